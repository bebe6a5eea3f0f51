//! `[sensor]` (what the emulator's drive measures) and `[observer]` (how the controller
//! estimates what the law needs from it).

use super::{check, finite, non_negative, positive, InvalidField};
use serde::{Deserialize, Serialize};

/// The longest sensor delay the emulator models (periods).
pub const MAX_SENSOR_DELAY_PERIODS: u32 = 1000;

/// The longest sensor delay an observer compensates (periods): its input history is a fixed
/// array of this many entries, so the step stays allocation-free.
pub const MAX_OBSERVER_DELAY_PERIODS: u32 = 64;

/// How the emulated drive reports θ̇.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VelocitySource {
    /// The plant's exact θ̇ (delayed as configured; the noise and the counts are θ's only).
    Exact,
    /// Backward difference of the reported position over the period, as most drives do.
    Difference,
    /// The difference through a first-order low-pass of time constant `velocity_tau_s`.
    Filtered,
    /// No velocity: the state says `VELOCITY_NOT_MEASURED`, the controller must estimate it.
    None,
}

/// `[sensor]`: the emulator's encoder and velocity estimate, applied to the plant's exact state
/// in this order: white noise on θ, quantisation to whole counts, the velocity, the delay. The
/// defaults are the exact sensor (today's emulator, the paper's figures).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Encoder counts per revolution; θ is reported as a whole number of counts (2π/N rad each,
    /// the count itself in the state). 0 = θ exact, no encoder.
    pub counts_per_rev: u32,
    /// How θ̇ is reported.
    pub velocity: VelocitySource,
    /// Time constant of `velocity = "filtered"` (s).
    pub velocity_tau_s: f64,
    /// σ of white Gaussian noise added to θ before quantisation (rad); 0 = none.
    pub noise_rad: f64,
    /// Seed of the noise: the same seed gives the same run, bit for bit.
    pub seed: u64,
    /// The published measurement is this many periods old (the sample's `seq` and the plant's
    /// true state are current).
    pub delay_periods: u32,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            counts_per_rev: 0,
            velocity: VelocitySource::Exact,
            velocity_tau_s: 1e-3,
            noise_rad: 0.0,
            seed: 0,
            delay_periods: 0,
        }
    }
}

impl SensorConfig {
    /// An ordinary drive: a 16384-count encoder, velocity differenced over the period.
    pub fn encoder_16k() -> Self {
        Self { counts_per_rev: 16384, velocity: VelocitySource::Difference, ..Self::default() }
    }

    /// The exact sensor: the state carries the plant's θ, θ̇ as they are.
    pub fn is_exact(&self) -> bool {
        self.counts_per_rev == 0
            && self.velocity == VelocitySource::Exact
            && self.noise_rad == 0.0
            && self.delay_periods == 0
    }

    /// One count (rad), or 0 without an encoder.
    pub fn count_rad(&self) -> f64 {
        if self.counts_per_rev == 0 {
            0.0
        } else {
            core::f64::consts::TAU / f64::from(self.counts_per_rev)
        }
    }
}

/// Which observer turns the driver's measurement into the θ, θ̇ the law sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ObserverKind {
    /// The driver's θ and θ̇ as they are (a driver that measures no θ̇ gets the backward
    /// difference of θ).
    None,
    /// θ as measured, θ̇ the backward difference of θ over the period.
    Difference,
    /// θ as measured, θ̇ the difference through a first-order low-pass of time constant `tau_s`.
    Lowpass,
    /// A Kalman filter on (θ, θ̇, a lumped disturbance torque), driven by the law's own output
    /// `w` through the model `Ĵθ̈ + B̂θ̇ = w + d` with the law's current estimates, corrected
    /// by the measured θ alone.
    Kalman,
}

/// `[observer]`: the controller's state estimate. The defaults are no observer (today's
/// controller, the paper's figures).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ObserverConfig {
    /// Which observer.
    pub kind: ObserverKind,
    /// Time constant of `lowpass` (s).
    pub tau_s: f64,
    /// `kalman`: σ of the position measurement (rad); 0 = one count / √12 from the state's
    /// `counts_per_rev` (the quantisation's own σ), or 1e-6 rad without an encoder.
    pub position_sigma_rad: f64,
    /// `kalman`: σ of the unmodelled angular acceleration, white (rad/s² per √Hz).
    pub accel_sigma: f64,
    /// `kalman`: σ of the lumped disturbance's random walk (V per √s).
    pub disturbance_sigma: f64,
    /// `kalman`: the sensor delay it compensates (periods): it predicts the estimate that many
    /// periods ahead through the commands sent since. At most 64.
    pub delay_periods: u32,
}

impl Default for ObserverConfig {
    fn default() -> Self {
        Self {
            kind: ObserverKind::None,
            tau_s: 1e-3,
            position_sigma_rad: 0.0,
            // Chosen by a sweep of encoder-16k (docs/sensing.md, "The observer's tuning"): the
            // best late max |e| of paper-adaptive, and under 1e-3 rad with Fig. 7's 0.4 V step too.
            accel_sigma: 0.03,
            disturbance_sigma: 0.1,
            delay_periods: 0,
        }
    }
}

/// Checks `[sensor]` and `[observer]`.
pub(super) fn validate(sensor: &SensorConfig, observer: &ObserverConfig) -> Result<(), InvalidField> {
    positive("sensor.velocity_tau_s", sensor.velocity_tau_s)?;
    non_negative("sensor.noise_rad", sensor.noise_rad)?;
    let delay = f64::from(sensor.delay_periods);
    let rule = "must be <= 1000";
    check("sensor.delay_periods", delay, sensor.delay_periods <= MAX_SENSOR_DELAY_PERIODS, rule)?;
    if i64::try_from(sensor.seed).is_err() {
        let rule = "must be <= 9223372036854775807 (a TOML integer)";
        return Err(InvalidField { field: "sensor.seed", value: sensor.seed.to_string(), rule });
    }
    positive("observer.tau_s", observer.tau_s)?;
    non_negative("observer.position_sigma_rad", observer.position_sigma_rad)?;
    finite("observer.accel_sigma", observer.accel_sigma)?;
    non_negative("observer.accel_sigma", observer.accel_sigma)?;
    non_negative("observer.disturbance_sigma", observer.disturbance_sigma)?;
    let delay = f64::from(observer.delay_periods);
    let rule = "must be <= 64";
    check("observer.delay_periods", delay, observer.delay_periods <= MAX_OBSERVER_DELAY_PERIODS, rule)?;
    if sensor.velocity == VelocitySource::None && observer.kind == ObserverKind::None {
        // Not an error a real driver could make (the controller falls back to the difference
        // there); in a scenario it is a forgotten `[observer]`, said so.
        let rule = "must not be none when sensor.velocity = none (the drive measures no speed)";
        return Err(InvalidField { field: "observer.kind", value: "\"none\"".into(), rule });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::config::{Scenario, ScenarioFile};

    fn error_of(text: &str) -> String {
        let file = ScenarioFile::from_toml(text, "test").expect("parses");
        Scenario::validate(file).map(|_| ()).expect_err("invalid").to_string()
    }

    #[test]
    fn each_sensing_rule_names_its_field() {
        for (text, field) in [
            ("[sensor]\nvelocity_tau_s = 0.0", "sensor.velocity_tau_s"),
            ("[sensor]\nnoise_rad = -1e-3", "sensor.noise_rad"),
            ("[sensor]\ndelay_periods = 1001", "sensor.delay_periods"),
            ("[observer]\ntau_s = -1.0", "observer.tau_s"),
            ("[observer]\ndelay_periods = 65", "observer.delay_periods"),
            ("[observer]\naccel_sigma = -1.0", "observer.accel_sigma"),
            ("[sensor]\nvelocity = \"none\"", "observer.kind"),
        ] {
            let e = error_of(text);
            assert!(e.contains(field), "{text:?}: {e}");
        }
        let e = ScenarioFile::from_toml("[sensor]\nvelocity = \"guess\"", "test").unwrap_err().to_string();
        assert!(e.contains("velocity") && e.contains("difference"), "{e}");
    }

    #[test]
    fn the_defaults_are_the_exact_sensor_and_no_observer() {
        let s = Scenario::builtin("paper-adaptive").expect("built-in");
        assert!(s.sensor().is_exact());
        assert_eq!(s.observer().kind, super::ObserverKind::None);
        let e = Scenario::builtin("encoder-16k").expect("built-in");
        assert_eq!(
            (e.sensor().counts_per_rev, e.sensor().velocity),
            (16384, super::VelocitySource::Difference)
        );
    }
}
