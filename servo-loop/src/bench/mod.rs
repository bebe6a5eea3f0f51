//! `servo-loop bench` (and `cargo bench -p servo-loop --bench ipc`): the loop's latencies beside
//! what this machine can do at best, measured in one invocation, on the same cores and at the
//! same priority as the loop:
//!
//! 1. the OS baseline — a calibration loop, the plant's own absolute-deadline clock and wait
//!    doing no work (our cyclictest), the same with a plain sleep, and `cyclictest` and
//!    `jitterdebugger` themselves when they are installed;
//! 2. a raw iceoryx2 ping-pong of the sample sizes between two processes, busy-poll and event;
//! 3. the same ping-pong over a Unix domain socket, busy-poll and blocking: the transport
//!    baseline;
//! 4. the full loop in `realtime` (`servo-loop run`), its five latency metrics;
//! 5. lockstep runs of the whole scenario: the time per step against a raw round trip;
//! 6. the maths alone (`offline`): the law's step, and the offline closed loop against the
//!    reference trajectory alone;
//!
//! 7. the raw round trip and the loop, unarmed and with its kernel trace armed, alternated in
//!    short blocks (`blocks.rs`): ratios as medians with their spread, and the trace's cost;
//! 8. with `--load`, cyclictest and the loop under each load in turn (`loads.rs`);
//!
//! then one table (p50 … max per line) and the ratios the targets are set on, each with
//! PASS/MISS — a miss is a finding, never a failing exit. `--stress` runs all of it with a CPU
//! and memory load on the other core. Results also go to `DIR/bench.json` (and the table to
//! `DIR/bench.txt`); the loop's own report folder is `DIR/loop`.
//!
//! Every measurement runs in processes of its own (`servo-loop bench-peer`, [`peer`]) that
//! apply the real-time settings the loop's processes apply. Those that busy-poll run under
//! normal scheduling, those that sleep under SCHED_FIFO: a FIFO thread that spins 100 % is
//! throttled by the kernel (docs/design.md, "RT throttling"), which is also why the loop's plant
//! sleeps part of every period and lockstep never uses FIFO.
//!
//! The files follow the steps of [`run`]: `plan.rs` (how long, which settings), `parts.rs` (the
//! parts), `lockstep.rs` (the lockstep runs), `offline.rs` (the maths), `ratios.rs` (targets) and
//! `report.rs` (`bench.json`, the table).

mod blocks;
mod bus;
mod calibrate;
mod loads;
mod lockstep;
mod loop_run;
pub(crate) mod machine;
mod offline;
mod parts;
pub mod peer;
mod pingpong;
mod plan;
mod proc;
mod ratios;
pub mod record_cost;
mod report;
mod stats;
mod stress;

pub(crate) use lockstep::LockstepSummary;
pub(crate) use plan::{Plan, Settings};
pub(crate) use ratios::ratios;
pub use report::{table, BenchReport, LoopSummary, Row};

use common::cli::Mode;
use common::config::Scenario;
use common::rt::RtSettings;
use machine::Machine;
use peer::RtArgs;
use proc::MeasureError;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};
use stress::LoadKind;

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
    /// Lockstep runs of the whole scenario after the realtime loop (`servo-loop bench`: 3, 1
    /// with `--quick`; the cargo bench 5).
    pub lockstep_runs: usize,
    /// `--load`: the loop and cyclictest under each of these loads, one at a time.
    pub loads: Vec<LoadKind>,
    /// `--bus`: the loop over EtherCAT at this period (µs) beside shared memory, or `None`.
    pub bus_dt_us: Option<f64>,
    /// The command line, as recorded in the results.
    pub command: String,
}

/// `--load`'s values: one load, or all of them in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LoadArg {
    /// A thread spinning on arithmetic.
    Cpu,
    /// Writes and syncs to a file.
    Io,
    /// A walk over a buffer far beyond any cache.
    Mem,
    /// cpu, io and mem, in turn.
    All,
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
    /// After the bench, the loop and cyclictest under each load in turn (stress-ng if
    /// installed, else built in), side by side with the idle figures: cpu, io, mem, all;
    /// comma-separated or repeated.
    #[arg(long, value_enum, value_delimiter = ',', value_name = "LOAD")]
    pub load: Vec<LoadArg>,
    /// Arm a kernel trace for the realtime loop run (as `run --break-us`): the first period
    /// over N µs stops it and the loop's report names what held its core (`rt.break_us`).
    #[arg(long, value_name = "N")]
    pub break_us: Option<u32>,
    /// Also the realtime loop over EtherCAT (`ecat-driver` against `ecat-drive-sim` in a lab:
    /// root), paper-pd at --bus-dt-us, beside the same loop over shared memory.
    #[arg(long)]
    pub bus: bool,
    /// The period of the --bus loops (µs).
    #[arg(long, value_name = "US", default_value_t = 1000.0)]
    pub bus_dt_us: f64,
}

/// Invalid `bench` arguments, or a bench that could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchMainError {
    /// The scenario did not load.
    #[error(transparent)]
    Scenario(#[from] common::config::ScenarioLoadError),
    /// `--break-us` broke the scenario's rules.
    #[error("--break-us: {0}")]
    BreakUs(#[from] common::config::ScenarioOverrideError),
    /// `--stress` and `--load` together would load each other's figures.
    #[error(
        "--stress and --load: choose one (--stress loads the whole bench, --load runs each load on its own)"
    )]
    StressAndLoad,
    /// `--bus-dt-us` is not a usable period.
    #[error("--bus-dt-us = {0} (must be finite and >= 50)")]
    BusPeriod(f64),
    /// `--duration` is not a positive number of seconds.
    #[error("--duration = {0} (must be finite and > 0)")]
    Duration(f64),
    /// The `servo-loop` binary, which runs the peers, cannot be found.
    #[error("cannot find this executable: {0}")]
    Exe(String),
    /// The bench could not run.
    #[error(transparent)]
    Bench(#[from] BenchError),
    /// It ran; some of its parts failed (their rows say why).
    #[error("{0} part(s) of the bench failed")]
    PartsFailed(usize),
}

impl common::exit::Fault for BenchMainError {
    /// The arguments were at fault (exit code 2) rather than the run (1).
    fn is_input(&self) -> bool {
        matches!(
            self,
            Self::Scenario(_)
                | Self::Duration(_)
                | Self::BreakUs(_)
                | Self::StressAndLoad
                | Self::BusPeriod(_)
        )
    }
}

/// `servo-loop bench` with `exe` as the `servo-loop` binary: runs it, prints the table, writes
/// `DIR/bench.json` and `DIR/bench.txt`; fails if a part failed.
pub fn main(args: &BenchArgs, exe: &std::io::Result<PathBuf>) -> Result<(), BenchMainError> {
    let exe = exe.as_ref().map_err(|e| BenchMainError::Exe(e.to_string()))?.clone();
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(us) = args.break_us {
        scenario = scenario.with_overrides(&[("rt.break_us", &us.to_string())])?;
    }
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(BenchMainError::Duration(d));
        }
    }
    if args.stress && !args.load.is_empty() {
        return Err(BenchMainError::StressAndLoad);
    }
    let mut loads: Vec<LoadKind> = Vec::new();
    for l in &args.load {
        let kinds: &[LoadKind] = match l {
            LoadArg::Cpu => &[LoadKind::Cpu],
            LoadArg::Io => &[LoadKind::Io],
            LoadArg::Mem => &[LoadKind::Mem],
            LoadArg::All => &LoadKind::ALL,
        };
        for k in kinds {
            if !loads.contains(k) {
                loads.push(*k);
            }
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
    if let Some(us) = args.break_us {
        command += &format!(" --break-us {us}");
    }
    if !loads.is_empty() {
        let names: Vec<&str> = loads.iter().map(|k| k.name()).collect();
        command += &format!(" --load {}", names.join(","));
    }
    if args.bus {
        if !(args.bus_dt_us.is_finite() && args.bus_dt_us >= 50.0) {
            return Err(BenchMainError::BusPeriod(args.bus_dt_us));
        }
        command += &format!(" --bus --bus-dt-us {}", args.bus_dt_us);
    }
    let opts = BenchOptions {
        exe,
        out: args.out.clone(),
        scenario,
        quick: args.quick,
        stress: args.stress,
        duration_s: args.duration,
        lockstep_runs: if args.quick { 1 } else { 3 },
        loads,
        bus_dt_us: args.bus.then_some(args.bus_dt_us),
        command,
    };
    let report = run(&opts)?;
    print!("{}", table(&report));
    println!("wrote {0}/bench.json, {0}/bench.txt", args.out.display());
    if report.failures > 0 {
        return Err(BenchMainError::PartsFailed(report.failures));
    }
    Ok(())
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

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> BenchError {
    let path = path.to_owned();
    move |source| BenchError::Io { path, source }
}

/// What every part of one bench shares.
struct Bench<'a> {
    opts: &'a BenchOptions,
    /// `DIR/logs`: the peers' output.
    logs: PathBuf,
    /// `DIR/scenario.toml`: what the loop runs.
    scenario_file: PathBuf,
    /// `DIR/scenario-unarmed.toml`: the same without a kernel trace (the blocks' loop).
    unarmed_file: PathBuf,
    /// `DIR/scenario-armed.toml`: the same with its kernel trace armed, never to trigger
    /// (`rt.break_us` = [`blocks::NEVER_US`]; the blocks' armed loop).
    armed_file: PathBuf,
    plan: Plan,
    settings: Settings,
    /// Unique to this bench: its services and sockets do not meet another's.
    tag: String,
}

impl<'a> Bench<'a> {
    /// Creates `DIR/logs` and writes `DIR/scenario.toml`.
    fn prepare(opts: &'a BenchOptions) -> Result<Self, BenchError> {
        let logs = opts.out.join("logs");
        std::fs::create_dir_all(&logs).map_err(io_error(&logs))?;
        let scenario_file = opts.out.join("scenario.toml");
        std::fs::write(&scenario_file, opts.scenario.file().to_toml()).map_err(io_error(&scenario_file))?;
        // The blocks' two loops: unarmed (whatever `--break-us` says) and armed never to fire.
        let with_break = |break_us| {
            let mut file = opts.scenario.file().clone();
            file.rt.break_us = break_us;
            file.to_toml()
        };
        let unarmed_file = opts.out.join("scenario-unarmed.toml");
        std::fs::write(&unarmed_file, with_break(None)).map_err(io_error(&unarmed_file))?;
        let armed_file = opts.out.join("scenario-armed.toml");
        std::fs::write(&armed_file, with_break(Some(blocks::NEVER_US))).map_err(io_error(&armed_file))?;
        let tag = {
            let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
            format!("{}-{nanos}", std::process::id())
        };
        Ok(Self {
            opts,
            logs,
            scenario_file,
            unarmed_file,
            armed_file,
            plan: Plan::of(opts),
            settings: Settings::of(&opts.scenario),
            tag,
        })
    }

    /// The service prefix of one part.
    fn prefix(&self, what: &str) -> String {
        format!("servo-bench/{}/{what}", self.tag)
    }

    /// The plant side's settings: its core, and SCHED_FIFO only if it sleeps.
    fn plant(&self, sleeps: bool) -> RtArgs {
        let rt = &self.settings.rt;
        RtArgs::of(&RtSettings::for_loop(rt, rt.plant_core, Mode::Realtime, sleeps))
    }

    /// The controller side's settings: as the plant's, on the controller's core.
    fn controller(&self, sleeps: bool) -> RtArgs {
        let rt = &self.settings.rt;
        RtArgs::of(&RtSettings::for_loop(rt, rt.controller_core, Mode::Realtime, sleeps))
    }

    /// The `--stress` load on a core the loop does not use, if asked for.
    fn start_stress(&self) -> Result<Option<stress::Stress>, BenchError> {
        if !self.opts.stress {
            return Ok(None);
        }
        let allowed = common::rt::allowed_cores();
        let (core, note) =
            stress::pick_core(&allowed, self.settings.rt.plant_core, self.settings.rt.controller_core);
        eprintln!("bench: starting the load on {note}");
        stress::start(&self.opts.exe, &self.logs, core, note, &[LoadKind::Cpu, LoadKind::Mem], "")
            .map(Some)
            .map_err(BenchError::Stress)
    }
}

/// Runs the bench; prints progress on stderr; writes `bench.json` and `bench.txt`.
pub fn run(opts: &BenchOptions) -> Result<BenchReport, BenchError> {
    let bench = Bench::prepare(opts)?;
    let stress = bench.start_stress()?;

    // 1. The OS baseline.
    let mut rows = parts::calibration(&bench);
    rows.push(parts::cyclictest(&bench));
    rows.push(parts::jitterdebugger(&bench));
    // 2./3. The ping-pongs.
    rows.extend(parts::ping_pongs(&bench));
    // 4. The loop.
    let (loop_rows, loop_summary) = parts::realtime_loop(&bench);
    rows.extend(loop_rows);
    // 5. Lockstep.
    let lockstep = (opts.lockstep_runs > 0).then(|| lockstep::lockstep_runs(&bench, &rows));
    // 6. The maths alone.
    let (offline_row, offline) = parts::offline(&bench);
    rows.push(offline_row);
    // 7. The raw round trip and the loop (unarmed, armed) in alternated blocks.
    let blocks = blocks::alternated(&bench);
    let stress_info = stress.as_ref().map(|s| s.info.clone());
    drop(stress);
    // 8. `--load`: each load in turn, beside the idle column.
    let loads = if opts.loads.is_empty() {
        Vec::new()
    } else {
        let idle = loads::idle(&rows, loop_summary.as_ref());
        std::iter::once(idle).chain(loads::under_loads(&bench, &opts.loads)).collect()
    };

    // 9. `--bus`: the loop over EtherCAT beside shared memory.
    let bus = opts.bus_dt_us.map(|dt_us| bus::bus_vs_shm(&bench, dt_us, bench.plan.loop_s));
    let ratios = ratios(&rows, lockstep.as_ref(), offline.as_ref(), &blocks);
    let failures = rows.iter().filter(|r| r.error.is_some()).count()
        + lockstep.as_ref().map_or(0, |l| l.failures.len())
        + blocks.failures.len()
        + loads.iter().map(|l| l.errors.len()).sum::<usize>()
        + bus.as_ref().map_or(0, |b| b.errors.iter().filter(|e| !e.starts_with("skipped")).count());
    let report = BenchReport {
        date_utc: machine::utc_now(),
        command: opts.command.clone(),
        machine: Machine::this(),
        scenario: opts.scenario.name().to_owned(),
        settings: bench.settings,
        plan: bench.plan,
        quick: opts.quick,
        stress: stress_info,
        rows,
        ratios,
        loop_run: loop_summary,
        lockstep,
        offline,
        blocks,
        loads,
        bus,
        failures,
        out: opts.out.display().to_string(),
    };
    report::write_files(&opts.out, &report)?;
    Ok(report)
}
