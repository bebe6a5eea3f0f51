#!/usr/bin/env python3
"""Re-writes a record.mcap with PyPI's `mcap` writer at its defaults (zstd chunks), as another
tool would: every schema, channel, message (in file order) and metadata record, none of
servo-loop's code. The test suite replays the result (`servo-loop replay` reads zstd).

    python3 python/rewrite_record.py IN/record.mcap OUT/record.mcap
"""

import sys

from mcap.reader import make_reader
from mcap.writer import Writer


def rewrite(src, dst):
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        metadata = list(reader.iter_metadata())
        w = Writer(out)  # the defaults: zstd chunks
        w.start(profile=reader.get_header().profile, library="pypi mcap (rewrite_record.py)")
        schema_ids = {}
        for sid, s in summary.schemas.items():
            schema_ids[sid] = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        channel_ids = {}
        for cid, c in summary.channels.items():
            channel_ids[cid] = w.register_channel(
                topic=c.topic,
                message_encoding=c.message_encoding,
                schema_id=schema_ids.get(c.schema_id, 0),
                metadata=dict(c.metadata),
            )
        # The scenario first, the end-of-run records after the messages, as the monitor writes.
        first = [m for m in metadata if m.name == "scenario"]
        for m in first:
            w.add_metadata(m.name, dict(m.metadata))
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            w.add_message(
                channel_id=channel_ids[channel.id],
                log_time=message.log_time,
                data=message.data,
                publish_time=message.publish_time,
                sequence=message.sequence,
            )
        for m in metadata:
            if m.name != "scenario":
                w.add_metadata(m.name, dict(m.metadata))
        w.finish()


if __name__ == "__main__":
    rewrite(sys.argv[1], sys.argv[2])
