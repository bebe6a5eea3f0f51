#!/usr/bin/env python3
"""SOEM (PyPI pysoem) as an independent EtherCAT master against ecat-drive-sim.

Brings the one SubDevice on IFACE to OP, reads its identity (SII through SOEM's scan, and
0x1018 by SDO unless --no-sdo), maps the PDOs (config_map), exchanges CYCLES process-data
cycles and checks each against what the device behind it must answer:

- ``--expect echo``: the test stand-in, whose 4 input bytes echo the 4 output bytes;
- ``--expect drive``: the CiA 402 drive, taken through shutdown / switch on / enable
  operation, whose statusword must reach "operation enabled" and whose position must move
  in the direction of the target torque.

Prints one JSON line with what it saw and exits 0, or prints the failure and exits 1.
"""
import argparse
import json
import struct
import sys
import time

import pysoem

# How long SOEM waits for a frame to come back (µs). Its default, 2 ms, suits a real wire and a
# real-time host; this shared VM stops its vCPUs for 1–50 ms at times (the loop's overruns show
# it), so at 2 ms a frame the emulator answered is counted lost now and then. The emulator's own
# counters (frames received = answered) say whether it answered every frame; this says how long
# the master gives it, here or in the VM's stalls.
FRAME_TIMEOUT_US = 50_000
pysoem.settings.timeouts.ret = FRAME_TIMEOUT_US


def fail(msg):
    print(f"ecat_pysoem: {msg}", file=sys.stderr)
    sys.exit(1)


def state_name(s):
    return {1: "INIT", 2: "PRE-OP", 3: "BOOT", 4: "SAFE-OP", 8: "OP"}.get(s & 0x0F, hex(s))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("iface")
    ap.add_argument("--expect", choices=["echo", "drive", "fault"], required=True)
    ap.add_argument("--fault-code", type=lambda t: int(t, 0), default=0x2310,
                    help="with --expect fault: the 0x603F the drive must show")
    ap.add_argument("--dump-sii", type=int, default=0, metavar="WORDS",
                    help="read the first WORDS words of the SII EEPROM (in PRE-OP) into the JSON")
    ap.add_argument("--cycles", type=int, default=1000)
    ap.add_argument("--period", type=float, default=0.001, help="seconds between cycles")
    ap.add_argument("--no-sdo", action="store_true", help="the device has no SDO server")
    ap.add_argument("--dc", action="store_true", help="configure DC and Sync0 at --period")
    ap.add_argument("--tolerate-wkc", action="store_true",
                    help="count wrong working counters without failing (fault injection)")
    ap.add_argument("--watchdog-ms", type=float, default=1000,
                    help="the SM (process-data) watchdog: long, so that a Python hiccup on a "
                         "loaded machine is not an expiry")
    a = ap.parse_args()

    m = pysoem.Master()
    m.open(a.iface)
    found = m.config_init()
    if found != 1:
        fail(f"config_init found {found} SubDevices, expected 1")
    dev = m.slaves[0]
    seen = {"name": dev.name, "man": dev.man, "id": dev.id, "rev": dev.rev}
    if not a.no_sdo:
        ident = [struct.unpack("<I", dev.sdo_read(0x1018, sub))[0] for sub in (1, 2, 3, 4)]
        seen["sdo_1018"] = ident
        if ident[:3] != [dev.man, dev.id, dev.rev]:
            fail(f"0x1018 {ident} does not match the SII's identity {seen}")
        seen["sdo_1000"] = struct.unpack("<I", dev.sdo_read(0x1000, 0))[0]

    if a.dump_sii:
        words = bytearray()
        for w in range(0, a.dump_sii, 2):
            words += bytes(dev.eeprom_read(w))
        seen["sii_hex"] = words[: 2 * a.dump_sii].hex()

    iomap = m.config_map()
    dev.set_watchdog("processdata", a.watchdog_ms)
    seen["iomap_bytes"] = iomap
    seen["out_bytes"] = len(dev.output)
    seen["in_bytes"] = len(dev.input)
    if a.dc:
        m.config_dc()
        dev.dc_sync(True, int(a.period * 1e9))
    if m.state_check(pysoem.SAFEOP_STATE, 500_000) != pysoem.SAFEOP_STATE:
        m.read_state()
        fail(f"not SAFE-OP: {state_name(dev.state)} AL status {dev.al_status:#06x}")
    expected = m.expected_wkc
    seen["expected_wkc"] = expected

    m.send_processdata()
    m.receive_processdata(FRAME_TIMEOUT_US)
    m.state = pysoem.OP_STATE
    m.write_state()
    deadline = time.monotonic() + 5
    while m.state_check(pysoem.OP_STATE, 50_000) != pysoem.OP_STATE:
        m.send_processdata()
        m.receive_processdata(FRAME_TIMEOUT_US)
        if time.monotonic() > deadline:
            m.read_state()
            fail(f"not OP: {state_name(dev.state)} AL status {dev.al_status:#06x}")
    seen["reached"] = "OP"

    bad_wkc = 0
    mismatches = 0
    out_len = len(dev.output)
    if a.expect == "echo":
        for i in range(a.cycles):
            value = struct.pack("<I", 0x1000 + i)
            dev.output = value + bytes(out_len - 4)
            m.send_processdata()
            wkc = m.receive_processdata(FRAME_TIMEOUT_US)
            if wkc != expected:
                bad_wkc += 1
                print(f"ecat_pysoem: cycle {i}: working counter {wkc}, expected {expected}", file=sys.stderr)
            elif bytes(dev.input[:4]) != value:
                mismatches += 1
            time.sleep(a.period)
    else:
        (drive_cycles if a.expect == "drive" else fault_cycles)(a, m, dev, expected, seen)
        bad_wkc = seen.pop("bad_wkc")
        mismatches = seen.pop("mismatches")
    seen["cycles"] = a.cycles
    seen["bad_wkc"] = bad_wkc
    seen["mismatches"] = mismatches

    m.state = pysoem.INIT_STATE
    m.write_state()
    m.close()
    print(json.dumps(seen))
    if (bad_wkc and not a.tolerate_wkc) or mismatches:
        fail(f"{bad_wkc} cycles with a wrong working counter, {mismatches} with wrong inputs")


def controlword(status):
    """The master's side of the CiA 402 state machine: the controlword that takes the drive
    from the state its statusword shows one step towards "operation enabled"."""
    if status & 0x4F == 0x08:
        return 0x0080  # fault: fault reset
    if status & 0x4F == 0x40:
        return 0x0006  # switch on disabled: shutdown
    if status & 0x6F == 0x21:
        return 0x0007  # ready to switch on: switch on
    if status & 0x6F in (0x23, 0x27):
        return 0x000F  # switched on / operation enabled: enable operation
    return 0x0006  # quick stop active, not ready: shutdown when possible


def state_of(status):
    if status & 0x4F == 0x40:
        return "switch on disabled"
    if status & 0x4F == 0x0F:
        return "fault reaction active"
    if status & 0x4F == 0x08:
        return "fault"
    return {0x21: "ready to switch on", 0x23: "switched on", 0x27: "operation enabled",
            0x07: "quick stop active"}.get(status & 0x6F, f"{status:#06x}")


def drive_cycles(a, m, dev, expected, seen):
    """The CiA 402 sequence on the default mapping (RxPDO: controlword, modes of operation =
    CST, target torque; TxPDO: statusword, position, velocity, torque, error code, modes
    display), then torque: +20 % of rated for half the remaining cycles, −20 % for the rest.
    The drive must reach "operation enabled", show CST, report the torque it was given, and
    its position must rise under + torque and fall back under − torque."""
    out = bytearray(len(dev.output))
    bad_wkc = 0
    states = []
    status = 0
    cycles_seen = seen["cycle_io"] = []

    def cycle(control, torque):
        nonlocal bad_wkc
        struct.pack_into("<Hbh", out, 0, control, 10, torque)
        dev.output = bytes(out)
        m.send_processdata()
        wkc = m.receive_processdata(FRAME_TIMEOUT_US)
        if wkc != expected:
            bad_wkc += 1
            if not a.tolerate_wkc:
                print(f"ecat_pysoem: working counter {wkc}, expected {expected}", file=sys.stderr)
        if a.period:
            time.sleep(a.period)
        inputs = struct.unpack_from("<HiihHb", bytes(dev.input), 0)
        # Every cycle as sent and answered: the test replays the outputs into the drive model.
        cycles_seen.append([bytes(out).hex(), bytes(dev.input).hex()])
        return inputs

    enabled_at = None
    trace = []
    for i in range(a.cycles):
        if enabled_at is None:
            status, *_ = cycle(controlword(status), 0)
            if not states or states[-1] != state_of(status):
                states.append(state_of(status))
            if state_of(status) == "operation enabled":
                enabled_at = i
        else:
            torque = 200 if i < (enabled_at + a.cycles) // 2 else -200
            status, position, velocity, torque_actual, error, mode = cycle(0x000F, torque)
            trace.append((torque, position, velocity, torque_actual, status, mode))
    seen["states"] = states
    seen["enabled_at_cycle"] = enabled_at
    problems = []
    if enabled_at is None:
        problems.append("never reached operation enabled")
    else:
        up = [t for t in trace if t[0] > 0]
        down = [t for t in trace if t[0] < 0]
        if not up or not down:
            problems.append("too few cycles after operation enabled")
        else:
            seen["position_up"] = [up[0][1], up[-1][1]]
            seen["position_down"] = [down[0][1], down[-1][1]]
            if up[-1][1] <= up[0][1]:
                problems.append(f"position did not rise under +torque: {up[0][1]} → {up[-1][1]}")
            if down[-1][2] >= down[0][2]:
                problems.append(f"velocity did not fall under −torque: {down[0][2]} → {down[-1][2]}")
            if any(state_of(t[4]) != "operation enabled" for t in trace):
                problems.append("left operation enabled under torque")
            if any(t[5] != 10 for t in trace):
                problems.append("modes of operation display is not CST (10)")
            # Torque actual is the amplifier's output after its deadzone: 0 or the target's
            # sign, never more than the target; above the deadzone on the way up.
            # In realtime the inputs are latched before the frame's outputs act (at Sync0, or
            # as the frame arrives): the torque actual may still be the previous cycle's.
            def fits(actual, target):
                return 0 <= actual <= target or target <= actual <= 0
            wrong = [t for k, t in enumerate(trace)
                     if not (fits(t[3], t[0]) or (k > 0 and fits(t[3], trace[k - 1][0])))]
            if all(t[3] == 0 for t in up):
                problems.append("torque actual stayed 0 under +torque")
            if wrong:
                problems.append(f"torque actual is not the target torque less the deadzone: {wrong[:3]}")
    for p in problems:
        print(f"ecat_pysoem: {p}", file=sys.stderr)
    seen["bad_wkc"] = bad_wkc
    seen["mismatches"] = len(problems)


def fault_cycles(a, m, dev, expected, seen):
    """A drive fault injected at a plant step: the walk to "operation enabled" with +torque,
    then the drive must show fault with 0x603F = --fault-code and torque actual 0; a fault
    reset and the walk again must bring it back to "operation enabled"."""
    out = bytearray(len(dev.output))
    status, control, bad_wkc = 0, 0, 0
    events = []
    problems = []
    for i in range(a.cycles):
        control = controlword(status)
        torque = 200 if state_of(status) == "operation enabled" else 0
        struct.pack_into("<Hbh", out, 0, control, 10, torque)
        dev.output = bytes(out)
        m.send_processdata()
        if m.receive_processdata(FRAME_TIMEOUT_US) != expected:
            bad_wkc += 1
        status, _, _, torque_actual, error, _ = struct.unpack_from("<HiihHb", bytes(dev.input), 0)
        st = state_of(status)
        if not events or events[-1][1] != st:
            events.append((i, st, error))
        if st == "fault" and torque_actual != 0:
            problems.append(f"cycle {i}: torque actual {torque_actual} in fault")
    seen["events"] = events
    faults = [e for e in events if e[1] == "fault"]
    if not faults:
        problems.append("the drive never showed fault")
    elif faults[0][2] != a.fault_code:
        problems.append(f"0x603F in fault is {faults[0][2]:#06x}, expected {a.fault_code:#06x}")
    elif not any(e[1] == "operation enabled" and e[0] > faults[0][0] for e in events):
        problems.append("not back to operation enabled after the fault reset")
    for p in problems[:5]:
        print(f"ecat_pysoem: {p}", file=sys.stderr)
    seen["bad_wkc"] = bad_wkc
    seen["mismatches"] = len(problems)


if __name__ == "__main__":
    main()
