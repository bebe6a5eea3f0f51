//! The plan of a study: the `--vary` axes parsed against the base scenario (keys and values
//! through [`common::config::overrides`]), the ablation variants, and every grid point built
//! and validated before anything runs.

use super::{StudyInputError, StudyOptions, FIGURES, MAX_RUNS};
use crate::sim::read_delay_table;
use common::config::overrides::{label, number};
use common::config::{LawKind, Scenario, ScenarioFile, ScenarioTable};
use plant_sim::delay::DelayTable;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use toml::Value;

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
    /// [`controller::KnownInverse`]: PD with the exact deadzone inverse (the plant's true d₊, d₋).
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
    /// Index into `FIGURES`.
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

/// Builds and validates every run of the study (nothing runs yet).
///
/// Long because each kind of study (grid, ablation, seeds) and each of its input rules is
/// checked here, in the order the command line gives them, before anything runs.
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
                        let t = Arc::new(read_delay_table(path)?);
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
