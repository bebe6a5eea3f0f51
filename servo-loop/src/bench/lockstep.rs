//! The lockstep runs of the whole scenario (`BenchOptions::lockstep_runs`): the real-time
//! factor and the per-step cost against the raw iceoryx2 round trip, as medians.
//!
//! The runs alternate without and with `record.mcap`: the per-step target is on the loop (plant,
//! controller, monitor and its statistics over every step), and what the record adds is shown
//! beside it. In lockstep nothing waits, so on a machine with no core free of the loop every
//! CPU-µs the record's writer takes is taken from the loop; in realtime the writer has the
//! idle part of each period (`servo-loop record-cost`).

use super::ratios::{dist_of, Ratio, TARGET_LOCKSTEP_RTF};
use super::stats::median;
use super::{loop_run, Bench, Row};
use monitor::record::RecordKind;
use serde::Serialize;

/// One lockstep run.
#[derive(Debug, Clone, Serialize)]
pub struct LockstepRun {
    /// Whether the monitor wrote `record.mcap`.
    pub record: bool,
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
    /// The monitor's CPU time until its loop and record were done (s).
    pub monitor_cpu_s: Option<f64>,
}

/// The lockstep runs, medians, and the real-time factor's target (the per-step ratio's is in
/// the bench's ratios).
#[derive(Debug, Clone, Serialize)]
pub struct LockstepSummary {
    /// Every run that completed, in order.
    pub runs: Vec<LockstepRun>,
    /// Runs that failed, and why.
    pub failures: Vec<String>,
    /// Median real-time factor of the runs without a record.
    pub median_real_time_factor: Option<f64>,
    /// Median per-step cost of the runs without a record (µs).
    pub median_per_step_us: Option<f64>,
    /// That over the raw iceoryx2 busy round trip mean.
    pub per_step_over_raw_mean: Option<f64>,
    /// Median per-step cost of the runs with `record.mcap` (µs).
    pub median_per_step_with_record_us: Option<f64>,
    /// That over the raw iceoryx2 busy round trip mean.
    pub per_step_with_record_over_raw_mean: Option<f64>,
    /// Targets.
    pub targets: Vec<Ratio>,
}

/// The lockstep runs of the whole scenario, each count without and with the record,
/// alternated: real-time factor and per-step cost.
pub(super) fn lockstep_runs(bench: &Bench<'_>, rows: &[Row]) -> LockstepSummary {
    let opts = bench.opts;
    let mut runs = Vec::new();
    let mut failures = Vec::new();
    let total = 2 * opts.lockstep_runs;
    for i in 1..=total {
        let record = if i % 2 == 1 { RecordKind::None } else { RecordKind::Mcap };
        eprintln!("bench: lockstep run {i} of {total} (record: {})", record.name());
        let out = opts.out.join(format!("lockstep-{i}"));
        match loop_run::run(
            &opts.exe,
            &bench.scenario_file,
            "lockstep",
            None,
            &out,
            &bench.prefix(&format!("lockstep-{i}")),
            record,
        ) {
            Ok(r) => runs.push(LockstepRun {
                record: record == RecordKind::Mcap,
                loop_s: r.report.wall.loop_s,
                real_time_factor: r.report.wall.real_time_factor,
                steps: r.report.steps,
                per_step_us: r.report.wall.loop_s / r.report.steps.max(1) as f64 * 1e6,
                io_p50_us: r.report.latency_ns.get("io_latency").map(|s| s.p50 as f64 * 1e-3),
                monitor_cpu_s: r.report.monitor_cpu_s,
            }),
            Err(e) => failures.push(format!("run {i}: {e}")),
        }
    }
    let of = |record: bool, f: fn(&LockstepRun) -> f64| {
        median(runs.iter().filter(|r| r.record == record).map(f).collect())
    };
    let rtf = of(false, |r| r.real_time_factor);
    let step = of(false, |r| r.per_step_us);
    let step_recorded = of(true, |r| r.per_step_us);
    let raw_mean_us = dist_of(rows, "iceoryx2_busy").map(|d| d.mean * 1e-3);
    let over_raw = |s: Option<f64>| match (s, raw_mean_us) {
        (Some(s), Some(m)) if m > 0.0 => Some(s / m),
        _ => None,
    };
    LockstepSummary {
        failures,
        median_real_time_factor: rtf,
        median_per_step_us: step,
        per_step_over_raw_mean: over_raw(step),
        median_per_step_with_record_us: step_recorded,
        per_step_with_record_over_raw_mean: over_raw(step_recorded),
        targets: vec![Ratio::new(
            "lockstep_real_time_factor",
            "lockstep real-time factor (median, no record)",
            rtf,
            ">=",
            TARGET_LOCKSTEP_RTF,
        )],
        runs,
    }
}
