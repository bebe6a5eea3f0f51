//! `servo-loop identify DIR`: the drive's J, B, Coulomb friction, deadzone d₊ d₋ and loop delay
//! fitted from a run's `record.mcap`, with 95 % intervals, validated on the record's held-out
//! last part; writes `identified.toml` (a scenario of the paper's law for that drive),
//! `identify.json` and `identify.png`. docs/identify.md has the method and what it assumes.
//!
//! The maths is pure ([`data`]: record → series, [`fit`]: series → parameters, [`simulate`]:
//! parameters → response); this module wires them and does the files.

pub mod data;
pub mod fit;
pub mod output;
pub mod simulate;
pub mod synth;
pub mod whatif;

use crate::replay::{self, ReplayError};
use common::config::{LawKind, Scenario};
use fit::{Fit, FitError, Plant, Settings, NAMES};
use monitor::record::Record;
use std::path::PathBuf;
use std::time::Instant;

/// The share of the record fitted; the rest validates.
pub const FIT_FRACTION: f64 = 0.7;

/// Why `identify` failed.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// The record or its scenario.
    #[error(transparent)]
    Load(#[from] ReplayError),
    /// The record's series.
    #[error("{path}: {source}")]
    Samples {
        /// The record.
        path: PathBuf,
        /// Why.
        source: data::SamplesError,
    },
    /// The fit.
    #[error("{path}: {source}")]
    Fit {
        /// The record.
        path: PathBuf,
        /// Why.
        source: FitError,
    },
    /// Writing the outputs.
    #[error("cannot write {path}: {message}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
}

impl common::exit::Fault for IdentifyError {
    fn is_input(&self) -> bool {
        match self {
            Self::Load(e) => e.is_input(),
            Self::Samples { .. } | Self::Fit { .. } => true,
            Self::Write { .. } => false,
        }
    }
}

/// Errors of the pure part (no path yet).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Failure {
    /// The series.
    #[error(transparent)]
    Samples(#[from] data::SamplesError),
    /// The fit.
    #[error(transparent)]
    Fit(#[from] FitError),
}

/// The held-out validation: the model run open loop from the validation part's first state.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Validation {
    /// First period of the held-out part.
    pub from: usize,
    /// NRMSE of θ̇ (model vs the smoothed measurement).
    pub nrmse_velocity: f64,
    /// NRMSE of θ (model vs measured; an open-loop position drifts with any error).
    pub nrmse_position: f64,
    /// Measured and model θ, θ̇ over the part (for the plot): (t, θ, θ_model, θ̇, θ̇_model).
    #[serde(skip)]
    pub curves: Vec<[f64; 5]>,
}

/// Everything `identify` found on one record.
#[derive(Debug, Clone, PartialEq)]
pub struct Identification {
    /// The series it fitted.
    pub samples: data::Samples,
    /// The fit settings.
    pub settings: Settings,
    /// The fit.
    pub fit: Fit,
    /// The validation.
    pub validation: Validation,
    /// The emulator's truth, when the record is an emulator's (its scenario's plant).
    pub truth: Option<Plant>,
    /// The adaptive law's own estimates on this record (Ĵ, B̂, d̂₊, d̂₋) and where they come from.
    pub online: Option<([f64; 4], &'static str)>,
    /// Seconds the identification took (series, fit, validation; not the file reading).
    pub identify_s: f64,
}

/// Identifies the plant of `record` (run with `scenario`). Pure: no files.
pub fn identify(record: &Record, scenario: &Scenario) -> Result<Identification, Failure> {
    let start = Instant::now();
    let samples = data::samples(record, scenario)?;
    let settings = Settings::for_period(samples.dt_s);
    let n = samples.theta_rad.len();
    let omega_hat = fit::smooth_velocity(&samples.theta_rad, samples.dt_s, settings.smooth_half);
    let split = (n as f64 * FIT_FRACTION) as usize;
    let fit = fit::fit(&samples.theta_rad, &omega_hat, &samples.u_v, samples.dt_s, 0..split, &settings)?;
    // The held-out part starts at its first period with a state and a velocity.
    let from =
        (split..n).find(|&k| samples.theta_rad[k].is_finite() && omega_hat[k].is_finite()).unwrap_or(split);
    let (th, om) = simulate::open_loop(
        &fit.plant,
        &samples.u_v,
        samples.dt_s,
        from,
        samples.theta_rad[from],
        omega_hat[from],
    );
    let validation = Validation {
        from,
        nrmse_velocity: simulate::nrmse(&om, &omega_hat[from..]),
        nrmse_position: simulate::nrmse(&th, &samples.theta_rad[from..]),
        curves: (0..th.len())
            .map(|i| {
                let k = from + i;
                [k as f64 * samples.dt_s, samples.theta_rad[k], th[i], omega_hat[k], om[i]]
            })
            .collect(),
    };
    let identify_s = start.elapsed().as_secs_f64();
    let truth = (!samples.omega_true_rad_s.is_empty()).then(|| {
        let (p, a) = (scenario.plant(), scenario.amplifier());
        Plant {
            j: p.j,
            b: p.b,
            coulomb_v: p.coulomb_v,
            d_plus_v: a.d_plus_v,
            d_minus_v: a.d_minus_v,
            delay_periods: scenario.delay().fixed_us * 1e-6 / scenario.dt_s(),
        }
    });
    let online = online_estimates(record, scenario, &samples);
    Ok(Identification { samples, settings, fit, validation, truth, online, identify_s })
}

/// The paper's online estimates on this record: the recorded ones if the run's law adapted,
/// else the adaptive law fed the recorded states (open loop, `whatif`'s walk).
fn online_estimates(
    record: &Record,
    scenario: &Scenario,
    samples: &data::Samples,
) -> Option<([f64; 4], &'static str)> {
    if let Some(e) = samples.online_estimates {
        return Some((e, "the run's adaptive law, its last command"));
    }
    let mut file = scenario.file().clone();
    file.controller.law = LawKind::Adaptive;
    let adaptive = Scenario::validate(file).ok()?;
    let w = replay::whatif::what_if(record, &adaptive);
    let last = w.rows.iter().rev().find(|r| r.whatif[2].is_finite())?;
    Some((
        [last.whatif[2], last.whatif[3], last.whatif[4], last.whatif[5]],
        "the adaptive law (the record's gains) fed the recorded states, open loop",
    ))
}

/// `servo-loop identify`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct IdentifyArgs {
    /// A run's output folder (or its record.mcap).
    pub dir: PathBuf,
    /// Where identified.toml, identify.json and identify.png go (default: DIR).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `servo-loop identify DIR [--out OUT]`.
pub fn main(args: &IdentifyArgs) -> Result<(), IdentifyError> {
    let read_start = Instant::now();
    let (path, record, scenario) = replay::load(&args.dir, &[])?;
    let read_s = read_start.elapsed().as_secs_f64();
    let id = identify(&record, &scenario).map_err(|e| match e {
        Failure::Samples(source) => IdentifyError::Samples { path: path.clone(), source },
        Failure::Fit(source) => IdentifyError::Fit { path: path.clone(), source },
    })?;
    let folder = args.out.clone().unwrap_or_else(|| path.parent().map(PathBuf::from).unwrap_or_default());
    let files = output::write(&folder, &path, &scenario, &id, read_s)?;
    print!("{}", output::text(&path, &id, read_s, &files));
    Ok(())
}

/// The parameter names as the outputs print them.
pub fn label(i: usize) -> &'static str {
    ["J (V·s²/rad)", "B (V·s/rad)", "Coulomb T_c (V)", "d₊ (V)", "d₋ (V)", "delay (periods)"]
        [i.min(NAMES.len() - 1)]
}
