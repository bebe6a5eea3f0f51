#!/usr/bin/env python3
"""An independent check of `servo-loop identify`: the same model fitted to the same record with
SciPy's `least_squares`, none of servo-loop's code.

    python3 python/identify_check.py DIR        # DIR holds record.mcap and identify.json

It reads the record with PyPI's `mcap` and `mcap-protobuf-support`, builds the series as
docs/identify.md says (θ from the encoder counts, the commanded voltage through the amplifier
limit), and from identify.json takes only the data selection: the smoother's half-width, the
window length and the first period of each window the fit used. The regressors (the
modulating-function integrals) and the fit of J, B, T_c, d₊, d₋ and the delay are its own,
started from a generic guess, not from servo-loop's answer. Prints one JSON object: both
estimates and their relative differences.
"""

import json
import math
import sys
import tomllib

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from scipy.optimize import least_squares

END_OF_RUN = 1
NONE = 2**64 - 1
NAMES = ["j", "b", "coulomb_v", "d_plus_v", "d_minus_v", "delay_periods"]


def read(path):
    states, commands, scenario = [], {}, None
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, m in reader.iter_decoded_messages(log_time_order=False):
            leaf = channel.topic.rsplit("/", 1)[-1]
            if leaf == "state" and not (m.flags & END_OF_RUN):
                states.append((m.seq, m.encoder_count, m.counts_per_rev, m.theta_rad))
            elif leaf == "command" and m.seq != NONE:
                commands[m.seq] = m.u_v
        for meta in reader.iter_metadata():
            if meta.name == "scenario":
                scenario = tomllib.loads(meta.metadata["scenario.toml"])
    return states, commands, scenario


def series(states, commands, scenario):
    states.sort()
    first = states[0][0]
    theta = np.array(
        [c * 2 * math.pi / n if n > 0 else th for (_s, c, n, th) in states], dtype=float
    )
    limit = scenario.get("amplifier", {}).get("u_max_v")
    u, held = [], 0.0
    for (seq, *_rest) in states:
        if seq in commands and math.isfinite(commands[seq]):
            held = commands[seq] if limit is None else min(max(commands[seq], -limit), limit)
        u.append(held)
    return first, theta, np.array(u), scenario["run"]["dt_s"]


def smooth(theta, dt, half):
    # The centred least-squares slope over 2·half + 1 periods (only its sign is used).
    j = np.arange(-half, half + 1, dtype=float)
    kernel = j[::-1] / (dt * np.sum(j * j))
    w = np.convolve(theta, kernel, mode="same")
    w[:half] = 0.0
    w[-half:] = 0.0
    return w


def regressors(theta, omega, dt, starts, periods):
    n = periods
    length = n * dt
    wv = 2 * math.pi / length
    t = np.arange(n + 1) * dt
    d1 = 0.5 * wv * np.sin(wv * t)
    d2 = 0.5 * wv * wv * np.cos(wv * t)
    trap = np.ones(n + 1)
    trap[0] = trap[-1] = 0.5
    big = lambda x: 0.5 * x - 0.5 * np.sin(wv * x) / wv  # ∫φ
    cell = big(t[1:]) - big(t[:-1])
    rows = []
    for a in starts:
        th = theta[a : a + n + 1]
        mid = 0.5 * (omega[a : a + n] + omega[a + 1 : a + n + 1])
        rows.append(
            (
                np.sum(trap * d2 * th) * dt,
                -np.sum(trap * d1 * th) * dt,
                np.sum(np.sign(mid) * cell),
            )
        )
    return np.array(rows)


def modulated_input(u, dt, starts, periods, dp, dm, tau):
    """∫φ·D_d(u(t − τ)) over each window, the voltage held over each period."""
    n = periods
    length = n * dt
    wv = 2 * math.pi / length
    big = lambda x: 0.5 * x - 0.5 * np.sin(wv * x) / wv
    m = math.floor(tau)
    f = tau - m
    t = np.arange(n) * dt
    w_old = big(t + f * dt) - big(t)
    w_new = big(t + dt) - big(t + f * dt)
    dz = np.where(u > dp, u - dp, np.where(u > dm, 0.0, u - dm))
    out = []
    for a in starts:
        k = np.arange(a, a + n) - m
        out.append(np.sum(w_old * dz[k - 1] + w_new * dz[k]))
    return np.array(out)


def main(folder):
    with open(f"{folder}/identify.json") as f:
        ours = json.load(f)
    states, commands, scenario = read(f"{folder}/record.mcap")
    _first, theta, u, dt = series(states, commands, scenario)
    half = ours["settings"]["smooth_half"]
    periods = ours["settings"]["window"]
    starts = ours["fit"]["window_starts"]
    omega = smooth(theta, dt, half)
    g = regressors(theta, omega, dt, starts, periods)
    # Scaled unknowns (each of order 1), so that one step size suits all six.
    scale = np.array([1e-2, 1e-2, 1e-1, 1e-1, 1e-1, 1.0])

    def residual(x):
        j, b, c, dp, dm, tau = x * scale
        return g[:, 0] * j + g[:, 1] * b + g[:, 2] * c - modulated_input(u, dt, starts, periods, dp, dm, tau)

    # A generic start: J = B = 0.01, no friction, a ±0.05 V deadzone, a half-period delay.
    x0 = np.array([1.0, 1.0, 0.0, 0.5, -0.5, 0.5])
    lower = np.array([0.0, -np.inf, -np.inf, 0.0, -np.inf, -1.0])
    upper = np.array([np.inf, np.inf, np.inf, np.inf, 0.0, ours["settings"]["max_delay_periods"]])
    fit = least_squares(residual, x0, bounds=(lower, upper), method="trf", x_scale="jac",
                        diff_step=1e-6, xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=2000)
    theirs = fit.x * scale
    report = {"scipy": dict(zip(NAMES, theirs.tolist())), "servo_loop": {}, "relative_difference": {},
              "status": int(fit.status), "nfev": int(fit.nfev)}
    for i, name in enumerate(NAMES):
        mine = ours["parameters"][name]["estimate"]
        report["servo_loop"][name] = mine
        # The delay is near zero in a lockstep record: its difference is relative to a period.
        ref = abs(mine) if name != "delay_periods" else 1.0
        report["relative_difference"][name] = abs(theirs[i] - mine) / ref
    json.dump(report, sys.stdout)
    print()


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: identify_check.py DIR")
    main(sys.argv[1])
