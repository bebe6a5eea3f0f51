//! The closed loop in process, asserting in simulated time (never wall-clock).
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::config::{Scenario, ScenarioFile};
use servo_loop::sim::simulate;

fn run(name: &str) -> (monitor::Recorder, monitor::Report) {
    simulate(&Scenario::builtin(name).expect(name), 1)
}

fn max_abs_e_from(rec: &monitor::Recorder, t0: f64) -> f64 {
    rec.rows().iter().filter(|r| r.t_s >= t0).map(|r| r.e_rad.abs()).fold(0.0, f64::max)
}

#[test]
fn pd_keeps_a_steady_error_above_a_tenth_of_a_radian() {
    let (rec, report) = run("paper-pd");
    let late = report.tracking.max_abs_e_late.unwrap();
    assert!(late > 0.1, "PD second-half max |e| = {late}");
    // Not a single spike: the error stays large over every second of the second half.
    for sec in 5..10 {
        let t = f64::from(sec);
        let m = rec
            .rows()
            .iter()
            .filter(|r| r.t_s >= t && r.t_s < t + 1.0)
            .map(|r| r.e_rad.abs())
            .fold(0.0, f64::max);
        assert!(m > 0.1, "PD max |e| in [{t}, {}) = {m}", t + 1.0);
    }
}

#[test]
fn adaptive_converges_within_a_second_and_stays_there() {
    let (rec, report) = run("paper-adaptive");
    let after_1s = max_abs_e_from(&rec, 1.0);
    assert!(after_1s < 0.01, "max |e| after 1 s = {after_1s}");
    let settle = report.tracking.settle_time_s.expect("settles");
    assert!(settle <= 1.0, "settle time {settle}");
    assert_eq!(report.steps, 100_000);
}

#[test]
fn adaptive_beats_pd_by_three_orders_of_magnitude_in_the_second_half() {
    let (_, pd) = run("paper-pd");
    let (_, ad) = run("paper-adaptive");
    let (pd_late, ad_late) = (pd.tracking.max_abs_e_late.unwrap(), ad.tracking.max_abs_e_late.unwrap());
    assert!(pd_late >= 1000.0 * ad_late, "PD {pd_late} vs adaptive {ad_late}");
}

#[test]
fn disturbance_is_rejected_to_below_a_milliradian() {
    let (rec, _) = run("paper-disturbance");
    // From the step at t = 2 s on, over every step (the trace keeps all of them here).
    let after = max_abs_e_from(&rec, 2.0);
    assert!(after < 1e-3, "max |e| after 2 s = {after}");
}

#[test]
fn the_other_sign_is_harder_and_stays_bounded() {
    // T_d = -0.4 asks for negative torque all the time, where the deadzone is wide (d- = -0.2)
    // and the sigma-modification caps d-^ near -1/k = -0.02: |T_d| + |d~-| = 0.58 exceeds
    // k* = 0.5, so the robust term cannot hold s in the boundary layer. The error stays bounded
    // by the PD part instead of vanishing: a finding reported in the README, not tuned away.
    let (rec, report) = run("paper-disturbance-neg");
    let after = max_abs_e_from(&rec, 2.0);
    assert!(after > 1e-3 && after < 0.15, "max |e| after 2 s = {after}");
    assert!(report.tracking.max_abs_e_late.unwrap() < 0.15);
}

#[test]
fn estimates_never_leave_their_projection_intervals() {
    for name in ["paper-adaptive", "paper-disturbance", "paper-disturbance-neg", "paper-saturated"] {
        let s = Scenario::builtin(name).unwrap();
        let c = *s.controller();
        let (rec, _) = simulate(&s, 1);
        for r in rec.rows() {
            assert!((c.j_min..=c.j_max).contains(&r.j_hat), "{name}: Ĵ = {} at {}", r.j_hat, r.t_s);
            assert!((c.b_min..=c.b_max).contains(&r.b_hat), "{name}: B̂ = {} at {}", r.b_hat, r.t_s);
        }
    }
}

#[test]
fn a_run_is_deterministic_to_the_bit() {
    let s = Scenario::builtin("paper-disturbance").unwrap();
    let (a, ra) = simulate(&s, 1);
    let (b, rb) = simulate(&s, 1);
    assert_eq!(a.rows(), b.rows());
    assert_eq!(ra.tracking, rb.tracking);
}

#[test]
fn a_diverging_setting_shows_in_the_figures_not_as_a_crash() {
    // docs/paper-notes.md #1: the Euler d^ law is unstable while |s_D| > 2/(dt*G*k) = 40; with
    // lambda = 100, s(0) = 3.5 + 2*lambda starts far beyond it. (The boundary in lambda is not a
    // clean threshold: some values between 25 and 100 recover.)
    let mut f = ScenarioFile::builtin("paper-adaptive").unwrap();
    f.controller.lambda_per_s = 100.0;
    f.run.duration_s = 0.5;
    let (_, report) = simulate(&Scenario::validate(f).unwrap(), 10);
    // Not e(0) = 2: the second half of the run, where a converging loop is at 1e-4 rad.
    let late = report.tracking.max_abs_e_late.unwrap_or(f64::NAN);
    assert!(late.is_nan() || late >= 1.0, "expected divergence, late max |e| = {late}");
}

/// Issue 15's target: through a 16384-count encoder with a differenced velocity, the Kalman
/// observer brings the paper's law to ≤ 1e-3 rad late, > 100× better than without it and
/// > 300× better than PD with exact sensors; and the error is of the plant's true θ.
#[test]
fn the_kalman_observer_makes_the_paper_law_survive_a_real_encoder() {
    let late = |name: &str| run(name).1.tracking.max_abs_e_late.unwrap();
    let (observer, bare, pd) = (late("encoder-16k-observer"), late("encoder-16k"), late("paper-pd"));
    assert!(observer <= 1e-3, "encoder-16k-observer late max |e| = {observer}");
    assert!(bare / observer > 100.0, "{bare} without the observer, {observer} with");
    assert!(pd / observer > 300.0, "PD {pd}, {observer} with the observer");
    // The measurement is within a count of the truth (a floored count), and the record's
    // error is the plant's, not the measurement's.
    let (rec, report) = run("encoder-16k-observer");
    let sensing = report.sensing.expect("the emulator gives the true state");
    let count_rad = std::f64::consts::TAU / 16384.0;
    assert_eq!(sensing.counts_per_rev, 16384);
    assert!(sensing.max_abs_theta_meas_err_late <= count_rad + 1e-12);
    assert!(rec.rows().iter().any(|r| r.theta_meas_rad != r.theta_rad), "measured ≠ true θ");
    assert!(sensing.rms_omega_meas_err_late.unwrap() > 100.0 * sensing.rms_omega_hat_err_late);
}

/// A drive that measures position only (no θ̇ at all) is controlled through the observer.
#[test]
fn a_position_only_drive_is_controlled_through_the_observer() {
    let s = Scenario::builtin("encoder-16k-observer")
        .unwrap()
        .with_overrides(&[("sensor.velocity", "none")])
        .unwrap();
    let (rec, report) = simulate(&s, 1);
    assert!(rec.rows().iter().all(|r| r.omega_meas_rad_s.is_nan()), "no speed was measured");
    assert!(!report.sensing.unwrap().velocity_measured);
    let late = report.tracking.max_abs_e_late.unwrap();
    assert!(late <= 1e-3, "late max |e| {late}");
}
