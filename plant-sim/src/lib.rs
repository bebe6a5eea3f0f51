//! The DC servo + deadzone amplifier emulator of servo-loop: eq. (8) of the seed paper,
//! `J·θ̈ + B·θ̇ + T_d = T`, driven through the amplifier's optional saturation and deadzone,
//! integrated by classic RK4 over each interval a command is held.
//!
//! Pure maths: no IPC, no clock. The `plant-sim` binary wraps it in a driver loop; [`delay`]
//! emulates the transport before the amplifier (the delay each command takes to reach it).
//!
//! ```
//! use common::config::Scenario;
//! use plant_sim::Emulator;
//!
//! let scenario = Scenario::builtin("paper-adaptive")?;
//! let mut plant = Emulator::new(&scenario);
//! plant.hold(1.0, 0, 0.0, scenario.dt_s()); // 1 V for one period
//! let state = plant.state(1, scenario.t_of_step(1));
//! assert!(state.omega_rad_s > 0.0);
//! assert_eq!(state.torque_v, 1.0 - 0.08); // through the deadzone
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![forbid(unsafe_code)]

pub mod delay;
pub mod sensor;
mod servo;

pub use servo::DcServo;

use common::config::{AmplifierConfig, DisturbanceConfig, Scenario};
use common::deadzone::{dead_zone, saturate};
use common::driver::{Driver, Measurement};
use common::sample::{StateSample, NONE};
use sensor::Sensor;

/// The amplifier: the optional command quantum (`command_quantum_v`, a DAC's or a fieldbus
/// torque unit's), the optional symmetric limit, then the deadzone of eq. (1).
#[derive(Debug, Clone, Copy)]
pub struct Amplifier {
    config: AmplifierConfig,
}

/// What the amplifier put out for one command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    /// The voltage after saturation (V).
    pub u_v: f64,
    /// The deadzone output T = D_d(u) (V).
    pub torque_v: f64,
}

impl Amplifier {
    /// From `[amplifier]`.
    pub fn new(config: &AmplifierConfig) -> Self {
        Self { config: *config }
    }

    /// Quantisation (the nearest multiple of the quantum, half away from zero), saturation,
    /// then deadzone.
    #[inline]
    pub fn apply(&self, u_cmd_v: f64) -> Applied {
        let q = self.config.command_quantum_v;
        let u_q = if q > 0.0 { (u_cmd_v / q).round() * q } else { u_cmd_v };
        let u_v = saturate(u_q, self.config.u_max_v);
        Applied { u_v, torque_v: dead_zone(u_v, self.config.d_plus_v, self.config.d_minus_v) }
    }
}

/// The disturbance schedule: a step of T_d.
#[derive(Debug, Clone, Copy)]
pub struct Disturbance {
    config: DisturbanceConfig,
}

impl Disturbance {
    /// From `[disturbance]`.
    pub fn new(config: &DisturbanceConfig) -> Self {
        Self { config: *config }
    }

    /// T_d at `t_s` (V), held over the interval that starts there.
    #[inline]
    pub fn at(&self, t_s: f64) -> f64 {
        if t_s >= self.config.step_at_s {
            self.config.step_v
        } else {
            0.0
        }
    }
}

/// Servo, amplifier and disturbance together: what a driver samples and commands.
#[derive(Debug, Clone)]
pub struct Emulator {
    servo: DcServo,
    amplifier: Amplifier,
    disturbance: Disturbance,
    sensor: Sensor,
    last: Applied,
    last_cmd_seq: u64,
}

impl Emulator {
    /// The scenario's plant at its initial state, amplifier at zero.
    pub fn new(scenario: &Scenario) -> Self {
        let run = scenario.run();
        Self {
            servo: DcServo::new(scenario.plant(), run.theta0_rad, run.omega0_rad_s),
            amplifier: Amplifier::new(scenario.amplifier()),
            disturbance: Disturbance::new(scenario.disturbance()),
            sensor: Sensor::new(scenario.sensor(), scenario.dt_s()),
            last: Applied { u_v: 0.0, torque_v: 0.0 },
            last_cmd_seq: NONE,
        }
    }

    /// Applies `u_cmd_v` (the command with `cmd_seq`, [`NONE`] for the safe zero) from `t_s`
    /// for `h_s` seconds: amplifier, then one RK4 step with T and T_d held.
    #[inline]
    pub fn hold(&mut self, u_cmd_v: f64, cmd_seq: u64, t_s: f64, h_s: f64) {
        self.last = self.amplifier.apply(u_cmd_v);
        self.last_cmd_seq = cmd_seq;
        if h_s > 0.0 {
            self.servo.step(self.last.torque_v, self.disturbance.at(t_s), h_s);
        }
    }

    /// What the drive measures at period `seq` (`[sensor]`, read once per period, in order),
    /// with the plant's exact state beside it, and what the amplifier put out over the
    /// interval that just ended.
    #[inline]
    pub fn measure(&mut self, seq: u64) -> Measurement {
        let (theta, omega) = (self.servo.theta_rad(), self.servo.omega_rad_s());
        let reading = self.sensor.read(seq, theta, omega);
        Measurement {
            theta_rad: reading.theta_rad,
            omega_rad_s: reading.omega_rad_s,
            encoder: reading.encoder,
            true_state: Some((theta, omega)),
            u_applied_v: self.last.u_v,
            torque_v: self.last.torque_v,
            cmd_seq_applied: self.last_cmd_seq,
        }
    }

    /// The state sample of step `seq` at sim time `t_s` ([`Self::measure`]): timestamps and
    /// the timing flags are the driver's to fill in.
    #[inline]
    pub fn state(&mut self, seq: u64, t_s: f64) -> StateSample {
        self.measure(seq).state(seq, t_s)
    }

    /// The servo (for tests and truth).
    pub fn servo(&self) -> &DcServo {
        &self.servo
    }
}

/// The emulator as a [`Driver`]: `read` integrates the rest of the previous period with the
/// voltage it was last given, `apply` splits the period at the moment a command arrives, so a
/// late command shows in the physics exactly as it would on a real motor.
///
/// With every command applied at the start of its period (lockstep), each period is one
/// `hold(u, seq, k·dt, dt)`: the same call, with the same numbers, as the offline runner makes.
///
/// Periods the host skipped (an overrun: the process was not running) are integrated one by
/// one, as if they had run, with the voltage held: the motor and its amplifier do not stop
/// when the emulating process does. (Cutting the held voltage there, as a firmware watchdog
/// would, was tried: it turns every stall of this VM into a control disturbance no real drive
/// would see, and the driver's watchdog trips at the first period after a long stall anyway.)
#[derive(Debug, Clone)]
pub struct EmulatedDriver {
    plant: Emulator,
    dt_s: f64,
    /// Sim time of the last read, and its `seq`.
    read_t_s: f64,
    read_seq: u64,
    /// The voltage held since `held_from_s` after the last read.
    held_u_v: f64,
    held_seq: u64,
    held_from_s: f64,
}

impl EmulatedDriver {
    /// The scenario's plant at rest, amplifier at zero.
    pub fn new(scenario: &Scenario) -> Self {
        Self {
            plant: Emulator::new(scenario),
            dt_s: scenario.dt_s(),
            read_t_s: 0.0,
            read_seq: 0,
            held_u_v: 0.0,
            held_seq: NONE,
            held_from_s: 0.0,
        }
    }
}

impl Driver for EmulatedDriver {
    #[inline]
    fn read(&mut self, seq: u64, t_sim_s: f64) -> Measurement {
        if seq > self.read_seq {
            // The rest of the last period read (`dt`, not t − t_prev, so that lockstep
            // integrates with the very numbers the offline runner uses).
            self.plant.hold(
                self.held_u_v,
                self.held_seq,
                self.read_t_s + self.held_from_s,
                self.dt_s - self.held_from_s,
            );
            // Periods skipped by an overrun, each a whole period.
            for k in self.read_seq + 1..seq {
                self.plant.hold(self.held_u_v, self.held_seq, k as f64 * self.dt_s, self.dt_s);
            }
        }
        self.read_seq = seq;
        self.read_t_s = t_sim_s;
        self.held_from_s = 0.0;
        let mut m = self.plant.measure(seq);
        // What the amplifier puts out *now*: the held command. After a full period this is
        // what the last hold applied; after a `go_safe` at this instant it is already zero.
        let now = self.plant.amplifier.apply(self.held_u_v);
        m.u_applied_v = now.u_v;
        m.torque_v = now.torque_v;
        m.cmd_seq_applied = self.held_seq;
        m
    }

    #[inline]
    fn apply(&mut self, u_v: f64, cmd_seq: u64, since_read_s: f64) {
        let since = since_read_s.clamp(0.0, self.dt_s);
        if since > self.held_from_s {
            // The old voltage acted until now.
            self.plant.hold(
                self.held_u_v,
                self.held_seq,
                self.read_t_s + self.held_from_s,
                since - self.held_from_s,
            );
            self.held_from_s = since;
        }
        self.held_u_v = u_v;
        self.held_seq = cmd_seq;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn amplifier_saturates_before_the_deadzone() {
        let s = Scenario::builtin("paper-saturated").unwrap();
        let amp = Amplifier::new(s.amplifier());
        assert_eq!(amp.apply(2.0), Applied { u_v: 0.8, torque_v: 0.8 - 0.08 });
        assert_eq!(amp.apply(-2.0), Applied { u_v: -0.8, torque_v: -0.8 + 0.2 });
        assert_eq!(amp.apply(0.05), Applied { u_v: 0.05, torque_v: 0.0 });
    }

    #[test]
    fn the_command_quantum_rounds_before_saturation_and_deadzone() {
        let mut s = Scenario::builtin("paper-saturated").unwrap().file().clone();
        s.amplifier.command_quantum_v = 0.25;
        let amp = Amplifier::new(&Scenario::validate(s).unwrap().amplifier().clone());
        assert_eq!(amp.apply(0.37), Applied { u_v: 0.25, torque_v: 0.25 - 0.08 });
        assert_eq!(amp.apply(0.375).u_v, 0.5, "half away from zero");
        assert_eq!(amp.apply(-0.375).u_v, -0.5);
        assert_eq!(amp.apply(0.1), Applied { u_v: 0.0, torque_v: 0.0 });
        assert_eq!(amp.apply(0.9).u_v, 0.8, "rounded to 1.0, then saturated");
        let off = Amplifier::new(Scenario::builtin("paper-saturated").unwrap().amplifier());
        assert_eq!(off.apply(0.149).u_v, 0.149, "0 = no quantum");
    }

    #[test]
    fn disturbance_steps_at_its_time() {
        let s = Scenario::builtin("paper-disturbance").unwrap();
        let d = Disturbance::new(s.disturbance());
        assert_eq!(d.at(1.9999), 0.0);
        assert_eq!(d.at(2.0), 0.4);
        assert_eq!(d.at(5.0), 0.4);
    }

    #[test]
    fn lockstep_driver_matches_hold_per_period_to_the_bit() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        let mut plain = Emulator::new(&s);
        let mut driver = EmulatedDriver::new(&s);
        for k in 0..500u64 {
            let t = s.t_of_step(k);
            let m = driver.read(k, t);
            let p = plain.state(k, t);
            assert_eq!(
                (m.theta_rad, m.omega_rad_s, m.u_applied_v),
                (p.theta_rad, Some(p.omega_rad_s), p.u_applied_v)
            );
            let u = (k as f64 * 0.37).sin();
            driver.apply(u, k, 0.0);
            plain.hold(u, k, t, s.dt_s());
        }
    }

    #[test]
    fn going_safe_shows_at_once_in_a_second_read_of_the_same_period() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        let mut d = EmulatedDriver::new(&s);
        d.read(0, 0.0);
        d.apply(1.0, 0, 0.0);
        let before = d.read(1, s.dt_s());
        assert_eq!(before.u_applied_v, 1.0);
        d.go_safe(0.0);
        let after = d.read(1, s.dt_s());
        assert_eq!((after.u_applied_v, after.torque_v, after.cmd_seq_applied), (0.0, 0.0, NONE));
        assert_eq!(after.theta_rad, before.theta_rad, "no time passed");
    }

    #[test]
    fn a_late_command_acts_only_from_its_arrival() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        let dt = s.dt_s();
        let (mut early, mut late) = (EmulatedDriver::new(&s), EmulatedDriver::new(&s));
        early.read(0, 0.0);
        late.read(0, 0.0);
        early.apply(1.0, 0, 0.0);
        late.apply(1.0, 0, 0.5 * dt);
        let (e, l) = (early.read(1, dt).state(1, dt), late.read(1, dt).state(1, dt));
        assert!(l.omega_rad_s > 0.0 && l.omega_rad_s < e.omega_rad_s);
        assert!((l.omega_rad_s / e.omega_rad_s - 0.5).abs() < 1e-3, "about half the impulse");
    }

    #[test]
    fn skipped_periods_integrate_the_held_voltage_period_by_period() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        let dt = s.dt_s();
        let mut d = EmulatedDriver::new(&s);
        d.read(0, 0.0);
        d.apply(1.0, 0, 0.0);
        let m = d.read(3, 3.0 * dt);
        let mut reference = Emulator::new(&s);
        for k in 0..3 {
            reference.hold(1.0, 0, k as f64 * dt, dt);
        }
        let r = reference.state(3, 3.0 * dt);
        assert_eq!(
            (m.theta_rad, m.omega_rad_s, m.u_applied_v, m.cmd_seq_applied),
            (r.theta_rad, Some(r.omega_rad_s), 1.0, 0)
        );
    }

    /// A 100 ms stall (1 000 skipped periods) is integrated as if every period had been read:
    /// the disturbance step inside it acts at its time, and RK4 keeps its step size.
    #[test]
    fn a_long_stall_is_integrated_as_if_every_period_had_run() {
        let s = Scenario::builtin("paper-disturbance").unwrap();
        let dt = s.dt_s();
        let (from, stall) = (19_500u64, 1_000u64);
        let mut d = EmulatedDriver::new(&s);
        d.read(0, 0.0);
        d.apply(2.0, 0, 0.0);
        d.read(from, from as f64 * dt);
        let m = d.read(from + stall, (from + stall) as f64 * dt);
        let mut reference = EmulatedDriver::new(&s);
        reference.read(0, 0.0);
        reference.apply(2.0, 0, 0.0);
        for k in 1..=from + stall {
            reference.read(k, k as f64 * dt);
        }
        let r = reference.read(from + stall, (from + stall) as f64 * dt);
        assert_eq!((m.theta_rad, m.omega_rad_s, m.u_applied_v), (r.theta_rad, r.omega_rad_s, 2.0));
    }

    #[test]
    fn deadzone_input_leaves_the_servo_at_rest() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        let mut p = Emulator::new(&s);
        for k in 0..1000 {
            p.hold(0.079, k, s.t_of_step(k), s.dt_s());
        }
        assert_eq!((p.servo().theta_rad(), p.servo().omega_rad_s()), (0.0, 0.0));
    }
}
