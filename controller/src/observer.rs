//! The controller's state estimate (`[observer]`): what the law sees of the driver's
//! measurement. A real drive reports encoder counts and a velocity differenced from them; the
//! paper's boundary layer Φ = 0.002 rad/s is three orders of magnitude below one count per
//! period at 16384 counts/rev, so the law needs a better θ̇ than the drive's.
//!
//! Pure, allocation-free after [`Observer::new`]; stepped by [`crate::respond`], so `sim`,
//! `study` and the controller process estimate with the very same code.
//!
//! The Kalman filter's model is the law's own: `Ĵθ̈ + B̂θ̇ = w + d`, with the law's current
//! Ĵ, B̂ (the projection interval's values for PD), its own output `w` as the input (the torque
//! the precompensated amplifier is asked for) and a lumped disturbance `d` — the deadzone
//! mismatch, T_d, the friction the law does not know — as a random walk. It is corrected by the
//! measured θ alone: a drive's differenced θ̇ has no information the counts do not have, and
//! its error is correlated with theirs. A sensor delay of `delay_periods` is compensated by
//! filtering at the measurement's time and predicting forward through the commands sent since.

use crate::Estimates;
use common::config::{ControllerConfig, ObserverConfig, ObserverKind, Scenario, MAX_OBSERVER_DELAY_PERIODS};
use common::sample::StateSample;
use nalgebra::{Matrix3, Vector3};

/// What the law sees at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// θ̂ (rad).
    pub theta_rad: f64,
    /// θ̇̂ (rad/s).
    pub omega_rad_s: f64,
    /// The lumped disturbance d̂ (V); 0.0 for an observer without one.
    pub disturbance_v: f64,
}

/// Entries of the input history: the compensated delay plus as many periods again (older
/// entries are the held command, by [`Kalman::hold_inputs_until`]).
const HISTORY: usize = 2 * MAX_OBSERVER_DELAY_PERIODS as usize;

/// A gap between two states longer than this (10⁵ periods, 10 s at the paper's dt) starts the
/// filter again from the measurement; a shorter one is predicted across with the held command.
const MAX_GAP_PERIODS: u64 = 100_000;

/// The longest step the filter predicts a gap in (periods): short against J/B ≈ 0.9 s.
const GAP_STEP_PERIODS: u64 = 64;

/// The observer of `[observer]`. See the module docs.
#[derive(Debug, Clone)]
pub struct Observer {
    kind: ObserverKind,
    dt_s: f64,
    /// The previous measurement's `seq` and θ (difference, lowpass, none without a θ̇).
    previous: Option<(u64, f64)>,
    lowpass_alpha: f64,
    lowpass_rad_s: f64,
    kalman: Kalman,
}

impl Observer {
    /// The observer of `config`, for the law of `controller`, stepped every `dt_s`.
    pub fn new(config: &ObserverConfig, controller: &ControllerConfig, dt_s: f64) -> Self {
        Self {
            kind: config.kind,
            dt_s,
            previous: None,
            lowpass_alpha: 1.0 - (-dt_s / config.tau_s).exp(),
            lowpass_rad_s: 0.0,
            kalman: Kalman::new(config, controller, dt_s),
        }
    }

    /// The observer of a scenario's `[observer]`, for its law and period.
    pub fn of(scenario: &Scenario) -> Self {
        Self::new(scenario.observer(), scenario.controller(), scenario.dt_s())
    }

    /// The estimate for `state` (valid, newer than the last one), with the law's current
    /// estimates `model` (the Kalman filter's Ĵ, B̂).
    #[inline]
    pub fn update(&mut self, state: &StateSample, model: &Estimates) -> Estimate {
        let theta = state.theta_rad;
        let difference = match self.previous {
            Some((seq, prev)) if state.seq > seq => (theta - prev) / ((state.seq - seq) as f64 * self.dt_s),
            _ => 0.0,
        };
        self.previous = Some((state.seq, theta));
        let omega = match self.kind {
            ObserverKind::None => state.measured_omega().unwrap_or(difference),
            ObserverKind::Difference => difference,
            ObserverKind::Lowpass => {
                self.lowpass_rad_s += self.lowpass_alpha * (difference - self.lowpass_rad_s);
                self.lowpass_rad_s
            }
            ObserverKind::Kalman => return self.kalman.update(state, model),
        };
        Estimate { theta_rad: theta, omega_rad_s: omega, disturbance_v: 0.0 }
    }

    /// The law's output `w_v` answering state `seq`: the input the plant is driven by from now
    /// (0.0 for a safe answer: zero volts is zero torque through any deadzone).
    #[inline]
    pub fn on_output(&mut self, seq: u64, w_v: f64) {
        if self.kind == ObserverKind::Kalman {
            self.kalman.on_output(seq, w_v);
        }
    }
}

/// The measured θ as an unbiased measurement: a counting encoder's θ lies in
/// `[count·q, (count + 1)·q)`, so its centre is `(count + ½)·q` (the reported `count·q` is half
/// a count low on average, an offset the law would otherwise servo into the error).
#[inline]
fn measured_theta(state: &StateSample) -> f64 {
    if state.counts_per_rev > 0 {
        state.theta_rad + 0.5 * core::f64::consts::TAU / f64::from(state.counts_per_rev)
    } else {
        state.theta_rad
    }
}

/// The Kalman filter on x = (θ, θ̇, d). See the module docs.
#[derive(Debug, Clone)]
struct Kalman {
    dt_s: f64,
    delay: u64,
    /// Measurement variance R (rad²); 0 = from the state's counts per revolution.
    r_rad2: f64,
    /// Continuous white-noise densities of the acceleration (rad²/s³) and of d's walk (V²/s).
    q_accel: f64,
    q_disturbance: f64,
    /// The model of PD (no estimates of its own): the projection intervals' clamp of Ĵ(0), B̂(0).
    j_fallback: f64,
    b_fallback: f64,
    /// The filtered state at the last measurement's time, and its covariance.
    x: Vector3<f64>,
    p: Matrix3<f64>,
    /// `seq` of the last state updated on, `None` before the first.
    last_seq: Option<u64>,
    /// `w` sent at step k, at `k % HISTORY` (the driver holds it until the next).
    inputs: [f64; HISTORY],
    /// The step of the last `w` sent.
    last_input: Option<u64>,
}

impl Kalman {
    fn new(config: &ObserverConfig, controller: &ControllerConfig, dt_s: f64) -> Self {
        Self {
            dt_s,
            delay: u64::from(config.delay_periods),
            r_rad2: config.position_sigma_rad * config.position_sigma_rad,
            q_accel: config.accel_sigma * config.accel_sigma,
            q_disturbance: config.disturbance_sigma * config.disturbance_sigma,
            j_fallback: controller.j_hat0.clamp(controller.j_min, controller.j_max),
            b_fallback: controller.b_hat0.clamp(controller.b_min, controller.b_max),
            x: Vector3::zeros(),
            p: Matrix3::zeros(),
            last_seq: None,
            inputs: [0.0; HISTORY],
            last_input: None,
        }
    }

    /// The input over step `k` (0 before the first command).
    fn input(&self, k: i64) -> f64 {
        if k < 0 {
            0.0
        } else {
            self.inputs[k as usize % HISTORY]
        }
    }

    fn on_output(&mut self, seq: u64, w_v: f64) {
        self.hold_inputs_until(seq);
        self.inputs[seq as usize % HISTORY] = w_v;
        self.last_input = Some(seq);
    }

    /// The driver held the last command over the steps before `seq` that got none (states
    /// skipped or never received).
    fn hold_inputs_until(&mut self, seq: u64) {
        if let Some(last) = self.last_input {
            let held = self.inputs[last as usize % HISTORY];
            // More than the history back is never looked at again.
            for k in last.saturating_add(1).max(seq.saturating_sub(HISTORY as u64))..seq {
                self.inputs[k as usize % HISTORY] = held;
            }
        }
    }

    /// The transition matrix, input vector and process noise of `periods` periods with this
    /// Ĵ, B̂ (a constant acceleration over them: one period is four orders of magnitude below
    /// J/B, and a long gap is taken in steps of at most [`GAP_STEP_PERIODS`]).
    fn model(&self, estimates: &Estimates, periods: u64) -> (Matrix3<f64>, Vector3<f64>, Matrix3<f64>) {
        let j = if estimates.j_hat > 0.0 { estimates.j_hat } else { self.j_fallback };
        let b = if estimates.j_hat > 0.0 { estimates.b_hat } else { self.b_fallback };
        let dt = self.dt_s * periods as f64;
        let h2 = 0.5 * dt * dt;
        #[rustfmt::skip]
        let f = Matrix3::new(
            1.0, dt - h2 * b / j, h2 / j,
            0.0, 1.0 - dt * b / j, dt / j,
            0.0, 0.0, 1.0,
        );
        // Continuous white acceleration and a random-walk d, integrated over dt.
        let qa = self.q_accel;
        #[rustfmt::skip]
        let q = Matrix3::new(
            qa * dt * dt * dt / 3.0, qa * dt * dt / 2.0, 0.0,
            qa * dt * dt / 2.0, qa * dt, 0.0,
            0.0, 0.0, self.q_disturbance * dt,
        );
        (f, Vector3::new(h2 / j, dt / j, 0.0), q)
    }

    fn r_of(&self, state: &StateSample) -> f64 {
        if self.r_rad2 > 0.0 {
            self.r_rad2
        } else if state.counts_per_rev > 0 {
            // A count's quantisation error is uniform over one count: variance q²/12.
            let q = core::f64::consts::TAU / f64::from(state.counts_per_rev);
            q * q / 12.0
        } else {
            1e-12
        }
    }

    fn start(&mut self, state: &StateSample, r: f64) {
        self.x = Vector3::new(measured_theta(state), state.measured_omega().unwrap_or(0.0), 0.0);
        // Unsure of everything but the position: the first few updates find speed and d.
        self.p = Matrix3::from_diagonal(&Vector3::new(r, 1.0, 1.0));
        self.last_seq = Some(state.seq);
        // A first state, or one after a restart or a long silence: no input known before it.
        self.inputs = [0.0; HISTORY];
        self.last_input = None;
    }

    fn update(&mut self, state: &StateSample, estimates: &Estimates) -> Estimate {
        let r = self.r_of(state);
        let gap = self.last_seq.map(|last| state.seq.saturating_sub(last));
        match gap {
            // A stall of the loop: the plant went on under the held command, and so does the
            // filter (its speed and d̂ are still the best guess; P grows with the gap).
            Some(g) if (1..=MAX_GAP_PERIODS).contains(&g) => {}
            // The first state, a driver that started again (seq not increasing), or a silence
            // so long the estimate means nothing: from the measurement.
            _ => {
                self.start(state, r);
                return self.predicted(state.seq, estimates);
            }
        }
        // The measurement is of step seq − delay; the filter was at last_seq − delay.
        let last = self.last_seq.unwrap_or(state.seq) as i64;
        let (from, to) = (last - self.delay as i64, state.seq as i64 - self.delay as i64);
        // The last command sent, held by the driver through a gap longer than the history.
        let held = self.last_input.map_or(0.0, |k| self.inputs[k as usize % HISTORY]);
        self.hold_inputs_until(state.seq);
        // Steps older than the history (a long stall): the held command, in steps of at most
        // GAP_STEP_PERIODS; then period by period with each period's own input.
        let exact_from = from.max(state.seq as i64 - HISTORY as i64);
        let mut rest = (exact_from - from).max(0) as u64;
        while rest > 0 {
            let n = rest.min(GAP_STEP_PERIODS);
            let (f, g_u, q) = self.model(estimates, n);
            self.x = f * self.x + g_u * held;
            self.p = f * self.p * f.transpose() + q;
            rest -= n;
        }
        let (f, g_u, q) = self.model(estimates, 1);
        for k in exact_from..to {
            self.x = f * self.x + g_u * self.input(k);
            self.p = f * self.p * f.transpose() + q;
        }
        // Correct with θ: H = (1, 0, 0), a scalar innovation.
        let innovation = measured_theta(state) - self.x[0];
        let s = self.p[(0, 0)] + r;
        let gain = self.p.column(0) / s;
        self.x += gain * innovation;
        self.p -= gain * self.p.row(0);
        self.p = (self.p + self.p.transpose()) * 0.5;
        self.last_seq = Some(state.seq);
        self.predicted(state.seq, estimates)
    }

    /// The filtered state carried forward from the measurement's time to `seq`'s.
    fn predicted(&self, seq: u64, estimates: &Estimates) -> Estimate {
        let mut x = self.x;
        if self.delay > 0 {
            let (f, g_u, _) = self.model(estimates, 1);
            for k in seq as i64 - self.delay as i64..seq as i64 {
                x = f * x + g_u * self.input(k);
            }
        }
        Estimate { theta_rad: x[0], omega_rad_s: x[1], disturbance_v: x[2] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::sample::Flags;

    const DT: f64 = 1e-4;

    fn observer(kind: ObserverKind) -> Observer {
        let sc = Scenario::builtin("paper-adaptive").expect("a built-in");
        let config = ObserverConfig { kind, tau_s: 2e-3, ..Default::default() };
        Observer::new(&config, sc.controller(), DT)
    }

    fn quantised(theta: f64, n: u32) -> StateSample {
        let q = core::f64::consts::TAU / f64::from(n);
        let count = (theta / q).floor() as i64;
        StateSample {
            theta_rad: count as f64 * q,
            encoder_count: count,
            counts_per_rev: n,
            flags: Flags::VELOCITY_NOT_MEASURED,
            ..StateSample::zeroed()
        }
    }

    /// θ = A·sin(ωt): the observers' θ̇ against the analytic A·ω·cos(ωt), late in a run on a
    /// 16384-count encoder. Returns the largest |θ̇̂ − θ̇| over the last half.
    fn late_speed_error(kind: ObserverKind, model: &Estimates, input: impl Fn(f64) -> f64) -> f64 {
        let mut obs = observer(kind);
        let (a, w) = (1.0, 2.0 * core::f64::consts::PI);
        let steps = 20_000u64;
        let mut worst = 0.0f64;
        for k in 0..steps {
            let t = k as f64 * DT;
            let state = StateSample { seq: k, t_sim_s: t, ..quantised(a * (w * t).sin(), 16384) };
            let est = obs.update(&state, model);
            obs.on_output(k, input(t));
            if k > steps / 2 {
                worst = worst.max((est.omega_rad_s - a * w * (w * t).cos()).abs());
            }
        }
        worst
    }

    #[test]
    fn the_difference_of_a_ramp_is_its_slope() {
        let mut obs = observer(ObserverKind::Difference);
        for k in 0..10u64 {
            let s = StateSample { seq: k, theta_rad: 0.25 * k as f64 * DT, ..StateSample::zeroed() };
            let est = obs.update(&s, &Estimates::default());
            assert_eq!(est.theta_rad, s.theta_rad);
            if k > 0 {
                assert!((est.omega_rad_s - 0.25).abs() < 1e-9, "step {k}: {}", est.omega_rad_s);
            }
        }
    }

    #[test]
    fn none_passes_the_drivers_speed_through_and_differences_when_there_is_none() {
        let mut obs = observer(ObserverKind::None);
        let s = StateSample { seq: 0, theta_rad: 1.0, omega_rad_s: 3.0, ..StateSample::zeroed() };
        assert_eq!(obs.update(&s, &Estimates::default()).omega_rad_s, 3.0);
        let s = StateSample { seq: 1, theta_rad: 1.0 + 2.0 * DT, flags: Flags::VELOCITY_NOT_MEASURED, ..s };
        assert!((obs.update(&s, &Estimates::default()).omega_rad_s - 2.0).abs() < 1e-9);
    }

    #[test]
    fn the_lowpass_settles_on_a_ramps_slope() {
        let mut obs = observer(ObserverKind::Lowpass);
        let mut last = 0.0;
        for k in 0..400u64 {
            // 400 periods = 20 τ.
            let s = StateSample { seq: k, theta_rad: -0.5 * k as f64 * DT, ..StateSample::zeroed() };
            last = obs.update(&s, &Estimates::default()).omega_rad_s;
        }
        assert!((last + 0.5).abs() < 1e-6, "{last}");
    }

    #[test]
    fn the_kalman_filter_tracks_a_sine_through_an_encoder_far_better_than_the_difference() {
        // The true plant: J θ̈ + B θ̇ = w, with the input that makes θ = sin(2πt) exact.
        let (j, b) = (7.876e-3, 8.666e-3);
        let model = Estimates { j_hat: j, b_hat: b, ..Default::default() };
        let w = 2.0 * core::f64::consts::PI;
        let input = |t: f64| -j * w * w * (w * t).sin() + b * w * (w * t).cos();
        let kalman = late_speed_error(ObserverKind::Kalman, &model, input);
        let difference = late_speed_error(ObserverKind::Difference, &model, input);
        let q = core::f64::consts::TAU / 16384.0;
        assert!(difference > 0.5 * q / DT, "the difference moves in whole counts per period: {difference}");
        assert!(kalman < 0.05, "Kalman late |θ̇̂ − θ̇| {kalman} rad/s (difference {difference})");
    }

    #[test]
    fn the_kalman_filter_finds_an_unmodelled_constant_torque() {
        // The model is told nothing of a constant 0.3 V: d̂ must find it, θ̂ still track.
        let (j, b) = (7.876e-3, 8.666e-3);
        let model = Estimates { j_hat: j, b_hat: b, ..Default::default() };
        let mut obs = observer(ObserverKind::Kalman);
        let (mut theta, mut omega) = (0.0f64, 0.0f64);
        let mut est = None;
        for k in 0..30_000u64 {
            let state = StateSample { seq: k, ..quantised(theta, 16384) };
            est = Some(obs.update(&state, &model));
            obs.on_output(k, 0.0);
            // Exact for a constant torque over the period (J θ̈ = 0.3 − Bθ̇).
            let a = (0.3 - b * omega) / j;
            theta += omega * DT + 0.5 * a * DT * DT;
            omega += a * DT;
        }
        let est = est.expect("estimated");
        assert!((est.disturbance_v - 0.3).abs() < 0.02, "d̂ {}", est.disturbance_v);
        assert!((est.omega_rad_s - omega).abs() < 0.05 * omega.abs(), "θ̇̂ {} vs {omega}", est.omega_rad_s);
    }

    #[test]
    fn a_skipped_state_holds_the_last_input_and_a_safe_answer_stays_zero_volts() {
        let model = Estimates { j_hat: 7.876e-3, b_hat: 8.666e-3, ..Default::default() };
        let config = ObserverConfig { kind: ObserverKind::Kalman, delay_periods: 2, ..Default::default() };
        let sc = Scenario::builtin("paper-adaptive").expect("a built-in");
        let (mut skipping, mut told) =
            (Observer::new(&config, sc.controller(), DT), Observer::new(&config, sc.controller(), DT));
        let state = |k: u64| StateSample { seq: k, ..quantised(1e-3 * k as f64, 16384) };
        let mut last = (None, None);
        for k in 0..300u64 {
            // Neither sees states 10..13 (a controller that fell behind); `told` is given the
            // command the driver held over them, `skipping` must hold it itself.
            if (10..13).contains(&k) {
                told.on_output(k, 0.5);
                continue;
            }
            last.0 = Some(skipping.update(&state(k), &model));
            skipping.on_output(k, 0.5);
            last.1 = Some(told.update(&state(k), &model));
            told.on_output(k, 0.5);
        }
        assert_eq!(last.0.expect("estimated"), last.1.expect("estimated"));
        // An invalid state answered with zero volts: no update, and the zero is what the model
        // is driven by over its step, not overwritten by the held command at the next update.
        skipping.on_output(300, 0.0);
        let _ = skipping.update(&state(301), &model);
        assert_eq!(skipping.kalman.inputs[300 % HISTORY], 0.0);
        assert_eq!(skipping.kalman.inputs[299 % HISTORY], 0.5);
    }

    #[test]
    fn a_long_stall_keeps_the_speed_and_disturbance_and_a_restart_starts_again() {
        // A motor coasting at 6 rad/s against an unmodelled 0.3 V, position only; then 500
        // states missing (a 50 ms stall of the loop), then a driver that starts again at 0.
        let (j, b) = (7.876e-3, 8.666e-3);
        let model = Estimates { j_hat: j, b_hat: b, ..Default::default() };
        let mut obs = observer(ObserverKind::Kalman);
        let (mut theta, mut omega) = (0.0f64, 6.0f64);
        let w = b * 6.0 - 0.3; // holds 6 rad/s with the 0.3 V
        let mut before = None;
        for k in 0..25_000u64 {
            if !(20_000..20_500).contains(&k) {
                let est = obs.update(&StateSample { seq: k, ..quantised(theta, 16384) }, &model);
                obs.on_output(k, w);
                before = before.or((k == 20_500).then_some(est));
            }
            let a = (w + 0.3 - b * omega) / j;
            theta += omega * DT + 0.5 * a * DT * DT;
            omega += a * DT;
        }
        let after = before.expect("estimated after the stall");
        assert!((after.omega_rad_s - 6.0).abs() < 0.05, "θ̇̂ {} after the stall", after.omega_rad_s);
        assert!((after.disturbance_v - 0.3).abs() < 0.03, "d̂ {} after the stall", after.disturbance_v);
        let restarted = obs.update(&StateSample { seq: 0, ..quantised(0.5, 16384) }, &model);
        assert_eq!((restarted.omega_rad_s, restarted.disturbance_v), (0.0, 0.0), "a restart starts afresh");
        assert!(obs.kalman.inputs.iter().all(|&u| u == 0.0), "and forgets the old run's commands");
    }

    #[test]
    fn a_delayed_measurement_is_predicted_forward() {
        // A coasting motor (no torque, B = 0 modelled as tiny): position delayed 10 periods.
        let sc = Scenario::builtin("paper-adaptive").expect("a built-in");
        let config = ObserverConfig { kind: ObserverKind::Kalman, delay_periods: 10, ..Default::default() };
        let mut obs = Observer::new(&config, sc.controller(), DT);
        let model = Estimates { j_hat: 1.0, b_hat: 0.0, ..Default::default() };
        let speed = 1.0;
        let mut est = None;
        for k in 0..20_000u64 {
            let measured_at = k.saturating_sub(10) as f64 * DT;
            let state = StateSample { seq: k, ..quantised(speed * measured_at, 1 << 20) };
            est = Some(obs.update(&state, &model));
            obs.on_output(k, 0.0);
        }
        let est = est.expect("estimated");
        let now = speed * 19_999.0 * DT;
        assert!(
            (est.theta_rad - now).abs() < 2e-5,
            "θ̂ {} vs {now} (measured {})",
            est.theta_rad,
            now - 10.0 * DT
        );
    }
}
