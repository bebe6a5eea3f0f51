//! The lockstep runs of the whole scenario (`BenchOptions::lockstep_runs`): the real-time
//! factor and the per-step cost against the raw iceoryx2 round trip, as medians.

use super::ratios::{dist_of, Ratio, TARGET_LOCKSTEP_RTF};
use super::{loop_run, Bench, Row};
use serde::Serialize;

/// One lockstep run.
#[derive(Debug, Clone, Serialize)]
pub struct LockstepRun {
    /// Wall time of the loop (s).
    pub loop_s: f64,
    /// Sim time / wall time.
    pub real_time_factor: f64,
    /// Steps.
    pub steps: u64,
    /// `loop_s / steps` (µs).
    pub per_step_us: f64,
    /// `io_latency` p50 (µs).
    pub io_p50_us: Option<f64>,
}

/// The lockstep runs, medians, and the real-time factor's target (the per-step ratio's is in
/// the bench's ratios).
#[derive(Debug, Clone, Serialize)]
pub struct LockstepSummary {
    /// Every run that completed.
    pub runs: Vec<LockstepRun>,
    /// Runs that failed, and why.
    pub failures: Vec<String>,
    /// Medians.
    pub median_real_time_factor: Option<f64>,
    /// Median per-step cost (µs).
    pub median_per_step_us: Option<f64>,
    /// Median per-step cost over the raw iceoryx2 busy round trip mean.
    pub per_step_over_raw_mean: Option<f64>,
    /// Targets.
    pub targets: Vec<Ratio>,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

/// The lockstep runs of the whole scenario: real-time factor and per-step cost.
pub(super) fn lockstep_runs(bench: &Bench<'_>, rows: &[Row]) -> LockstepSummary {
    let opts = bench.opts;
    let mut runs = Vec::new();
    let mut failures = Vec::new();
    for i in 1..=opts.lockstep_runs {
        eprintln!("bench: lockstep run {i} of {}", opts.lockstep_runs);
        let out = opts.out.join(format!("lockstep-{i}"));
        match loop_run::run(
            &opts.exe,
            &bench.scenario_file,
            "lockstep",
            None,
            &out,
            &bench.prefix(&format!("lockstep-{i}")),
        ) {
            Ok(r) => runs.push(LockstepRun {
                loop_s: r.report.wall.loop_s,
                real_time_factor: r.report.wall.real_time_factor,
                steps: r.report.steps,
                per_step_us: r.report.wall.loop_s / r.report.steps.max(1) as f64 * 1e6,
                io_p50_us: r.report.latency_ns.get("io_latency").map(|s| s.p50 as f64 * 1e-3),
            }),
            Err(e) => failures.push(format!("run {i}: {e}")),
        }
    }
    let rtf = median(runs.iter().map(|r| r.real_time_factor).collect());
    let step = median(runs.iter().map(|r| r.per_step_us).collect());
    let raw_mean_us = dist_of(rows, "iceoryx2_busy").map(|d| d.mean * 1e-3);
    let step_ratio = match (step, raw_mean_us) {
        (Some(s), Some(m)) if m > 0.0 => Some(s / m),
        _ => None,
    };
    LockstepSummary {
        runs,
        failures,
        median_real_time_factor: rtf,
        median_per_step_us: step,
        per_step_over_raw_mean: step_ratio,
        targets: vec![Ratio::new(
            "lockstep_real_time_factor",
            "lockstep real-time factor (median)",
            rtf,
            ">=",
            TARGET_LOCKSTEP_RTF,
        )],
    }
}
