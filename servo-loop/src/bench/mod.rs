//! `servo-loop bench` (and `cargo bench -p servo-loop --bench ipc`): the loop's latencies beside
//! what this machine can do at best, measured in one invocation, on the same cores and at the
//! same priority as the loop:
//!
//! 1. the OS baseline — a calibration loop, the plant's own absolute-deadline clock and wait
//!    doing no work (our cyclictest), the same with a plain sleep, and `cyclictest` itself
//!    when it is installed;
//! 2. a raw iceoryx2 ping-pong of the sample sizes between two processes, busy-poll and event;
//! 3. the same ping-pong over a Unix domain socket, busy-poll and blocking: the transport
//!    baseline;
//! 4. the full loop in `realtime` (`servo-loop run`), its five latency metrics;
//!
//! then one table (p50 … max per line) and the ratios the targets are set on, each with
//! PASS/MISS — a miss is a finding, never a failing exit. `--stress` runs all of it with a CPU
//! and memory load on the other core. Results also go to `DIR/bench.json` (and the table to
//! `DIR/bench.txt`); the loop's own report folder is `DIR/loop`.
//!
//! Every measurement runs in processes of its own (`servo-loop bench-peer`, [`peer`]) that
//! apply the real-time settings the loop's processes apply. Those that busy-poll run under
//! normal scheduling, those that sleep under SCHED_FIFO: a FIFO thread that spins 100 % is
//! throttled by the kernel (DESIGN.md), which is also why the loop's plant sleeps part of every
//! period and lockstep never uses FIFO.

pub mod calibrate;
pub mod loop_run;
pub mod machine;
pub mod peer;
pub mod pingpong;
pub mod proc;
pub mod stats;
pub mod stress;

use calibrate::Cyclictest;
use common::config::Scenario;
use machine::{CpuSnap, Machine, Noise};
use monitor::latency::{Metric, METRICS};
use monitor::report::{Counters, RtItem};
use peer::{CalibrationWait, PeerResult, RtArgs, Transport};
use proc::{MeasureError, Proc};
use serde::Serialize;
use stats::{us, Dist};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Loop `wake_latency` p99 over the calibration loop's p99: at most this.
pub const TARGET_WAKE_RATIO: f64 = 1.25;
/// Loop `io_latency` p50 over the raw iceoryx2 busy round trip p50: at most this.
pub const TARGET_IO_RATIO: f64 = 1.5;
/// UDS round trip p50 over the iceoryx2 one: at least this.
pub const TARGET_TRANSPORT_RATIO: f64 = 1.5;
/// Lockstep real-time factor (cargo bench only): at least this.
pub const TARGET_LOCKSTEP_RTF: f64 = 20.0;
/// Lockstep per-step cost over the raw busy round trip mean (cargo bench only): at most this.
pub const TARGET_LOCKSTEP_STEP_RATIO: f64 = 1.5;

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// The `servo-loop` binary: it runs the peers and the loop (`plant-sim`, `controller` and
    /// `monitor` must be beside it).
    pub exe: PathBuf,
    /// The output folder.
    pub out: PathBuf,
    /// The scenario: period, cores, priority, memory locking, and what the loop runs.
    pub scenario: Scenario,
    /// A few seconds instead of about a minute.
    pub quick: bool,
    /// A CPU and memory load on the other core throughout.
    pub stress: bool,
    /// Length of each calibration loop and of the loop run (s), instead of the plan's.
    pub duration_s: Option<f64>,
    /// Lockstep runs of the whole scenario after the rest (0: none; the cargo bench runs 5).
    pub lockstep_runs: usize,
    /// The command line, as recorded in the results.
    pub command: String,
}

/// `servo-loop bench`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Output folder: bench.json, bench.txt, the loop's report folder (loop/), logs/.
    #[arg(long)]
    pub out: PathBuf,
    /// A few seconds instead of about a minute (shorter runs, fewer round trips).
    #[arg(long)]
    pub quick: bool,
    /// A CPU and memory load on the other core throughout (stress-ng if installed, else built in).
    #[arg(long)]
    pub stress: bool,
    /// The scenario: period, cores, priority, and what the loop runs.
    #[arg(long, default_value = "paper-adaptive")]
    pub scenario: String,
    /// Length of each calibration loop and of the loop run, in seconds.
    #[arg(long)]
    pub duration: Option<f64>,
}

/// Invalid `bench` arguments, or a bench that could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchMainError {
    /// The scenario did not load.
    #[error(transparent)]
    Scenario(#[from] common::config::ScenarioLoadError),
    /// `--duration` is not a positive number of seconds.
    #[error("--duration = {0} (must be finite and > 0)")]
    Duration(f64),
    /// The bench could not run.
    #[error(transparent)]
    Bench(#[from] BenchError),
}

impl BenchMainError {
    /// Whether the arguments were at fault (exit code 2) rather than the run (1).
    pub fn is_input(&self) -> bool {
        matches!(self, Self::Scenario(_) | Self::Duration(_))
    }
}

/// Runs `servo-loop bench` with `exe` as the `servo-loop` binary.
pub fn main(args: &BenchArgs, exe: PathBuf) -> Result<BenchReport, BenchMainError> {
    let scenario = Scenario::load(&args.scenario)?;
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(BenchMainError::Duration(d));
        }
    }
    let mut command = format!("servo-loop bench --out {}", args.out.display());
    if args.quick {
        command += " --quick";
    }
    if args.stress {
        command += " --stress";
    }
    if args.scenario != "paper-adaptive" {
        command += &format!(" --scenario {}", args.scenario);
    }
    if let Some(d) = args.duration {
        command += &format!(" --duration {d}");
    }
    let opts = BenchOptions {
        exe,
        out: args.out.clone(),
        scenario,
        quick: args.quick,
        stress: args.stress,
        duration_s: args.duration,
        lockstep_runs: 0,
        command,
    };
    Ok(run(&opts)?)
}

/// How long each part runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Plan {
    /// Each calibration loop (s).
    pub calibration_s: f64,
    /// The realtime loop (s).
    pub loop_s: f64,
    /// Measured round trips per ping-pong.
    pub round_trips: u64,
    /// Round trips before those.
    pub warmup: u64,
}

impl Plan {
    /// The plan of `opts`.
    pub fn of(opts: &BenchOptions) -> Self {
        let mut plan = if opts.quick {
            Self { calibration_s: 0.5, loop_s: 1.0, round_trips: 2_000, warmup: 200 }
        } else {
            Self { calibration_s: 10.0, loop_s: 10.0, round_trips: 100_000, warmup: 10_000 }
        };
        if let Some(d) = opts.duration_s {
            plan.calibration_s = d;
            plan.loop_s = d;
        }
        plan
    }
}

/// One line of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Stable key: `calibration_hybrid`, `calibration_sleep`, `cyclictest`, `iceoryx2_busy`,
    /// `iceoryx2_event`, `uds_busy`, `uds_blocking`, `loop_<metric>`.
    pub id: String,
    /// For people.
    pub label: String,
    /// What the values are: `wake latency` or `round trip` or the loop metric's meaning.
    pub measures: String,
    /// The distribution (ns), absent when the part failed or did not run.
    pub dist_ns: Option<Dist>,
    /// Anything worth knowing beside the numbers (lost round trips, overruns, scheduling).
    pub note: String,
    /// Why there are no numbers.
    pub error: Option<String>,
    /// What the real-time settings did in the processes measuring it.
    pub rt: Vec<RtItem>,
    /// Load from outside the bench meanwhile.
    pub machine_meanwhile: Option<Noise>,
}

/// One ratio with its target.
#[derive(Debug, Clone, Serialize)]
pub struct Ratio {
    /// Stable key: `wake_p99_over_calibration_p99`, `io_p50_over_iceoryx2_busy_p50`,
    /// `uds_busy_p50_over_iceoryx2_busy_p50`, `uds_blocking_p50_over_iceoryx2_event_p50`.
    pub id: String,
    /// For people.
    pub label: String,
    /// The ratio, absent when a side is missing.
    pub value: Option<f64>,
    /// The target's bound.
    pub limit: f64,
    /// `<=` or `>=`.
    pub op: String,
    /// Whether the target is met.
    pub pass: Option<bool>,
}

impl Ratio {
    fn new(id: &str, label: &str, value: Option<f64>, op: &str, limit: f64) -> Self {
        let pass = value.map(|v| if op == "<=" { v <= limit } else { v >= limit });
        Self { id: id.into(), label: label.into(), value, limit, op: op.into(), pass }
    }

    /// `PASS`, `MISS` or `n/a`.
    pub fn verdict(&self) -> &'static str {
        match self.pass {
            Some(true) => "PASS",
            Some(false) => "MISS",
            None => "n/a",
        }
    }
}

/// What the realtime loop run reported beside its latencies.
#[derive(Debug, Clone, Serialize)]
pub struct LoopSummary {
    /// Steps recorded.
    pub steps: u64,
    /// Its counters (deadline misses, overruns, lost samples, …).
    pub counters: Counters,
    /// CPU per loop process over the middle of the run.
    pub cpu: Vec<loop_run::CpuUse>,
    /// The CPU window (s).
    pub cpu_window_s: f64,
    /// Its report folder.
    pub out: String,
}

/// One lockstep run (cargo bench).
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

/// The lockstep runs (cargo bench), medians and targets.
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

/// Everything one bench measured (`bench.json`).
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// When.
    pub date_utc: String,
    /// The command line.
    pub command: String,
    /// Where.
    pub machine: Machine,
    /// The scenario.
    pub scenario: String,
    /// Its settings: period, cores, priority, memory locking.
    pub settings: Settings,
    /// How long each part ran.
    pub plan: Plan,
    /// `--quick`.
    pub quick: bool,
    /// The `--stress` load, if any.
    pub stress: Option<stress::StressInfo>,
    /// The table.
    pub rows: Vec<Row>,
    /// The ratios and targets.
    pub ratios: Vec<Ratio>,
    /// The realtime loop run.
    pub loop_run: Option<LoopSummary>,
    /// Lockstep runs (cargo bench).
    pub lockstep: Option<LockstepSummary>,
    /// Parts that failed (cyclictest not being installed is not a failure).
    pub failures: usize,
    /// The output folder (the peers' logs are in `logs/` there).
    pub out: String,
}

/// The settings every part shares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Settings {
    /// The period (ns).
    pub period_ns: u64,
    /// The plant's core (calibration, the ping side).
    pub plant_core: Option<usize>,
    /// The controller's core (the echo side).
    pub controller_core: Option<usize>,
    /// SCHED_FIFO priority where the part sleeps (0 = off).
    pub fifo_priority: i32,
    /// mlockall.
    pub lock_memory: bool,
}

/// Why a bench could not run at all (a part that fails is a row with an error instead).
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// The output folder could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The `--stress` load could not be started.
    #[error("--stress: {0}")]
    Stress(MeasureError),
}

fn row(id: &str, label: &str, measures: &str) -> Row {
    Row {
        id: id.into(),
        label: label.into(),
        measures: measures.into(),
        dist_ns: None,
        note: String::new(),
        error: None,
        rt: Vec::new(),
        machine_meanwhile: None,
    }
}

/// Runs the bench; prints progress on stderr; writes `bench.json` and `bench.txt`.
pub fn run(opts: &BenchOptions) -> Result<BenchReport, BenchError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| BenchError::Io { path, source }
    };
    let logs = opts.out.join("logs");
    std::fs::create_dir_all(&logs).map_err(io(&logs))?;
    let scenario_file = opts.out.join("scenario.toml");
    std::fs::write(&scenario_file, opts.scenario.file().to_toml()).map_err(io(&scenario_file))?;
    let plan = Plan::of(opts);
    let rt = opts.scenario.rt();
    let settings = Settings {
        period_ns: opts.scenario.period_ns(),
        plant_core: rt.plant_core,
        controller_core: rt.controller_core,
        fifo_priority: rt.fifo_priority,
        lock_memory: rt.lock_memory,
    };
    let tag = {
        let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
        format!("{}-{nanos}", std::process::id())
    };
    let prefix = |what: &str| format!("servo-bench/{tag}/{what}");
    let plant = |sleeps: bool| RtArgs {
        core: settings.plant_core,
        priority: if sleeps { settings.fifo_priority } else { 0 },
        lock_memory: settings.lock_memory,
    };
    let controller = |sleeps: bool| RtArgs { core: settings.controller_core, ..plant(sleeps) };

    let stress = if opts.stress {
        let allowed = crate::check_rt::allowed_cores();
        let (core, note) = stress::pick_core(&allowed, settings.plant_core, settings.controller_core);
        eprintln!("bench: starting the load on {note}");
        Some(stress::start(&opts.exe, &logs, core, note).map_err(BenchError::Stress)?)
    } else {
        None
    };

    let mut rows = Vec::new();
    // 1. The OS baseline.
    for (wait, id, label, note) in [
        (
            CalibrationWait::Hybrid,
            "calibration_hybrid",
            "calibration: plant's clock + wait",
            "sleep to period/5 before, then spin",
        ),
        (
            CalibrationWait::Sleep,
            "calibration_sleep",
            "calibration: clock_nanosleep only",
            "cyclictest's method",
        ),
    ] {
        eprintln!("bench: {label}, {} s", plan.calibration_s);
        let mut r = row(id, label, "wake-up − absolute deadline");
        r.note = note.into();
        let before = CpuSnap::take();
        match calibrate::calibration(
            &opts.exe,
            &logs,
            &plant(true),
            settings.period_ns,
            plan.calibration_s,
            wait,
        ) {
            Ok(res) => fill(&mut r, res, |res| {
                if res.overrun_periods > 0 {
                    format!("; {} periods overrun", res.overrun_periods)
                } else {
                    String::new()
                }
            }),
            Err(e) => r.error = Some(e.to_string()),
        }
        r.machine_meanwhile = Some(Noise::between(&before, &CpuSnap::take()));
        rows.push(r);
    }
    let mut r = row("cyclictest", "cyclictest", "wake-up − absolute deadline");
    let before = CpuSnap::take();
    eprintln!("bench: cyclictest, {} s (if installed)", plan.calibration_s);
    match calibrate::cyclictest(&plant(true), settings.period_ns, plan.calibration_s) {
        Ok(Some(Cyclictest { dist, overflows, command })) => {
            r.dist_ns = dist;
            r.note = format!(
                "{command}{}",
                if overflows > 0 { format!("; {overflows} overflows") } else { String::new() }
            );
            r.machine_meanwhile = Some(Noise::between(&before, &CpuSnap::take()));
        }
        Ok(None) => r.note = "not installed (Debian/Ubuntu: apt install rt-tests)".into(),
        Err(e) => r.error = Some(e.to_string()),
    }
    rows.push(r);

    // 2./3. The ping-pongs.
    for transport in Transport::ALL {
        let (id, label) = match transport {
            Transport::IoxBusy => ("iceoryx2_busy", "iceoryx2 ping-pong, busy-poll"),
            Transport::IoxEvent => ("iceoryx2_event", "iceoryx2 ping-pong, event"),
            Transport::UdsBusy => ("uds_busy", "UDS ping-pong, busy-poll"),
            Transport::UdsBlocking => ("uds_blocking", "UDS ping-pong, blocking"),
        };
        eprintln!("bench: {label}, {} round trips", plan.round_trips);
        let endpoint = match transport {
            Transport::IoxBusy | Transport::IoxEvent => prefix(id),
            Transport::UdsBusy | Transport::UdsBlocking => {
                std::env::temp_dir().join(format!("servo-bench-{tag}-{id}.sock")).display().to_string()
            }
        };
        let mut r = row(id, label, "round trip, 96 B out, 136 B back");
        let before = CpuSnap::take();
        let sleeps = transport.sleeps();
        match ping_pong(opts, &logs, transport, &endpoint, &plant(sleeps), &controller(sleeps), &plan) {
            Ok((res, echo_rt)) => {
                fill(&mut r, res, |res| {
                    let mut n = String::new();
                    if res.lost > 0 {
                        n += &format!("; {} lost", res.lost);
                    }
                    n
                });
                r.rt.extend(echo_rt);
                let sched = if sleeps && settings.fifo_priority > 0 {
                    format!("SCHED_FIFO {} (both sides sleep)", settings.fifo_priority)
                } else {
                    "normal scheduling (both sides spin)".to_owned()
                };
                r.note = format!("{sched}{}", r.note);
            }
            Err(e) => r.error = Some(e.to_string()),
        }
        r.machine_meanwhile = Some(Noise::between(&before, &CpuSnap::take()));
        rows.push(r);
    }

    // 4. The loop.
    eprintln!("bench: the loop, servo-loop run --mode realtime --duration {}", plan.loop_s);
    let before = CpuSnap::take();
    let run = loop_run::run(
        &opts.exe,
        &scenario_file,
        "realtime",
        Some(plan.loop_s),
        &opts.out.join("loop"),
        &prefix("loop"),
    );
    let noise = Noise::between(&before, &CpuSnap::take());
    let loop_summary = match &run {
        Ok(run) => {
            for m in METRICS {
                let mut r = row(
                    &format!("loop_{}", m.name()),
                    &format!("loop {}", m.name()),
                    monitor::table::meaning(m),
                );
                r.dist_ns = run.report.latency_ns.get(m.name()).map(Dist::of_summary);
                if r.dist_ns.is_none() {
                    r.error = Some("not in the loop's report".into());
                }
                r.rt.clone_from(&run.report.rt);
                r.machine_meanwhile = Some(noise);
                if m == Metric::IoLatency {
                    r.note = format!("deadline misses {}", run.report.counters.deadline_misses);
                }
                if m == Metric::WakeLatency {
                    let c = &run.report.counters;
                    r.note = format!(
                        "overruns {}, lost periods {} ({} of them in the first {} periods)",
                        c.overruns,
                        c.lost_samples,
                        c.startup_lost_periods,
                        monitor::recorder::STARTUP_PERIODS
                    );
                }
                rows.push(r);
            }
            Some(LoopSummary {
                steps: run.report.steps,
                counters: run.report.counters,
                cpu: run.cpu.clone(),
                cpu_window_s: run.cpu_window_s,
                out: run.out.display().to_string(),
            })
        }
        Err(e) => {
            for m in METRICS {
                let mut r = row(
                    &format!("loop_{}", m.name()),
                    &format!("loop {}", m.name()),
                    monitor::table::meaning(m),
                );
                r.error = Some(e.to_string());
                rows.push(r);
            }
            None
        }
    };

    let lockstep = (opts.lockstep_runs > 0).then(|| lockstep_runs(opts, &scenario_file, &prefix, &rows));
    let stress_info = stress.as_ref().map(|s| s.info.clone());
    drop(stress);

    let ratios = ratios(&rows);
    let failures =
        rows.iter().filter(|r| r.error.is_some()).count() + lockstep.as_ref().map_or(0, |l| l.failures.len());
    let report = BenchReport {
        date_utc: machine::utc_now(),
        command: opts.command.clone(),
        machine: Machine::this(),
        scenario: opts.scenario.name().to_owned(),
        settings,
        plan,
        quick: opts.quick,
        stress: stress_info,
        rows,
        ratios,
        loop_run: loop_summary,
        lockstep,
        failures,
        out: opts.out.display().to_string(),
    };
    let json = opts.out.join("bench.json");
    let text = serde_json::to_string_pretty(&report)
        .map_err(|e| BenchError::Io { path: json.clone(), source: e.into() })?;
    std::fs::write(&json, text + "\n").map_err(io(&json))?;
    let txt = opts.out.join("bench.txt");
    std::fs::write(&txt, table(&report)).map_err(io(&txt))?;
    Ok(report)
}

/// Puts a peer's result into its row.
fn fill(r: &mut Row, res: PeerResult, note: impl Fn(&PeerResult) -> String) {
    r.note += &note(&res);
    r.dist_ns = res.dist;
    if r.dist_ns.is_none() {
        r.error = Some("no sample".into());
    }
    r.rt = res.rt;
}

/// One ping-pong: the echo on the controller's core, then the ping on the plant's.
fn ping_pong(
    opts: &BenchOptions,
    logs: &Path,
    transport: Transport,
    endpoint: &str,
    ping_rt: &RtArgs,
    echo_rt: &RtArgs,
    plan: &Plan,
) -> Result<(PeerResult, Vec<RtItem>), MeasureError> {
    let flag = transport.flag();
    let mut echo_args: Vec<String> = vec!["bench-peer".into(), "echo".into()];
    echo_args.extend(echo_rt.to_args());
    echo_args.extend(["--transport".into(), flag.into(), "--endpoint".into(), endpoint.into()]);
    let mut echo =
        Proc::spawn(&format!("the {flag} echo"), &opts.exe, &echo_args, logs, &format!("echo-{flag}"))?;
    let echo_ready = echo.expect("ready", Duration::from_secs(30))?;
    let echo_items: Vec<RtItem> = serde_json::from_str(&echo_ready).unwrap_or_default();
    let mut ping_args: Vec<String> = vec!["bench-peer".into(), "ping".into()];
    ping_args.extend(ping_rt.to_args());
    ping_args.extend([
        "--transport".into(),
        flag.into(),
        "--endpoint".into(),
        endpoint.into(),
        "--round-trips".into(),
        plan.round_trips.to_string(),
        "--warmup".into(),
        plan.warmup.to_string(),
    ]);
    let what = format!("the {flag} ping");
    let mut ping = Proc::spawn(&what, &opts.exe, &ping_args, logs, &format!("ping-{flag}"))?;
    ping.expect("ready", Duration::from_secs(30))?;
    // At worst every round trip times out at 100 ms until 1000 are lost: ~100 s.
    let limit = Duration::from_secs(150) + Duration::from_micros(plan.round_trips + plan.warmup) * 200;
    let line = ping.expect("result", limit)?;
    ping.finish(Duration::from_secs(10))?;
    echo.finish(Duration::from_secs(10))?;
    let result = serde_json::from_str(&line).map_err(|e| MeasureError::Protocol {
        what,
        line,
        reason: e.to_string(),
    })?;
    Ok((result, echo_items))
}

fn dist_of<'a>(rows: &'a [Row], id: &str) -> Option<&'a Dist> {
    rows.iter().find(|r| r.id == id).and_then(|r| r.dist_ns.as_ref())
}

fn quotient(a: Option<u64>, b: Option<u64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b > 0 => Some(a as f64 / b as f64),
        _ => None,
    }
}

/// The ratios the targets are set on.
pub fn ratios(rows: &[Row]) -> Vec<Ratio> {
    let p50 = |id| dist_of(rows, id).map(|d| d.p50);
    let p99 = |id| dist_of(rows, id).map(|d| d.p99);
    vec![
        Ratio::new(
            "wake_p99_over_calibration_p99",
            "loop wake_latency p99 / calibration (plant's wait) p99",
            quotient(p99("loop_wake_latency"), p99("calibration_hybrid")),
            "<=",
            TARGET_WAKE_RATIO,
        ),
        Ratio::new(
            "io_p50_over_iceoryx2_busy_p50",
            "loop io_latency p50 / iceoryx2 busy round trip p50",
            quotient(p50("loop_io_latency"), p50("iceoryx2_busy")),
            "<=",
            TARGET_IO_RATIO,
        ),
        Ratio::new(
            "uds_busy_p50_over_iceoryx2_busy_p50",
            "UDS busy round trip p50 / iceoryx2 busy p50",
            quotient(p50("uds_busy"), p50("iceoryx2_busy")),
            ">=",
            TARGET_TRANSPORT_RATIO,
        ),
        Ratio::new(
            "uds_blocking_p50_over_iceoryx2_event_p50",
            "UDS blocking round trip p50 / iceoryx2 event p50",
            quotient(p50("uds_blocking"), p50("iceoryx2_event")),
            ">=",
            TARGET_TRANSPORT_RATIO,
        ),
    ]
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

/// The cargo bench's lockstep runs of the whole scenario: real-time factor and per-step cost.
fn lockstep_runs(
    opts: &BenchOptions,
    scenario_file: &Path,
    prefix: &dyn Fn(&str) -> String,
    rows: &[Row],
) -> LockstepSummary {
    let mut runs = Vec::new();
    let mut failures = Vec::new();
    for i in 1..=opts.lockstep_runs {
        eprintln!("bench: lockstep run {i} of {}", opts.lockstep_runs);
        let out = opts.out.join(format!("lockstep-{i}"));
        match loop_run::run(
            &opts.exe,
            scenario_file,
            "lockstep",
            None,
            &out,
            &prefix(&format!("lockstep-{i}")),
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
        targets: vec![
            Ratio::new(
                "lockstep_real_time_factor",
                "lockstep real-time factor (median)",
                rtf,
                ">=",
                TARGET_LOCKSTEP_RTF,
            ),
            Ratio::new(
                "lockstep_per_step_over_iceoryx2_busy_mean",
                "lockstep per-step cost / iceoryx2 busy round trip mean",
                step_ratio,
                "<=",
                TARGET_LOCKSTEP_STEP_RATIO,
            ),
        ],
    }
}

/// The table a person reads (also `bench.txt`).
pub fn table(r: &BenchReport) -> String {
    let mut out = String::new();
    let m = &r.machine;
    let _ = writeln!(
        out,
        "servo-loop bench, {}: {}, {} cores{}, Linux {}",
        r.date_utc,
        m.cpu,
        m.nproc,
        if m.virtual_machine { " (virtual machine)" } else { "" },
        m.kernel
    );
    let s = &r.settings;
    let core = |c: Option<usize>| c.map_or_else(|| "unpinned".to_owned(), |c| format!("core {c}"));
    let _ = writeln!(
        out,
        "scenario {}: period {} µs; plant side {}, controller side {}; SCHED_FIFO {} where a part sleeps; mlockall {}",
        r.scenario,
        s.period_ns as f64 * 1e-3,
        core(s.plant_core),
        core(s.controller_core),
        s.fifo_priority,
        if s.lock_memory { "on" } else { "off" }
    );
    let load =
        r.stress.as_ref().map_or_else(|| "none".to_owned(), |st| format!("{} on {}", st.tool, st.note));
    let _ = writeln!(
        out,
        "command: {}; calibration {} s each, {} round trips per ping-pong, loop {} s; load: {load}\n",
        r.command, r.plan.calibration_s, r.plan.round_trips, r.plan.loop_s
    );
    let _ = writeln!(
        out,
        "{:<37} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}  {:>5} {:>6}  notes",
        "(µs)", "n", "p50", "p90", "p99", "p99.9", "p99.99", "max", "steal", "others"
    );
    for row in &r.rows {
        let (steal, others) = row.machine_meanwhile.map_or_else(
            || (String::new(), String::new()),
            |n| (format!("{:.1}%", n.steal_pct), format!("{:.0}%", n.other_processes_pct)),
        );
        match (&row.dist_ns, &row.error) {
            (Some(d), _) => {
                let c = d.columns();
                let _ = writeln!(
                    out,
                    "{:<37} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}  {steal:>5} {others:>6}  {}",
                    row.label,
                    d.count,
                    us(c[0]),
                    us(c[1]),
                    us(c[2]),
                    us(c[3]),
                    us(c[4]),
                    us(c[5]),
                    row.note
                );
            }
            (None, Some(e)) => {
                let first = e.lines().next().unwrap_or_default();
                let _ = writeln!(out, "{:<37} FAILED: {first}", row.label);
            }
            (None, None) => {
                let _ = writeln!(out, "{:<37} {}", row.label, row.note);
            }
        }
    }
    let _ = writeln!(out, "\n{:<58} {:>7}  {:<7} ", "ratio", "value", "target");
    let ratio_line = |out: &mut String, q: &Ratio| {
        let v = q.value.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.2}"));
        let _ = writeln!(out, "{:<58} {v:>7}  {} {:<4} {}", q.label, q.op, q.limit, q.verdict());
    };
    for q in &r.ratios {
        ratio_line(&mut out, q);
    }
    if let Some(l) = &r.loop_run {
        let c = &l.counters;
        let _ = writeln!(
            out,
            "\nloop: {} steps, deadline misses {}, overruns {}, lost samples {}, watchdog trips {}, unanswered states {}",
            l.steps, c.deadline_misses, c.overruns, c.lost_samples, c.watchdog_trips, c.unanswered_states
        );
        let _ = writeln!(
            out,
            "loop start-up: {} periods lost in the first {} (a driver that maps its peers after state 0 loses 100+)",
            c.startup_lost_periods,
            monitor::recorder::STARTUP_PERIODS
        );
        if !l.cpu.is_empty() {
            let cpu: Vec<String> =
                l.cpu.iter().map(|c| format!("{} {:.0} %", c.process, c.percent_of_core)).collect();
            let _ =
                writeln!(out, "loop CPU (% of one core, over {:.1} s): {}", l.cpu_window_s, cpu.join(", "));
        }
        let _ = writeln!(out, "loop report folder: {}", l.out);
    }
    let refused: Vec<String> = r
        .rows
        .iter()
        .flat_map(|row| {
            row.rt
                .iter()
                .filter(|i| !i.applied)
                .map(move |i| format!("{} {}: {}", row.id, i.process, i.detail))
        })
        .collect();
    if !refused.is_empty() {
        let _ = writeln!(out, "real-time settings refused: {}", refused.join("; "));
    }
    if let Some(l) = &r.lockstep {
        let _ = writeln!(out, "\nlockstep, {} runs of the whole scenario:", l.runs.len());
        for (i, run) in l.runs.iter().enumerate() {
            let _ = writeln!(
                out,
                "  run {}: loop {:.3} s, real-time factor {:.1}, {:.3} µs/step, io_latency p50 {}",
                i + 1,
                run.loop_s,
                run.real_time_factor,
                run.per_step_us,
                run.io_p50_us.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.2} µs"))
            );
        }
        for f in &l.failures {
            let _ = writeln!(out, "  FAILED {f}");
        }
        for q in &l.targets {
            ratio_line(&mut out, q);
        }
    }
    let worst_steal =
        r.rows.iter().filter_map(|row| row.machine_meanwhile).map(|n| n.steal_pct).fold(0.0, f64::max);
    let _ = writeln!(
        out,
        "\nsteal: CPU time the hypervisor gave to someone else while a part ran (worst {worst_steal:.1} % of one core); \
         others: CPU other processes used meanwhile (% of one core; a --stress load counts here). A miss under \
         either is the machine's, not the loop's"
    );
    if r.failures > 0 {
        let _ = writeln!(out, "{} part(s) FAILED; see the FAILED lines and {}/logs", r.failures, r.out);
    }
    out
}
