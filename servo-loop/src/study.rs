//! `servo-loop study`: the offline simulation over a grid of scenario settings, or over the
//! built-in ablations of the paper's controller, run in parallel on every core.
//!
//! A grid axis is any scenario key, by its dotted TOML path (`controller.lambda_per_s`), by a
//! key name that is unique across sections (`lambda_per_s`, `sigma_k`), or by a short alias
//! ([`ALIASES`]: `lambda`, `k`, `gamma`, `delay_us`, …), with a list of values (`5,10,20`) or an
//! inclusive range (`5..50:5`). The grid is the cartesian product of the axes, the first axis
//! varying slowest. Every grid point is validated before anything runs.
//!
//! Each run is exactly [`crate::sim::simulate_with`] of its scenario, so a row equals a `sim` of
//! the same settings. A run that diverges (NaN/Inf, or |e| beyond `limits.theta_max_rad`) is a
//! row whose `status` says so; it never stops the study.
//!
//! ```
//! use common::config::Scenario;
//! use servo_loop::study::{plan, run_plan, StudyOptions};
//!
//! let base = Scenario::builtin("paper-adaptive").unwrap().with_duration(0.2).unwrap();
//! let opts = StudyOptions { vary: vec!["lambda=5,10".into(), "k=5..50:45".into()], ..Default::default() };
//! let plan = plan(&base, &opts).unwrap();
//! assert_eq!(plan.jobs.len(), 4);
//! let results = run_plan(&plan, 2, &|_| {});
//! assert!(results.iter().all(|r| r.status.is_ok()));
//! ```

use crate::sim::{simulate_with, DelayLoadError, DelayStats, DelayTable};
use common::config::overrides::{number, ScenarioOverrideError};
use common::config::{InvalidField, LawKind, Scenario, ScenarioFile, ScenarioTable};
use controller::{KnownInverse, Law};
use monitor::plot::{write_png, Chart, Color, PlotError, Scale, Series};
use monitor::trace::TraceRow;
use monitor::Report;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;
use toml::Value;

pub use common::config::overrides::{label, ALIASES};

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
    /// A `--vary` key or value that [`ScenarioTable`](common::config::ScenarioTable) refused, in `--vary`'s words.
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

/// One axis of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// The column name: the key as given (alias, key name or dotted key).
    pub name: String,
    /// The dotted keys it sets (several for an alias such as `gamma`).
    pub keys: Vec<String>,
    /// The values, in order.
    pub values: Vec<Value>,
}

/// The laws a run may use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LawChoice {
    /// The scenario's `controller.law`.
    Scenario,
    /// [`KnownInverse`]: PD with the exact deadzone inverse (the plant's true d₊, d₋).
    KnownInverse,
}

/// One run of the study.
#[derive(Debug, Clone)]
pub struct Job {
    /// The value of each axis, in [`Plan::columns`] order.
    pub values: Vec<Value>,
    /// The validated scenario.
    pub scenario: Scenario,
    /// Its law.
    pub law: LawChoice,
    /// The distribution of its `delay.from_hlog`, read once for the whole study.
    pub delay_table: Option<Arc<DelayTable>>,
}

/// What the plot shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlotPlan {
    /// Index into [`FIGURES`].
    pub figure: usize,
    /// Index into [`Plan::columns`] of the x axis.
    pub x: usize,
}

/// Every run of a study, validated, and what to write.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The base scenario's name.
    pub scenario: String,
    /// Column names of the varied values (`variant` and `disturbance.step_v` first in an
    /// ablation, then the `--vary` axes).
    pub columns: Vec<String>,
    /// The runs, in grid order.
    pub jobs: Vec<Job>,
    /// An ablation study.
    pub ablation: bool,
    /// The grid plot, if there is a numeric axis to plot against.
    pub plot: Option<PlotPlan>,
    /// Keep every `trace_every`-th trace row of each run (`u64::MAX`: none but the first).
    pub trace_every: u64,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Every figure is finite and the error stayed within `limits.theta_max_rad`.
    Ok,
    /// It blew up; the reason says how.
    Diverged(&'static str),
}

impl Status {
    /// Whether the run stayed bounded.
    pub fn is_ok(&self) -> bool {
        matches!(self, Self::Ok)
    }

    /// `ok` or `diverged`.
    pub fn word(&self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Diverged(_) => "diverged",
        }
    }

    /// Why it diverged (empty when ok).
    pub fn reason(&self) -> &'static str {
        match self {
            Self::Ok => "",
            Self::Diverged(r) => r,
        }
    }
}

/// One run's outcome.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Index into [`Plan::jobs`].
    pub job: usize,
    /// ok or diverged.
    pub status: Status,
    /// The run's `report.json`.
    pub report: Report,
    /// What the delay did (zeros without one).
    pub delay: DelayStats,
    /// The trace rows kept ([`Plan::trace_every`]).
    pub rows: Vec<TraceRow>,
}

/// The built-in ablations of the paper's controller: name, what it changes.
pub const ABLATIONS: [(&str, &str); 6] = [
    ("full", "the paper's controller, eq. (13)-(21)"),
    ("no-d-adaptation", "Γ₊ = Γ₋ = 0: d̂ stays at d̂(0)"),
    ("no-adaptation", "k_J = k_B = Γ₊ = Γ₋ = 0: Ĵ, B̂, d̂ stay at their initial values"),
    ("no-robust-term", "k* = 0"),
    ("pd-known-inverse", "PD + the exact deadzone inverse (true d₊, d₋)"),
    ("pd-only", "u = k_d·s (Fig. 3)"),
];

fn ablate(variant: usize, file: &mut ScenarioFile) -> LawChoice {
    let c = &mut file.controller;
    c.law = LawKind::Adaptive;
    match variant {
        1 => (c.gamma_plus, c.gamma_minus) = (0.0, 0.0),
        2 => (c.k_j, c.k_b, c.gamma_plus, c.gamma_minus) = (0.0, 0.0, 0.0, 0.0),
        3 => c.k_star_v = 0.0,
        4 => return LawChoice::KnownInverse,
        5 => c.law = LawKind::Pd,
        _ => {}
    }
    LawChoice::Scenario
}

// ---------------------------------------------------------------------------------------------
// Keys and values
// ---------------------------------------------------------------------------------------------

/// Rounds away the last bits of `a + i·step` (0.1 + 2·0.1 = 0.30000000000000004 → 0.3).
fn tidy(x: f64) -> f64 {
    format!("{x:.12e}").parse().unwrap_or(x)
}

/// The numbers of `a..b:step` (inclusive of b within rounding).
fn range(spec: &str, text: &str) -> Result<Option<Vec<f64>>, StudyInputError> {
    let Some((a, rest)) = text.split_once("..") else { return Ok(None) };
    let bad = |rule| StudyInputError::Spec { spec: spec.to_owned(), rule };
    let (b, step) = rest.split_once(':').ok_or_else(|| bad("a range is FROM..TO:STEP, e.g. 5..50:5"))?;
    let num = |s: &str| s.trim().parse::<f64>().ok().filter(|v| v.is_finite());
    let (a, b, step) = match (num(a), num(b), num(step)) {
        (Some(a), Some(b), Some(s)) => (a, b, s),
        _ => return Err(bad("FROM, TO and STEP of a range must be finite numbers")),
    };
    if step <= 0.0 || b < a {
        return Err(bad("a range needs STEP > 0 and TO >= FROM"));
    }
    let n = ((b - a) / step * (1.0 + 1e-12) + 1e-9).floor() + 1.0;
    if n > MAX_RUNS as f64 {
        return Err(bad("a range may have at most 100000 values"));
    }
    Ok(Some((0..n as usize).map(|i| tidy(a + i as f64 * step)).collect()))
}

impl Axis {
    /// Parses `KEY=VALUES` against `base` (whose keys and value types it checks).
    pub fn parse(spec: &str, base: &ScenarioFile) -> Result<Self, StudyInputError> {
        let bad = |rule| StudyInputError::Spec { spec: spec.to_owned(), rule };
        let (name, values) =
            spec.split_once('=').ok_or_else(|| bad("must be KEY=VALUES, e.g. lambda=5,10,20"))?;
        let name = name.trim();
        if name.is_empty() || values.trim().is_empty() {
            return Err(bad("must be KEY=VALUES, e.g. lambda=5,10,20"));
        }
        let table = ScenarioTable::of(base)?;
        let keys = table.resolve(name)?;
        let first = &keys[0];
        let values = match range(spec, values.trim())? {
            Some(xs) => xs.into_iter().map(|x| table.from_number(first, x)).collect::<Result<Vec<_>, _>>()?,
            None => values.split(',').map(|v| table.typed(first, v)).collect::<Result<Vec<_>, _>>()?,
        };
        // Each value must make a scenario file (a wrong type or enum name fails here).
        for v in &values {
            table.check(&keys, v)?;
        }
        Ok(Self { name: name.to_owned(), keys, values })
    }
}

// ---------------------------------------------------------------------------------------------
// The plan
// ---------------------------------------------------------------------------------------------

/// Builds and validates every run of the study (nothing runs yet).
pub fn plan(base: &Scenario, opts: &StudyOptions) -> Result<Plan, StudyInputError> {
    if opts.threads == Some(0) {
        return Err(StudyInputError::Threads);
    }
    let mut base_file = base.file().clone();
    if let Some(path) = &opts.delay_from {
        base_file.delay.from_hlog = Some(path.clone());
    }
    let mut axes: Vec<Axis> = Vec::new();
    for spec in &opts.vary {
        let axis = Axis::parse(spec, &base_file)?;
        if let Some(k) = axis.keys.iter().find(|k| axes.iter().any(|a| a.keys.contains(k))) {
            return Err(StudyInputError::Duplicate { key: k.clone() });
        }
        axes.push(axis);
    }
    if axes.is_empty() && !opts.ablation {
        return Err(StudyInputError::Nothing);
    }
    // Ablation: variant × {no disturbance, the disturbance}, then the grid.
    let disturbance_v = if base_file.disturbance.step_v != 0.0 { base_file.disturbance.step_v } else { 0.4 };
    let mut prefix: Vec<(Vec<Value>, usize)> = Vec::new();
    let mut columns: Vec<String> = Vec::new();
    if opts.ablation {
        if axes.iter().any(|a| a.keys.iter().any(|k| k == "disturbance.step_v")) {
            return Err(StudyInputError::Duplicate { key: "disturbance.step_v (set by --ablation)".into() });
        }
        columns.push("variant".into());
        columns.push("disturbance.step_v".into());
        for (i, (name, _)) in ABLATIONS.iter().enumerate() {
            for d in [0.0, disturbance_v] {
                prefix.push((vec![Value::String((*name).into()), Value::Float(d)], i));
            }
        }
    } else {
        prefix.push((Vec::new(), 0));
    }
    columns.extend(axes.iter().map(|a| a.name.clone()));
    let grid: usize = axes.iter().map(|a| a.values.len()).product();
    let runs = grid.saturating_mul(prefix.len());
    if runs > MAX_RUNS {
        return Err(StudyInputError::TooMany { runs });
    }
    let table = ScenarioTable::of(&base_file)?;
    let mut tables: HashMap<PathBuf, Arc<DelayTable>> = HashMap::new();
    let mut jobs = Vec::with_capacity(runs);
    for (head, variant) in &prefix {
        for g in 0..grid {
            // Mixed radix, the first axis slowest.
            let mut idx = Vec::with_capacity(axes.len());
            let mut rest = g;
            for a in axes.iter().rev() {
                idx.push(rest % a.values.len());
                rest /= a.values.len();
            }
            idx.reverse();
            let mut t = table.clone();
            let mut values = head.clone();
            for (a, &i) in axes.iter().zip(&idx) {
                for k in &a.keys {
                    t.set(k, a.values[i].clone());
                }
                values.push(a.values[i].clone());
            }
            let point = || {
                columns
                    .iter()
                    .zip(&values)
                    .map(|(c, v)| format!("{c}={}", label(v)))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let mut file: ScenarioFile = t.into_file().map_err(|e| StudyInputError::Value {
                key: point(),
                value: String::new(),
                rule: e.message().to_owned(),
            })?;
            let law = if opts.ablation {
                file.disturbance.step_v = number(&head[1]).unwrap_or(0.0);
                ablate(*variant, &mut file)
            } else {
                LawChoice::Scenario
            };
            let scenario = Scenario::validate(file)
                .map_err(|source| StudyInputError::Invalid { point: point(), source })?;
            let delay_table = match &scenario.delay().from_hlog {
                Some(path) => Some(match tables.get(path) {
                    Some(t) => t.clone(),
                    None => {
                        let t = Arc::new(DelayTable::read_hlog(path)?);
                        tables.insert(path.clone(), t.clone());
                        t
                    }
                }),
                None => None,
            };
            jobs.push(Job { values, scenario, law, delay_table });
        }
    }
    let offset = columns.len() - axes.len();
    let plot = plot_plan(opts, &axes, offset)?;
    let trace_every = if opts.ablation && axes.is_empty() { 10 } else { u64::MAX };
    Ok(Plan { scenario: base.name().to_owned(), columns, jobs, ablation: opts.ablation, plot, trace_every })
}

fn plot_plan(opts: &StudyOptions, axes: &[Axis], offset: usize) -> Result<Option<PlotPlan>, StudyInputError> {
    let figure = FIGURES.iter().position(|f| f.name == opts.plot).ok_or_else(|| StudyInputError::Plot {
        arg: "--plot",
        value: opts.plot.clone(),
        rule: format!("must be one of {}", FIGURES.iter().map(|f| f.name).collect::<Vec<_>>().join(", ")),
    })?;
    let numeric = |a: &Axis| a.values.iter().all(|v| number(v).is_some());
    let x = match &opts.plot_x {
        Some(name) => {
            let i = axes
                .iter()
                .position(|a| &a.name == name || a.keys.iter().any(|k| k == name))
                .ok_or_else(|| StudyInputError::Plot {
                    arg: "--plot-x",
                    value: name.clone(),
                    rule: format!(
                        "must be one of the --vary keys ({})",
                        axes.iter().map(|a| a.name.as_str()).collect::<Vec<_>>().join(", ")
                    ),
                })?;
            if !numeric(&axes[i]) {
                return Err(StudyInputError::Plot {
                    arg: "--plot-x",
                    value: name.clone(),
                    rule: "must be a key with numeric values".into(),
                });
            }
            Some(i)
        }
        None => axes.iter().position(numeric),
    };
    Ok(x.map(|x| PlotPlan { figure, x: offset + x }))
}

// ---------------------------------------------------------------------------------------------
// Running
// ---------------------------------------------------------------------------------------------

/// Whether a run stayed bounded: every figure finite, and max |e| within
/// `limits.theta_max_rad` (the range the controller process accepts a state in).
pub fn classify(report: &Report, theta_max_rad: f64) -> Status {
    let t = &report.tracking;
    let finite = |v: Option<f64>| v.is_none_or(f64::is_finite);
    let estimates_finite = report
        .estimates
        .is_none_or(|e| [e.j_hat, e.b_hat, e.d_plus_hat, e.d_minus_hat].iter().all(|v| v.is_finite()));
    let all_finite = finite(t.max_abs_e)
        && finite(t.rms_e)
        && finite(t.rms_e_late)
        && finite(report.input.rms_u)
        && estimates_finite;
    if !all_finite {
        Status::Diverged("NaN or Inf in the error or the estimates")
    } else if t.max_abs_e.is_some_and(|e| e > theta_max_rad) {
        Status::Diverged("runaway: max |e| beyond limits.theta_max_rad")
    } else {
        Status::Ok
    }
}

/// Runs one job of `plan`.
pub fn run_job(plan: &Plan, job: usize) -> RunResult {
    let j = &plan.jobs[job];
    let s = &j.scenario;
    let table = j.delay_table.clone();
    let (recorder, report, delay) = match j.law {
        LawChoice::Scenario => simulate_with(s, Law::new(s.controller(), s.dt_s()), table, plan.trace_every),
        LawChoice::KnownInverse => simulate_with(s, KnownInverse::new(s), table, plan.trace_every),
    };
    let rows = if plan.trace_every == u64::MAX { Vec::new() } else { recorder.rows().to_vec() };
    RunResult { job, status: classify(&report, s.limits().theta_max_rad), report, delay, rows }
}

/// Runs every job on `threads` workers taking jobs from one queue; `on_done` is called as each
/// run finishes (from the worker's thread). Returns the results in job order.
pub fn run_plan(plan: &Plan, threads: usize, on_done: &(dyn Fn(&RunResult) + Sync)) -> Vec<RunResult> {
    let n = plan.jobs.len();
    let threads = threads.clamp(1, n.max(1));
    let next = AtomicUsize::new(0);
    let work = || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                return done;
            }
            let r = run_job(plan, i);
            on_done(&r);
            done.push(r);
        }
    };
    let mut all: Vec<RunResult> = if threads == 1 {
        work()
    } else {
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads).map(|_| scope.spawn(work)).collect();
            // A worker can only end by returning (panic = abort in release); a panic in a test
            // build is re-raised here.
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
                .collect()
        })
    };
    all.sort_by_key(|r| r.job);
    all
}

/// What a whole study did.
#[derive(Debug)]
pub struct StudyOutcome {
    /// The plan.
    pub plan: Plan,
    /// One result per job, in job order.
    pub results: Vec<RunResult>,
    /// Worker threads used.
    pub threads: usize,
    /// Wall time of all the runs (s).
    pub wall_s: f64,
    /// The files written.
    pub files: Vec<PathBuf>,
}

impl StudyOutcome {
    /// A few lines for a person.
    pub fn summary(&self) -> String {
        let n = self.results.len();
        let diverged = self.results.iter().filter(|r| !r.status.is_ok()).count();
        let loops: f64 = self.results.iter().map(|r| r.report.wall.loop_s).sum();
        let mut out = format!(
            "study of {}: {n} runs ({diverged} diverged) on {} threads in {:.2} s wall \
             ({:.1} runs/s; loops {:.2} s CPU, {:.2}x parallel)\n",
            self.plan.scenario,
            self.threads,
            self.wall_s,
            n as f64 / self.wall_s.max(1e-9),
            loops,
            loops / self.wall_s.max(1e-9),
        );
        for f in &self.files {
            let _ = writeln!(out, "  wrote {}", f.display());
        }
        out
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

// ---------------------------------------------------------------------------------------------
// Figures and files
// ---------------------------------------------------------------------------------------------

/// A number of a run, as a `study.csv` column.
#[derive(Debug, Clone, Copy)]
pub struct Figure {
    /// The column name (report.json's key).
    pub name: &'static str,
    /// How a person reads it, with its unit.
    pub caption: &'static str,
    /// The value (`None`: report.json's null).
    pub get: fn(&RunResult) -> Option<f64>,
}

fn est(r: &RunResult, f: fn(&monitor::report::EstimatesReport) -> Option<f64>) -> Option<f64> {
    r.report.estimates.as_ref().and_then(f)
}

/// Every figure of `report.json`'s tracking and estimates sections, the applied input, and what
/// the delay did, in `study.csv` order.
pub const FIGURES: [Figure; 19] = [
    Figure { name: "max_abs_e", caption: "max |e| (rad)", get: |r| r.report.tracking.max_abs_e },
    Figure { name: "rms_e", caption: "RMS e (rad)", get: |r| r.report.tracking.rms_e },
    Figure {
        name: "max_abs_e_late",
        caption: "max |e|, late half (rad)",
        get: |r| r.report.tracking.max_abs_e_late,
    },
    Figure { name: "rms_e_late", caption: "RMS e, late half (rad)", get: |r| r.report.tracking.rms_e_late },
    Figure {
        name: "late_from_s",
        caption: "late half from (s)",
        get: |r| Some(r.report.tracking.late_from_s),
    },
    Figure {
        name: "settle_band",
        caption: "settle band (rad)",
        get: |r| Some(r.report.tracking.settle_band),
    },
    Figure { name: "settle_time_s", caption: "settle time (s)", get: |r| r.report.tracking.settle_time_s },
    Figure { name: "j_hat", caption: "Ĵ final", get: |r| est(r, |e| Some(e.j_hat)) },
    Figure { name: "b_hat", caption: "B̂ final", get: |r| est(r, |e| Some(e.b_hat)) },
    Figure { name: "d_plus_hat", caption: "d̂₊ final (V)", get: |r| est(r, |e| Some(e.d_plus_hat)) },
    Figure { name: "d_minus_hat", caption: "d̂₋ final (V)", get: |r| est(r, |e| Some(e.d_minus_hat)) },
    Figure { name: "truth_j", caption: "true J", get: |r| est(r, |e| e.truth.map(|t| t.j)) },
    Figure { name: "truth_b", caption: "true B", get: |r| est(r, |e| e.truth.map(|t| t.b)) },
    Figure { name: "truth_d_plus", caption: "true d₊ (V)", get: |r| est(r, |e| e.truth.map(|t| t.d_plus)) },
    Figure {
        name: "truth_d_minus", caption: "true d₋ (V)", get: |r| est(r, |e| e.truth.map(|t| t.d_minus))
    },
    Figure { name: "max_abs_u", caption: "max |u| (V)", get: |r| r.report.input.max_abs_u },
    Figure { name: "rms_u", caption: "RMS u (V)", get: |r| r.report.input.rms_u },
    Figure { name: "delay_mean_us", caption: "mean delay (µs)", get: |r| Some(r.delay.mean_ns * 1e-3) },
    Figure { name: "delay_max_us", caption: "max delay (µs)", get: |r| Some(r.delay.max_ns as f64 * 1e-3) },
];

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

/// `study.csv`: a header, then one row per run — the varied values, the status, the steps, every
/// figure of [`FIGURES`] (shortest exact form; empty for null) and the delay counters.
pub fn csv(outcome: &StudyOutcome) -> String {
    let plan = &outcome.plan;
    let mut out = String::from("run");
    for c in &plan.columns {
        out.push(',');
        out += &csv_cell(c);
    }
    out += ",status,reason,steps";
    for f in &FIGURES {
        out.push(',');
        out += f.name;
    }
    out += ",deadline_misses,watchdog_trips,superseded_commands\n";
    for r in &outcome.results {
        let _ = write!(out, "{}", r.job);
        for v in &plan.jobs[r.job].values {
            out.push(',');
            out += &csv_cell(&label(v));
        }
        let _ = write!(out, ",{},{},{}", r.status.word(), csv_cell(r.status.reason()), r.report.steps);
        for f in &FIGURES {
            out.push(',');
            if let Some(v) = (f.get)(r) {
                let _ = write!(out, "{v:?}");
            }
        }
        let d = &r.delay;
        let _ = writeln!(out, ",{},{},{}", d.deadline_misses, d.watchdog_trips, d.superseded);
    }
    out
}

fn sci(v: Option<f64>) -> String {
    match v {
        None => "—".into(),
        Some(x) if x.is_finite() => format!("{x:.3e}"),
        Some(x) => format!("{x}"),
    }
}

fn settle(v: Option<f64>) -> String {
    v.map_or_else(|| "never".into(), |t| if t.is_finite() { format!("{t:.4}") } else { format!("{t}") })
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|")
}

/// `study.md`: what ran, then a table a person reads (and, for an ablation, the side-by-side
/// comparison first).
pub fn markdown(outcome: &StudyOutcome) -> String {
    let plan = &outcome.plan;
    let n = outcome.results.len();
    let diverged = outcome.results.iter().filter(|r| !r.status.is_ok()).count();
    let mut md = format!("# servo-loop study: {}\n\n", plan.scenario);
    let _ = writeln!(
        md,
        "{n} offline runs ({diverged} diverged) on {} threads in {:.2} s wall. Every figure is over every \
         step of the run; \"late\" is its second half; settle time is the first time after which \
         |e| < the settle band holds to the end. `study.csv` holds every figure of every run.\n",
        outcome.threads, outcome.wall_s
    );
    if plan.ablation {
        ablation_table(&mut md, outcome);
    }
    let any_delay = outcome.results.iter().any(|r| r.delay.applied > 0);
    md += "## All runs\n\n| run |";
    for c in &plan.columns {
        let _ = write!(md, " {} |", md_escape(c));
    }
    md += " status | max \\|e\\| (rad) | RMS e (rad) | late max \\|e\\| (rad) | late RMS e (rad) \
           | settle (s) | max \\|u\\| (V) | Ĵ | B̂ | d̂₊ (V) | d̂₋ (V) |";
    if any_delay {
        md += " mean delay (µs) | deadline misses |";
    }
    md += "\n|---:|";
    md += &"---|".repeat(plan.columns.len());
    md += "---|";
    md += &"---:|".repeat(if any_delay { 12 } else { 10 });
    md += "\n";
    for r in &outcome.results {
        let t = &r.report.tracking;
        let _ = write!(md, "| {} |", r.job);
        for v in &plan.jobs[r.job].values {
            let _ = write!(md, " {} |", md_escape(&label(v)));
        }
        let status = match r.status {
            Status::Ok => "ok".to_owned(),
            Status::Diverged(why) => format!("**diverged**: {}", md_escape(why)),
        };
        if !r.status.is_ok() {
            // Past a blow-up the other figures mean nothing (a NaN drops out of a maximum).
            let _ = write!(md, " {status} | {} |{}", sci(t.max_abs_e), " — |".repeat(9));
            if any_delay {
                let _ = write!(md, " {:.1} | {} |", r.delay.mean_ns * 1e-3, r.delay.deadline_misses);
            }
            md += "\n";
            continue;
        }
        let e = |f: fn(&monitor::report::EstimatesReport) -> f64| sci(r.report.estimates.as_ref().map(f));
        let _ = write!(
            md,
            " {status} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            sci(t.max_abs_e),
            sci(t.rms_e),
            sci(t.max_abs_e_late),
            sci(t.rms_e_late),
            settle(t.settle_time_s),
            sci(r.report.input.max_abs_u),
            e(|e| e.j_hat),
            e(|e| e.b_hat),
            e(|e| e.d_plus_hat),
            e(|e| e.d_minus_hat),
        );
        if any_delay {
            let _ = write!(md, " {:.1} | {} |", r.delay.mean_ns * 1e-3, r.delay.deadline_misses);
        }
        md += "\n";
    }
    md
}

fn ablation_table(md: &mut String, outcome: &StudyOutcome) {
    let plan = &outcome.plan;
    let extra = plan.columns.len() > 2;
    let disturbance = plan.jobs.get(1).and_then(|j| number(&j.values[1])).unwrap_or(0.0);
    let _ = writeln!(
        md,
        "## Ablation: which term carries the result\n\nEach variant of the paper's controller without \
         and with the disturbance (T_d = {disturbance:+} V in eq. 8 from t = {} s), side by side. \
         \"× full\" is the late max |e| over the full controller's in the same column.{}\n",
        plan.jobs.first().map_or(2.0, |j| j.scenario.disturbance().step_at_s),
        if extra { " This table shows the first point of the --vary grid; all runs are below." } else { "" },
    );
    md.push_str(
        "| variant | what it changes | late max \\|e\\| (rad), T_d = 0 | × full | settle (s), T_d = 0 \
         | late max \\|e\\| (rad), with T_d | × full | settle (s), with T_d |\n\
         |---|---|---:|---:|---:|---:|---:|---:|\n",
    );
    // The first grid point of each (variant, disturbance) pair.
    let per = plan.jobs.len() / (2 * ABLATIONS.len()).max(1);
    let at = |variant: usize, with: usize| outcome.results.get((variant * 2 + with) * per);
    let late = |r: Option<&RunResult>| r.and_then(|r| r.report.tracking.max_abs_e_late);
    for (i, (name, what)) in ABLATIONS.iter().enumerate() {
        let _ = write!(md, "| {name} | {} |", md_escape(what));
        for with in 0..2 {
            let r = at(i, with);
            let cell = match r {
                Some(r) if !r.status.is_ok() => "**diverged**".to_owned(),
                _ => sci(late(r)),
            };
            let ratio = match (late(r), late(at(0, with))) {
                (Some(a), Some(b)) if b > 0.0 && a.is_finite() && a / b < 10.0 => format!("{:.2}", a / b),
                (Some(a), Some(b)) if b > 0.0 && a.is_finite() => format!("{:.0}", a / b),
                _ => "—".into(),
            };
            let _ = write!(
                md,
                " {cell} | {ratio} | {} |",
                settle(r.and_then(|r| r.report.tracking.settle_time_s))
            );
        }
        md.push('\n');
    }
    md.push('\n');
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> StudyWriteError + '_ {
    move |source| StudyWriteError::Io { path: path.to_owned(), source }
}

const PALETTE: [Color; 7] =
    [Color::Blue, Color::Red, Color::Green, Color::Orange, Color::Purple, Color::Black, Color::Gray];

/// The grid plot: the chosen figure against the chosen axis, one line per combination of the
/// other axes; diverged runs are left out. `None` when nothing is drawable.
fn grid_plot(dir: &Path, outcome: &StudyOutcome, p: PlotPlan) -> Result<Option<PathBuf>, StudyWriteError> {
    let plan = &outcome.plan;
    let figure = &FIGURES[p.figure];
    let x_name = &plan.columns[p.x];
    let mut groups: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let mut left_out = 0usize;
    for r in &outcome.results {
        let values = &plan.jobs[r.job].values;
        let (Some(x), Some(y)) = (number(&values[p.x]), (figure.get)(r)) else { continue };
        if !r.status.is_ok() || !y.is_finite() {
            left_out += 1;
            continue;
        }
        let key: Vec<String> = plan
            .columns
            .iter()
            .zip(values)
            .enumerate()
            .filter(|&(i, _)| i != p.x)
            .map(|(_, (c, v))| format!("{c}={}", label(v)))
            .collect();
        let key = if key.is_empty() { figure.name.to_owned() } else { key.join(", ") };
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, pts)) => pts.push((x, y)),
            None => groups.push((key, vec![(x, y)])),
        }
    }
    if groups.is_empty() {
        return Ok(None);
    }
    for (_, pts) in &mut groups {
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let all = || groups.iter().flat_map(|(_, pts)| pts.iter());
    let positive_y = all().all(|&(_, y)| y > 0.0);
    let (x_lo, x_hi) =
        all().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(x, _)| (lo.min(x), hi.max(x)));
    let y_scale = if positive_y { Scale::Log10 } else { Scale::Linear };
    let x_scale = if x_lo > 0.0 && x_hi / x_lo >= 100.0 { Scale::Log10 } else { Scale::Linear };
    let series: Vec<Series<'_>> = groups
        .iter()
        .enumerate()
        .map(|(i, (label, pts))| Series { label, points: pts, color: PALETTE[i % PALETTE.len()] })
        .collect();
    let title = format!(
        "{}: {} against {x_name}{}",
        plan.scenario,
        figure.caption,
        if left_out > 0 { format!(" ({left_out} diverged runs left out)") } else { String::new() }
    );
    let chart = Chart {
        title: &title,
        x_label: x_name,
        y_label: figure.caption,
        series: &series,
        x_scale,
        y_scale,
        y_range: None,
    };
    let file: String = format!("{}_vs_{x_name}.png", figure.name)
        .chars()
        .map(|c| if c.is_alphanumeric() || "_-.".contains(c) { c } else { '_' })
        .collect();
    let path = dir.join(file);
    write_png(&path, 1000, 560, &[chart])?;
    Ok(Some(path))
}

/// A labelled line of points.
type Line = (String, Vec<(f64, f64)>);

/// `ablation.png`: |e| against time for every variant, without and with the disturbance.
fn ablation_plot(dir: &Path, outcome: &StudyOutcome) -> Result<Option<PathBuf>, StudyWriteError> {
    let plan = &outcome.plan;
    let mut lines: [Vec<Line>; 2] = [Vec::new(), Vec::new()];
    for r in &outcome.results {
        let with = usize::from(number(&plan.jobs[r.job].values[1]).is_some_and(|d| d != 0.0));
        let pts: Vec<(f64, f64)> = r.rows.iter().map(|row| (row.t_s, row.e_rad.abs())).collect();
        lines[with].push((label(&plan.jobs[r.job].values[0]), pts));
    }
    let drawable = |ls: &[Line]| ls.iter().any(|(_, pts)| pts.iter().any(|&(_, y)| y.is_finite() && y > 0.0));
    if !drawable(&lines[0]) || !drawable(&lines[1]) {
        return Ok(None);
    }
    let series: Vec<Vec<Series<'_>>> = lines
        .iter()
        .map(|ls| {
            ls.iter()
                .enumerate()
                .map(|(i, (label, pts))| Series { label, points: pts, color: PALETTE[i % PALETTE.len()] })
                .collect()
        })
        .collect();
    let d = plan.jobs.get(1).and_then(|j| number(&j.values[1])).unwrap_or(0.0);
    let titles = [
        format!("{}: |e| of each ablation, no disturbance", plan.scenario),
        format!("{}: |e| of each ablation, T_d = {d:+} V", plan.scenario),
    ];
    let charts: Vec<Chart<'_>> = (0..2)
        .map(|i| Chart {
            title: &titles[i],
            x_label: "t (s)",
            y_label: "|e| (rad)",
            series: &series[i],
            x_scale: Scale::Linear,
            y_scale: Scale::Log10,
            y_range: None,
        })
        .collect();
    let path = dir.join("ablation.png");
    write_png(&path, 1200, 480, &charts)?;
    Ok(Some(path))
}

/// Writes `study.csv`, `study.md` and the plots into `dir` (created if needed); returns the
/// paths written.
pub fn write(dir: &Path, outcome: &StudyOutcome) -> Result<Vec<PathBuf>, StudyWriteError> {
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    let mut files = Vec::new();
    let csv_path = dir.join("study.csv");
    std::fs::write(&csv_path, csv(outcome)).map_err(io_error(&csv_path))?;
    files.push(csv_path);
    let md_path = dir.join("study.md");
    std::fs::write(&md_path, markdown(outcome)).map_err(io_error(&md_path))?;
    files.push(md_path);
    if let Some(p) = outcome.plan.plot {
        files.extend(grid_plot(dir, outcome, p)?);
    }
    if outcome.plan.ablation && outcome.plan.trace_every != u64::MAX {
        files.extend(ablation_plot(dir, outcome)?);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> ScenarioFile {
        ScenarioFile::builtin("paper-adaptive").unwrap()
    }

    #[test]
    fn keys_resolve_by_alias_leaf_and_dotted_path() {
        let b = base();
        assert_eq!(Axis::parse("lambda=5,10", &b).unwrap().keys, ["controller.lambda_per_s"]);
        assert_eq!(Axis::parse("sigma_k=5", &b).unwrap().keys, ["controller.sigma_k"]);
        assert_eq!(Axis::parse("controller.k_d=0.1", &b).unwrap().keys, ["controller.k_d"]);
        assert_eq!(Axis::parse("gamma=1", &b).unwrap().keys.len(), 2);
        assert_eq!(Axis::parse("u_max=0.8", &b).unwrap().values, [Value::Float(0.8)]);
        let e = Axis::parse("lambdaa=5", &b).unwrap_err().to_string();
        assert!(e.contains("lambdaa") && e.contains("did you mean lambda?"), "{e}");
        let e = Axis::parse("sigma=5", &b).unwrap_err().to_string();
        assert!(e.contains("controller.sigma_k"), "{e}");
        let e = Axis::parse("controller.lamda_per_s=5", &b).unwrap_err().to_string();
        assert!(e.contains("lambda_per_s"), "suggests the right key: {e}");
        assert!(matches!(Axis::parse("law=pid", &b), Err(StudyInputError::Value { .. })));
        assert!(matches!(Axis::parse("lambda", &b), Err(StudyInputError::Spec { .. })));
    }

    #[test]
    fn ranges_are_inclusive_and_tidy() {
        let b = base();
        let a = Axis::parse("lambda=5..50:5", &b).unwrap();
        assert_eq!(a.values.len(), 10);
        assert_eq!(a.values[9], Value::Float(50.0));
        let a = Axis::parse("phi=0.1..0.5:0.1", &b).unwrap();
        assert_eq!(a.values.iter().map(label).collect::<Vec<_>>(), ["0.1", "0.2", "0.3", "0.4", "0.5"]);
        let a = Axis::parse("watchdog_periods=1..7:3", &b).unwrap();
        assert_eq!(a.values, [Value::Integer(1), Value::Integer(4), Value::Integer(7)]);
        assert!(Axis::parse("watchdog_periods=1..2:0.5", &b).is_err());
        assert!(Axis::parse("lambda=50..5:5", &b).is_err());
        assert!(Axis::parse("lambda=5..50", &b).is_err());
    }

    #[test]
    fn an_invalid_grid_point_is_named_before_anything_runs() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        let opts = StudyOptions { vary: vec!["lambda=5,0".into(), "k=5".into()], ..Default::default() };
        let e = plan(&s, &opts).unwrap_err().to_string();
        assert!(e.contains("lambda=0") && e.contains("controller.lambda_per_s"), "{e}");
        let opts =
            StudyOptions { vary: vec!["lambda=5".into(), "lambda_per_s=6".into()], ..Default::default() };
        assert!(matches!(plan(&s, &opts), Err(StudyInputError::Duplicate { .. })));
        assert!(matches!(plan(&s, &StudyOptions::default()), Err(StudyInputError::Nothing)));
    }
}
