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
//! volts) if conform dies (`crate::orphan`), and its whole group is killed when conform is done
//! with it: conform never leaves a process behind.
//!
//! The parts: `plan.rs` (arguments), `process.rs` (the driver process), `run.rs` (conform's
//! ports, the realtime drive, the shutdown), `lockstep.rs` (the lockstep drive). The judge (the
//! profile, the record, the verdicts of both modes, the report's lines) is pure and
//! lives in `judge` (its submodules). This file is the start-up and the order of it all (`conform`).

pub(crate) mod judge;
mod lockstep;
mod plan;
mod process;
mod run;

pub(crate) use crate::conform::judge::realtime::analyse;
pub(crate) use crate::conform::judge::record::{Record, Seen};
pub(crate) use crate::conform::judge::report::{ConformReport, Verdict};
pub(crate) use plan::ConformPlan;
pub use plan::{ConformArgs, ConformArgsError};

use crate::conform::judge::realtime;
use crate::conform::judge::report::fmt_ns;
use common::cli::Mode;
use common::rt::monotonic_ns;
use common::service::PortIoError;
use common::service::{NodeCreateError, PortCreateError, ServiceOpenError, Services, ServoNode};
use iceoryx2::port::{LoanError, SendError};
use iceoryx2::prelude::{ipc, MessagingPattern, Service, ServiceName};
use process::DriverProcess;
use run::Ports;
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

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
    #[error("conform: {0}")]
    Io(#[from] PortIoError),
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

impl common::exit::Fault for ConformError {
    fn is_input(&self) -> bool {
        matches!(self, Self::Args(_))
    }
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

/// Runs every check against the driver of `plan`; prints nothing (the caller prints the
/// report). A driver's failure is a `FAIL` line; an `Err` is conform's own failure.
pub(crate) fn conform(plan: &ConformPlan) -> Result<ConformReport, ConformRunError> {
    let mut report = ConformReport::default();
    match check(plan, &mut report) {
        Ok(()) => report.sort(),
        Err(Halt::Failed { check, detail }) => report.fail_rest(check, detail),
        Err(Halt::Conform(e)) => return Err(e),
    }
    Ok(report)
}

/// The run, in order: start (or find) the driver, open its services, take its first state,
/// drive the profile, judge. A start-up failure halts it.
fn check(plan: &ConformPlan, report: &mut ConformReport) -> Result<(), Halt> {
    let started = Instant::now();
    let mut session = Session::new(plan, started)?;
    session.start_driver()?;
    session.wait_for_services()?;
    let services = session.open_services(report)?;
    let ports = Ports::create(&services)?;
    let first = session.first_state(&services, &ports)?;
    report.pass("start", format!("first state after {:.0} ms", started.elapsed().as_secs_f64() * 1e3));
    let mut record = Record::for_profile(&plan.profile);
    match plan.mode {
        Mode::Lockstep => {
            let lockstep = lockstep::drive(plan, &ports, first, &mut session.driver, &mut record)?;
            realtime::layout_and_handshake(&record.states, session.driver.is_some(), report);
            crate::conform::judge::lockstep::analyse(&plan.judge(), &record, &lockstep, report);
            report.set(
                "shutdown",
                Verdict::Skip,
                crate::conform::judge::lockstep::shutdown_detail(&record, &lockstep),
            );
            report.skip_rest("not reached");
        }
        Mode::Realtime => {
            run::drive(plan, &ports, first, &mut session.driver, &mut record)?;
            let (verdict, detail) = run::shutdown(plan, &ports, session.driver.as_mut(), &mut record)?;
            analyse(&plan.judge(), &record, session.driver.is_some(), report);
            report.set("shutdown", verdict, detail);
        }
    }
    Ok(())
}

/// Why [`check`] stopped early.
#[derive(Debug)]
enum Halt {
    /// A check failed before the drive: the checks not yet judged are not reached.
    Failed {
        /// The check.
        check: &'static str,
        /// Why.
        detail: String,
    },
    /// conform itself failed.
    Conform(ConformRunError),
}

/// `start` failed.
fn start_failed(detail: String) -> Halt {
    Halt::Failed { check: "start", detail }
}

/// conform's own failures halt the run as they are.
impl<E> From<E> for Halt
where
    E: Into<ConformRunError>,
{
    fn from(e: E) -> Self {
        Self::Conform(e.into())
    }
}

/// One conform run: its node, and the driver it started (kept to the end, then killed).
#[derive(Debug)]
struct Session<'a> {
    plan: &'a ConformPlan,
    node: ServoNode,
    /// The driver process, if conform started it.
    driver: Option<DriverProcess>,
    /// By when the driver must have published its first state.
    deadline: Instant,
    /// `{prefix}/{axis}`, for messages.
    base: String,
}

impl<'a> Session<'a> {
    fn new(plan: &'a ConformPlan, started: Instant) -> Result<Self, NodeCreateError> {
        Ok(Self {
            plan,
            node: ServoNode::create("servo-conform")?,
            driver: None,
            deadline: started + plan.start_timeout,
            base: format!("{}/{}", plan.names.prefix(), plan.names.axis()),
        })
    }

    fn exists(&self, name: &ServiceName) -> bool {
        let config = self.node.node().config();
        ipc::Service::does_exist(name, config, MessagingPattern::PublishSubscribe).unwrap_or(false)
    }

    /// Starts the driver command, unless another driver already publishes on the axis; with
    /// `--attach`, nothing to start.
    fn start_driver(&mut self) -> Result<(), Halt> {
        let Some(words) = &self.plan.command else { return Ok(()) };
        if self.exists(self.plan.names.state()) {
            let probe = self.node.open_services(&self.plan.names);
            if probe.is_ok_and(|s| s.peer_counts().state_publishers > 0) {
                return Err(start_failed(format!(
                    "a driver already publishes on {}/state: stop it, or use --attach or another --prefix",
                    self.base
                )));
            }
        }
        let driver = DriverProcess::spawn(words)
            .map_err(|e| start_failed(format!("cannot start `{}`: {e}", words[0])))?;
        self.driver = Some(driver);
        Ok(())
    }

    /// Waits for the driver's services, so that a wrong layout is the driver's, seen on opening.
    fn wait_for_services(&mut self) -> Result<(), Halt> {
        let (base, timeout) = (&self.base, self.plan.start_timeout);
        while !self.exists(self.plan.names.state()) {
            if let Some(reason) = process::gone(&mut self.driver) {
                let tail = self.driver.as_ref().map(DriverProcess::tail).unwrap_or_default();
                return Err(start_failed(format!(
                    "the driver {reason} before creating {base}/state; {tail}"
                )));
            }
            if self.driver.is_none() && Instant::now() > self.deadline {
                return Err(start_failed(format!(
                    "no driver is running on {base}: {base}/state did not appear within {timeout:?}"
                )));
            }
            if Instant::now() > self.deadline {
                return Err(start_failed(format!(
                    "the driver did not create {base}/state within {timeout:?} (does it take --prefix/--axis?)"
                )));
            }
            if common::stop::requested() {
                return Err(ConformRunError::Interrupted.into());
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        Ok(())
    }

    /// Opens the driver's services: a wrong layout fails `layout` (`start` passed: the services
    /// are there); an attached run also fails if a controller is connected already.
    fn open_services(&self, report: &mut ConformReport) -> Result<Services, Halt> {
        let services = run::open_with_retry(&self.node, &self.plan.names, self.deadline).map_err(|e| {
            let layout = matches!(
                e,
                ServiceOpenError::LayoutVersionMismatch { .. }
                    | ServiceOpenError::LayoutVersionMissing { .. }
                    | ServiceOpenError::PublishSubscribe { .. }
            );
            if layout {
                report.pass("start", "the driver created its services");
                Halt::Failed { check: "layout", detail: e.to_string() }
            } else {
                start_failed(format!("cannot open the driver's services: {e}"))
            }
        })?;
        if self.driver.is_none() && services.peer_counts().command_publishers > 0 {
            return Err(start_failed(format!(
                "a controller is already connected to {}/command: conform must be the only one",
                self.base
            )));
        }
        Ok(services)
    }

    /// Waits for the driver's first state.
    fn first_state(&mut self, services: &Services, ports: &Ports) -> Result<Seen, Halt> {
        loop {
            if let Some(s) = ports.states.receive()? {
                return Ok(Seen { state: *s, rx_ns: monotonic_ns() });
            }
            ports.drain_monitor()?;
            if let Some(reason) = process::gone(&mut self.driver) {
                let tail = self.driver.as_ref().map(DriverProcess::tail).unwrap_or_default();
                return Err(start_failed(format!("the driver {reason} before publishing a state; {tail}")));
            }
            if Instant::now() > self.deadline {
                let counts = services.peer_counts();
                return Err(start_failed(format!(
                    "no state on {}/state within {:?} (ports seen: {counts})",
                    self.base, self.plan.start_timeout
                )));
            }
            if common::stop::requested() {
                return Err(ConformRunError::Interrupted.into());
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
}
