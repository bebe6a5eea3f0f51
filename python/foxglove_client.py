#!/usr/bin/env python3
"""A headless Foxglove WebSocket client (protocol `foxglove.sdk.v1`, written here on PyPI
`websockets`): connects to `monitor --foxglove`, subscribes to the given topics, decodes every
message with the protobuf schema the server advertised, and prints one JSON line per message
({"topic", "log_time", "fields", "f64_bits"}: each double's bits) until the server closes or `--seconds` pass; and the server's parameters (the scenario) as one
{"parameters": [...]} line.

    python3 python/foxglove_client.py ws://127.0.0.1:8765 /servo/x/state /servo/x/command

The test suite compares what it received with record.mcap, seq by seq.
"""

import argparse
import asyncio
import base64
import json
import struct
import sys

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


def message_class(schema_name, schema_b64):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


async def run(url, topics, seconds, ready):
    decoders = {}  # subscription id -> (topic, class)
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        next_id = 1

        async def receive():
            nonlocal next_id
            async for frame in ws:
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "parameterValues":
                        print(json.dumps({"parameters": msg["parameters"]}), flush=True)
                    if msg.get("op") == "serverInfo" and "parameters" in msg.get("capabilities", []):
                        # The scenario, as the server's read-only parameters (all of them).
                        await ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "scenario"}))
                    if msg.get("op") != "advertise":
                        continue
                    subs = []
                    for ch in msg["channels"]:
                        if ch["topic"] in topics and ch["encoding"] == "protobuf":
                            cls = message_class(ch["schemaName"], ch["schema"])
                            decoders[next_id] = (ch["topic"], cls)
                            subs.append({"id": next_id, "channelId": ch["id"]})
                            next_id += 1
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        if ready:
                            print(json.dumps({"subscribed": [decoders[s["id"]][0] for s in subs]}), flush=True)
                    continue
                if frame[0] != 1:  # 1: message data
                    continue
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                if sub not in decoders:
                    continue
                topic, cls = decoders[sub]
                m = cls.FromString(bytes(frame[13:]))
                fields = {d.name: getattr(m, d.name) for d in m.DESCRIPTOR.fields}
                # A double's bits too: a JSON reader may round the decimal by one ulp.
                bits = {k: struct.unpack("<Q", struct.pack("<d", v))[0] for k, v in fields.items() if isinstance(v, float)}
                print(json.dumps({"topic": topic, "log_time": log_time, "fields": fields, "f64_bits": bits}))

        try:
            await asyncio.wait_for(receive(), seconds)
        except (asyncio.TimeoutError, websockets.ConnectionClosed):
            pass


def main():
    p = argparse.ArgumentParser()
    p.add_argument("url")
    p.add_argument("topics", nargs="+")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--connect-for", type=float, default=30.0, help="keep trying to connect this long")
    a = p.parse_args()
    loop_until = asyncio.get_event_loop_policy().new_event_loop()
    deadline = None
    import time

    deadline = time.monotonic() + a.connect_for
    while True:
        try:
            loop_until.run_until_complete(run(a.url, set(a.topics), a.seconds, True))
            break
        except OSError:
            if time.monotonic() > deadline:
                print("cannot connect to " + a.url, file=sys.stderr)
                sys.exit(1)
            time.sleep(0.05)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
