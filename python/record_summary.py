#!/usr/bin/env python3
"""Reads a servo-loop record.mcap with PyPI's `mcap` and `mcap-protobuf-support` (none of
servo-loop's own code) and prints one JSON object: messages per topic, and a few fields of the
first state and of the first and last command, decoded through the record's own protobuf schema.

    python3 python/record_summary.py DIR/record.mcap

The test suite runs it on a fresh record and compares the counts with report.json's.
"""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def summary(path):
    counts = {}
    first = {}
    last = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, proto in reader.iter_decoded_messages(log_time_order=False):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            leaf = channel.topic.rsplit("/", 1)[-1]
            if leaf == "status":
                continue
            fields = {d.name: getattr(proto, d.name) for d in proto.DESCRIPTOR.fields}
            first.setdefault(leaf, fields)
            last[leaf] = fields
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return {
        "counts": counts,
        "first": first,
        "last": last,
        "metadata_names": sorted(metadata),
        "record": metadata.get("record", {}),
    }


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: record_summary.py RECORD.mcap")
    json.dump(summary(sys.argv[1]), sys.stdout, default=str)
    print()
