//! The closed-loop what-if (`servo-loop whatif DIR --plant identified.toml --set …`): the
//! changed controller run against the **identified** plant — its J, B, Coulomb friction,
//! deadzone and measured delay — from the record's initial state, over the record's length and
//! reference. Its tracking is a prediction from a model, printed beside what the record did.

use common::config::{Scenario, ScenarioFile};
use common::sample::{Flags, NONE};
use monitor::record::Record;

/// Tracking figures: RMS e and max |e| (rad), over the run and over its second half (after the
/// initial transient, which dominates the whole run's figures when θd(0) ≠ θ(0)).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Tracking {
    /// RMS e (rad).
    pub rms_e: f64,
    /// max |e| (rad).
    pub max_abs_e: f64,
    /// RMS e over the second half (rad).
    pub rms_e_late: f64,
    /// max |e| over the second half (rad).
    pub max_abs_e_late: f64,
}

/// What the record's commands say the tracking was (their `e`).
pub fn recorded_tracking(record: &Record) -> Option<Tracking> {
    let e: Vec<f64> = record
        .commands
        .iter()
        .map(|c| &c.sample)
        .filter(|c| c.seq != NONE && c.e_rad.is_finite())
        .map(|c| c.e_rad)
        .collect();
    let rms = |x: &[f64]| (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt();
    let max = |x: &[f64]| x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let late = &e[e.len() / 2..];
    (!e.is_empty()).then(|| Tracking {
        rms_e: rms(&e),
        max_abs_e: max(&e),
        rms_e_late: rms(late),
        max_abs_e_late: max(late),
    })
}

/// The record's scenario with `set` applied and started where the record started (its first
/// state's θ, and θ̇ if the drive measured it).
pub fn from_record_start(
    recorded: &Scenario,
    record: &Record,
    set: &[(&str, &str)],
) -> Result<ScenarioFile, String> {
    let mut f = recorded.with_overrides(set).map_err(|e| e.to_string())?.file().clone();
    if let Some(s) = record.states.first().map(|s| &s.sample) {
        f.run.theta0_rad = if s.counts_per_rev > 0 {
            s.encoder_count as f64 * core::f64::consts::TAU / f64::from(s.counts_per_rev)
        } else {
            s.theta_rad
        };
        f.run.omega0_rad_s = if s.flags.contains(Flags::VELOCITY_NOT_MEASURED) { 0.0 } else { s.omega_rad_s };
    }
    Ok(f)
}

/// The what-if scenario: [`from_record_start`] with the plant, the deadzone and the delay of
/// `identified` (an `identified.toml`).
pub fn against_identified(
    recorded: &Scenario,
    record: &Record,
    identified: &ScenarioFile,
    set: &[(&str, &str)],
) -> Result<Scenario, String> {
    let mut f = from_record_start(recorded, record, set)?;
    f.plant = identified.plant;
    f.amplifier.d_plus_v = identified.amplifier.d_plus_v;
    f.amplifier.d_minus_v = identified.amplifier.d_minus_v;
    f.delay.fixed_us = identified.delay.fixed_us;
    f.delay.from_hlog = None;
    Scenario::validate(f).map_err(|e| e.to_string())
}

/// Runs `scenario` offline and returns its tracking.
pub fn predict(scenario: &Scenario) -> Option<Tracking> {
    let (_, report) = crate::sim::simulate(scenario, 100);
    let t = &report.tracking;
    Some(Tracking {
        rms_e: t.rms_e?,
        max_abs_e: t.max_abs_e?,
        rms_e_late: t.rms_e_late?,
        max_abs_e_late: t.max_abs_e_late?,
    })
}
