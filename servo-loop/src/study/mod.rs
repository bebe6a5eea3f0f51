//! `servo-loop study`: the offline simulation over a grid of scenario settings, or over the
//! built-in ablations of the paper's controller, run in parallel on every core.
//!
//! A grid axis is any scenario key, by its dotted TOML path (`controller.lambda_per_s`), by a
//! key name that is unique across sections (`lambda_per_s`, `sigma_k`), or by a short alias
//! ([`common::config::overrides::ALIASES`]: `lambda`, `k`, `gamma`, `delay_us`, …), with a list of values (`5,10,20`) or an
//! inclusive range (`5..50:5`). The grid is the cartesian product of the axes, the first axis
//! varying slowest. Every grid point is validated before anything runs.
//!
//! Each run is exactly `crate::sim::simulate_with` of its scenario, so a row equals a `sim` of
//! the same settings. A run that diverges (NaN/Inf, or |e| beyond `limits.theta_max_rad`) is a
//! row whose `status` says so; it never stops the study.
//!
//! The files follow a study's steps: `plan.rs` (axes, ablation variants, every grid point
//! validated), `run.rs` (the workers), `outcome.rs` (status, figures, the summary), `files.rs`
//! (`study.csv`, `study.md`) and `plots.rs`.
//!
//! ```
//! use common::config::Scenario;
//! use servo_loop::study::{plan, run_plan, StudyOptions};
//!
//! let base = Scenario::builtin("paper-adaptive")?.with_duration(0.2)?;
//! let opts = StudyOptions { vary: vec!["lambda=5,10".into(), "k=5..50:45".into()], ..Default::default() };
//! let plan = plan(&base, &opts)?;
//! assert_eq!(plan.jobs.len(), 4);
//! let results = run_plan(&plan, 2, &|_| {});
//! assert!(results.iter().all(|r| r.status.is_ok()));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod files;
mod outcome;
mod plan;
mod plots;
mod run;

pub use files::{csv, write};
pub(crate) use outcome::FIGURES;
pub use outcome::{Figure, RunResult, Status, StudyOutcome};
pub(crate) use plan::ABLATIONS;
pub use plan::{plan, Axis, Job, LawChoice, Plan, PlotPlan};
pub use run::run_plan;

use crate::sim::DelayLoadError;
use common::config::overrides::ScenarioOverrideError;
use common::config::{InvalidField, Scenario};
use monitor::plot::PlotError;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The most runs one study may have.
pub const MAX_RUNS: usize = 100_000;

/// Why a study cannot start. Each message names the argument or key, the value and the rule.
#[derive(Debug, thiserror::Error)]
pub enum StudyInputError {
    /// `--vary` is not `KEY=VALUES`.
    #[error("--vary {spec:?}: {rule}")]
    Spec {
        /// The argument.
        spec: String,
        /// What is wrong.
        rule: &'static str,
    },
    /// The key is neither a scenario key nor an alias.
    #[error("--vary: unknown key '{key}' ({hint})")]
    UnknownKey {
        /// As given.
        key: String,
        /// Close matches, or where to look.
        hint: String,
    },
    /// The same key varied twice.
    #[error("--vary: key {key} is varied twice")]
    Duplicate {
        /// The dotted key.
        key: String,
    },
    /// A value does not fit its key.
    #[error("--vary {key}: value {value:?} {rule}")]
    Value {
        /// The dotted key.
        key: String,
        /// As given.
        value: String,
        /// What is wrong.
        rule: String,
    },
    /// Nothing to run.
    #[error("nothing to study: give at least one --vary KEY=VALUES, or --ablation")]
    Nothing,
    /// The grid is too large.
    #[error("the grid has {runs} runs, more than the {MAX_RUNS} a study may have")]
    TooMany {
        /// Runs asked for.
        runs: usize,
    },
    /// A grid point breaks a scenario rule.
    #[error("grid point {point}: {source}")]
    Invalid {
        /// The point, `key=value, …`.
        point: String,
        /// The rule it breaks.
        source: InvalidField,
    },
    /// The delay distribution cannot be read.
    #[error(transparent)]
    Delay(#[from] DelayLoadError),
    /// `--plot` or `--plot-x` names nothing plottable.
    #[error("{arg} {value:?}: {rule}")]
    Plot {
        /// `--plot` or `--plot-x`.
        arg: &'static str,
        /// As given.
        value: String,
        /// What is allowed.
        rule: String,
    },
    /// `--threads 0`.
    #[error("--threads 0: must be >= 1")]
    Threads,
}

impl From<ScenarioOverrideError> for StudyInputError {
    /// A `--vary` key or value that [`ScenarioTable`](common::config::ScenarioTable) refused,
    /// in `--vary`'s words.
    fn from(e: ScenarioOverrideError) -> Self {
        match e {
            ScenarioOverrideError::Spec { spec, rule } => Self::Spec { spec, rule },
            ScenarioOverrideError::UnknownKey { key, hint } => Self::UnknownKey { key, hint },
            ScenarioOverrideError::Value { key, value, rule } => Self::Value { key, value, rule },
            ScenarioOverrideError::Invalid(source) => {
                Self::Invalid { point: source.field.to_owned(), source }
            }
        }
    }
}

/// Why the study's files could not be written.
#[derive(Debug, thiserror::Error)]
pub enum StudyWriteError {
    /// A file or the folder could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

/// A study failure: bad input (exit code 2) or a write failure at run time (exit code 1).
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    /// Nothing ran.
    #[error(transparent)]
    Input(#[from] StudyInputError),
    /// The runs ran; their files could not be written.
    #[error(transparent)]
    Write(#[from] StudyWriteError),
}

/// What `servo-loop study` was asked for.
#[derive(Debug, Clone)]
pub struct StudyOptions {
    /// `KEY=VALUES` axes.
    pub vary: Vec<String>,
    /// The built-in ablations, with and without the disturbance.
    pub ablation: bool,
    /// The figure to plot (a `study.csv` column).
    pub plot: String,
    /// The axis on the plot's x (default: the first numeric `--vary` axis).
    pub plot_x: Option<String>,
    /// Draw each command's delay from this `latency.hlog` (sets `delay.from_hlog`).
    pub delay_from: Option<PathBuf>,
    /// Worker threads (default: every core).
    pub threads: Option<usize>,
    /// Draw a progress bar on stderr (when it is a terminal).
    pub progress: bool,
}

impl Default for StudyOptions {
    fn default() -> Self {
        Self {
            vary: Vec::new(),
            ablation: false,
            plot: "max_abs_e_late".into(),
            plot_x: None,
            delay_from: None,
            threads: None,
            progress: false,
        }
    }
}

/// The whole study: plan, run in parallel (with a progress bar if asked), write `DIR/study.csv`,
/// `DIR/study.md` and the plots.
pub fn run_study(base: &Scenario, opts: &StudyOptions, dir: &Path) -> Result<StudyOutcome, StudyError> {
    let plan = plan(base, opts)?;
    let threads = opts
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, plan.jobs.len().max(1));
    let bar = if opts.progress {
        indicatif::ProgressBar::new(plan.jobs.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{bar:40} {pos}/{len} runs, {elapsed} elapsed, eta {eta} {msg}",
    ) {
        bar.set_style(style);
    }
    let start = Instant::now();
    let results = run_plan(&plan, threads, &|r| {
        if !r.status.is_ok() {
            bar.set_message("(some diverged)");
        }
        bar.inc(1);
    });
    let wall_s = start.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let mut outcome = StudyOutcome { plan, results, threads, wall_s, files: Vec::new() };
    outcome.files = write(dir, &outcome)?;
    Ok(outcome)
}

impl common::exit::Fault for StudyError {
    fn is_input(&self) -> bool {
        matches!(self, Self::Input(_))
    }
}

/// `servo-loop study`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct StudyArgs {
    /// The base scenario: a built-in name or a .toml file.
    #[arg(long)]
    pub scenario: String,
    /// KEY=VALUES, repeatable (the grid is their product): a dotted scenario key, a key name
    /// unique across sections, or an alias (lambda, k, k_star, phi, gamma, delay_us, seed,
    /// disturbance, d_plus, d_minus, u_max, coulomb, dt, duration, law); values as a list
    /// `5,10,20` or a range `5..50:5`.
    #[arg(long = "vary", value_name = "KEY=VALUES")]
    pub vary: Vec<String>,
    /// The built-in ablations of the paper's controller, each without and with the disturbance.
    #[arg(long)]
    pub ablation: bool,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// The figure to plot (a study.csv column).
    #[arg(long, default_value = "max_abs_e_late")]
    pub plot: String,
    /// The varied key on the plot's x axis (default: the first numeric one).
    #[arg(long)]
    pub plot_x: Option<String>,
    /// Draw each command's delay from the io_latency of this latency.hlog (sets delay.from_hlog).
    #[arg(long, value_name = "FILE")]
    pub delay_from: Option<PathBuf>,
    /// Worker threads (default: every core).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// Why `servo-loop study` failed.
#[derive(Debug, thiserror::Error)]
pub enum StudyMainError {
    /// The base scenario did not load (exit 2).
    #[error(transparent)]
    Scenario(#[from] common::config::ScenarioLoadError),
    /// The study (exit 2 bad input, 1 its files).
    #[error(transparent)]
    Study(#[from] StudyError),
}

impl common::exit::Fault for StudyMainError {
    fn is_input(&self) -> bool {
        match self {
            Self::Scenario(_) => true,
            Self::Study(e) => e.is_input(),
        }
    }
}

/// `servo-loop study`: [`run_study`] with a progress bar, then its summary.
pub fn main(args: &StudyArgs) -> Result<(), StudyMainError> {
    let base = Scenario::load(&args.scenario)?;
    let opts = StudyOptions {
        vary: args.vary.clone(),
        ablation: args.ablation,
        plot: args.plot.clone(),
        plot_x: args.plot_x.clone(),
        delay_from: args.delay_from.clone(),
        threads: args.threads,
        progress: true,
    };
    let outcome = run_study(&base, &opts, &args.out)?;
    print!("{}", outcome.summary());
    Ok(())
}
