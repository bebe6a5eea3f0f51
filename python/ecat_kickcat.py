#!/usr/bin/env python3
"""KickCAT (PyPI kickcat, its master-side bindings) as an independent EtherCAT master against
ecat-drive-sim: init (scan, SII, mailboxes, PRE-OP), 0x1018 by SDO, the PDO mapping
(create_mapping), SAFE-OP, OP, then CYCLES process-data cycles through the CiA 402 sequence
to "operation enabled" with +torque: the position must rise.

Prints one JSON line with what it saw and exits 0, or prints the failure and exits 1.
"""
import argparse
import json
import struct
import sys
from datetime import timedelta

import kickcat


def fail(msg):
    print(f"ecat_kickcat: {msg}", file=sys.stderr)
    sys.exit(1)


def controlword(status):
    """The master's side of CiA 402 (as in ecat_pysoem.py)."""
    if status & 0x4F == 0x08:
        return 0x0080
    if status & 0x4F == 0x40:
        return 0x0006
    if status & 0x6F == 0x21:
        return 0x0007
    if status & 0x6F in (0x23, 0x27):
        return 0x000F
    return 0x0006


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("iface")
    ap.add_argument("--cycles", type=int, default=1000)
    a = ap.parse_args()

    link = kickcat.create_link(a.iface, "")
    # A frame's timeout: generous, the lab shares 2 cores with builds (on a dedicated NIC a
    # frame comes back in microseconds).
    link.set_timeout(timedelta(milliseconds=100))
    bus = kickcat.Bus(link)
    bus.init(timedelta(seconds=1))
    slaves = bus.slaves()
    if len(slaves) != 1:
        fail(f"found {len(slaves)} SubDevices, expected 1")
    dev = slaves[0]
    seen = {"address": dev.address}
    ident = []
    for sub in (1, 2, 3, 4):
        raw = bus.read_sdo(dev, 0x1018, sub, kickcat.Access.PARTIAL, 4, timedelta(seconds=1))
        ident.append(struct.unpack("<I", bytes(raw)[:4])[0])
    seen["sdo_1018"] = ident
    bus.create_mapping()
    seen["out_bytes"] = dev.output_size
    seen["in_bytes"] = dev.input_size
    out = bytearray(dev.output_size)
    dev.set_output_bytes(bytes(out))

    def cycle():
        bus.process_data()

    bus.request_state(kickcat.State.SAFE_OP)
    bus.wait_for_state(kickcat.State.SAFE_OP, timedelta(seconds=2), cycle)
    bus.request_state(kickcat.State.OPERATIONAL)
    bus.wait_for_state(kickcat.State.OPERATIONAL, timedelta(seconds=2), cycle)
    seen["reached"] = "OP"

    status, enabled_at, positions, errors = 0, None, [], 0
    for i in range(a.cycles):
        torque = 200 if enabled_at is not None else 0
        struct.pack_into("<Hbh", out, 0, controlword(status), 10, torque)
        dev.set_output_bytes(bytes(out))
        try:
            bus.process_data()
        except Exception as e:  # KickCAT raises on a lost frame or a wrong working counter
            errors += 1
            print(f"ecat_kickcat: cycle {i}: {e}", file=sys.stderr)
            continue
        status, position = struct.unpack_from("<Hi", bytes(dev.input_data), 0)
        if enabled_at is None and status & 0x6F == 0x27:
            enabled_at = i
        if enabled_at is not None:
            positions.append(position)
    seen["cycles"] = a.cycles
    seen["errors"] = errors
    seen["enabled_at_cycle"] = enabled_at
    seen["position_first_last"] = [positions[0], positions[-1]] if positions else []
    bus.request_state(kickcat.State.INIT)
    print(json.dumps(seen))
    if errors:
        fail(f"{errors} cycles failed")
    if enabled_at is None:
        fail("never reached operation enabled")
    if positions[-1] <= positions[0]:
        fail(f"position did not rise under +torque: {positions[0]} → {positions[-1]}")


if __name__ == "__main__":
    main()
