//! `servo-loop record-cost`: what `record.mcap` costs, measured in one invocation.
//!
//! 1. **Side by side**: one realtime loop with two monitors on it at once, one recording and
//!    one not. Both see the same states and commands on the same machine at the same moment,
//!    so the difference of their CPU times (each monitor's own, every thread's, until its loop
//!    and record are done: `report.json` `monitor_cpu_s`) is the record's cost, and the noise
//!    of the machine falls on both alike. The result is a ratio and a share of one core.
//! 2. **Alternated**: loops with one monitor each, recording on, off, on, off: the loop's own
//!    figures (deadline misses, lost samples, overruns, io_latency) with and without a recording
//!    monitor beside it. The monitor is a passive subscriber, so a difference can only come
//!    from the CPU it takes from the loop's cores.

use crate::child::{describe, Child, Group};
use monitor::report::Report;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// One monitor of a run.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct MonitorFigures {
    /// Whether it wrote record.mcap.
    pub record: bool,
    /// Its CPU time until its loop and record were done (s).
    pub cpu_s: f64,
    /// The loop's wall time it saw (s).
    pub loop_s: f64,
    /// The record's size (bytes), 0 without one.
    pub record_bytes: u64,
    /// Samples its writer dropped.
    pub dropped: u64,
    /// States it recorded.
    pub steps: u64,
}

/// The loop's figures of one run, as its (first) monitor recorded them.
#[derive(Debug, Clone, Serialize)]
pub(crate) struct LoopFigures {
    /// Whether the run's monitor recorded.
    pub record: bool,
    /// Commands that reached the plant more than one period late (or never).
    pub deadline_misses: u64,
    /// States missing from the stream.
    pub lost_samples: u64,
    /// Driver periods that woke after their next deadline.
    pub overruns: u64,
    /// io_latency p99 (µs).
    pub io_p99_us: f64,
    /// io_latency max (µs).
    pub io_max_us: f64,
    /// The monitor's CPU (s).
    pub monitor_cpu_s: f64,
}

/// The whole measurement (`DIR/record-cost.json`).
#[derive(Debug, Clone, Serialize)]
pub(crate) struct RecordCost {
    /// The scenario.
    pub scenario: String,
    /// Its period (µs).
    pub period_us: f64,
    /// Length of each run (s).
    pub duration_s: f64,
    /// Part 1: the two monitors of one run, recording first.
    pub side_by_side: [MonitorFigures; 2],
    /// CPU recording / CPU not recording.
    pub cpu_ratio: f64,
    /// (CPU recording − CPU not) / loop wall time, % of one core.
    pub extra_core_percent: f64,
    /// Record bytes per second of loop.
    pub record_bytes_per_s: f64,
    /// Part 2: the alternated runs.
    pub alternated: Vec<LoopFigures>,
}

/// Why the measurement could not run.
#[derive(Debug, thiserror::Error)]
pub enum RecordCostError {
    /// A file.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A process of the loop.
    #[error("{0}")]
    Run(String),
}

/// Runs one realtime loop (plant-sim, controller, one monitor per `monitors` entry: its output
/// folder and whether it records) and returns each monitor's report.
fn run_loop(
    bin_dir: &Path,
    scenario_file: &Path,
    prefix: &str,
    duration_s: f64,
    monitors: &[(PathBuf, bool)],
    logs: &Path,
) -> Result<Vec<Report>, RecordCostError> {
    let args: Vec<String> = [
        "--scenario",
        &scenario_file.display().to_string(),
        "--mode",
        "realtime",
        "--prefix",
        prefix,
        "--duration",
        &duration_s.to_string(),
    ]
    .iter()
    .map(|s| (*s).to_owned())
    .collect();
    let log = |name: &str| {
        let path = logs.join(format!("{name}.log"));
        std::fs::File::create(&path).map_err(|source| RecordCostError::Io { path, source })
    };
    let mut children = Vec::new();
    let mut spawn = |name: &str, tag: String, extra: Vec<String>| -> Result<(), RecordCostError> {
        let file = log(&tag)?;
        let mut cmd = Command::new(bin_dir.join(name));
        cmd.args(&args).args(extra).stdin(Stdio::null()).stdout(Stdio::null());
        cmd.stderr(file);
        let child = Child::spawn(tag.clone(), &mut cmd, Group::Inherit)
            .map_err(|e| RecordCostError::Run(format!("cannot start {name}: {e}")))?;
        children.push(child);
        Ok(())
    };
    for (i, (out, record)) in monitors.iter().enumerate() {
        let record = if *record { "mcap" } else { "none" };
        let extra = vec!["--out".into(), out.display().to_string(), "--record".into(), record.into()];
        spawn("monitor", format!("monitor{i}"), extra)?;
    }
    spawn("controller", "controller".into(), Vec::new())?;
    spawn("plant-sim", "plant-sim".into(), Vec::new())?;
    let limit = Duration::from_secs_f64(60.0 + 3.0 * duration_s);
    for child in &mut children {
        match child.wait_timeout(limit) {
            Ok(Some(status)) if status.success() => {}
            Ok(Some(status)) => {
                return Err(RecordCostError::Run(format!(
                    "{} {} (see {})",
                    child.name(),
                    describe(status),
                    logs.display()
                )))
            }
            _ => return Err(RecordCostError::Run(format!("{} did not end within {limit:?}", child.name()))),
        }
    }
    monitors
        .iter()
        .map(|(out, _)| {
            Report::read_json(&out.join("report.json"))
                .map_err(|e| RecordCostError::Run(format!("{}/report.json: {e}", out.display())))
        })
        .collect()
}

fn monitor_figures(r: &Report, record: bool) -> MonitorFigures {
    let counts = r.record.unwrap_or_default();
    MonitorFigures {
        record,
        cpu_s: r.monitor_cpu_s.unwrap_or(f64::NAN),
        loop_s: r.wall.loop_s,
        record_bytes: counts.bytes,
        dropped: counts.dropped_states + counts.dropped_commands,
        steps: r.steps,
    }
}

fn loop_figures(r: &Report, record: bool) -> LoopFigures {
    let io = r.latency_ns.get("io_latency");
    let us = |v: Option<u64>| v.map_or(f64::NAN, |v| v as f64 * 1e-3);
    LoopFigures {
        record,
        deadline_misses: r.counters.deadline_misses,
        lost_samples: r.counters.lost_samples,
        overruns: r.counters.overruns,
        io_p99_us: us(io.map(|s| s.p99)),
        io_max_us: us(io.map(|s| s.max)),
        monitor_cpu_s: r.monitor_cpu_s.unwrap_or(f64::NAN),
    }
}

/// Measures; `bin_dir` holds plant-sim, controller and monitor; writes `out/record-cost.json`
/// and `out/record-cost.txt`.
pub(crate) fn measure(
    bin_dir: &Path,
    scenario: &common::config::Scenario,
    duration_s: f64,
    out: &Path,
) -> Result<RecordCost, RecordCostError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| RecordCostError::Io { path, source }
    };
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).map_err(io(&logs))?;
    let scenario_file = out.join("scenario.toml");
    std::fs::write(&scenario_file, scenario.file().to_toml()).map_err(io(&scenario_file))?;
    let tag =
        format!("servo-bench-record/{}-{}", std::process::id(), common::rt::monotonic_ns() % 1_000_000_007);
    eprintln!("bench: record cost, side by side: one loop, a recording and a plain monitor, {duration_s} s");
    let pair = [(out.join("side-by-side/record"), true), (out.join("side-by-side/none"), false)];
    let reports = run_loop(bin_dir, &scenario_file, &format!("{tag}/pair"), duration_s, &pair, &logs)?;
    let side_by_side = [monitor_figures(&reports[0], true), monitor_figures(&reports[1], false)];
    let mut alternated = Vec::new();
    for (i, record) in [true, false, true, false].into_iter().enumerate() {
        let which = if record { "recording" } else { "not recording" };
        eprintln!("bench: record cost, alternated run {} of 4: one monitor, {which}, {duration_s} s", i + 1);
        let dir = out.join(format!("alternated/{}-{}", i + 1, if record { "record" } else { "none" }));
        let reports =
            run_loop(bin_dir, &scenario_file, &format!("{tag}/alt{i}"), duration_s, &[(dir, record)], &logs)?;
        alternated.push(loop_figures(&reports[0], record));
    }
    let [on, off] = &side_by_side;
    let loop_s = on.loop_s.max(1e-9);
    let cost = RecordCost {
        scenario: scenario.name().to_owned(),
        period_us: scenario.dt_s() * 1e6,
        duration_s,
        cpu_ratio: on.cpu_s / off.cpu_s,
        extra_core_percent: (on.cpu_s - off.cpu_s) / loop_s * 100.0,
        record_bytes_per_s: on.record_bytes as f64 / loop_s,
        side_by_side: side_by_side.clone(),
        alternated,
    };
    let json = out.join("record-cost.json");
    let text = serde_json::to_string_pretty(&cost).unwrap_or_default();
    std::fs::write(&json, text).map_err(io(&json))?;
    let txt = out.join("record-cost.txt");
    std::fs::write(&txt, table(&cost)).map_err(io(&txt))?;
    Ok(cost)
}

/// The table a person reads.
pub(crate) fn table(c: &RecordCost) -> String {
    let [on, off] = &c.side_by_side;
    let mut t = String::new();
    let _ = writeln!(
        t,
        "record.mcap cost: {} realtime, {} µs period, {} s per run",
        c.scenario, c.period_us, c.duration_s
    );
    let _ = writeln!(t, "side by side (one loop, two monitors at once):");
    let _ = writeln!(
        t,
        "  monitor CPU recording {:.3} s, not recording {:.3} s over {:.2} s: ratio {:.2}, extra {:.1} % of one core",
        on.cpu_s, off.cpu_s, on.loop_s, c.cpu_ratio, c.extra_core_percent
    );
    let _ = writeln!(
        t,
        "  record {:.1} MB for {} states: {:.2} MB/s; dropped by its writer: {}",
        on.record_bytes as f64 / 1e6,
        on.steps,
        c.record_bytes_per_s / 1e6,
        on.dropped
    );
    let _ = writeln!(t, "alternated runs (one monitor each):");
    let _ = writeln!(
        t,
        "  run  record  deadline_misses  lost_samples  overruns  io_p99_us  io_max_us  monitor_cpu_s"
    );
    for (i, r) in c.alternated.iter().enumerate() {
        let _ = writeln!(
            t,
            "  {:<4} {:<7} {:>15}  {:>12}  {:>8}  {:>9.1}  {:>9.1}  {:>13.3}",
            i + 1,
            if r.record { "on" } else { "off" },
            r.deadline_misses,
            r.lost_samples,
            r.overruns,
            r.io_p99_us,
            r.io_max_us,
            r.monitor_cpu_s
        );
    }
    t
}

/// `servo-loop record-cost`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordCostArgs {
    /// Output folder: record-cost.json, record-cost.txt, the runs' folders, logs/.
    #[arg(long)]
    pub out: PathBuf,
    /// 3 s per loop instead of 10.
    #[arg(long)]
    pub quick: bool,
    /// The scenario the loops run.
    #[arg(long, default_value = "paper-adaptive")]
    pub scenario: String,
    /// Length of each loop, in seconds (default 10, 3 with --quick).
    #[arg(long)]
    pub duration: Option<f64>,
}

/// Why `servo-loop record-cost` failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordCostMainError {
    /// The scenario did not load (exit 2).
    #[error(transparent)]
    Scenario(#[from] common::config::ScenarioLoadError),
    /// `--duration` is not a positive number of seconds (exit 2).
    #[error("--duration = {0} (must be finite and > 0)")]
    Duration(f64),
    /// The measurement (exit 1).
    #[error(transparent)]
    Measure(#[from] RecordCostError),
}

impl common::exit::Fault for RecordCostMainError {
    fn is_input(&self) -> bool {
        !matches!(self, Self::Measure(_))
    }
}

/// `servo-loop record-cost`: `measure` with the binaries of `bin_dir`, then the table.
pub fn main(args: &RecordCostArgs, bin_dir: &Path) -> Result<(), RecordCostMainError> {
    let scenario = common::config::Scenario::load(&args.scenario)?;
    let duration = args.duration.unwrap_or(if args.quick { 3.0 } else { 10.0 });
    if !(duration.is_finite() && duration > 0.0) {
        return Err(RecordCostMainError::Duration(duration));
    }
    let cost = measure(bin_dir, &scenario, duration, &args.out)?;
    print!("{}", table(&cost));
    println!("wrote {0}/record-cost.json, {0}/record-cost.txt", args.out.display());
    Ok(())
}
