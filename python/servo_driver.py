#!/usr/bin/env python3
"""A servo-loop driver in Python: the template for vendor SDKs that only speak Python.

It implements the driver contract (docs/driver-contract.md) with the `iceoryx2` package from
PyPI (0.10, the same version as the Rust crate) and ctypes mirrors of the two samples, around a
plant emulator of its own (servo_plant.py beside this file): the same DC servo as `plant-sim`
(J·θ̈ + B·θ̇ + T_d + T_c·sign(θ̇) = D_d(sat(u)), eq. 8 of the seed paper, with the amplifier's
optional command quantum and saturation and its deadzone, eq. 1), integrated by the same RK4,
seen through the same `[sensor]` model (noise, encoder, velocity estimate, delay), so that a
lockstep run records what `servo-loop sim` records, bit for bit. The Rust `controller` and
`monitor` close the loop with it unchanged:

    python3 -m venv .venv && .venv/bin/pip install -r python/requirements.txt
    target/release/monitor    --scenario paper-adaptive --mode lockstep --out run-py &
    target/release/controller --scenario paper-adaptive --mode lockstep &
    .venv/bin/python python/servo_driver.py --scenario paper-adaptive --mode lockstep

To drive real hardware, replace `ServoPlant` with your SDK: `read()` returns what the encoder
(θ from its count, no true state) and the amplifier say at the start of a period, `apply()`
puts out a voltage, `go_safe()` puts out zero. Everything else (clock, handshake, watchdog, validation, shutdown) is the contract and
stays as it is.

Arguments mirror the Rust processes' (`--scenario`, `--mode`, `--axis`, `--prefix`,
`--duration`, `--start-timeout`, `--no-monitor`). Exit codes: 0 ok, 2 invalid input (arguments,
scenario, a peer with another sample layout), 1 a failure at run time.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import math
import os
import signal
import sys
import time
import tomllib

from servo_plant import ServoPlant

PROG = "servo_driver.py"
NODE_NAME = "servo-driver-py"  # the iceoryx2 node, and the process name in the run's report

# ---------------------------------------------------------------------------------------------
# The contract: sample layouts, flags, service names, QoS. Mirrors common/src/sample.rs and
# common/src/service/; docs/driver-contract.md is the reference, and a test compares all three.
# ---------------------------------------------------------------------------------------------

LAYOUT_VERSION = 3
LAYOUT_VERSION_KEY = "servo.layout_version"
NONE = 2**64 - 1  # "no command applied yet" / "timestamp not taken"

END_OF_RUN = 1 << 0
STALE_COMMAND = 1 << 1
STALE_STATE = 1 << 2
INVALID_STATE = 1 << 3
INVALID_COMMAND = 1 << 4
OVERRUN = 1 << 5
SAFE_OUTPUT = 1 << 6
ADAPTATION_FROZEN = 1 << 7
LAW_RESET = 1 << 8  # controller: the law diverged; zero volts, estimates start over
VELOCITY_NOT_MEASURED = 1 << 9  # driver: position only, omega_rad_s means nothing
TRUE_STATE = 1 << 10  # driver: an emulator's exact state is in theta_true_rad, omega_true_rad_s
# The drive's state (driver; the controller echoes them on its 0 V answer). None set: "operation
# enabled", which is what a driver without a drive state machine, as this one, says.
DRIVE_DISABLED = 1 << 11
DRIVE_QUICK_STOP = 1 << 12
DRIVE_FAULT = 1 << 13  # with drive_error_code, CiA 402 0x603F, never 0

MAX_PUBLISHERS = 1  # state and command: one driver, one controller per axis
MAX_PROGRESS_PUBLISHERS = 2
MAX_STATUS_PUBLISHERS = 4  # status: a driver and a controller, and their successors
MAX_SUBSCRIBERS = 8
SUBSCRIBER_MAX_BUFFER_SIZE = 8192
SUBSCRIBER_MAX_BORROWED_SAMPLES = 2
HISTORY_SIZE = 0
STATUS_HISTORY_SIZE = 2  # the status service keeps the start-up and end-of-run reports
ENABLE_SAFE_OVERFLOW = True
MAX_NODES = 20
PUBLISHER_MAX_LOANED_SAMPLES = 2
MAX_NOTIFIERS = 2
MAX_LISTENERS = 8
CONTROLLER_BUFFER_SIZE = 16
PROGRESS_BUFFER_SIZE = 4
STATUS_TEXT_BYTES = 1016
STATUS_BUFFER_SIZE = 8  # the status service's largest subscriber buffer (a 1 KiB sample)

u64, f64, u32, u16 = ctypes.c_uint64, ctypes.c_double, ctypes.c_uint32, ctypes.c_uint16


class StateSample(ctypes.Structure):
    """`servo.State.v3`, 128 bytes: the driver's sample of the plant at step `seq`."""

    _fields_ = [
        ("seq", u64),
        ("t_sim_s", f64),
        ("theta_rad", f64),
        ("omega_rad_s", f64),
        ("u_applied_v", f64),
        ("torque_v", f64),
        ("cmd_seq_applied", u64),
        ("t_deadline_ns", u64),
        ("t_wake_ns", u64),
        ("t_publish_ns", u64),
        ("t_cmd_rx_ns", u64),
        ("theta_true_rad", f64),
        ("omega_true_rad_s", f64),
        ("encoder_count", ctypes.c_int64),
        ("counts_per_rev", u32),
        ("layout_version", u32),
        ("flags", u32),
        ("drive_error_code", u16),
        ("_reserved", u16),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; must equal the Rust `#[type_name]`."""
        return "servo.State.v3"


class CommandSample(ctypes.Structure):
    """`servo.Command.v3`, 160 bytes: the controller's answer to the state with the same seq."""

    _fields_ = [
        ("seq", u64),
        ("t_sim_s", f64),
        ("u_v", f64),
        ("w_v", f64),
        ("e_rad", f64),
        ("s_rad_s", f64),
        ("j_hat", f64),
        ("b_hat", f64),
        ("d_plus_hat_v", f64),
        ("d_minus_hat_v", f64),
        ("pd_v", f64),
        ("model_v", f64),
        ("robust_v", f64),
        ("precomp_v", f64),
        ("theta_hat_rad", f64),
        ("omega_hat_rad_s", f64),
        ("disturbance_hat_v", f64),
        ("t_state_rx_ns", u64),
        ("t_publish_ns", u64),
        ("layout_version", u32),
        ("flags", u32),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; must equal the Rust `#[type_name]`."""
        return "servo.Command.v3"


class MonitorProgress(ctypes.Structure):
    """`servo.MonitorProgress.v1`, 16 bytes: how far the monitor has recorded (lockstep only)."""

    _fields_ = [("state_seq", u64), ("layout_version", u32), ("_reserved", u32)]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; must equal the Rust `#[type_name]`."""
        return "servo.MonitorProgress.v1"


class StatusSample(ctypes.Structure):
    """`servo.Status.v1`, 1024 bytes: what a process reports of itself, UTF-8 JSON lines."""

    _fields_ = [("layout_version", u32), ("len", u32), ("text", ctypes.c_uint8 * STATUS_TEXT_BYTES)]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; must equal the Rust `#[type_name]`."""
        return "servo.Status.v1"


assert ctypes.sizeof(StateSample) == 128 and ctypes.alignment(StateSample) == 8
assert ctypes.sizeof(CommandSample) == 160 and ctypes.alignment(CommandSample) == 8
assert ctypes.sizeof(MonitorProgress) == 16
assert ctypes.sizeof(StatusSample) == 1024


def layout_text() -> str:
    """The ctypes layouts, one line per type and per field, for the contract test:
    `type NAME SIZE ALIGN`, then `field NAME OFFSET SIZE`."""
    lines = []
    for t in (StateSample, CommandSample, MonitorProgress):
        lines.append(f"type {t.type_name()} {ctypes.sizeof(t)} {ctypes.alignment(t)}")
        for name, _ in t._fields_:
            lines.append(f"field {name} {getattr(t, name).offset} {getattr(t, name).size}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Scenario: the keys a driver needs, from a built-in name or a TOML file (`servo-loop scenario
# NAME` prints one). The Rust peers validate the whole file; this reads only the plant's part.
# ---------------------------------------------------------------------------------------------

DEFAULTS = {
    "run": {"duration_s": 10.0, "dt_s": 1e-4, "theta0_rad": 0.0, "omega0_rad_s": 0.0},
    "plant": {"j": 7.876e-3, "b": 8.666e-3, "coulomb_v": 0.0},
    "amplifier": {"d_plus_v": 0.08, "d_minus_v": -0.2, "u_max_v": None, "command_quantum_v": 0.0},
    "disturbance": {"step_v": 0.0, "step_at_s": 2.0},
    "loop": {"watchdog_periods": 3},
    "limits": {"u_max_cmd_v": 10.0},
    "rt": {"plant_core": 1, "fifo_priority": 80, "lock_memory": True, "break_us": None},
    # common/src/config/sensing.rs: the exact sensor.
    "sensor": {
        "counts_per_rev": 0,
        "velocity": "exact",
        "velocity_tau_s": 1e-3,
        "noise_rad": 0.0,
        "seed": 0,
        "delay_periods": 0,
    },
    "observer": {"kind": "none"},  # the controller's; read only for the rule beside sensor.velocity
}

VELOCITY_SOURCES = ("exact", "difference", "filtered", "none")
OBSERVER_KINDS = ("none", "difference", "lowpass", "kalman")
MAX_SENSOR_DELAY_PERIODS = 1000
ENCODER_16K = {"counts_per_rev": 16384, "velocity": "difference"}

# What the built-in scenarios change in the plant's part (common/src/config/mod.rs).
BUILTIN = {
    "paper-pd": {},
    "paper-adaptive": {},
    "paper-disturbance": {"disturbance": {"step_v": 0.4}},
    "paper-disturbance-neg": {"disturbance": {"step_v": -0.4}},
    "paper-saturated": {"disturbance": {"step_v": 0.4}, "amplifier": {"u_max_v": 0.8}},
    "encoder-16k": {"sensor": ENCODER_16K},
    "encoder-16k-observer": {"sensor": ENCODER_16K, "observer": {"kind": "kalman"}},
}


class InputError(Exception):
    """Invalid input: exit code 2, one line."""


def load_scenario(name_or_path: str, duration: float | None) -> dict:
    """The scenario as {section: {key: value}}, defaults filled in and the used keys checked."""
    if name_or_path.endswith(".toml") or (os.path.isfile(name_or_path) and name_or_path not in BUILTIN):
        try:
            with open(name_or_path, "rb") as f:
                given = tomllib.load(f)
        except OSError as e:
            raise InputError(f"cannot read scenario file {name_or_path}: {e.strerror}") from e
        except tomllib.TOMLDecodeError as e:
            raise InputError(f"invalid scenario file {name_or_path}: {e}") from e
    elif name_or_path in BUILTIN:
        given = BUILTIN[name_or_path]
    else:
        known = ", ".join(BUILTIN)
        raise InputError(
            f"unknown scenario '{name_or_path}' (built-in: {known}; or give a path to a .toml file)"
        )
    s = {section: dict(values) for section, values in DEFAULTS.items()}
    sensor_given = given.get("sensor", {})
    if not isinstance(sensor_given, dict):
        raise InputError("invalid scenario: sensor must be a table ([sensor])")
    for key in sensor_given:
        if key not in s["sensor"]:
            known = ", ".join(s["sensor"])
            raise InputError(f"invalid scenario: unknown key sensor.{key} (known: {known})")
    for section, values in given.items():
        if section in s and isinstance(values, dict):
            for key, value in values.items():
                if key in s[section]:
                    s[section][key] = value
    if duration is not None:
        s["run"]["duration_s"] = duration

    def rule(field: str, ok: bool, text: str) -> None:
        section, key = field.split(".")
        value = s[section][key]
        if not ok:
            shown = f'"{value}"' if isinstance(value, str) else value  # as TOML writes it
            raise InputError(f"invalid scenario: {field} = {shown} ({text})")

    def num(field: str) -> float:
        section, key = field.split(".")
        value = s[section][key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            rule(field, False, "must be a finite number")
        return float(value)

    run = s["run"]
    rule("run.duration_s", num("run.duration_s") > 0, "must be finite and > 0")
    rule("run.dt_s", num("run.dt_s") > 0, "must be finite and > 0")
    rule("run.dt_s", run["dt_s"] <= run["duration_s"], "must be <= run.duration_s")
    num("run.theta0_rad")
    num("run.omega0_rad_s")
    rule("plant.j", num("plant.j") > 0, "must be finite and > 0")
    rule("plant.b", num("plant.b") >= 0, "must be finite and >= 0")
    rule("plant.coulomb_v", num("plant.coulomb_v") >= 0, "must be finite and >= 0")
    rule("amplifier.d_plus_v", num("amplifier.d_plus_v") >= 0, "must be finite and >= 0")
    rule("amplifier.d_minus_v", num("amplifier.d_minus_v") <= 0, "must be finite and <= 0")
    if s["amplifier"]["u_max_v"] is not None:
        rule("amplifier.u_max_v", num("amplifier.u_max_v") > 0, "must be finite and > 0")
    rule("amplifier.command_quantum_v", num("amplifier.command_quantum_v") >= 0, "must be finite and >= 0")
    num("disturbance.step_v")
    rule("disturbance.step_at_s", num("disturbance.step_at_s") >= 0, "must be finite and >= 0")
    wd = s["loop"]["watchdog_periods"]
    rule("loop.watchdog_periods", isinstance(wd, int) and wd >= 1, "must be >= 1")
    rule("limits.u_max_cmd_v", num("limits.u_max_cmd_v") > 0, "must be finite and > 0")
    check_sensor(s, rule, num)
    run["steps"] = int(round(run["duration_s"] / run["dt_s"]))
    return s


def check_sensor(s: dict, rule, num) -> None:
    """`[sensor]` by the rules of common/src/config/sensing.rs (and the TOML types its serde
    reads: whole numbers in range, a known velocity)."""
    sensor = s["sensor"]

    def whole(field: str, top: int) -> None:
        value = sensor[field.split(".")[1]]
        ok = isinstance(value, int) and not isinstance(value, bool) and 0 <= value <= top
        rule(field, ok, f"must be a whole number from 0 to {top}")

    whole("sensor.counts_per_rev", 2**32 - 1)
    velocity = sensor["velocity"]
    choices = ", ".join(f'"{v}"' for v in VELOCITY_SOURCES)
    rule("sensor.velocity", velocity in VELOCITY_SOURCES, f"must be one of {choices}")
    rule("sensor.velocity_tau_s", num("sensor.velocity_tau_s") > 0, "must be finite and > 0")
    rule("sensor.noise_rad", num("sensor.noise_rad") >= 0, "must be finite and >= 0")
    whole("sensor.seed", 2**63 - 1)
    delay = sensor["delay_periods"]
    whole("sensor.delay_periods", 2**32 - 1)
    rule("sensor.delay_periods", delay <= MAX_SENSOR_DELAY_PERIODS, f"must be <= {MAX_SENSOR_DELAY_PERIODS}")
    kind = s["observer"]["kind"]
    choices = ", ".join(f'"{k}"' for k in OBSERVER_KINDS)
    rule("observer.kind", kind in OBSERVER_KINDS, f"must be one of {choices}")
    if velocity == "none" and kind == "none":
        rule("observer.kind", False, "must not be none when sensor.velocity = none (the drive measures no speed)")


# ---------------------------------------------------------------------------------------------
# The clock: CLOCK_MONOTONIC, absolute-deadline sleeps, 1 ns timer slack (as common/src/rt.rs).
# ---------------------------------------------------------------------------------------------

_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
PR_SET_TIMERSLACK = 29
MCL_CURRENT, MCL_FUTURE = 1, 2


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_libc.clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
_ts = _Timespec()
monotonic_ns = time.monotonic_ns  # CLOCK_MONOTONIC on Linux: comparable with the Rust processes


def sleep_until_ns(deadline_ns: int) -> None:
    """clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME): never wakes before the deadline."""
    _ts.tv_sec, _ts.tv_nsec = divmod(deadline_ns, 1_000_000_000)
    while _libc.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(_ts), None) == 4:  # EINTR
        if STOP[0]:
            return


def apply_rt(s: dict, realtime: bool) -> list[tuple[str, str, str | None]]:
    """As plant-sim: timer slack, core and mlockall always; SCHED_FIFO in realtime only (a
    lockstep loop spins all the time, and the kernel throttles a spinning FIFO thread).
    Returns (setting, what was asked, why it was refused or None) for each setting."""
    items = []

    def errno_reason() -> str:
        return os.strerror(ctypes.get_errno())

    ok = _libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(1), 0, 0, 0) == 0
    items.append(("timer_slack", "timer slack 1 ns", None if ok else errno_reason()))
    rt = s["rt"]
    if rt.get("plant_core") is not None:
        core = int(rt["plant_core"])
        try:
            os.sched_setaffinity(0, {core})
            items.append(("core", f"core {core}", None))
        except OSError as e:
            items.append(("core", f"core {core}", e.strerror))
    if rt.get("lock_memory"):
        ok = _libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0
        items.append(("mlockall", "mlockall", None if ok else errno_reason()))
    prio = int(rt.get("fifo_priority") or 0)
    if realtime and prio > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            items.append(("sched_fifo", f"SCHED_FIFO {prio}", None))
        except OSError as e:
            items.append(("sched_fifo", f"SCHED_FIFO {prio}", e.strerror))
    return items


def rt_lines(items: list[tuple[str, str, str | None]]) -> str:
    """What the real-time settings did, as the status report's JSON lines (common/src/status.rs)."""
    lines = []
    for setting, requested, reason in items:
        detail = requested if reason is None else f"{requested} (refused: {reason})"
        item = {"process": NODE_NAME, "setting": setting, "applied": reason is None, "detail": detail}
        lines.append(json.dumps(item) + "\n")
    return "".join(lines)


def counters_line(counters: dict[str, int]) -> str:
    """The run's counters, as the status report's JSON line (common/src/status.rs)."""
    return json.dumps({"process": NODE_NAME, "counters": counters}, separators=(",", ":")) + "\n"


STOP = [False]


def _on_signal(_signum, _frame) -> None:
    if STOP[0]:
        os._exit(130)  # second signal: the user insists
    STOP[0] = True


# ---------------------------------------------------------------------------------------------
# The services: the same names, QoS and layout attribute as common/src/service/, so whoever
# comes first creates them and the others open them.
# ---------------------------------------------------------------------------------------------


class RunError(Exception):
    """A failure at run time: exit code 1."""


def _pub_sub(
    iox2,
    node,
    name: str,
    payload,
    max_publishers: int = MAX_PUBLISHERS,
    history_size: int = HISTORY_SIZE,
    max_buffer_size: int = SUBSCRIBER_MAX_BUFFER_SIZE,
):
    verifier = iox2.AttributeVerifier.new().require(
        iox2.AttributeKey.new(LAYOUT_VERSION_KEY), iox2.AttributeValue.new(str(LAYOUT_VERSION))
    )
    builder = (
        node.service_builder(iox2.ServiceName.new(name))
        .publish_subscribe(payload)
        .max_publishers(max_publishers)
        .max_subscribers(MAX_SUBSCRIBERS)
        .subscriber_max_buffer_size(max_buffer_size)
        .subscriber_max_borrowed_samples(SUBSCRIBER_MAX_BORROWED_SAMPLES)
        .history_size(history_size)
        .enable_safe_overflow(ENABLE_SAFE_OVERFLOW)
        .max_nodes(MAX_NODES)
    )
    try:
        return builder.open_or_create_with_attributes(verifier)
    except iox2.PublishSubscribeOpenOrCreateError as e:
        if "IncompatibleAttributes" in str(e):
            theirs = _layout_of(iox2, node, name)
            raise InputError(
                f"layout version mismatch on {name}: this process speaks {LAYOUT_VERSION}, "
                f"the service was created with {theirs}"
            ) from e
        raise RunError(f"cannot open {name}: {e}") from e


def _layout_of(iox2, node, name: str) -> str:
    try:
        details = iox2.Service.details(
            iox2.ServiceName.new(name), node.config, iox2.MessagingPattern.PublishSubscribe, iox2.ServiceType.Ipc
        )
        for attribute in details.attributes.values:
            if attribute.key.to_string() == LAYOUT_VERSION_KEY:
                return attribute.value.to_string()
    except Exception:  # noqa: BLE001 - only used to word an error message
        pass
    return "none"


def _event(iox2, node, name: str):
    try:
        return (
            node.service_builder(iox2.ServiceName.new(name))
            .event()
            .max_notifiers(MAX_NOTIFIERS)
            .max_listeners(MAX_LISTENERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
        )
    except iox2.EventOpenOrCreateError as e:
        raise RunError(f"cannot open {name}: {e}") from e


class RoleHeld(Exception):
    """The driver role on the axis is held by another live process: exit code 2."""


def _live_nodes(iox2, node) -> str:
    """The live nodes other than ours, by name and pid: the binding does not say which one
    holds a port, so the user sees the candidates."""
    seen = []
    for state in iox2.Node.list(iox2.ServiceType.Ipc, iox2.config.global_config()):
        if isinstance(state, iox2.NodeState.Alive):
            view = state[0]
            if view.id.value != node.id.value and view.details is not None:
                seen.append(f"node '{view.details.name.as_str()}' pid {view.details.process_id}")
    return "live nodes: " + (", ".join(seen) or "none readable")


class Ports:
    """The driver's ports, built in the order the handshake needs (common/src/service/mod.rs module doc)."""

    def __init__(self, iox2, node, prefix: str, axis: str) -> None:
        base = f"{prefix}/{axis}"
        self.base = base
        self.iox2, self.node = iox2, node
        self.state_service = _pub_sub(iox2, node, f"{base}/state", StateSample)
        self.command_service = _pub_sub(iox2, node, f"{base}/command", CommandSample)
        self.progress_service = _pub_sub(
            iox2, node, f"{base}/monitor_progress", MonitorProgress, MAX_PROGRESS_PUBLISHERS
        )
        self.status_service = _pub_sub(
            iox2, node, f"{base}/status", StatusSample, MAX_STATUS_PUBLISHERS, STATUS_HISTORY_SIZE, STATUS_BUFFER_SIZE
        )
        self.state_event = _event(iox2, node, f"{base}/state_event")
        _event(iox2, node, f"{base}/command_event")
        # Before any port: a refused driver must leave a running loop untouched.
        if self.state_service.dynamic_config.number_of_publishers > 0:
            raise RoleHeld(f"the driver role on {base} is held by a live process ({_live_nodes(iox2, node)}): "
                           "one driver per axis; stop it first, or use another --axis")
        self.commands = self.command_service.subscriber_builder().buffer_size(CONTROLLER_BUFFER_SIZE).create()
        self.progress = self.progress_service.subscriber_builder().buffer_size(PROGRESS_BUFFER_SIZE).create()
        self.states = None
        self.notifier = None
        self.status = None

    def connect(self, with_monitor: bool, timeout_s: float) -> None:
        """Waits for the controller (and monitor), *then* creates the state publisher."""
        extra = 1 if with_monitor else 0
        need = (1 + extra, 1, 1 + extra)  # state subscribers, command publishers, command subscribers
        until = time.monotonic() + timeout_s
        while True:
            have = (
                self.state_service.dynamic_config.number_of_subscribers,
                self.command_service.dynamic_config.number_of_publishers,
                self.command_service.dynamic_config.number_of_subscribers,
            )
            if all(h >= n for h, n in zip(have, need)):
                break
            if STOP[0]:
                raise RunError("stopped before the peers connected")
            if time.monotonic() > until:
                raise RunError(
                    f"peers on {self.base} did not connect within {timeout_s:g} s: have state "
                    f"{have[0]} sub, command {have[1]} pub/{have[2]} sub, need {need[0]} sub, "
                    f"{need[1]} pub/{need[2]} sub"
                )
            time.sleep(0.0002)
        # Python sees only the number_of_subscribers property, which counts a port as soon as it takes its
        # slot, before it is fully registered; Rust counts fully registered ports. A short grace
        # lets a port that was just counted finish registering before the publisher reads the
        # list, so the first state is not lost.
        time.sleep(0.02)
        # The state service takes one publisher: of two drivers racing through start-up, iceoryx2
        # gives it to exactly one.
        try:
            self.states = (
                self.state_service.publisher_builder().max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES).create()
            )
        except self.iox2.PublisherCreateError as e:
            if self.state_service.dynamic_config.number_of_publishers == 0:
                raise
            raise RoleHeld(
                f"the driver role on {self.base} was taken by another driver starting at the same time "
                f"({_live_nodes(self.iox2, self.node)}): one driver per axis"
            ) from e
        self.notifier = self.state_event.notifier_builder().create()
        # After the handshake: no peer waits for it.
        try:
            self.status = (
                self.status_service.publisher_builder().max_loaned_samples(PUBLISHER_MAX_LOANED_SAMPLES).create()
            )
        except Exception as e:  # noqa: BLE001 - reporting never fails the run
            print(f"{PROG}: no status reports for this run: {e}", file=sys.stderr)

    def report(self, text: str) -> None:
        """Publishes a status report for the monitor's report.json; never fails the run."""
        data = text.encode("utf-8")
        if self.status is None or len(data) > STATUS_TEXT_BYTES:
            print(f"{PROG}: cannot publish a status report of {len(data)} bytes", file=sys.stderr)
            return
        sample = StatusSample(layout_version=LAYOUT_VERSION, len=len(data))
        ctypes.memmove(sample.text, data, len(data))
        try:
            self.status.loan_uninit().write_payload(sample).send()
        except Exception as e:  # noqa: BLE001 - reporting never fails the run
            print(f"{PROG}: cannot publish a status report: {e}", file=sys.stderr)

    def connect_before_first_state(self) -> int:
        """Connects every port to the peers the handshake counted, *before* state 0, and drains
        the commands sent before it (no state for them to answer yet); returns how many. A
        subscriber maps a publisher's data segment on its first receive after the publisher
        appears: 10-15 ms under mlockall, a stall of 100+ periods if it came after state 0."""
        self.states.update_connections()
        self.commands.has_samples()  # has_samples() updates the connections, as receive() does
        self.progress.has_samples()
        drained = 0
        while self.commands.receive() is not None:
            drained += 1
        while self.progress.receive() is not None:
            pass
        return drained

    def publish(self, state: StateSample) -> None:
        state.t_publish_ns = monotonic_ns()
        self.states.loan_uninit().write_payload(state).send()
        self.notifier.notify()


def valid_command(c, u_limit_v: float) -> bool:
    """A command may reach the amplifier: our layout, finite, within the limit."""
    return c.layout_version == LAYOUT_VERSION and math.isfinite(c.u_v) and abs(c.u_v) <= u_limit_v


class Summary:
    """What a run did (printed when something was rejected or tripped)."""

    def __init__(self) -> None:
        self.periods = 0
        self.applied = 0
        self.rejected = 0
        self.watchdog_trips = 0
        self.overrun_periods = 0
        self.next_seq = 0

    def counters(self) -> dict[str, int]:
        """The counters of the run's status report (the kit's names where they mean the same)."""
        return {
            "periods": self.periods + 1,  # the END_OF_RUN state included, as the kit counts
            "commands_applied": self.applied,
            "commands_rejected": self.rejected,
            "watchdog_trips": self.watchdog_trips,
            "overrun_periods": self.overrun_periods,
            # This process's CPU time so far, as the kit's StatusReporter adds it (the monitor
            # tells the loop's use of its core from everyone else's with it).
            "cpu_us": time.process_time_ns() // 1000,
        }


def make_state(seq: int, t_sim_s: float, m) -> StateSample:
    """The state of a measurement from ServoPlant.read (common/src/driver.rs, Measurement::state)."""
    theta, omega, encoder, theta_true, omega_true, u, torque, cmd_seq = m
    # An emulator knows the plant's exact state: the record's tracking error is of it. A real
    # drive gives None for it: theta_true_rad, omega_true_rad_s stay 0 and TRUE_STATE clear.
    flags = 0 if theta_true is None else TRUE_STATE
    if theta_true is None:
        theta_true, omega_true = 0.0, 0.0
    if omega is None:
        omega, flags = 0.0, flags | VELOCITY_NOT_MEASURED
    state = StateSample(
        seq=seq,
        t_sim_s=t_sim_s,
        theta_rad=theta,
        omega_rad_s=omega,
        u_applied_v=u,
        torque_v=torque,
        cmd_seq_applied=cmd_seq,
        t_cmd_rx_ns=NONE,
        theta_true_rad=theta_true,
        omega_true_rad_s=omega_true,
        layout_version=LAYOUT_VERSION,
        # No drive state machine here: the drive is always "operation enabled" (no DRIVE_* bit,
        # drive_error_code 0). A driver of a real drive sets its bit and, in fault, the code.
        flags=flags,
        drive_error_code=0,
    )
    if encoder is not None:
        state.encoder_count, state.counts_per_rev = encoder
    return state


# The contract's timeouts and limits (common::timeouts; common/tests/driver_contract.rs checks them).
LAST_LOOK_DIVISOR = 10
REALTIME_START_PERIODS = 10
MONITOR_LEAD_LIMIT = 4096
PROGRESS_CHECK_EVERY = 512
MONITOR_STALL_LIMIT_S = 2
LOCKSTEP_ANSWER_TIMEOUT_S = 5
DEFAULT_START_TIMEOUT_S = 60


def lockstep(plant: ServoPlant, ports: Ports, s: dict, sm: Summary, with_monitor: bool) -> None:
    """Publish state k, wait for the command answering it, apply it, advance one period."""
    dt, steps, u_limit = s["run"]["dt_s"], s["run"]["steps"], s["limits"]["u_max_cmd_v"]
    receive = ports.commands.receive
    monitors, monitor_alive = {}, with_monitor
    cmd_rx_ns = NONE
    pending_flags = 0
    for k in range(steps):
        if STOP[0]:
            return
        if monitor_alive and k % PROGRESS_CHECK_EVERY == 0:
            monitor_alive = wait_for_monitor(ports, k, monitors)
        t = k * dt
        state = make_state(k, t, plant.read(k, t))
        state.t_wake_ns = monotonic_ns()
        state.t_cmd_rx_ns = cmd_rx_ns
        state.flags |= pending_flags
        pending_flags = 0
        ports.publish(state)
        sm.periods += 1
        # State k is out: a run that ends while waiting for its answer must not give the
        # END_OF_RUN state k's seq too (common/src/driver/kit.rs).
        sm.next_seq = k + 1
        waited_from = time.monotonic()
        polls = 0
        while True:
            sample = receive()
            if sample is not None:
                c = sample.payload().contents
                seq, u = c.seq, c.u_v
                ok = valid_command(c, u_limit)
                del c, sample
                if seq != k:
                    sm.rejected += 1
                    continue
                cmd_rx_ns = monotonic_ns()
                if not ok:
                    # The answer to this state is unusable: zero volts for this period, flagged.
                    sm.rejected += 1
                    pending_flags |= INVALID_COMMAND | SAFE_OUTPUT
                    u, seq = 0.0, NONE
                break
            polls += 1
            if polls % 32 == 0:
                # The controller may be waiting for this very core (common::rt::lockstep_idle).
                os.sched_yield()
            if polls % 256 == 0:
                if STOP[0]:
                    return
                if time.monotonic() - waited_from > LOCKSTEP_ANSWER_TIMEOUT_S:
                    raise RunError(
                        f"no command answered state {k} within {LOCKSTEP_ANSWER_TIMEOUT_S:g} s: "
                        "the controller is gone (output set to 0 V)"
                    )
        plant.apply(u, seq, 0.0)
        sm.applied += 1


def wait_for_monitor(ports: Ports, k: int, monitors: dict) -> bool:
    """Holds lockstep back while the slowest monitor still waited for is more than
    MONITOR_LEAD_LIMIT states behind; `monitors` maps a progress publisher's id to
    [highest state seq, when it last moved, left behind]. A monitor that makes no progress for
    MONITOR_STALL_LIMIT_S is left behind for the rest of the run. Returns whether any is still
    waited for. Before the first report it waits for one (or the stall limit): a monitor that
    has not yet seen the state publisher is not connected to it, and a short run could end and
    drop the publisher before it is (the monitor would then wait until its start timeout)."""
    started = time.monotonic()
    while True:
        while (p := ports.progress.receive()) is not None:
            seq, pub = p.payload().contents.state_seq, p.header.publisher_id.value
            del p
            entry = monitors.setdefault(pub, [seq, time.monotonic(), False])
            if seq > entry[0]:
                entry[0], entry[1] = seq, time.monotonic()
        waited = [(e[0], e) for e in monitors.values() if not e[2]]
        if monitors and not waited:
            return False
        seq, entry = min(waited, key=lambda w: w[0]) if waited else (0, None)
        if entry is not None and k < seq + MONITOR_LEAD_LIMIT:
            return True
        moved = max(entry[1], started) if entry else started
        if time.monotonic() - moved > MONITOR_STALL_LIMIT_S or STOP[0]:
            print(f"{PROG}: a monitor stopped recording at state {seq}; lockstep goes on without it", file=sys.stderr)
            if entry is None:
                return False
            entry[2] = True
            continue
        time.sleep(0.0002)


class TraceBreak:
    """common::ktrace::TraceBreak: on the first period (from ARMED_FROM_STEP on) whose value
    exceeds the threshold, one marker line in the armed ftrace instance and the tracer stopped."""

    ARMED_FROM_STEP = 100

    def __init__(self, instance: str, limit_us: int) -> None:
        self.marker = os.open(os.path.join(instance, "trace_marker"), os.O_WRONLY)
        self.tracing_on = os.open(os.path.join(instance, "tracing_on"), os.O_WRONLY)
        self.limit_ns = limit_us * 1000
        self.fired = False

    def check(self, step: int, metric: str, value_ns: int) -> None:
        if self.fired or step < self.ARMED_FROM_STEP or value_ns <= self.limit_ns:
            return
        self.fired = True
        line = f"servo-loop break: step={step} metric={metric} value_ns={value_ns} limit_ns={self.limit_ns}\n"
        try:
            os.write(self.marker, line.encode())
            os.write(self.tracing_on, b"0")
        except OSError:
            pass  # the capture is lost, not the run


def realtime(plant: ServoPlant, ports: Ports, s: dict, sm: Summary, brk: TraceBreak | None = None) -> None:
    """Wake on an absolute-deadline grid, publish, apply each command the moment it arrives."""
    dt, steps, u_limit = s["run"]["dt_s"], s["run"]["steps"], s["limits"]["u_max_cmd_v"]
    watchdog = s["loop"]["watchdog_periods"]
    period_ns = max(1, round(dt * 1e9))
    spin_ns = period_ns // 2  # poll for the answer at most half a period, then sleep
    margin_ns = period_ns // 5  # sleep until this long before a deadline, then spin
    receive = ports.commands.receive
    start_ns = monotonic_ns() + REALTIME_START_PERIODS * period_ns
    k, next_deadline = 0, start_ns
    last_cmd_period, last_cmd_seq = None, None
    cmd_rx_ns = NONE
    pending_flags = 0
    safe = True
    while k < steps:
        if STOP[0]:
            return
        deadline = next_deadline
        if monotonic_ns() < deadline - margin_ns:
            sleep_until_ns(deadline - margin_ns)
        while (wake := monotonic_ns()) < deadline:
            pass
        late = wake - deadline
        if brk is not None:
            brk.check(k, "wake_latency", late)
        skipped = (late - 1) // period_ns if late > 0 else 0
        next_deadline = deadline + (skipped + 1) * period_ns
        if sm.periods == 0:
            # The first state is seq 0 whatever start-up cost: there is nothing to catch up
            # yet, and a gap before the first state would be counted by nobody.
            skipped = 0
        if skipped:
            # Periods past the run's last were never the run's: the END_OF_RUN state is seq N.
            skipped = min(skipped, steps - k)
            sm.overrun_periods += skipped
            k += skipped
            sm.next_seq = k
            if k >= steps:
                break
        t = k * dt
        m = plant.read(k, t)
        stale = (k >= watchdog) if last_cmd_period is None else (k - last_cmd_period > watchdog)
        if stale and not safe:
            # The watchdog: no fresh valid command for `watchdog_periods`. Zero volts now, and
            # the state says so (read again: no time has passed, the output has changed).
            plant.go_safe(0.0)
            sm.watchdog_trips += 1
            safe = True
            m = plant.read(k, t)
        state = make_state(k, t, m)
        state.t_deadline_ns, state.t_wake_ns, state.t_cmd_rx_ns = deadline, wake, cmd_rx_ns
        state.flags |= pending_flags
        pending_flags = 0
        if skipped:
            state.flags |= OVERRUN
        if stale:
            state.flags |= STALE_COMMAND | SAFE_OUTPUT
        ports.publish(state)
        sm.periods += 1
        sm.next_seq = k + 1  # state k is out (as in lockstep)
        cmd_rx_ns = NONE
        spin_until = wake + spin_ns
        last_look = next_deadline - period_ns // LAST_LOOK_DIVISOR
        looked_last = False
        # An older command arriving late is applied and the wait goes on: stopping there would
        # leave this state's answer to the next period, and the next (a self-sustaining lag).
        while True:
            answered = False
            while (sample := receive()) is not None:
                c = sample.payload().contents
                seq, u = c.seq, c.u_v
                ok = valid_command(c, u_limit)
                del c, sample
                fresh = (last_cmd_seq is None or seq > last_cmd_seq) and seq <= k
                if not fresh:
                    sm.rejected += 1
                    continue
                now = monotonic_ns()
                since_s = min((now - wake) * 1e-9, dt)
                if not ok:
                    # Never reaches the amplifier: zero volts from now, flagged. The watchdog
                    # is not fed: only a valid command counts as fresh.
                    sm.rejected += 1
                    plant.go_safe(since_s)
                    safe, last_cmd_seq = True, seq
                    pending_flags |= INVALID_COMMAND | SAFE_OUTPUT
                    answered = answered or seq == k  # this state's answer, unusable
                    continue
                plant.apply(u, seq, since_s)
                sm.applied += 1
                last_cmd_seq, last_cmd_period, safe = seq, k, False
                if seq == k:
                    cmd_rx_ns, answered = now, True
            if answered or looked_last:
                break
            if monotonic_ns() >= spin_until:
                sleep_until_ns(last_look)
                looked_last = True
        if brk is not None and cmd_rx_ns != NONE:
            brk.check(k, "io_latency", cmd_rx_ns - wake)
        k += 1
        sm.next_seq = k


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", help="a built-in scenario name or a .toml file")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep")
    p.add_argument("--axis", default="x", help="the service namespace {prefix}/{axis}/...")
    p.add_argument("--prefix", default="servo")
    p.add_argument("--duration", type=float, help="run length (s), overriding run.duration_s")
    p.add_argument("--start-timeout", type=float, default=float(DEFAULT_START_TIMEOUT_S), help="how long to wait for the peers (s)")
    p.add_argument("--break-trace", metavar="DIR", help="the ftrace instance servo-loop run armed for rt.break_us (realtime)")
    p.add_argument("--no-monitor", action="store_true", help="start without waiting for a monitor")
    p.add_argument("--print-layout", action="store_true", help="print the ctypes sample layouts (for the contract test)")
    try:
        args = p.parse_args(argv)
    except SystemExit as e:
        return 2 if e.code else 0
    if args.print_layout:
        print(layout_text())
        return 0
    try:
        if args.scenario is None:
            raise InputError("--scenario is required")
        s = load_scenario(args.scenario, args.duration)
        if not (math.isfinite(args.start_timeout) and args.start_timeout > 0):
            raise InputError(f"--start-timeout = {args.start_timeout} (must be finite and > 0)")
        for field, value in (("axis", args.axis), ("prefix", args.prefix)):
            if not value or any(c.isspace() for c in value):
                raise InputError(f"--axis/--prefix: {field} {value!r} must be non-empty, without spaces")
        if "/" in args.axis:
            raise InputError(f"--axis/--prefix: axis {args.axis!r} must not contain '/'")
    except InputError as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 2

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _on_signal)
    import iceoryx2 as iox2  # noqa: PLC0415 - after argument checks, so --help works without it

    # Load iceoryx2's config quietly (no "No config file was loaded"), then warnings only.
    if "IOX2_LOG_LEVEL" in os.environ:
        iox2.set_log_level_from_env_or(iox2.LogLevel.Warn)
    else:
        iox2.set_log_level(iox2.LogLevel.Error)
        iox2.config.global_config()
        iox2.set_log_level(iox2.LogLevel.Warn)

    realtime_mode = args.mode == "realtime"
    plant = ServoPlant(s)
    sm = Summary()
    ports = None
    code = 0
    try:
        node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(NODE_NAME))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        ports = Ports(iox2, node, args.prefix, args.axis)
        ports.connect(not args.no_monitor, args.start_timeout)
        rt_items = apply_rt(s, realtime_mode)
        ports.report(rt_lines(rt_items))
        refused = [f"{asked} ({why})" for _, asked, why in rt_items if why is not None]
        if refused:
            print(f"{PROG}: real-time settings refused: {', '.join(refused)}", file=sys.stderr)
        # After mlockall, so that every page the mappings bring is locked now, not in period 0.
        sm.rejected += ports.connect_before_first_state()
        if realtime_mode:
            brk = None
            if args.break_trace and s["rt"].get("break_us"):
                try:
                    brk = TraceBreak(args.break_trace, int(s["rt"]["break_us"]))
                except OSError as e:
                    print(f"{PROG}: --break-trace {args.break_trace}: {e}; no capture", file=sys.stderr)
            realtime(plant, ports, s, sm, brk)
        else:
            lockstep(plant, ports, s, sm, not args.no_monitor)
    except (InputError, RoleHeld) as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 2
    except RunError as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        code = 1
    except Exception as e:  # noqa: BLE001 - an iceoryx2 error: one line, exit 1
        print(f"{PROG}: {type(e).__name__}: {e}", file=sys.stderr)
        code = 1
    # Shutdown: the last period runs to its end with its command held (as the kit and `sim` do),
    # then zero volts at once, then the END_OF_RUN state so the controller and monitor finish.
    last = sm.next_seq
    t = last * s["run"]["dt_s"]
    plant.read(last, t)
    plant.go_safe(0.0)
    if ports is not None and ports.states is not None:
        end = make_state(last, t, plant.read(last, t))
        end.flags |= END_OF_RUN | SAFE_OUTPUT
        end.t_wake_ns = monotonic_ns()
        # Before the END_OF_RUN state, on which the monitor finishes.
        ports.report(counters_line(sm.counters()))
        try:
            ports.publish(end)
        except Exception:  # noqa: BLE001 - best effort: the peers may be gone
            pass
        sm.periods += 1
    if sm.rejected or sm.watchdog_trips:
        print(
            f"{PROG}: {sm.periods} periods, {sm.rejected} commands rejected, {sm.watchdog_trips} "
            f"watchdog trips, {sm.overrun_periods} periods lost to overruns",
            file=sys.stderr,
        )
    return code


if __name__ == "__main__":
    sys.exit(main())
