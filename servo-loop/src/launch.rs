//! `servo-loop run`: spawns `plant-sim` (or the user's `--driver` command), `controller` and
//! `monitor` for one scenario, forwards a stop, waits for them with a deadline and reports a
//! child that died. Each child is a [`crate::child::Child`]: killed if the launcher is done
//! with it before it ends, and sent SIGTERM by the kernel if the launcher dies.

use crate::child::{describe, Child, Group};
use common::cli::{LoopArgs, LoopArgsError, Mode};
use common::config::Scenario;
use common::service::ServiceNames;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The three processes, in the order they are started (the driver last: it is the clock, and
/// its first state waits for the other two).
pub(crate) const PROCESSES: [&str; 3] = ["monitor", "controller", "plant-sim"];

/// The name `run --driver` gives the user's driver in messages and `DIR/logs/`.
pub(crate) const DRIVER: &str = "driver";

/// What to run.
#[derive(Debug, Clone)]
pub(crate) struct LaunchOptions {
    /// The scenario (already validated, `--duration` applied).
    pub(crate) scenario: Scenario,
    /// lockstep or realtime.
    pub(crate) mode: Mode,
    /// Output folder.
    pub(crate) out: PathBuf,
    /// The axis.
    pub(crate) axis: String,
    /// The service prefix.
    pub(crate) prefix: String,
    /// Keep every N-th step in `trace.csv`.
    pub(crate) trace_every: u64,
    /// Where the binaries are (default: beside this executable).
    pub(crate) bin_dir: PathBuf,
    /// The monitor's live view on this terminal (`--live`): plant-sim's and controller's
    /// output then goes to `DIR/logs/` and is printed after the run, not over the view.
    pub(crate) live: bool,
    /// A driver command line to run in place of plant-sim (`--driver "CMD …"`), split like a
    /// shell would; `--scenario`, `--mode`, `--axis`, `--prefix` and `--duration` are appended.
    pub(crate) driver: Option<String>,
    /// What the monitor records beside the report (`--record`): `record.mcap` or nothing.
    pub(crate) record: monitor::record::RecordKind,
    /// The monitor's Foxglove live server (`--foxglove`, `--foxglove-every`).
    pub(crate) foxglove: monitor::foxglove::FoxgloveArgs,
    /// How long plant-sim, controller and monitor wait for their peers at start-up (s).
    pub(crate) start_timeout_s: f64,
    /// `--drive-*`: the emulated drive's state, passed on to plant-sim (none with `--driver`).
    pub(crate) drive: plant_sim::drive::DriveArgs,
}

impl LaunchOptions {
    /// Realtime with `[rt] break_us`: arms the run's kernel trace, or says in one line why
    /// not and goes on without it.
    fn arm_trace(&self) -> Option<crate::ktrace::ArmedTrace> {
        let us = self.scenario.rt().break_us?;
        if self.mode != Mode::Realtime {
            eprintln!("servo-loop: rt.break_us = {us}: no kernel trace in lockstep (a period has no deadline there)");
            return None;
        }
        let rt = self.scenario.rt();
        let cores: Vec<usize> = [rt.plant_core, rt.controller_core].into_iter().flatten().collect();
        let tag = format!(
            "{}-{}",
            std::process::id(),
            self.prefix.replace(|c: char| !c.is_ascii_alphanumeric(), "_")
        );
        match crate::ktrace::arm(&tag, &cores) {
            Ok(armed) => {
                eprintln!(
                    "servo-loop: kernel trace armed ({}; cores {cores:?}): the first period over {us} µs stops it",
                    armed.events.len()
                );
                Some(armed)
            }
            Err(why) => {
                eprintln!(
                    "servo-loop: rt.break_us = {us}: no kernel trace ({why}); the run goes on without it"
                );
                None
            }
        }
    }
}

/// Why a launch failed.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// A binary is missing.
    #[error("{name} not found in {dir}: build it with `cargo build --release --workspace`")]
    MissingBinary {
        /// The binary.
        name: &'static str,
        /// Where it was looked for.
        dir: String,
    },
    /// The output folder or the scenario file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A child could not be started.
    #[error("cannot start {name}: {source}")]
    Spawn {
        /// The binary (or `DRIVER`).
        name: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A child failed; the others were stopped.
    #[error("{name} {status}; see its message above (what the monitor recorded is in the output folder)")]
    ChildFailed {
        /// The binary (or `DRIVER`).
        name: &'static str,
        /// How it ended.
        status: String,
    },
    /// The `--driver` command cannot be run in the loop.
    #[error(transparent)]
    DriverCommand(#[from] crate::driver_command::DriverCommandError),
    /// `--drive-*` with `--driver`: the knob is plant-sim's emulated drive.
    #[error(
        "--drive-disable, --drive-quick-stop and --drive-fault act on plant-sim's emulated drive; with --driver, \
         put your driver's own option in its command"
    )]
    DriveKnobWithDriver,
    /// `--live` without a terminal to draw on.
    #[error("--live needs a terminal on standard output (it is a file or a pipe); run without --live")]
    NotATerminal,
    /// The run did not end in time; the children were killed.
    #[error("the run did not end within {0:?}; the processes were killed")]
    Timeout(Duration),
}

impl common::exit::Fault for LaunchError {
    /// A `--driver` that cannot run or `--live` without a terminal is the user's to change.
    fn is_input(&self) -> bool {
        matches!(self, Self::NotATerminal | Self::DriverCommand(_) | Self::DriveKnobWithDriver)
    }
}

/// `servo-loop run`'s arguments: the loop processes' own ([`LoopArgs`]: `--scenario`, `--mode`,
/// `--axis`, `--prefix`, `--duration`, `--start-timeout`) and the launcher's.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// `--scenario`, `--mode`, `--axis`, `--prefix`, `--duration`, `--start-timeout`.
    #[command(flatten)]
    pub loop_args: LoopArgs,
    /// `--set KEY=VALUE`, applied before `--duration`.
    #[command(flatten)]
    pub set: crate::scenarios::SetArgs,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Keep every N-th step in trace.csv.
    #[arg(long, default_value_t = 10)]
    pub trace_every: u64,
    /// The monitor's live view on this terminal: latency percentiles, tracking, estimates
    /// against the truth, fault counters, 4 times a second. plant-sim's and controller's
    /// output goes to DIR/logs/ and is printed after the run.
    #[arg(long)]
    pub live: bool,
    /// Run this driver command in place of plant-sim, e.g. "python3 python/servo_driver.py"
    /// (split like a shell would; a bare name is looked up beside servo-loop first). The
    /// launcher appends --scenario, --mode, --axis, --prefix and --duration
    /// (docs/driver-contract.md).
    #[arg(long, value_name = "COMMAND")]
    pub driver: Option<String>,
    /// `mcap`: DIR/record.mcap, every state and command at full rate, for Foxglove,
    /// PlotJuggler and `servo-loop replay`; `none`: no record.
    #[arg(long, value_enum, default_value = "mcap")]
    pub record: monitor::record::RecordKind,
    /// Realtime, as root: arm a kernel trace (sched, irq, timer events on the loop's cores);
    /// the first period whose wake latency or io_latency exceeds N µs stops it, and the report
    /// names what held the loop's core (DIR/trace.txt; docs/jitter.md). Sets `rt.break_us`.
    #[arg(long, value_name = "N")]
    pub break_us: Option<u32>,
    #[command(flatten)]
    /// `--foxglove ADDR:PORT`, `--foxglove-every N`: the monitor's live server.
    pub foxglove: monitor::foxglove::FoxgloveArgs,
    /// `--drive-disable`, `--drive-quick-stop`, `--drive-fault`: passed on to plant-sim.
    #[command(flatten)]
    pub drive: plant_sim::drive::DriveArgs,
}

/// Why `servo-loop run` failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The scenario, `--duration`, `--start-timeout`, `--axis` or `--prefix` (exit 2).
    #[error(transparent)]
    Args(#[from] LoopArgsError),
    /// A `--set` (exit 2).
    #[error("--set: {0}")]
    Set(#[from] common::config::ScenarioOverrideError),
    /// Two `--drive-*` windows overlap (exit 2).
    #[error(transparent)]
    Drive(#[from] plant_sim::drive::OverlappingWindows),
    /// The run (exit 1), or a `--driver`/`--live` that cannot be (exit 2).
    #[error(transparent)]
    Launch(#[from] LaunchError),
}

impl common::exit::Fault for RunError {
    fn is_input(&self) -> bool {
        match self {
            Self::Args(_) | Self::Set(_) | Self::Drive(_) => true,
            Self::Launch(e) => e.is_input(),
        }
    }
}

/// `servo-loop run`: validates the arguments (the scenario, each `--set` in order, then
/// `--duration`), runs the loop with the binaries of `bin_dir`, says where the output went.
pub fn main(args: &RunArgs, bin_dir: &Path) -> Result<(), RunError> {
    let l = &args.loop_args;
    let mut scenario = args.set.apply(Scenario::load(&l.scenario).map_err(LoopArgsError::from)?)?;
    if let Some(us) = args.break_us {
        scenario = scenario.with_overrides(&[("rt.break_us", &us.to_string())])?;
    }
    if let Some(d) = l.duration {
        scenario = scenario.with_duration(d).map_err(LoopArgsError::from)?;
    }
    if !(l.start_timeout.is_finite() && l.start_timeout > 0.0) {
        return Err(LoopArgsError::StartTimeout(l.start_timeout).into());
    }
    ServiceNames::new(&l.prefix, &l.axis).map_err(LoopArgsError::from)?;
    args.drive.schedule()?;
    common::stop::install();
    launch(&LaunchOptions {
        scenario,
        mode: l.mode,
        out: args.out.clone(),
        axis: l.axis.clone(),
        prefix: l.prefix.clone(),
        trace_every: args.trace_every,
        bin_dir: bin_dir.to_owned(),
        live: args.live,
        driver: args.driver.clone(),
        record: args.record,
        foxglove: args.foxglove.clone(),
        start_timeout_s: l.start_timeout,
        drive: args.drive.clone(),
    })?;
    println!("  wrote {}", args.out.display());
    Ok(())
}

/// The children, each under the name it has in messages; dropped, they are killed.
type Children = Vec<(&'static str, Child)>;

/// Runs the loop; returns when all three have ended. With `live`, the processes' messages that
/// went to `DIR/logs/` are printed after, whatever the outcome.
pub(crate) fn launch(opts: &LaunchOptions) -> Result<(), LaunchError> {
    if opts.live && !std::io::stdout().is_terminal() {
        return Err(LaunchError::NotATerminal);
    }
    let outcome = launch_children(opts);
    if opts.live {
        for name in process_names(opts) {
            if let Ok(text) = std::fs::read_to_string(log_path(&opts.out, name)) {
                eprint!("{text}");
            }
        }
    }
    outcome
}

/// Where a process's standard output and error go under `--live`.
pub(crate) fn log_path(out: &Path, name: &str) -> PathBuf {
    out.join("logs").join(format!("{name}.log"))
}

/// The processes of this run, in start order: the driver slot is plant-sim or [`DRIVER`].
fn process_names(opts: &LaunchOptions) -> [&'static str; 3] {
    match opts.driver {
        Some(_) => ["monitor", "controller", DRIVER],
        None => PROCESSES,
    }
}

fn launch_children(opts: &LaunchOptions) -> Result<(), LaunchError> {
    // Armed before the loop starts, removed after every process has ended.
    let trace = opts.arm_trace();
    let mut children = spawn_children(opts, trace.as_ref().map(crate::ktrace::ArmedTrace::dir))?;
    let outcome = supervise(opts, &mut children);
    // The monitor saved a triggered ring as text; trace-cmd, where installed, saves it whole.
    if let Some(t) = trace.as_ref().filter(|_| opts.out.join("trace.txt").is_file()) {
        match t.save_dat(&opts.out) {
            Ok(Some(path)) => {
                eprintln!(
                    "servo-loop: the kernel trace also as {} (trace-cmd report -i, KernelShark)",
                    path.display()
                );
            }
            Ok(None) => {}
            Err(why) => eprintln!("servo-loop: no trace.dat: {why}"),
        }
    }
    outcome
}

/// Checks the binaries and the `--driver` command, writes `DIR/scenario.toml` and starts the
/// three processes, in [`process_names`] order.
fn spawn_children(opts: &LaunchOptions, break_trace: Option<&Path>) -> Result<Children, LaunchError> {
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| LaunchError::Io { path, source }
    };
    // Absolute: a driver that changes its working directory still finds them.
    let out = std::path::absolute(&opts.out).map_err(io(&opts.out))?;
    let scenario_file = out.join("scenario.toml");
    let mut loop_args = vec![
        ("scenario", scenario_file.to_string_lossy().into_owned()),
        ("mode", opts.mode.name().to_owned()),
        ("axis", opts.axis.clone()),
        ("prefix", opts.prefix.clone()),
    ];
    if let Some(dir) = break_trace {
        loop_args.push(("break-trace", dir.to_string_lossy().into_owned()));
    }
    // Checked before anything is written or started.
    if opts.driver.is_some() && !opts.drive.is_empty() {
        return Err(LaunchError::DriveKnobWithDriver);
    }
    let driver = match &opts.driver {
        Some(line) => {
            let duration = ("duration", format!("{}", opts.scenario.steps() as f64 * opts.scenario.dt_s()));
            let args = [&loop_args[..], &[duration]].concat();
            Some(crate::driver_command::loop_driver_command(line, &opts.bin_dir, &args)?)
        }
        None => None,
    };
    for name in process_names(opts).into_iter().filter(|n| *n != DRIVER) {
        if !opts.bin_dir.join(name).is_file() {
            return Err(LaunchError::MissingBinary { name, dir: opts.bin_dir.display().to_string() });
        }
    }
    std::fs::create_dir_all(&out).map_err(io(&out))?;
    // The exact scenario every process runs, kept with the results.
    std::fs::write(&scenario_file, opts.scenario.file().to_toml()).map_err(io(&scenario_file))?;
    let mut children = Children::new();
    for name in process_names(opts) {
        let mut cmd = match (name, &driver) {
            (DRIVER, Some(words)) => {
                let mut cmd = Command::new(&words[0]);
                cmd.args(&words[1..]);
                cmd
            }
            _ => {
                let mut cmd = Command::new(opts.bin_dir.join(name));
                for (flag, value) in &loop_args {
                    cmd.arg(format!("--{flag}")).arg(value);
                }
                cmd.arg("--start-timeout").arg(opts.start_timeout_s.to_string());
                if name == "plant-sim" {
                    cmd.args(opts.drive.to_args());
                }
                cmd
            }
        };
        // Out of the terminal's process group: Ctrl-C reaches the driver once, from this
        // launcher below, not twice (a second signal makes a driver exit at once, 130).
        let group = if matches!(name, "plant-sim" | DRIVER) { Group::Own } else { Group::Inherit };
        if name == "monitor" {
            cmd.arg("--out").arg(&out).args(["--trace-every", &opts.trace_every.to_string(), "--summary"]);
            cmd.args(["--record", opts.record.name()]);
            cmd.args(opts.foxglove.to_args());
            if opts.live {
                cmd.arg("--live");
            }
        } else if opts.live {
            // The view owns the terminal: a line written over it would stay until the next
            // full redraw, or vanish with the alternate screen. The monitor writes only after
            // its view has ended.
            let log = log_path(&out, name);
            if let Some(dir) = log.parent() {
                std::fs::create_dir_all(dir).map_err(io(dir))?;
            }
            let file = std::fs::File::create(&log).map_err(io(&log))?;
            cmd.stdout(file.try_clone().map_err(io(&log))?).stderr(file);
        }
        // Whatever kills this launcher, even SIGKILL, stops the loop: SIGTERM to each child.
        let child = Child::spawn(name, &mut cmd, group).map_err(|source| LaunchError::Spawn {
            name: match (name, &driver) {
                (DRIVER, Some(words)) => format!("the driver {}", words[0]),
                _ => name.to_owned(),
            },
            source,
        })?;
        children.push((name, child));
    }
    Ok(children)
}

/// Waits for `children` to end, forwards a stop to the driver, fails on the first that fails
/// (the others are stopped) or when the run is hung; a progress line on a terminal.
fn supervise(opts: &LaunchOptions, children: &mut Children) -> Result<(), LaunchError> {
    let sim_s = opts.scenario.steps() as f64 * opts.scenario.dt_s();
    // Lockstep runs far faster than real time; realtime takes the run's length. Either way a
    // run still going after this is hung.
    let limit = Duration::from_secs_f64(60.0 + 3.0 * sim_s);
    let start = Instant::now();
    // A progress line, unless the live view shows more.
    let live = !opts.live && std::io::stderr().is_terminal();
    let mut forwarded = false;
    let mut last_line = Instant::now();
    loop {
        let mut running = 0;
        for (name, child) in children.iter_mut() {
            match child.try_wait() {
                Ok(Some(status)) if !status.success() => {
                    let name = *name;
                    let status = describe(status);
                    stop_all(children, Duration::from_secs(5));
                    return Err(LaunchError::ChildFailed { name, status });
                }
                Ok(Some(_)) => {}
                _ => running += 1,
            }
        }
        if running == 0 {
            break;
        }
        if common::stop::requested() && !forwarded {
            // The plant ends the run: its end-of-run state lets controller and monitor finish.
            if let Some((_, plant)) = children.iter().find(|(n, _)| matches!(*n, "plant-sim" | DRIVER)) {
                plant.signal(libc::SIGINT);
            }
            forwarded = true;
        }
        if start.elapsed() > limit {
            return Err(LaunchError::Timeout(limit));
        }
        if live && last_line.elapsed() >= Duration::from_secs(1) {
            let t = start.elapsed().as_secs_f64();
            match opts.mode {
                Mode::Realtime => eprint!("\r  running {} {t:5.1} / {sim_s:.1} s ", opts.scenario.name()),
                Mode::Lockstep => eprint!("\r  running {} (lockstep) {t:5.1} s ", opts.scenario.name()),
            }
            last_line = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if live {
        eprint!("\r\x1b[K");
    }
    Ok(())
}

/// Asks every child to stop (SIGINT) and waits up to `grace` for them; what is left is killed
/// when `children` is dropped.
fn stop_all(children: &mut Children, grace: Duration) {
    for (_, child) in children.iter() {
        child.signal(libc::SIGINT);
    }
    let until = Instant::now() + grace;
    for (_, child) in children.iter_mut() {
        let _ = child.wait_until(until);
    }
}
