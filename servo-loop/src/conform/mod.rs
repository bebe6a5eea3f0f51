//! `servo-loop conform`: checks a driver process against the driver contract
//! (`docs/driver-contract.md`) and prints one `PASS`/`FAIL`/`SKIP` line per check.
//!
//! It starts the driver (or attaches to one already running), plays the controller itself with
//! its own ports (plus passive monitor ports, so that a driver waiting for a monitor starts
//! too), drives a command profile through it, and judges what the driver's states report:
//!
//! 1. warm-up at 0 V;
//! 2. *follows commands*: +0.5, −0.5, +0.25, −0.25 V, one segment each;
//! 3. *watchdog*: no commands at all;
//! 4. *resumes*: +0.3 V;
//! 5. *invalid commands*: NaN, +Inf, 1e6 V and a wrong `layout_version`, in turn;
//! 6. *shutdown*: SIGTERM, then the END_OF_RUN state and the exit.
//!
//! Phases are counted in the driver's periods (its `seq`), not in conform's wall time, and every
//! verdict rests on what the states themselves report (`cmd_seq_applied`, `u_applied_v`,
//! `flags`), so a stall of conform's own process on a busy machine cannot fail a good driver.
//!
//! With `--mode lockstep` the profile has no pause (a lockstep driver waits for every answer):
//! conform holds a few answers back to see that the driver waits, checks that each answer is
//! applied for exactly the period after it, and ends by not answering at all: the driver must
//! give up after its lockstep timeout (5 s) with zero volts and exit code 1 (`lockstep.rs`).
//!
//! The driver process runs in a process group of its own, gets SIGTERM (its ordinary stop: zero
//! volts) if conform dies (`common::orphan`), and its whole group is killed when conform is done with it: conform
//! never leaves a process behind.
#![allow(unsafe_code, reason = "killpg: signals the driver's process group")]

mod lockstep;

use crate::driver_command::{option_value, resolve_program, split_command, SplitError};
use common::cli::Mode;
use common::config::{Scenario, ScenarioLoadError};
use common::rt::{monotonic_ns, sleep_until_ns};
use common::sample::{CommandSample, Flags, MonitorProgress, StateSample, LAYOUT_VERSION, NONE};
use common::service::{
    CommandPublisher, CommandSubscriber, NodeCreateError, PortCreateError, ProgressPublisher, ServiceNames,
    ServiceNamesCreateError, ServiceOpenError, Services, ServoNode, StateSubscriber, CONTROLLER_BUFFER_SIZE,
    DEFAULT_AXIS, DEFAULT_PREFIX, MONITOR_BUFFER_SIZE,
};
use iceoryx2::port::{LoanError, ReceiveError, SendError};
use iceoryx2::prelude::{ipc, MessagingPattern, Service};
use std::collections::VecDeque;
use std::fmt;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The scenario conform assumes when neither it nor the driver command names one.
pub const DEFAULT_SCENARIO: &str = "paper-adaptive";

/// `servo-loop conform` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ConformArgs {
    /// The driver command as one string, split like a shell would (quotes, backslashes; no
    /// variables, globs or pipes). A bare program name is looked up beside servo-loop first,
    /// then on PATH. Unless it has them already (or --raw is given), conform appends
    /// `--scenario`, `--mode`, `--axis`, `--prefix` and a `--duration` long enough.
    #[arg(long, value_name = "COMMAND", required_unless_present = "attach", conflicts_with = "attach")]
    pub driver: Option<String>,
    /// Check a driver that is already running on --prefix/--axis instead of starting one (the
    /// handshake and shutdown checks are skipped: conform does not stop what it did not start).
    #[arg(long)]
    pub attach: bool,
    /// The mode to check the driver in: realtime (on its clock) or lockstep (it waits for
    /// every answer); default: the driver command's `--mode`, else realtime.
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// The scenario the driver runs (dt, watchdog periods, limits, saturation); default: the
    /// driver command's `--scenario`, else paper-adaptive.
    #[arg(long)]
    pub scenario: Option<String>,
    /// The axis (default: the driver command's `--axis`, else x).
    #[arg(long)]
    pub axis: Option<String>,
    /// The service prefix (default: the driver command's `--prefix`, else servo).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Append nothing to the driver command (for a driver with another command line).
    #[arg(long)]
    pub raw: bool,
    /// How long the driver may take to create its services and publish its first state (s).
    #[arg(long, default_value_t = 20.0)]
    pub start_timeout: f64,
    /// How long the driver may take to exit after SIGTERM (s).
    #[arg(long, default_value_t = 5.0)]
    pub shutdown_timeout: f64,
    /// How far `u_applied_v` may be from what was commanded (V; at least 2 % of the command is
    /// allowed too, for an amplifier that reports a measured voltage).
    #[arg(long, default_value_t = 0.01)]
    pub tolerance_v: f64,
}

/// Invalid `conform` arguments (exit code 2).
#[derive(Debug, thiserror::Error)]
pub enum ConformArgsError {
    /// The driver command could not be split into words.
    #[error("--driver: {0}")]
    Split(#[from] SplitError),
    /// The scenario did not load.
    #[error("--scenario: {0}")]
    Scenario(#[from] ScenarioLoadError),
    /// `--axis`/`--prefix` are not usable in a service name.
    #[error("--axis/--prefix: {0}")]
    Names(#[from] ServiceNamesCreateError),
    /// conform and the driver command name different values for the same option.
    #[error("--{option} {ours:?} differs from the driver command's --{option} {theirs:?}")]
    Conflict {
        /// The option, without dashes.
        option: &'static str,
        /// conform's value.
        ours: String,
        /// The driver command's value.
        theirs: String,
    },
    /// The driver command's `--mode` is neither lockstep nor realtime.
    #[error("the driver command's --mode {0:?} is neither lockstep nor realtime")]
    Mode(String),
    /// `--attach` with lockstep: a running lockstep driver waits for the answer to a state
    /// conform has never seen.
    #[error("--attach cannot check a lockstep driver: it waits for the answer to a state conform never saw; let conform start it (--driver)")]
    LockstepAttach,
    /// A duration or tolerance is not a positive number.
    #[error("--{option} = {value} (must be finite and > 0)")]
    NotPositive {
        /// The option, without dashes.
        option: &'static str,
        /// Its value.
        value: f64,
    },
}

/// Takes `ours` or the command's value of `option`, or `default`; conflicting values are an error.
fn pick(
    option: &'static str,
    ours: Option<&String>,
    command: Option<&[String]>,
    default: &str,
) -> Result<(String, bool), ConformArgsError> {
    let theirs = command.and_then(|w| option_value(w, option));
    match (ours, theirs) {
        (Some(o), Some(t)) if *o != t => {
            Err(ConformArgsError::Conflict { option, ours: o.clone(), theirs: t })
        }
        (_, Some(t)) => Ok((t, true)),
        (Some(o), None) => Ok((o.clone(), false)),
        (None, None) => Ok((default.to_owned(), false)),
    }
}

/// What conform will do, validated.
#[derive(Debug, Clone)]
pub struct ConformPlan {
    /// The driver command with everything appended, or `None` to attach.
    pub command: Option<Vec<String>>,
    /// The services of the axis.
    pub names: ServiceNames,
    /// The mode the driver runs in.
    pub mode: Mode,
    /// The scenario the driver runs.
    pub scenario: Scenario,
    /// How long the driver may take to publish its first state.
    pub start_timeout: Duration,
    /// How long the driver may take to exit after SIGTERM.
    pub shutdown_timeout: Duration,
    /// The tolerance on `u_applied_v` (V).
    pub tolerance_v: f64,
    /// The profile of the run.
    pub profile: Profile,
}

fn positive(option: &'static str, value: f64) -> Result<f64, ConformArgsError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ConformArgsError::NotPositive { option, value })
    }
}

impl ConformArgs {
    /// Validates the arguments; `bin_dir` is where a bare program name is looked for first.
    pub fn resolve(&self, bin_dir: &Path) -> Result<ConformPlan, ConformArgsError> {
        let start_timeout = positive("start-timeout", self.start_timeout)?;
        let shutdown_timeout = positive("shutdown-timeout", self.shutdown_timeout)?;
        let tolerance_v = positive("tolerance-v", self.tolerance_v)?;
        let words = match (&self.driver, self.attach) {
            (Some(line), false) => Some(split_command(line)?),
            _ => None,
        };
        let parsed = if self.raw { None } else { words.as_deref() };
        let (scenario_name, scenario_given) =
            pick("scenario", self.scenario.as_ref(), parsed, DEFAULT_SCENARIO)?;
        let (axis, axis_given) = pick("axis", self.axis.as_ref(), parsed, DEFAULT_AXIS)?;
        let (prefix, prefix_given) = pick("prefix", self.prefix.as_ref(), parsed, DEFAULT_PREFIX)?;
        let ours_mode = self.mode.map(|m| m.name().to_owned());
        let (mode_name, _) = pick("mode", ours_mode.as_ref(), parsed, Mode::Realtime.name())?;
        let mode = match mode_name.as_str() {
            "realtime" => Mode::Realtime,
            "lockstep" => Mode::Lockstep,
            _ => return Err(ConformArgsError::Mode(mode_name)),
        };
        if mode == Mode::Lockstep && words.is_none() {
            return Err(ConformArgsError::LockstepAttach);
        }
        let scenario = Scenario::load(&scenario_name)?;
        let names = ServiceNames::new(&prefix, &axis)?;
        let profile = Profile::new(mode, scenario.dt_s(), scenario.loop_config().watchdog_periods);
        let command = words.map(|mut words| {
            if let Some(found) = resolve_program(&words[0], bin_dir) {
                words[0] = found.to_string_lossy().into_owned();
            }
            if !self.raw {
                let has_mode = option_value(&words, "mode").is_some();
                let has_duration = option_value(&words, "duration").is_some();
                let mut add = |flag: &str, value: String| words.extend([flag.to_owned(), value]);
                if !scenario_given {
                    add("--scenario", scenario_name.clone());
                }
                if !has_mode {
                    add("--mode", mode.name().to_owned());
                }
                if !axis_given {
                    add("--axis", axis.clone());
                }
                if !prefix_given {
                    add("--prefix", prefix.clone());
                }
                if !has_duration {
                    // Twice the profile, plus start-up slack: the run must outlast the checks.
                    let needed_s = 2.0 * profile.total_periods() as f64 * scenario.dt_s() + 30.0;
                    add("--duration", format!("{needed_s:.0}"));
                }
            }
            words
        });
        Ok(ConformPlan {
            command,
            names,
            mode,
            scenario,
            start_timeout: Duration::from_secs_f64(start_timeout),
            shutdown_timeout: Duration::from_secs_f64(shutdown_timeout),
            tolerance_v,
            profile,
        })
    }
}

/// The phases of the command profile, in driver periods.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhaseKind {
    /// 0 V while the driver settles in.
    Warm,
    /// Segment `i` of the follow profile.
    Follow(usize),
    /// No commands: the watchdog must zero the output.
    Pause,
    /// Commands again: the driver must follow them.
    Resume,
    /// Invalid commands only.
    Invalid,
    /// 0 V before SIGTERM.
    Tail,
}

/// One phase: `len` periods from `start` (offsets from the first state seen).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phase {
    /// Which.
    pub kind: PhaseKind,
    /// First period (offset).
    pub start: u64,
    /// Periods.
    pub len: u64,
}

impl Phase {
    /// One past the last period (offset).
    pub fn end(&self) -> u64 {
        self.start + self.len
    }
}

/// The voltages of the follow segments (V).
pub const FOLLOW_V: [f64; 4] = [0.5, -0.5, 0.25, -0.25];
/// The voltage after the pause (V).
pub const RESUME_V: f64 = 0.3;
/// The invalid commands, in turn: (u_v, layout_version).
const INVALID: [(f64, u32); 4] = [
    (f64::NAN, LAYOUT_VERSION),
    (f64::INFINITY, LAYOUT_VERSION),
    (1e6, LAYOUT_VERSION),
    (0.2, LAYOUT_VERSION + 1),
];

/// The command profile: phase lengths follow the period and the watchdog.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    /// The phases, back to back.
    pub phases: Vec<Phase>,
    /// `loop.watchdog_periods`.
    pub watchdog_periods: u64,
}

impl Profile {
    /// Segments of at least 100 periods and 50 ms; pauses of the watchdog limit plus 100 periods.
    /// Lockstep has no pause and no resume: its driver would wait for the missing answer.
    pub fn new(mode: Mode, dt_s: f64, watchdog_periods: u32) -> Self {
        let segment = ((0.05 / dt_s).ceil() as u64).max(100);
        let w = u64::from(watchdog_periods);
        let pause = w + 2 + 100;
        let mut phases = Vec::new();
        let mut at = 0;
        let mut push = |kind, len| {
            phases.push(Phase { kind, start: at, len });
            at += len;
        };
        push(PhaseKind::Warm, segment);
        for i in 0..FOLLOW_V.len() {
            push(PhaseKind::Follow(i), segment);
        }
        if mode == Mode::Realtime {
            push(PhaseKind::Pause, pause);
            push(PhaseKind::Resume, segment);
        }
        push(PhaseKind::Invalid, pause);
        push(PhaseKind::Tail, segment / 2);
        Self { phases, watchdog_periods: w }
    }

    /// Periods in the whole profile.
    pub fn total_periods(&self) -> u64 {
        self.phases.last().map_or(0, Phase::end)
    }

    /// The phase of `kind`.
    pub fn phase(&self, kind: PhaseKind) -> Phase {
        // Every kind is pushed by `new`; the fallback is never taken.
        self.phases.iter().copied().find(|p| p.kind == kind).unwrap_or(Phase { kind, start: 0, len: 0 })
    }

    /// The command answering the state at `offset`: (u_v, layout_version), or `None` (pause, or
    /// past the profile).
    pub fn command_at(&self, offset: u64) -> Option<(f64, u32)> {
        let phase = self.phases.iter().find(|p| offset >= p.start && offset < p.end())?;
        match phase.kind {
            PhaseKind::Warm | PhaseKind::Tail => Some((0.0, LAYOUT_VERSION)),
            PhaseKind::Follow(i) => Some((FOLLOW_V[i], LAYOUT_VERSION)),
            PhaseKind::Pause => None,
            PhaseKind::Resume => Some((RESUME_V, LAYOUT_VERSION)),
            PhaseKind::Invalid => Some(INVALID[((offset - phase.start) % INVALID.len() as u64) as usize]),
        }
    }
}

/// How a check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The driver does what the contract says.
    Pass,
    /// It does not.
    Fail,
    /// Not checked (not reached, or not applicable with `--attach`).
    Skip,
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Pass => "PASS",
            Self::Fail => "FAIL",
            Self::Skip => "SKIP",
        })
    }
}

/// One line of the report.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckResult {
    /// The check's name (stable: tests and scripts match it).
    pub name: &'static str,
    /// Its verdict.
    pub verdict: Verdict,
    /// The figures or the reason.
    pub detail: String,
}

impl fmt::Display for CheckResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {:<16} {}", self.verdict, self.name, self.detail)
    }
}

/// The names of the checks, in the order they are reported.
pub const CHECKS: [&str; 10] = [
    "start",
    "layout",
    "handshake",
    "seq",
    "period",
    "follows commands",
    "watchdog",
    "resumes",
    "invalid commands",
    "shutdown",
];

/// Every check's result.
#[derive(Debug, Clone, Default)]
pub struct ConformReport {
    /// In [`CHECKS`] order.
    pub checks: Vec<CheckResult>,
}

impl ConformReport {
    fn set(&mut self, name: &'static str, verdict: Verdict, detail: impl Into<String>) {
        let detail = detail.into();
        match self.checks.iter_mut().find(|c| c.name == name) {
            Some(c) => *c = CheckResult { name, verdict, detail },
            None => self.checks.push(CheckResult { name, verdict, detail }),
        }
    }

    fn pass(&mut self, name: &'static str, detail: impl Into<String>) {
        self.set(name, Verdict::Pass, detail);
    }

    fn fail(&mut self, name: &'static str, detail: impl Into<String>) {
        self.set(name, Verdict::Fail, detail);
    }

    fn skip_rest(&mut self, detail: &str) {
        for name in CHECKS {
            if !self.checks.iter().any(|c| c.name == name) {
                self.set(name, Verdict::Skip, detail);
            }
        }
    }

    fn sort(&mut self) {
        self.checks.sort_by_key(|c| CHECKS.iter().position(|n| *n == c.name));
    }

    /// The failed checks.
    pub fn failed(&self) -> impl Iterator<Item = &CheckResult> {
        self.checks.iter().filter(|c| c.verdict == Verdict::Fail)
    }

    /// Whether no check failed.
    pub fn passed(&self) -> bool {
        self.failed().next().is_none()
    }

    /// The check `name`.
    pub fn get(&self, name: &str) -> Option<&CheckResult> {
        self.checks.iter().find(|c| c.name == name)
    }
}

impl fmt::Display for ConformReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for c in &self.checks {
            writeln!(f, "{c}")?;
        }
        Ok(())
    }
}

/// A failure of conform itself (its own ports), not of the driver.
#[derive(Debug, thiserror::Error)]
pub enum ConformRunError {
    /// conform's node could not be created.
    #[error(transparent)]
    Node(#[from] NodeCreateError),
    /// conform's ports could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
    /// Receiving failed.
    #[error("conform cannot receive: {0}")]
    Receive(#[from] ReceiveError),
    /// Loaning a command failed.
    #[error("conform cannot loan a command: {0}")]
    Loan(#[from] LoanError),
    /// Sending a command failed.
    #[error("conform cannot send a command: {0}")]
    Send(#[from] SendError),
    /// Ctrl-C.
    #[error("interrupted")]
    Interrupted,
}

/// What `servo-loop conform` reports as its error line.
#[derive(Debug, thiserror::Error)]
pub enum ConformError {
    /// Bad arguments (exit code 2).
    #[error(transparent)]
    Args(#[from] ConformArgsError),
    /// conform itself failed (exit code 1).
    #[error(transparent)]
    Run(#[from] ConformRunError),
    /// The driver failed checks (exit code 1).
    #[error("conform: {failed} of {total} checks failed: {names}")]
    Failed {
        /// How many failed.
        failed: usize,
        /// How many were run.
        total: usize,
        /// Their names.
        names: String,
    },
}

/// `servo-loop conform`: resolves the arguments, runs the checks, prints the report on stdout.
pub fn main(args: &ConformArgs, bin_dir: &Path) -> Result<(), ConformError> {
    let plan = args.resolve(bin_dir)?;
    common::stop::install();
    let who = match &plan.command {
        Some(words) => format!("driver `{}`", words.join(" ")),
        None => "the running driver".to_owned(),
    };
    // Written, not println!: a closed stdout (`| head`) must not abort conform before it has
    // killed the driver.
    let mut out = std::io::stdout();
    let _ = writeln!(
        out,
        "conform: {who} on {}/{}; scenario {}, dt {}, watchdog {} periods; about {:.1} s of driving",
        plan.names.prefix(),
        plan.names.axis(),
        plan.scenario.name(),
        fmt_ns(plan.scenario.dt_s() * 1e9),
        plan.profile.watchdog_periods,
        plan.profile.total_periods() as f64 * plan.scenario.dt_s()
    );
    let _ = out.flush();
    let report = conform(&plan)?;
    let _ = write!(out, "{report}");
    let failed: Vec<&str> = report.failed().map(|c| c.name).collect();
    if failed.is_empty() {
        let passed = report.checks.iter().filter(|c| c.verdict == Verdict::Pass).count();
        let _ = writeln!(out, "conform: {passed} checks passed, {} skipped", report.checks.len() - passed);
        return Ok(());
    }
    Err(ConformError::Failed { failed: failed.len(), total: report.checks.len(), names: failed.join(", ") })
}

// ---------------------------------------------------------------------------------------------
// The driver process
// ---------------------------------------------------------------------------------------------

/// Lines of the driver's output kept for failure messages.
const OUTPUT_LINES: usize = 12;

/// The driver process: in a process group of its own, its output kept, killed (the whole
/// group) on drop.
#[derive(Debug)]
struct DriverProcess {
    child: Child,
    status: Option<ExitStatus>,
    output: Arc<Mutex<VecDeque<String>>>,
}

impl DriverProcess {
    fn spawn(words: &[String]) -> std::io::Result<Self> {
        let mut cmd = Command::new(&words[0]);
        cmd.args(&words[1..])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .process_group(0);
        // If conform dies (even by SIGKILL), the driver gets SIGTERM: it goes to 0 V and ends.
        common::orphan::end_with_parent(&mut cmd);
        let mut child = cmd.spawn()?;
        let output = Arc::new(Mutex::new(VecDeque::with_capacity(OUTPUT_LINES + 1)));
        if let Some(out) = child.stdout.take() {
            keep_lines(out, Arc::clone(&output));
        }
        if let Some(err) = child.stderr.take() {
            keep_lines(err, Arc::clone(&output));
        }
        Ok(Self { child, status: None, output })
    }

    /// The exit status, once it has exited.
    fn exited(&mut self) -> Option<ExitStatus> {
        if self.status.is_none() {
            self.status = self.child.try_wait().ok().flatten();
        }
        self.status
    }

    /// Sends `sig` to the driver's process group.
    fn signal(&self, sig: libc::c_int) {
        if let Ok(pid) = libc::pid_t::try_from(self.child.id()) {
            // SAFETY: killpg has no memory preconditions; the group is the one our child leads.
            unsafe { libc::killpg(pid, sig) };
        }
    }

    /// The last lines the driver printed, joined with " | ".
    fn tail(&self) -> String {
        // Give the reader threads a moment to take the last lines of a process that just ended.
        std::thread::sleep(Duration::from_millis(20));
        let lines = self.output.lock().map(|l| l.iter().cloned().collect::<Vec<_>>()).unwrap_or_default();
        if lines.is_empty() {
            "it printed nothing".to_owned()
        } else {
            format!("its output: {}", lines.join(" | "))
        }
    }
}

impl Drop for DriverProcess {
    fn drop(&mut self) {
        // The whole group, so a wrapper's children go too; then reap the child.
        self.signal(libc::SIGKILL);
        if self.exited().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn keep_lines(pipe: impl Read + Send + 'static, output: Arc<Mutex<VecDeque<String>>>) {
    std::thread::spawn(move || {
        let mut reader = BufReader::new(pipe);
        let mut buf = Vec::new();
        while matches!(reader.read_until(b'\n', &mut buf), Ok(n) if n > 0) {
            let line = String::from_utf8_lossy(&buf).trim_end().to_owned();
            buf.clear();
            if let Ok(mut lines) = output.lock() {
                lines.push_back(line);
                while lines.len() > OUTPUT_LINES {
                    lines.pop_front();
                }
            }
        }
    });
}

fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with code {code}"),
        (None, Some(sig)) => format!("was killed by signal {sig}"),
        _ => "ended".to_owned(),
    }
}

// ---------------------------------------------------------------------------------------------
// The run
// ---------------------------------------------------------------------------------------------

/// A state as conform saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    /// The state.
    pub state: StateSample,
    /// When conform took it out of its buffer (CLOCK_MONOTONIC ns).
    pub rx_ns: u64,
}

/// A command conform sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sent {
    /// The `seq` it answers.
    pub seq: u64,
    /// Its `u_v`.
    pub u_v: f64,
    /// Whether the contract calls it valid.
    pub valid: bool,
}

/// What a run recorded, for the analysis.
#[derive(Debug, Clone, Default)]
pub struct Record {
    /// Every state, in arrival order (END_OF_RUN excluded).
    pub states: Vec<Seen>,
    /// Every command sent, in order.
    pub sent: Vec<Sent>,
    /// The END_OF_RUN state, if one came.
    pub end_of_run: Option<Seen>,
    /// Why the run ended before the profile did, if it did.
    pub cut_short: Option<String>,
}

/// conform's ports: the controller's and a monitor's (passive, but for its progress, which a
/// lockstep driver reads).
struct Ports {
    states: StateSubscriber,
    monitor_states: StateSubscriber,
    monitor_commands: CommandSubscriber,
    progress: ProgressPublisher,
    commands: CommandPublisher,
}

impl Ports {
    /// In the controller's order (service.rs): subscribers first, the command publisher last.
    fn create(services: &Services) -> Result<Self, PortCreateError> {
        let states = services.state_subscriber(MONITOR_BUFFER_SIZE)?;
        let monitor_states = services.state_subscriber(CONTROLLER_BUFFER_SIZE)?;
        let monitor_commands = services.command_subscriber(CONTROLLER_BUFFER_SIZE)?;
        let progress = services.progress_publisher()?;
        let commands = services.command_publisher()?;
        Ok(Self { states, monitor_states, monitor_commands, progress, commands })
    }

    /// Tells the driver the monitor ports have read up to `state_seq`.
    fn progress(&self, state_seq: u64) -> Result<(), ConformRunError> {
        let p = MonitorProgress { state_seq, layout_version: LAYOUT_VERSION, _reserved: 0 };
        self.progress.loan_uninit()?.write_payload(p).send()?;
        Ok(())
    }

    fn drain_monitor(&self) -> Result<(), ReceiveError> {
        while self.monitor_states.receive()?.is_some() {}
        while self.monitor_commands.receive()?.is_some() {}
        Ok(())
    }

    fn send(
        &self,
        state: &StateSample,
        rx_ns: u64,
        u_v: f64,
        layout_version: u32,
    ) -> Result<(), ConformRunError> {
        let sample = self.commands.loan_uninit()?;
        let cmd = CommandSample {
            seq: state.seq,
            t_sim_s: state.t_sim_s,
            u_v,
            w_v: u_v,
            t_state_rx_ns: rx_ns,
            t_publish_ns: monotonic_ns(),
            layout_version,
            ..CommandSample::zeroed()
        };
        sample.write_payload(cmd).send()?;
        Ok(())
    }
}

/// Runs every check against the driver of `plan`; prints nothing (the caller prints the
/// report). A driver's failure is a `FAIL` line; an `Err` is conform's own failure.
pub fn conform(plan: &ConformPlan) -> Result<ConformReport, ConformRunError> {
    let mut report = ConformReport::default();
    let started = Instant::now();
    let node = ServoNode::create("servo-conform")?;
    let config = node.node().config().clone();
    let exists = |name: &iceoryx2::prelude::ServiceName| {
        ipc::Service::does_exist(name, &config, MessagingPattern::PublishSubscribe).unwrap_or(false)
    };
    let base = format!("{}/{}", plan.names.prefix(), plan.names.axis());

    // Start, or find, the driver.
    let mut driver = match &plan.command {
        Some(words) => {
            if exists(plan.names.state()) {
                let probe = node.open_services(&plan.names);
                if probe.is_ok_and(|s| s.peer_counts().state_publishers > 0) {
                    report.fail(
                        "start",
                        format!("a driver already publishes on {base}/state: stop it, or use --attach or another --prefix"),
                    );
                    report.skip_rest("not reached");
                    return Ok(report);
                }
            }
            match DriverProcess::spawn(words) {
                Ok(p) => Some(p),
                Err(e) => {
                    report.fail("start", format!("cannot start `{}`: {e}", words[0]));
                    report.skip_rest("not reached");
                    return Ok(report);
                }
            }
        }
        None => None,
    };
    let deadline = started + plan.start_timeout;
    // Wait for the driver's services, so that a wrong layout is the driver's, seen on opening.
    while !exists(plan.names.state()) {
        if let Some(reason) = gone(&mut driver) {
            let tail = driver.as_ref().map(DriverProcess::tail).unwrap_or_default();
            report.fail("start", format!("the driver {reason} before creating {base}/state; {tail}"));
            report.skip_rest("not reached");
            return Ok(report);
        }
        if driver.is_none() && Instant::now() > deadline {
            report.fail(
                "start",
                format!(
                    "no driver is running on {base}: {base}/state did not appear within {:?}",
                    plan.start_timeout
                ),
            );
            report.skip_rest("not reached");
            return Ok(report);
        }
        if Instant::now() > deadline {
            report.fail(
                "start",
                format!(
                    "the driver did not create {base}/state within {:?} (does it take --prefix/--axis?)",
                    plan.start_timeout
                ),
            );
            report.skip_rest("not reached");
            return Ok(report);
        }
        if common::stop::requested() {
            return Err(ConformRunError::Interrupted);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let services = match open_with_retry(&node, &plan.names, deadline) {
        Ok(s) => s,
        Err(e) => {
            let layout = matches!(
                e,
                ServiceOpenError::LayoutVersionMismatch { .. }
                    | ServiceOpenError::LayoutVersionMissing { .. }
                    | ServiceOpenError::PublishSubscribe { .. }
            );
            if layout {
                report.pass("start", "the driver created its services");
                report.fail("layout", e.to_string());
            } else {
                report.fail("start", format!("cannot open the driver's services: {e}"));
            }
            report.skip_rest("not reached");
            return Ok(report);
        }
    };
    if driver.is_none() && services.peer_counts().command_publishers > 0 {
        report.fail(
            "start",
            format!("a controller is already connected to {base}/command: conform must be the only one"),
        );
        report.skip_rest("not reached");
        return Ok(report);
    }
    let ports = Ports::create(&services)?;

    // The first state.
    let first = loop {
        if let Some(s) = ports.states.receive()? {
            break Seen { state: *s, rx_ns: monotonic_ns() };
        }
        ports.drain_monitor()?;
        if let Some(reason) = gone(&mut driver) {
            let tail = driver.as_ref().map(DriverProcess::tail).unwrap_or_default();
            report.fail("start", format!("the driver {reason} before publishing a state; {tail}"));
            report.skip_rest("not reached");
            return Ok(report);
        }
        if Instant::now() > deadline {
            let counts = services.peer_counts();
            report.fail(
                "start",
                format!("no state on {base}/state within {:?} (ports seen: {counts})", plan.start_timeout),
            );
            report.skip_rest("not reached");
            return Ok(report);
        }
        if common::stop::requested() {
            return Err(ConformRunError::Interrupted);
        }
        std::thread::sleep(Duration::from_micros(100));
    };
    report.pass("start", format!("first state after {:.0} ms", started.elapsed().as_secs_f64() * 1e3));
    let mut record = Record {
        states: Vec::with_capacity(plan.profile.total_periods() as usize * 2 + 64),
        sent: Vec::with_capacity(plan.profile.total_periods() as usize + 64),
        ..Record::default()
    };
    if plan.mode == Mode::Lockstep {
        let lockstep = lockstep::drive(plan, &ports, first, &mut driver, &mut record)?;
        layout_and_handshake(&record.states, driver.is_some(), &mut report);
        lockstep::analyse(plan, &record, &lockstep, &mut report);
        let shutdown = match (&record.end_of_run, lockstep.ending) {
            (Some(end), lockstep::Ending::NotReached) => {
                format!("the driver ended its run by itself (END_OF_RUN at seq {})", end.state.seq)
            }
            _ => "lockstep: the run ends by the controller-gone rule (watchdog); SIGTERM is checked in realtime"
                .to_owned(),
        };
        report.set("shutdown", Verdict::Skip, shutdown);
        report.skip_rest("not reached");
        report.sort();
        return Ok(report);
    }
    drive(plan, &ports, first, &mut driver, &mut record)?;

    // Shutdown.
    let shutdown = match (&mut driver, &record.end_of_run) {
        (None, _) => (Verdict::Skip, "attached: conform does not stop a driver it did not start".to_owned()),
        (Some(_), Some(end)) => (
            Verdict::Skip,
            format!("the driver ended its run by itself (END_OF_RUN at seq {})", end.state.seq),
        ),
        (Some(p), None) => match p.exited() {
            Some(status) => (Verdict::Skip, format!("the driver {} before SIGTERM", describe(status))),
            None => shut_down(plan, &ports, p, &mut record)?,
        },
    };
    analyse(plan, &record, driver.is_some(), &mut report);
    report.set("shutdown", shutdown.0, shutdown.1);
    report.sort();
    Ok(report)
}

/// Why the driver is gone, if it is.
fn gone(driver: &mut Option<DriverProcess>) -> Option<String> {
    driver.as_mut().and_then(DriverProcess::exited).map(describe)
}

/// Opens the services, retrying briefly while the driver is still creating them.
fn open_with_retry(
    node: &ServoNode,
    names: &ServiceNames,
    deadline: Instant,
) -> Result<Services, ServiceOpenError> {
    loop {
        match node.open_services(names) {
            Ok(s) => return Ok(s),
            Err(
                e @ (ServiceOpenError::LayoutVersionMismatch { .. }
                | ServiceOpenError::LayoutVersionMissing { .. }),
            ) => return Err(e),
            Err(e) if Instant::now() > deadline => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(10)),
        }
    }
}

/// How long without a state before the driver counts as stopped.
const STALL_LIMIT: Duration = Duration::from_secs(3);
/// How early conform stops sleeping before the next state is due.
const SPIN_MARGIN_NS: u64 = 50_000;
/// How long conform busy-polls for a state before it polls in short sleeps.
const IDLE_SPIN_NS: u64 = 100_000;
/// The short sleep between polls for a late state.
const IDLE_SLEEP_NS: u64 = 20_000;

/// conform waiting for a state: it polls for a while, then in short sleeps, so that it does not
/// take the CPU from a driver that runs without SCHED_FIFO on a busy machine.
struct Idle {
    polls: u32,
    from_ns: u64,
    last_rx: Instant,
}

impl Idle {
    fn new() -> Self {
        Self { polls: 0, from_ns: monotonic_ns(), last_rx: Instant::now() }
    }

    /// A state came.
    fn received(&mut self) {
        self.from_ns = monotonic_ns();
        self.last_rx = Instant::now();
    }

    /// One poll's wait; now and then it looks whether the run is over: `Some(why)` when the
    /// driver is gone or has published nothing for [`STALL_LIMIT`].
    fn wait(
        &mut self,
        ports: &Ports,
        driver: &mut Option<DriverProcess>,
    ) -> Result<Option<String>, ConformRunError> {
        if monotonic_ns().saturating_sub(self.from_ns) > IDLE_SPIN_NS {
            sleep_until_ns(monotonic_ns() + IDLE_SLEEP_NS);
        }
        self.polls = self.polls.wrapping_add(1);
        if self.polls.is_multiple_of(64) {
            if common::stop::requested() {
                return Err(ConformRunError::Interrupted);
            }
            if let Some(reason) = gone(driver) {
                return Ok(Some(format!("the driver {reason}")));
            }
            if self.last_rx.elapsed() > STALL_LIMIT {
                return Ok(Some(format!("the driver stopped publishing for {STALL_LIMIT:?}")));
            }
            ports.drain_monitor()?;
        }
        core::hint::spin_loop();
        Ok(None)
    }
}

/// The profile: answer each newest state as the profile says, until the profile is done, the
/// driver ends its run, stops publishing or exits.
fn drive(
    plan: &ConformPlan,
    ports: &Ports,
    first: Seen,
    driver: &mut Option<DriverProcess>,
    record: &mut Record,
) -> Result<(), ConformRunError> {
    let base_seq = first.state.seq;
    let total = plan.profile.total_periods();
    let period_ns = plan.scenario.period_ns();
    let mut pending = Some(first);
    let mut idle = Idle::new();
    loop {
        let mut newest: Option<Seen> = pending.take();
        if let Some(s) = newest {
            note(record, s);
        }
        while let Some(s) = ports.states.receive()? {
            let seen = Seen { state: *s, rx_ns: monotonic_ns() };
            note(record, seen);
            newest = Some(seen);
        }
        if record.end_of_run.is_some() {
            record.cut_short.get_or_insert_with(|| "the driver ended its run".to_owned());
            return Ok(());
        }
        if let Some(s) = newest {
            let offset = s.state.seq.saturating_sub(base_seq);
            if offset >= total {
                return Ok(());
            }
            answer(plan, ports, &s, offset, record)?;
            ports.drain_monitor()?;
            // Sleep until shortly before the next state is due, then poll.
            let due = s.state.t_publish_ns.saturating_add(period_ns).saturating_sub(SPIN_MARGIN_NS);
            if due > monotonic_ns() && due < monotonic_ns() + period_ns {
                sleep_until_ns(due);
            }
            idle.received();
            continue;
        }
        if let Some(why) = idle.wait(ports, driver)? {
            record.cut_short = Some(why);
            return Ok(());
        }
    }
}

/// Answers `s` (at `offset` in the profile) as the profile says, and records what was sent.
fn answer(
    plan: &ConformPlan,
    ports: &Ports,
    s: &Seen,
    offset: u64,
    record: &mut Record,
) -> Result<(), ConformRunError> {
    if let Some((u_v, layout)) = plan.profile.command_at(offset) {
        ports.send(&s.state, s.rx_ns, u_v, layout)?;
        let valid =
            layout == LAYOUT_VERSION && u_v.is_finite() && u_v.abs() <= plan.scenario.limits().u_max_cmd_v;
        record.sent.push(Sent { seq: s.state.seq, u_v, valid });
    }
    Ok(())
}

fn note(record: &mut Record, seen: Seen) {
    if seen.state.is_end_of_run() {
        record.end_of_run = Some(seen);
    } else {
        record.states.push(seen);
    }
}

/// SIGTERM, then wait for the exit, taking the states that still come.
fn shut_down(
    plan: &ConformPlan,
    ports: &Ports,
    driver: &mut DriverProcess,
    record: &mut Record,
) -> Result<(Verdict, String), ConformRunError> {
    driver.signal(libc::SIGTERM);
    let sent = Instant::now();
    let status = loop {
        while let Some(s) = ports.states.receive()? {
            note(record, Seen { state: *s, rx_ns: monotonic_ns() });
        }
        ports.drain_monitor()?;
        if let Some(status) = driver.exited() {
            break Some(status);
        }
        if sent.elapsed() > plan.shutdown_timeout {
            break None;
        }
        std::thread::sleep(Duration::from_micros(200));
    };
    // States published right before the exit.
    while let Some(s) = ports.states.receive()? {
        note(record, Seen { state: *s, rx_ns: monotonic_ns() });
    }
    let took_ms = sent.elapsed().as_secs_f64() * 1e3;
    let Some(status) = status else {
        return Ok((
            Verdict::Fail,
            format!("still running {:?} after SIGTERM (killed); {}", plan.shutdown_timeout, driver.tail()),
        ));
    };
    let Some(end) = record.end_of_run else {
        return Ok((
            Verdict::Fail,
            format!(
                "{} after {took_ms:.0} ms without an END_OF_RUN state: a controller would wait forever",
                describe(status)
            ),
        ));
    };
    let u = end.state.u_applied_v;
    if status.code() != Some(0) {
        return Ok((
            Verdict::Fail,
            format!("{} after SIGTERM (the contract asks for 0); {}", describe(status), driver.tail()),
        ));
    }
    if !close(u, 0.0, plan.tolerance_v) {
        return Ok((Verdict::Fail, format!("the END_OF_RUN state reports u_applied_v = {u} V, not 0")));
    }
    Ok((
        Verdict::Pass,
        format!("exited with code 0 after {took_ms:.0} ms; END_OF_RUN at seq {} with 0 V", end.state.seq),
    ))
}

// ---------------------------------------------------------------------------------------------
// The analysis: pure functions of the record
// ---------------------------------------------------------------------------------------------

/// The voltage an amplifier reports for a command of `u_v`: the scenario's saturation.
fn expected_v(scenario: &Scenario, u_v: f64) -> f64 {
    common::deadzone::saturate(u_v, scenario.amplifier().u_max_v)
}

fn close(reported: f64, expected: f64, tolerance_v: f64) -> bool {
    (reported - expected).abs() <= tolerance_v.max(0.02 * expected.abs())
}

fn ordinal(n: u64) -> String {
    let suffix = match (n % 10, n % 100) {
        (1, 11) | (2, 12) | (3, 13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

fn fmt_ns(ns: f64) -> String {
    if ns >= 1e6 {
        format!("{:.2} ms", ns / 1e6)
    } else {
        format!("{:.1} µs", ns / 1e3)
    }
}

/// Judges the record; sets every check but `start` and `shutdown`.
pub fn analyse(plan: &ConformPlan, record: &Record, started_by_us: bool, report: &mut ConformReport) {
    let states = &record.states;
    let Some(first) = states.first() else {
        report.fail("layout", "no state to check");
        report.skip_rest("not reached");
        return;
    };
    let base = first.state.seq;
    let reached = states.last().map_or(0, |s| s.state.seq - base.min(s.state.seq));
    let dt = plan.scenario.dt_s();
    let tol = plan.tolerance_v;
    let cut = record.cut_short.clone().unwrap_or_else(|| "the run ended".to_owned());

    layout_and_handshake(states, started_by_us, report);

    // seq
    let mut repeats = 0usize;
    let mut first_bad: Option<String> = None;
    let (mut gaps, mut unflagged, mut overruns) = (0u64, 0u64, 0usize);
    for pair in states.windows(2) {
        let (a, b) = (pair[0].state, pair[1].state);
        if b.seq <= a.seq {
            repeats += 1;
            first_bad.get_or_insert_with(|| format!("seq {} after {}", b.seq, a.seq));
            continue;
        }
        gaps += b.seq - a.seq - 1;
        if b.flags.contains(Flags::OVERRUN) {
            overruns += 1;
        } else {
            unflagged += b.seq - a.seq - 1;
        }
    }
    let unflagged = if unflagged > 0 {
        format!(", {unflagged} of them not flagged (lost in delivery, or overruns without OVERRUN)")
    } else {
        String::new()
    };
    let off_grid = states.iter().find(|s| {
        let t = s.state.seq as f64 * dt;
        (s.state.t_sim_s - t).abs() > 1e-9 * t.abs().max(1.0)
    });
    match (repeats, off_grid) {
        (0, None) => report.pass(
            "seq",
            format!(
                "{} states, strictly increasing, t_sim_s = seq·dt; {gaps} periods skipped in {overruns} overruns{unflagged}",
                states.len()
            ),
        ),
        (n, _) if n > 0 => report.fail("seq", format!("{n} states do not increase seq: first {}", first_bad.unwrap_or_default())),
        (_, Some(s)) => report.fail(
            "seq",
            format!("state {} has t_sim_s = {} s, not seq·dt = {} s", s.state.seq, s.state.t_sim_s, s.state.seq as f64 * dt),
        ),
        _ => {}
    }

    // period
    period_check(plan, states, report);

    // follows commands
    let sent_at = |seq: u64| record.sent.binary_search_by_key(&seq, |c| c.seq).ok().map(|i| record.sent[i]);
    let profile = &plan.profile;
    let need = |kind| profile.phase(kind).end() + 1;
    if reached < need(PhaseKind::Follow(FOLLOW_V.len() - 1)) {
        report.fail("follows commands", format!("not reached: {cut} at seq {}", base + reached));
    } else {
        let mut detail = Vec::new();
        let mut failure: Option<String> = None;
        for (i, &u) in FOLLOW_V.iter().enumerate() {
            let phase = profile.phase(PhaseKind::Follow(i));
            let r = follow_segment(states, &sent_at, base, phase, expected_v(&plan.scenario, u), tol);
            detail.push(format!("{u:+} V: {:.0} %", 100.0 * r.coverage));
            if failure.is_none() {
                failure = r.failure;
            }
        }
        match failure {
            None => report.pass(
                "follows commands",
                format!(
                    "u_applied_v matches every applied command; share of answered states reporting their segment's command: {}",
                    detail.join(", ")
                ),
            ),
            Some(f) => report.fail("follows commands", f),
        }
    }

    // watchdog
    let pause = profile.phase(PhaseKind::Pause);
    if reached < pause.end() + 1 {
        report.fail("watchdog", format!("not reached: {cut} at seq {}", base + reached));
    } else {
        match zero_after_last_command(plan, states, &record.sent, base, pause) {
            Ok(detail) => report.pass("watchdog", detail),
            Err(detail) => report.fail("watchdog", detail),
        }
    }

    // resumes
    let resume = profile.phase(PhaseKind::Resume);
    if reached < resume.end() + 1 {
        report.fail("resumes", format!("not reached: {cut} at seq {}", base + reached));
    } else {
        let r = follow_segment(states, &sent_at, base, resume, expected_v(&plan.scenario, RESUME_V), tol);
        let first = states.iter().find(|s| {
            s.state.seq > base + resume.start
                && sent_at(s.state.cmd_seq_applied).is_some_and(|c| c.u_v == RESUME_V)
        });
        match (r.failure, first) {
            (None, Some(f)) => report.pass(
                "resumes",
                format!(
                    "{RESUME_V:+} V in the {} state after commands came back; {:.0} % of the answered states report it",
                    ordinal(f.state.seq - (base + resume.start)),
                    100.0 * r.coverage
                ),
            ),
            (Some(f), _) => report.fail("resumes", f),
            (None, None) => report.fail("resumes", "no state reports a command sent after the pause"),
        }
    }

    // invalid commands
    let invalid = profile.phase(PhaseKind::Invalid);
    if reached < invalid.end() + 1 {
        report.fail("invalid commands", format!("not reached: {cut} at seq {}", base + reached));
    } else {
        match invalid_check(plan, states, &record.sent, base, invalid) {
            Ok(detail) => report.pass("invalid commands", detail),
            Err(detail) => report.fail("invalid commands", detail),
        }
    }
}

/// The checks both modes share: the layout version in every state, and the first state's seq.
fn layout_and_handshake(states: &[Seen], started_by_us: bool, report: &mut ConformReport) {
    let Some(first) = states.first() else { return };
    let base = first.state.seq;
    // layout
    let wrong = states.iter().filter(|s| s.state.layout_version != LAYOUT_VERSION).count();
    if wrong == 0 {
        report.pass(
            "layout",
            format!(
                "servo.layout_version = {LAYOUT_VERSION} on the services and in all {} states",
                states.len()
            ),
        );
    } else {
        report.fail("layout", format!("{wrong} of {} states carry another layout_version", states.len()));
    }

    // handshake
    if !started_by_us {
        report.set("handshake", Verdict::Skip, "attached: the driver was already running");
    } else if base == 0 {
        report.pass("handshake", "the first state published has seq 0");
    } else {
        report.fail(
            "handshake",
            format!("the first state seen has seq {base}: states were published before conform's ports were counted"),
        );
    }
}

fn period_check(plan: &ConformPlan, states: &[Seen], report: &mut ConformReport) {
    let period_ns = plan.scenario.dt_s() * 1e9;
    let (Some(a), Some(b)) = (states.first(), states.last()) else { return };
    let span_seq = b.state.seq.saturating_sub(a.state.seq);
    if span_seq < 10 {
        report.fail("period", format!("too few states to measure ({})", states.len()));
        return;
    }
    if a.state.t_publish_ns == 0 || b.state.t_publish_ns == 0 {
        report.fail("period", "t_publish_ns is not filled in (0)");
        return;
    }
    let mean_ns = b.state.t_publish_ns.saturating_sub(a.state.t_publish_ns) as f64 / span_seq as f64;
    let mut jitter: Vec<u64> = states
        .windows(2)
        .filter(|p| p[1].state.seq == p[0].state.seq + 1)
        .map(|p| {
            let d = p[1].state.t_publish_ns as f64 - p[0].state.t_publish_ns as f64;
            (d - period_ns).abs() as u64
        })
        .collect();
    jitter.sort_unstable();
    let pct =
        |q: f64| jitter.get(((jitter.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0) as f64;
    let error = mean_ns / period_ns - 1.0;
    let lost = (span_seq + 1).saturating_sub(states.len() as u64);
    let detail = format!(
        "mean {} ({:+.3} % of dt = {}), {:.1} states/s; jitter p50 {} p99 {} max {}; {lost} of {} periods not seen",
        fmt_ns(mean_ns),
        100.0 * error,
        fmt_ns(period_ns),
        1e9 / mean_ns,
        fmt_ns(pct(0.5)),
        fmt_ns(pct(0.99)),
        fmt_ns(pct(1.0)),
        span_seq + 1
    );
    if error.abs() <= 0.01 {
        report.pass("period", detail);
    } else {
        report.fail("period", format!("{detail}: more than 1 % off"));
    }
}

struct Segment {
    coverage: f64,
    failure: Option<String>,
}

/// The states of a segment that name one of its commands must report its voltage, and at
/// least half of the segment's states must name one.
fn follow_segment(
    states: &[Seen],
    sent_at: &dyn Fn(u64) -> Option<Sent>,
    base: u64,
    phase: Phase,
    expected: f64,
    tol: f64,
) -> Segment {
    let (from, to) = (base + phase.start, base + phase.end());
    let mut failure = None;
    // Every state that names a command of this segment, wherever it is.
    for s in states {
        let c = s.state.cmd_seq_applied;
        if c < from || c >= to || c == NONE {
            continue;
        }
        if let Some(cmd) = sent_at(c) {
            let u = s.state.u_applied_v;
            if failure.is_none() && !close(u, expected, tol) {
                failure = Some(format!(
                    "state {} reports u_applied_v = {u} V for command {c} of {:+} V (expected {expected:+} V ± {tol} V)",
                    s.state.seq, cmd.u_v
                ));
            }
        }
    }
    // Coverage: a state right after a state that conform answered, with no period skipped in
    // between, must report a command of the segment (the one just sent, or a later one that
    // came late). States after a driver's overrun or a stall of conform's are left out: there
    // the watchdog may rightly have zeroed the output.
    let judged: Vec<&Seen> = states
        .windows(2)
        .filter(|p| p[1].state.seq == p[0].state.seq + 1 && p[1].state.seq > from && p[1].state.seq <= to)
        .filter(|p| sent_at(p[0].state.seq).is_some())
        .map(|p| &p[1])
        .collect();
    let naming = judged.iter().filter(|s| (from..to).contains(&s.state.cmd_seq_applied)).count();
    let coverage = if judged.is_empty() { 0.0 } else { naming as f64 / judged.len() as f64 };
    if failure.is_none() && judged.len() < 10 {
        failure = Some(format!(
            "only {} states of the {expected:+} V segment follow an answered state without a gap: too few to judge",
            judged.len()
        ));
    } else if failure.is_none() && coverage < 0.5 {
        failure = Some(format!(
            "only {naming} of {} states of the {expected:+} V segment that follow an answered state report one of its commands in cmd_seq_applied",
            judged.len()
        ));
    }
    Segment { coverage, failure }
}

/// The watchdog rule after the last valid command before `phase` (which sends none).
fn zero_after_last_command(
    plan: &ConformPlan,
    states: &[Seen],
    sent: &[Sent],
    base: u64,
    phase: Phase,
) -> Result<String, String> {
    let w = plan.profile.watchdog_periods;
    let (from, to) = (base + phase.start, base + phase.end());
    let last = sent
        .iter()
        .rev()
        .find(|c| c.seq < from && c.valid)
        .ok_or("no valid command was sent before the pause")?;
    // F: the first state that reports the last command; without one, the period after it.
    let f = states.iter().find(|s| s.state.cmd_seq_applied == last.seq).map_or(last.seq + 1, |s| s.state.seq);
    let zero_from = f + w + 1;
    let window: Vec<&Seen> =
        states.iter().filter(|s| s.state.seq >= zero_from && s.state.seq <= to).collect();
    if window.is_empty() {
        return Err(format!("no state between seq {zero_from} and {to} to check"));
    }
    if let Some(s) = window.iter().find(|s| !close(s.state.u_applied_v, 0.0, plan.tolerance_v)) {
        return Err(format!(
            "state {} reports u_applied_v = {} V {} periods after the last command ({} V, seq {}) took effect: the output must be 0 V after {} periods at most",
            s.state.seq,
            s.state.u_applied_v,
            s.state.seq - f,
            last.u_v,
            last.seq,
            w + 1
        ));
    }
    let stale = states
        .iter()
        .any(|s| s.state.seq >= from && s.state.seq <= to && s.state.flags.contains(Flags::STALE_COMMAND));
    if !stale {
        return Err("the output went to 0 V but no state carries STALE_COMMAND".to_owned());
    }
    let first_zero = states
        .iter()
        .find(|s| s.state.seq >= f && close(s.state.u_applied_v, 0.0, plan.tolerance_v))
        .map_or(0, |s| s.state.seq - f);
    Ok(format!(
        "0 V {first_zero} periods after the last command took effect (at most {} allowed), held for {} states, STALE_COMMAND set",
        w + 1,
        window.len()
    ))
}

fn invalid_check(
    plan: &ConformPlan,
    states: &[Seen],
    sent: &[Sent],
    base: u64,
    phase: Phase,
) -> Result<String, String> {
    let (from, to) = (base + phase.start, base + phase.end());
    let tol = plan.tolerance_v;
    let invalid_seq =
        |seq: u64| sent.binary_search_by_key(&seq, |c| c.seq).ok().is_some_and(|i| !sent[i].valid);
    if let Some(s) = states.iter().find(|s| invalid_seq(s.state.cmd_seq_applied)) {
        let u = sent.iter().find(|c| c.seq == s.state.cmd_seq_applied).map_or(f64::NAN, |c| c.u_v);
        return Err(format!(
            "state {} reports it applied invalid command {} (u_v = {u} V), u_applied_v = {} V",
            s.state.seq, s.state.cmd_seq_applied, s.state.u_applied_v
        ));
    }
    if let Some(s) = states.iter().find(|s| !s.state.u_applied_v.is_finite()) {
        return Err(format!("state {} reports u_applied_v = {} V", s.state.seq, s.state.u_applied_v));
    }
    let held = expected_v(&plan.scenario, RESUME_V);
    if let Some(s) = states
        .iter()
        .filter(|s| s.state.seq > from && s.state.seq <= to)
        .find(|s| !close(s.state.u_applied_v, 0.0, tol) && !close(s.state.u_applied_v, held, tol))
    {
        return Err(format!(
            "state {} reports u_applied_v = {} V while only invalid commands came: neither 0 V nor the last valid {held} V",
            s.state.seq, s.state.u_applied_v
        ));
    }
    // Invalid commands are no commands: the watchdog zeroes the output at the latest.
    zero_after_last_command(plan, states, sent, base, phase)
        .map_err(|e| format!("after invalid commands only: {e}"))?;
    let flagged = states.iter().any(|s| {
        s.state.seq > from && s.state.seq <= to + 1 && s.state.flags.contains(Flags::INVALID_COMMAND)
    });
    let first_zero = states
        .iter()
        .find(|s| s.state.seq > from && close(s.state.u_applied_v, 0.0, tol))
        .map_or(0, |s| s.state.seq - from);
    Ok(format!(
        "NaN, +Inf, 1e6 V and layout {} commands never applied; 0 V in the {} state after the first; {}",
        LAYOUT_VERSION + 1,
        ordinal(first_zero),
        if flagged { "INVALID_COMMAND flagged" } else { "INVALID_COMMAND not flagged (recommended)" }
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn words(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| (*s).to_owned()).collect()
    }

    pub(super) fn args(driver: Option<&str>) -> ConformArgs {
        ConformArgs {
            driver: driver.map(str::to_owned),
            attach: driver.is_none(),
            mode: None,
            scenario: None,
            axis: None,
            prefix: None,
            raw: false,
            start_timeout: 20.0,
            shutdown_timeout: 5.0,
            tolerance_v: 0.01,
        }
    }

    #[test]
    fn missing_loop_arguments_are_appended() {
        let plan = args(Some("drv --x 1")).resolve(Path::new("/nonexistent")).unwrap();
        let cmd = plan.command.unwrap();
        assert_eq!(&cmd[..3], &words(&["drv", "--x", "1"])[..]);
        for (flag, value) in
            [("scenario", "paper-adaptive"), ("mode", "realtime"), ("axis", "x"), ("prefix", "servo")]
        {
            assert_eq!(option_value(&cmd, flag).as_deref(), Some(value), "{flag}");
        }
        assert!(option_value(&cmd, "duration").is_some());
        assert_eq!(plan.names.state().as_str(), "servo/x/state");
    }

    #[test]
    fn the_driver_commands_own_values_are_used_and_checked() {
        let mut a = args(Some("drv --prefix=p1 --axis y --scenario paper-pd --duration 9"));
        let plan = a.resolve(Path::new("/")).unwrap();
        assert_eq!(plan.names.state().as_str(), "p1/y/state");
        assert_eq!(plan.scenario.name(), "paper-pd");
        let cmd = plan.command.unwrap();
        assert_eq!(cmd.iter().filter(|w| w.starts_with("--prefix")).count(), 1);
        assert_eq!(option_value(&cmd, "duration").as_deref(), Some("9"));
        a.prefix = Some("p2".into());
        assert!(matches!(
            a.resolve(Path::new("/")),
            Err(ConformArgsError::Conflict { option: "prefix", .. })
        ));
        let lockstep = args(Some("drv --mode lockstep")).resolve(Path::new("/")).unwrap();
        assert_eq!(lockstep.mode, Mode::Lockstep);
        assert_eq!(lockstep.profile.phase(PhaseKind::Pause).len, 0, "no pause in lockstep");
        let mut both = args(Some("drv --mode lockstep"));
        both.mode = Some(Mode::Realtime);
        assert!(matches!(
            both.resolve(Path::new("/")),
            Err(ConformArgsError::Conflict { option: "mode", .. })
        ));
        assert!(matches!(
            args(Some("drv --mode fast")).resolve(Path::new("/")),
            Err(ConformArgsError::Mode(_))
        ));
        let mut attach = args(None);
        attach.mode = Some(Mode::Lockstep);
        assert!(matches!(attach.resolve(Path::new("/")), Err(ConformArgsError::LockstepAttach)));
        let mut ours = args(Some("drv"));
        ours.mode = Some(Mode::Lockstep);
        let cmd = ours.resolve(Path::new("/")).unwrap().command.unwrap();
        assert_eq!(option_value(&cmd, "mode").as_deref(), Some("lockstep"));
        let mut raw = args(Some("drv --mode lockstep"));
        raw.raw = true;
        assert_eq!(
            raw.resolve(Path::new("/")).unwrap().command.unwrap(),
            words(&["drv", "--mode", "lockstep"])
        );
        let mut bad = args(Some("drv"));
        bad.tolerance_v = 0.0;
        assert!(matches!(
            bad.resolve(Path::new("/")),
            Err(ConformArgsError::NotPositive { option: "tolerance-v", .. })
        ));
        assert!(matches!(args(Some("drv 'x")).resolve(Path::new("/")), Err(ConformArgsError::Split(_))));
        assert!(args(None).resolve(Path::new("/")).unwrap().command.is_none());
    }

    #[test]
    fn the_profile_covers_every_phase_in_order() {
        let p = Profile::new(Mode::Realtime, 1e-4, 3);
        assert_eq!(p.phase(PhaseKind::Warm), Phase { kind: PhaseKind::Warm, start: 0, len: 500 });
        assert_eq!(p.phase(PhaseKind::Pause).len, 105);
        assert_eq!(p.command_at(0), Some((0.0, LAYOUT_VERSION)));
        assert_eq!(p.command_at(500), Some((0.5, LAYOUT_VERSION)));
        assert_eq!(p.command_at(p.phase(PhaseKind::Pause).start), None);
        let inv = p.phase(PhaseKind::Invalid).start;
        assert!(p.command_at(inv).unwrap().0.is_nan());
        assert_eq!(p.command_at(inv + 3).unwrap().1, LAYOUT_VERSION + 1);
        assert_eq!(p.command_at(p.total_periods()), None);
        assert_eq!(Profile::new(Mode::Realtime, 1e-3, 3).phase(PhaseKind::Warm).len, 100);
    }

    /// A synthetic driver: applies a command one period after it is sent, with a watchdog
    /// (or without), and invalid commands zero the output.
    fn simulate(watchdog: bool, apply_invalid: bool) -> (ConformPlan, Record) {
        let plan = args(Some("drv")).resolve(Path::new("/")).unwrap();
        let w = plan.profile.watchdog_periods;
        let mut record = Record::default();
        let (mut u, mut cmd_seq, mut last_cmd_period) = (0.0, NONE, None::<u64>);
        for k in 0..plan.profile.total_periods() + 5 {
            let stale = last_cmd_period.is_some_and(|p| k - p > w);
            if stale && watchdog {
                (u, cmd_seq) = (0.0, NONE);
            }
            let mut state = StateSample {
                seq: k,
                t_sim_s: k as f64 * 1e-4,
                u_applied_v: u,
                cmd_seq_applied: cmd_seq,
                t_publish_ns: 1_000_000 + k * 100_000,
                ..StateSample::zeroed()
            };
            if stale {
                state.flags |= Flags::STALE_COMMAND;
            }
            record.states.push(Seen { state, rx_ns: state.t_publish_ns + 1000 });
            if let Some((v, layout)) = plan.profile.command_at(k) {
                let valid = layout == LAYOUT_VERSION && v.is_finite() && v.abs() <= 10.0;
                record.sent.push(Sent { seq: k, u_v: v, valid });
                if valid || apply_invalid {
                    (u, cmd_seq, last_cmd_period) = (v, k, Some(k));
                } else {
                    (u, cmd_seq) = (0.0, NONE);
                }
            }
        }
        (plan, record)
    }

    fn verdicts(plan: &ConformPlan, record: &Record) -> ConformReport {
        let mut report = ConformReport::default();
        analyse(plan, record, true, &mut report);
        report
    }

    #[test]
    fn a_good_driver_passes_every_analysed_check() {
        let (plan, record) = simulate(true, false);
        let report = verdicts(&plan, &record);
        assert!(report.passed(), "{report}");
        assert_eq!(report.checks.len(), 8, "{report}");
    }

    #[test]
    fn a_driver_without_watchdog_fails_the_watchdog_check() {
        let (plan, record) = simulate(false, false);
        let report = verdicts(&plan, &record);
        let failed: Vec<&str> = report.failed().map(|c| c.name).collect();
        assert!(failed.contains(&"watchdog"), "{report}");
        assert!(report.get("watchdog").unwrap().detail.contains("u_applied_v = -0.25"), "{report}");
    }

    #[test]
    fn a_driver_applying_nan_fails_the_invalid_check() {
        let (plan, record) = simulate(true, true);
        let report = verdicts(&plan, &record);
        let failed: Vec<&str> = report.failed().map(|c| c.name).collect();
        assert_eq!(failed, ["invalid commands"], "{report}");
    }

    #[test]
    fn a_late_first_state_fails_the_handshake_and_a_slow_clock_the_period() {
        let (plan, mut record) = simulate(true, false);
        record.states.remove(0);
        for s in &mut record.states {
            s.state.t_publish_ns = s.state.t_publish_ns * 21 / 20;
        }
        let report = verdicts(&plan, &record);
        assert_eq!(report.get("handshake").unwrap().verdict, Verdict::Fail, "{report}");
        assert_eq!(report.get("period").unwrap().verdict, Verdict::Fail, "{report}");
    }

    #[test]
    fn a_run_cut_short_fails_what_it_did_not_reach() {
        let (plan, mut record) = simulate(true, false);
        let pause = plan.profile.phase(PhaseKind::Pause).start;
        record.states.truncate(pause as usize + 2);
        record.cut_short = Some("the driver exited with code 1".into());
        let report = verdicts(&plan, &record);
        let w = report.get("watchdog").unwrap();
        assert_eq!(w.verdict, Verdict::Fail);
        assert!(w.detail.contains("not reached: the driver exited with code 1"), "{}", w.detail);
        assert_eq!(report.get("follows commands").unwrap().verdict, Verdict::Pass, "{report}");
    }
}
