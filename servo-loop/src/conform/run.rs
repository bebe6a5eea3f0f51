//! Driving the driver: conform's ports, the realtime profile (answer each newest state as the
//! profile says), and the shutdown. What was seen and sent goes into a [`Record`] for the judge
//! (`crate::conform::judge::realtime`).

use super::plan::ConformPlan;
use super::process::{self, describe, DriverProcess};
use super::ConformRunError;
use crate::conform::judge::realtime::close;
use crate::conform::judge::record::{Record, Seen, Sent};
use crate::conform::judge::report::Verdict;
use common::rt::{monotonic_ns, sleep_until_ns};
use common::sample::{CommandSample, Flags, MonitorProgress, StateSample, LAYOUT_VERSION};
use common::service::PortIoError;
use common::service::{
    CommandPublisher, CommandSubscriber, PortCreateError, ProgressPublisher, ServiceNames, ServiceOpenError,
    Services, ServoNode, StateSubscriber, CONTROLLER_BUFFER_SIZE, MONITOR_BUFFER_SIZE,
};
use common::validate::is_valid_command;
use std::time::{Duration, Instant};

/// conform's ports: the controller's and a monitor's (passive, but for its progress, which a
/// lockstep driver reads).
pub(super) struct Ports {
    /// The driver's states, as the controller takes them.
    pub(super) states: StateSubscriber,
    monitor_states: StateSubscriber,
    monitor_commands: CommandSubscriber,
    progress: ProgressPublisher,
    commands: CommandPublisher,
}

impl Ports {
    /// In the controller's order (service/mod.rs): subscribers first, the command publisher last.
    pub(super) fn create(services: &Services) -> Result<Self, PortCreateError> {
        let states = services.state_subscriber(MONITOR_BUFFER_SIZE)?;
        let monitor_states = services.state_subscriber(CONTROLLER_BUFFER_SIZE)?;
        let monitor_commands = services.command_subscriber(CONTROLLER_BUFFER_SIZE)?;
        let progress = services.progress_publisher()?;
        let commands = services.command_publisher()?;
        Ok(Self { states, monitor_states, monitor_commands, progress, commands })
    }

    /// Tells the driver the monitor ports have read up to `state_seq`.
    pub(super) fn progress(&self, state_seq: u64) -> Result<(), ConformRunError> {
        let p = MonitorProgress { state_seq, layout_version: LAYOUT_VERSION, _reserved: 0 };
        self.progress.loan_uninit()?.write_payload(p).send()?;
        Ok(())
    }

    /// Empties the monitor ports' buffers (they only listen).
    pub(super) fn drain_monitor(&self) -> Result<(), PortIoError> {
        while self.monitor_states.receive()?.is_some() {}
        while self.monitor_commands.receive()?.is_some() {}
        Ok(())
    }

    /// Sends the answer to `state` (taken at `rx_ns`); returns what it sent.
    fn send(
        &self,
        state: &StateSample,
        rx_ns: u64,
        u_v: f64,
        layout_version: u32,
    ) -> Result<CommandSample, ConformRunError> {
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
        Ok(cmd)
    }
}

/// Opens the services, retrying briefly while the driver is still creating them.
pub(super) fn open_with_retry(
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

/// How long without a state before the driver counts as stopped: the controller's own limit
/// (longer than the longest pause of a correct lockstep driver, which waits for a slow monitor).
const STALL_LIMIT: Duration = common::timeouts::LOCKSTEP_STATE_TIMEOUT;
/// How early conform stops sleeping before the next state is due.
const SPIN_MARGIN_NS: u64 = 50_000;
/// How long conform busy-polls for a state before it polls in short sleeps.
const IDLE_SPIN_NS: u64 = 100_000;
/// The short sleep between polls for a late state.
const IDLE_SLEEP_NS: u64 = 20_000;

/// conform waiting for a state: it polls for a while, then in short sleeps, so that it does not
/// take the CPU from a driver that runs without SCHED_FIFO on a busy machine.
pub(super) struct Idle {
    polls: u32,
    from_ns: u64,
    last_rx: Instant,
}

impl Idle {
    pub(super) fn new() -> Self {
        Self { polls: 0, from_ns: monotonic_ns(), last_rx: Instant::now() }
    }

    /// A state came.
    pub(super) fn received(&mut self) {
        self.from_ns = monotonic_ns();
        self.last_rx = Instant::now();
    }

    /// One poll's wait; now and then it looks whether the run is over: `Some(why)` when the
    /// driver is gone or has published nothing for [`STALL_LIMIT`].
    pub(super) fn wait(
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
            if let Some(reason) = process::gone(driver) {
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
pub(super) fn drive(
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

/// Answers `s` (at `offset` in the profile) as the profile says — but a state of a drive that is
/// not enabled with 0 V, as the controller does — and records what was sent, valid or not by
/// the contract's own rule.
pub(super) fn answer(
    plan: &ConformPlan,
    ports: &Ports,
    s: &Seen,
    offset: u64,
    record: &mut Record,
) -> Result<(), ConformRunError> {
    if let Some((u_v, layout)) = plan.profile.command_at(offset) {
        let drive_not_enabled = s.state.flags.intersects(Flags::DRIVE_NOT_ENABLED);
        let (u_v, layout) = if drive_not_enabled { (0.0, LAYOUT_VERSION) } else { (u_v, layout) };
        let sent = ports.send(&s.state, s.rx_ns, u_v, layout)?;
        let valid = is_valid_command(&sent, plan.scenario.limits().u_max_cmd_v);
        record.sent.push(Sent { seq: s.state.seq, u_v, valid, drive_not_enabled });
    }
    Ok(())
}

/// Records a state: END_OF_RUN apart.
pub(super) fn note(record: &mut Record, seen: Seen) {
    if seen.state.is_end_of_run() {
        record.end_of_run = Some(seen);
    } else {
        record.states.push(seen);
    }
}

/// The `shutdown` check of a realtime run: skipped when attached, when the driver ended its
/// run or exited by itself; otherwise [`terminate`].
pub(super) fn shutdown(
    plan: &ConformPlan,
    ports: &Ports,
    driver: Option<&mut DriverProcess>,
    record: &mut Record,
) -> Result<(Verdict, String), ConformRunError> {
    Ok(match (driver, &record.end_of_run) {
        (None, _) => (Verdict::Skip, "attached: conform does not stop a driver it did not start".to_owned()),
        (Some(_), Some(end)) => (
            Verdict::Skip,
            format!("the driver ended its run by itself (END_OF_RUN at seq {})", end.state.seq),
        ),
        (Some(p), None) => match p.exited() {
            Some(status) => (Verdict::Skip, format!("the driver {} before SIGTERM", describe(status))),
            None => terminate(plan, ports, p, record)?,
        },
    })
}

/// SIGTERM, then wait for the exit, taking the states that still come.
fn terminate(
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
    if let Some(why) = record.end_seq_fault(false) {
        return Ok((Verdict::Fail, why));
    }
    Ok((
        Verdict::Pass,
        format!("exited with code 0 after {took_ms:.0} ms; END_OF_RUN at seq {} with 0 V", end.state.seq),
    ))
}
