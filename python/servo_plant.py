"""The Python driver's plant emulator: the same DC servo, amplifier, disturbance and sensors as
`plant-sim` (plant-sim/src/lib.rs, servo.rs, sensor.rs), step for step and float operation for
float operation, so that the Python driver in lockstep records what `servo-loop sim` records,
bit for bit (Python floats are IEEE doubles; math.log, math.cos and math.exp are the C
library's, as Rust's f64::ln, cos and exp).

What a real driver replaces with its SDK: `ServoPlant.read()` returns what the encoder and the
amplifier say at the start of a period, `apply()` puts out a voltage, `go_safe()` zero volts.
"""

from __future__ import annotations

import math

NONE = 2**64 - 1  # "no command applied yet"
MASK64 = 2**64 - 1
TWO_POW_53_INV = 1.0 / float(1 << 53)


class SplitMix64:
    """SplitMix64 (Steele, Lea, Flood 2014), as plant-sim/src/delay.rs: 64-bit wrapping ops."""

    def __init__(self, seed: int) -> None:
        self.state = seed & MASK64

    def next_u64(self) -> int:
        """The next 64 random bits."""
        self.state = (self.state + 0x9E3779B97F4A7C15) & MASK64
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK64
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK64
        return z ^ (z >> 31)


def standard_normal(rng: SplitMix64) -> float:
    """Box–Muller, the cosine branch only: two uniforms of 53 bits, u1 in (0, 1]."""
    u1 = float((rng.next_u64() >> 11) + 1) * TWO_POW_53_INV
    u2 = float(rng.next_u64() >> 11) * TWO_POW_53_INV
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(math.tau * u2)


class Sensor:
    """`[sensor]`: noise on θ, a floor-counting encoder, a velocity, a delay; sampled once per
    period. `read` returns (θ rad, θ̇ rad/s or None, (count, counts_per_rev) or None)."""

    def __init__(self, sensor: dict, dt_s: float) -> None:
        self.counts_per_rev = sensor["counts_per_rev"]
        self.velocity = sensor["velocity"]
        self.noise_rad = float(sensor["noise_rad"])
        self.delay = sensor["delay_periods"]
        self.count_rad = 0.0 if self.counts_per_rev == 0 else math.tau / float(self.counts_per_rev)
        self.dt_s = dt_s
        self.noise = SplitMix64(sensor["seed"])
        self.previous = None  # (seq, θ) of the previous undelayed reading
        self.filtered_rad_s = 0.0
        # Exact discretisation of dx/dt = (u − x)/τ with u held over the period.
        self.filter_alpha = 1.0 - math.exp(-dt_s / float(sensor["velocity_tau_s"]))
        self.history = [(0.0, None, None)] * (self.delay + 1)
        self.next = 0
        self.reads = 0
        self.last_seq = None
        self.last = None
        self.exact = (
            self.counts_per_rev == 0 and self.velocity == "exact" and self.noise_rad == 0.0 and self.delay == 0
        )

    def read(self, seq: int, theta_rad: float, omega_rad_s: float):
        """The reading published at period `seq`; the same `seq` again gives the same reading."""
        if self.exact:
            return theta_rad, omega_rad_s, None  # what the steps below give, without them
        if self.last_seq == seq:
            return self.last
        now = self._measure(seq, theta_rad, omega_rad_s)
        if self.delay == 0:
            reading = now
        else:
            n = len(self.history)
            self.history[self.next] = now
            self.next = (self.next + 1) % n
            self.reads += 1
            # Until the delay line is full the drive reports what it read at power-up.
            reading = self.history[0] if self.reads < n else self.history[self.next]
        self.last_seq, self.last = seq, reading
        return reading

    def _measure(self, seq: int, theta_rad: float, omega_rad_s: float):
        noisy = theta_rad + self.noise_rad * standard_normal(self.noise) if self.noise_rad > 0.0 else theta_rad
        if self.counts_per_rev == 0:
            reported, encoder = noisy, None
        else:
            # An incremental encoder counts the edges passed: floor, not round.
            count = math.floor(noisy / self.count_rad)
            reported, encoder = float(count) * self.count_rad, (count, self.counts_per_rev)
        prev = self.previous
        if prev is not None and seq > prev[0]:
            difference = (reported - prev[1]) / (float(seq - prev[0]) * self.dt_s)
        else:
            difference = 0.0  # a drive's first reading has nothing to difference against
        self.previous = (seq, reported)
        v = self.velocity
        if v == "exact":
            omega = omega_rad_s
        elif v == "difference":
            omega = difference
        elif v == "filtered":
            self.filtered_rad_s += self.filter_alpha * (difference - self.filtered_rad_s)
            omega = self.filtered_rad_s
        else:
            omega = None
        return reported, omega, encoder


def round_half_away(x: float) -> float:
    """The nearest whole number, half away from zero: Rust's `f64::round` (Python's `round` is
    half to even). `x - trunc(x)` is exact in binary floating point, so this is too."""
    if not math.isfinite(x):
        return x
    whole = math.copysign(float(math.trunc(x)), x)  # -0.3 gives -0.0, as in Rust
    return whole + math.copysign(1.0, x) if abs(x - whole) >= 0.5 else whole


class ServoPlant:
    """The DC servo of eq. (8) behind the amplifier (command quantum, saturation, deadzone),
    classic RK4 over each interval a voltage is held (plant-sim's `EmulatedDriver`, to the bit).

    `read(seq, t)` integrates the rest of the previous period with the voltage last given (and
    any skipped period, each a whole period) and returns the measurement; `apply(u, cmd_seq,
    since_read_s)` puts out `u` from that moment on, so a late command acts only from its
    arrival, as on a real motor.
    """

    def __init__(self, s: dict) -> None:
        self.j = float(s["plant"]["j"])
        self.b = float(s["plant"]["b"])
        self.coulomb_v = float(s["plant"]["coulomb_v"])
        self.d_plus_v = float(s["amplifier"]["d_plus_v"])
        self.d_minus_v = float(s["amplifier"]["d_minus_v"])
        u_max = s["amplifier"]["u_max_v"]
        self.u_max_v = None if u_max is None else float(u_max)
        self.quantum_v = float(s["amplifier"]["command_quantum_v"])
        self.step_v = float(s["disturbance"]["step_v"])
        self.step_at_s = float(s["disturbance"]["step_at_s"])
        self.dt_s = float(s["run"]["dt_s"])
        self.theta_rad = float(s["run"]["theta0_rad"])
        self.omega_rad_s = float(s["run"]["omega0_rad_s"])
        self.sensor = Sensor(s["sensor"], self.dt_s)
        self.u_v = 0.0  # after saturation: what the amplifier puts out
        self.torque_v = 0.0  # D_d(u)
        self.cmd_seq = NONE
        self.read_seq = 0
        self.read_t_s = 0.0
        self.held_from_s = 0.0  # since the last read, when the held voltage started

    def _hold(self, t_s: float, h_s: float) -> None:
        """One RK4 step of h_s with the held torque and T_d(t_s): servo.rs's `step`."""
        if not h_s > 0.0:
            return
        t_d = self.step_v if t_s >= self.step_at_s else 0.0
        j, b, c, torque = self.j, self.b, self.coulomb_v, self.torque_v
        th, om = self.theta_rad, self.omega_rad_s

        def alpha(w: float) -> float:
            coulomb = c if w > 0.0 else (-c if w < 0.0 else 0.0)
            return (torque - t_d - coulomb - b * w) / j

        a1 = alpha(om)
        o2 = om + 0.5 * h_s * a1
        a2 = alpha(o2)
        o3 = om + 0.5 * h_s * a2
        a3 = alpha(o3)
        o4 = om + h_s * a3
        a4 = alpha(o4)
        self.theta_rad = th + h_s / 6.0 * (om + 2.0 * o2 + 2.0 * o3 + o4)
        self.omega_rad_s = om + h_s / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)

    def read(self, seq: int, t_sim_s: float):
        """(θ, θ̇ or None, (count, counts_per_rev) or None, θ true, θ̇ true, u_applied V, torque V,
        cmd_seq_applied) at the start of period seq."""
        if seq > self.read_seq:
            # The rest of the last period read (dt, not t − t_prev: the offline runner's numbers).
            self._hold(self.read_t_s + self.held_from_s, self.dt_s - self.held_from_s)
            for k in range(self.read_seq + 1, seq):  # periods skipped by an overrun
                self._hold(k * self.dt_s, self.dt_s)
        self.read_seq, self.read_t_s, self.held_from_s = seq, t_sim_s, 0.0
        theta, omega = self.theta_rad, self.omega_rad_s
        m_theta, m_omega, encoder = self.sensor.read(seq, theta, omega)
        return m_theta, m_omega, encoder, theta, omega, self.u_v, self.torque_v, self.cmd_seq

    def apply(self, u_v: float, cmd_seq: int, since_read_s: float) -> None:
        """Puts out u_v from `since_read_s` after this period's read on."""
        since = min(max(since_read_s, 0.0), self.dt_s)
        if since > self.held_from_s:
            self._hold(self.read_t_s + self.held_from_s, since - self.held_from_s)
            self.held_from_s = since
        if self.quantum_v > 0.0:
            u_v = round_half_away(u_v / self.quantum_v) * self.quantum_v
        if self.u_max_v is not None:
            u_v = min(max(u_v, -self.u_max_v), self.u_max_v)
        if u_v > self.d_plus_v:
            torque = u_v - self.d_plus_v
        elif u_v > self.d_minus_v:
            torque = 0.0
        else:
            torque = u_v - self.d_minus_v
        self.u_v, self.torque_v, self.cmd_seq = u_v, torque, cmd_seq

    def go_safe(self, since_read_s: float) -> None:
        """Zero volts now (watchdog, shutdown)."""
        self.apply(0.0, NONE, since_read_s)
