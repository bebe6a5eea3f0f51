//! The controller process's loop: wait for a state, step the law, publish the command.
//!
//! It reacts to states; it never runs a clock of its own (the driver is the clock master). The
//! reference is evaluated at the state's own `t_sim_s`, so lockstep is deterministic.

use crate::supervisor::{ControllerCounters, Reply, Supervisor};
use common::cli::Mode;
use common::config::{Scenario, WaitKind};
use common::role::{self, Role};
use common::rt::{apply_rt, monotonic_ns, sleep_until_ns, RtReport, RtSettings};
use common::sample::{CommandSample, StateSample};
use common::service::{
    self, EventListener, LoanedPublisher, PeerCounts, PortIoError, ServiceNames, Services, ServoNode,
    SetupError, StateSubscriber, CONTROLLER_BUFFER_SIZE,
};
use common::status::StatusReporter;
use std::time::{Duration, Instant};

/// How the controller runs.
#[derive(Debug, Clone)]
pub struct ControllerOptions {
    /// The services of the axis.
    pub names: ServiceNames,
    /// lockstep or realtime (hybrid waiting needs a period to sleep through).
    pub mode: Mode,
    /// How to wait for states.
    pub wait: WaitKind,
    /// hybrid: stop sleeping this long before the next state is due (ns).
    pub spin_margin_ns: u64,
    /// How long to wait for the driver at start-up.
    pub start_timeout: Duration,
    /// Core, SCHED_FIFO, mlockall.
    pub rt: RtSettings,
}

/// What a controller run did.
#[derive(Debug, Clone, Default)]
pub struct ControllerSummary {
    /// What the supervisor counted: answered, skipped, rejected, stale, restarts, law resets.
    pub counters: ControllerCounters,
    /// The run ended on a stop request rather than the driver's end of run.
    pub stopped_early: bool,
    /// Commands published that reached no subscriber (iceoryx2's `send` counted none: the
    /// driver's command subscriber is not connected to this publisher). Lost: no one waits
    /// for them.
    pub undelivered: u64,
    /// Spells of [`SILENT_AFTER_STATES`] states or more received in a row with no command
    /// reaching a subscriber: the controller sees the driver, the driver does not hear it.
    pub silent_spells: u64,
    /// What the real-time settings did.
    pub rt: RtReport,
}

/// States received in a row without a command reaching a subscriber that make a silent spell
/// ([`ControllerSummary::silent_spells`]): more than the default watchdog of 3 periods, so a
/// realtime driver has gone safe by then.
pub const SILENT_AFTER_STATES: u64 = 8;

impl ControllerSummary {
    /// The counters for the run's status report.
    pub fn report_counters(&self) -> [(&'static str, u64); 10] {
        let c = &self.counters;
        [
            ("answered", c.answered),
            ("skipped", c.skipped),
            ("rejected", c.rejected),
            ("stale_trips", c.stale_trips),
            ("driver_restarts", c.driver_restarts),
            ("law_resets", c.law_resets),
            ("drive_not_enabled", c.drive_not_enabled),
            ("stopped_early", u64::from(self.stopped_early)),
            ("undelivered_commands", self.undelivered),
            ("silent_spells", self.silent_spells),
        ]
    }
}

/// Why a controller run failed.
#[derive(Debug, thiserror::Error)]
pub enum ControllerRunError {
    /// Start-up failed: node, services, role, ports or the wait for the driver.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// An iceoryx2 call of the loop failed.
    #[error(transparent)]
    Io(#[from] PortIoError),
}

impl common::exit::Fault for ControllerRunError {
    /// A peer of another layout version, or the role already held: the user must act first.
    fn is_input(&self) -> bool {
        matches!(self, Self::Setup(e) if e.is_input())
    }
}

struct Ports {
    states: StateSubscriber,
    listener: Option<EventListener>,
    /// Lockstep: an idle poll gives the CPU away now and then ([`common::rt::lockstep_idle`]).
    lockstep: bool,
}

/// Start-up: the controller's place on the axis and its ports, in the order the driver's
/// handshake relies on (service/mod.rs): state subscriber, then listener, then the command
/// publisher the driver waits for, which proves the ports before it are registered. A monitor
/// that joins later is connected by the publisher's next send.
fn start(
    opts: &ControllerOptions,
) -> Result<(ServoNode, Services, Ports, LoanedPublisher<CommandSample>), SetupError> {
    let (node, services) = service::join("controller", &opts.names, Some(Role::Controller))?;
    let states = services.state_subscriber(CONTROLLER_BUFFER_SIZE)?;
    let listener = match opts.wait {
        WaitKind::Event => Some(services.state_listener()?),
        WaitKind::Spin | WaitKind::Hybrid => None,
    };
    // The command service takes one publisher: of two controllers racing, exactly one gets it.
    let commands = services.command_publisher().map_err(|e| {
        if e.is_publisher_limit() {
            SetupError::from(role::held(&services, Role::Controller, &node))
        } else {
            e.into()
        }
    })?;
    services.wait_for_peers(
        PeerCounts { state_publishers: 1, ..PeerCounts::NONE },
        Instant::now() + opts.start_timeout,
    )?;
    // The next command's sample is loaned while the controller waits for the state it answers.
    Ok((
        node,
        services,
        Ports { states, listener, lockstep: opts.mode == Mode::Lockstep },
        LoanedPublisher::new(commands),
    ))
}

/// Runs the controller until the driver's end of run or a stop request.
pub fn run(scenario: &Scenario, opts: &ControllerOptions) -> Result<ControllerSummary, ControllerRunError> {
    // The node lives as long as its ports.
    let (_node, services, mut ports, mut commands) = start(opts)?;
    let status = StatusReporter::new(&services, "controller");
    let mut summary = ControllerSummary { rt: apply_rt(&opts.rt), ..Default::default() };
    if let Some(line) = summary.rt.warning_line("controller") {
        eprintln!("{line}");
    }
    status.rt(&summary.rt);
    let mut supervisor = Supervisor::new(scenario);
    let period_ns = scenario.period_ns();
    let hybrid = opts.wait == WaitKind::Hybrid && opts.mode == Mode::Realtime;
    // How long without a state before going safe: the watchdog in realtime; in lockstep, where
    // a period has no wall-clock length, long enough for any scheduling hiccup.
    let stale_after_ns = match opts.mode {
        Mode::Realtime => u64::from(scenario.loop_config().watchdog_periods) * period_ns,
        Mode::Lockstep => common::timeouts::LOCKSTEP_STATE_TIMEOUT.as_nanos() as u64,
    };
    let mut next_due_ns: Option<u64> = None;
    let mut last_rx_ns = monotonic_ns();
    let first_state_line_ns = match opts.mode {
        Mode::Realtime => NO_FIRST_STATE_LINE_NS,
        Mode::Lockstep => stale_after_ns,
    };
    let mut silence = Silence::new(last_rx_ns, first_state_line_ns);
    loop {
        commands.prepare()?;
        if hybrid {
            if let Some(due) = next_due_ns {
                let wake = due.saturating_sub(opts.spin_margin_ns);
                if monotonic_ns() < wake {
                    sleep_until_ns(wake);
                }
            }
        }
        // While stale, look once per period (after the hybrid sleep) instead of spinning.
        let stale_at_ns = if supervisor.is_stale() { monotonic_ns() } else { last_rx_ns + stale_after_ns };
        let state = match next_state(&mut ports, &mut supervisor, stale_at_ns)? {
            Next::State(state) => state,
            Next::Stop => {
                summary.stopped_early = true;
                break;
            }
            Next::Stale => {
                // The driver is gone or hung: say so once, with a safe command; nothing is
                // learnt until states return.
                if let Some(cmd) = supervisor.on_silence() {
                    let reached = publish(&mut commands, cmd, monotonic_ns())?;
                    silence.on_sent(reached, None, &mut summary);
                }
                silence.on_no_state(monotonic_ns(), &services);
                // Look again once a period, sleeping in between (a FIFO thread must not spin).
                next_due_ns = Some(monotonic_ns() + period_ns + opts.spin_margin_ns);
                continue;
            }
        };
        let rx_ns = monotonic_ns();
        let before = *supervisor.counters();
        let reached = match supervisor.on_state(&state) {
            Reply::Finish => break,
            Reply::Send(cmd) => Some(publish(&mut commands, cmd, rx_ns)?),
            Reply::Nothing => None,
        };
        silence.on_state(reached, &state, &mut summary);
        last_rx_ns = rx_ns;
        // The next state is due on the driver's deadline grid, not one period after this one
        // was published: a late wake-up of the driver must not make the controller late too.
        let base_ns = if state.t_deadline_ns != 0 { state.t_deadline_ns } else { state.t_publish_ns };
        next_due_ns = Some(base_ns + period_ns);
        if supervisor.counters() != &before {
            report_events(&before, supervisor.counters(), &state);
        }
    }
    summary.counters = *supervisor.counters();
    common::alloc_count::loop_finished();
    status.counters(&summary.report_counters());
    Ok(summary)
}

/// The one-off lines of a state that changed a rare counter (restart, first law reset), and
/// the end of start-up at the first answer.
#[cold]
fn report_events(before: &ControllerCounters, now: &ControllerCounters, state: &StateSample) {
    if now.answered == 1 && before.answered == 0 {
        common::alloc_count::loop_started();
    }
    if now.driver_restarts > before.driver_restarts {
        eprintln!("controller: the driver restarted (state {}); resuming", state.seq);
    }
    if now.law_resets == 1 && before.law_resets == 0 {
        eprintln!(
            "controller: the law diverged at step {} (output or estimates not finite); \
             zero volts, estimates reset and frozen until |s_Δ| is back within the \
             Euler limit (counted as law_resets)",
            state.seq
        );
    }
}

/// What waiting for a state brought.
enum Next {
    /// The newest state.
    State(StateSample),
    /// None came before the deadline.
    Stale,
    /// A stop was requested.
    Stop,
}

/// Publishes `cmd`, zero-copy, in the sample loaned ahead, stamped with the state's arrival
/// `rx_ns` and the time of publication; returns how many subscribers it reached.
#[inline]
fn publish(
    commands: &mut LoanedPublisher<CommandSample>,
    mut cmd: CommandSample,
    rx_ns: u64,
) -> Result<usize, ControllerRunError> {
    cmd.t_state_rx_ns = rx_ns;
    Ok(commands.send(cmd, |cmd| cmd.t_publish_ns = monotonic_ns())?)
}

/// Realtime: how long without any state after start-up before the controller says what it
/// waits on. A realtime driver's first state comes 10 periods after its handshake plus its own
/// start-up (mlockall, mapping the peers' segments: 10–50 ms here), so half a second is well
/// clear of a normal start and within a `faults` kill-controller run (killed 0.3–1.2 s in).
/// Lockstep says so at its stale limit.
const NO_FIRST_STATE_LINE_NS: u64 = 500_000_000;

/// Watches for a loop that does not close on the controller's side: commands that reach no
/// subscriber, states seen while nothing reaches the driver, no state at all. Each kind of
/// event is counted and gets one stderr line per run; plain integers in the loop, the lines
/// in `#[cold]` functions.
struct Silence {
    /// States received in a row since a command last reached a subscriber.
    unheard: u64,
    /// The first state of the current run of `unheard` ones.
    unheard_since: u64,
    /// When the loop started, until the first state.
    started_ns: u64,
    /// How long without a first state before the line.
    first_state_line_ns: u64,
    /// A state has come.
    seen_state: bool,
    /// Lines already written: undelivered, silent spell, no first state.
    said: [bool; 3],
}

impl Silence {
    fn new(now_ns: u64, first_state_line_ns: u64) -> Self {
        Self {
            unheard: 0,
            unheard_since: 0,
            started_ns: now_ns,
            first_state_line_ns,
            seen_state: false,
            said: [false; 3],
        }
    }

    /// A command answering `state` (or none, `None`) reached `reached` subscribers.
    #[inline]
    fn on_sent(&mut self, reached: usize, state: Option<&StateSample>, summary: &mut ControllerSummary) {
        if reached == 0 {
            summary.undelivered += 1;
            if !self.said[0] {
                self.said[0] = true;
                say_undelivered(state.map(|s| s.seq));
            }
        } else {
            self.unheard = 0;
        }
    }

    /// `state` was answered by a command that reached `reached` subscribers, or by none.
    #[inline]
    fn on_state(&mut self, reached: Option<usize>, state: &StateSample, summary: &mut ControllerSummary) {
        self.seen_state = true;
        if self.unheard == 0 {
            self.unheard_since = state.seq;
        }
        self.unheard += 1;
        if let Some(reached) = reached {
            self.on_sent(reached, Some(state), summary);
        }
        if self.unheard == SILENT_AFTER_STATES {
            summary.silent_spells += 1;
            if !self.said[1] {
                self.said[1] = true;
                say_silent(self.unheard_since, state.seq);
            }
        }
    }

    /// No state came within the stale limit.
    #[inline]
    fn on_no_state(&mut self, now_ns: u64, services: &Services) {
        let waited_ns = now_ns.saturating_sub(self.started_ns);
        if !self.seen_state && !self.said[2] && waited_ns >= self.first_state_line_ns {
            self.said[2] = true;
            say_no_first_state(waited_ns, services);
        }
    }
}

#[cold]
fn say_undelivered(seq: Option<u64>) {
    match seq {
        Some(seq) => eprintln!(
            "controller: the command answering state {seq} reached no subscriber: the driver's \
             command subscriber is not connected (counted as undelivered_commands)"
        ),
        None => eprintln!(
            "controller: the STALE_STATE command reached no subscriber (counted as undelivered_commands)"
        ),
    }
}

#[cold]
fn say_silent(from: u64, to: u64) {
    eprintln!(
        "controller: states {from}..={to} received and no command reached a subscriber: the loop \
         does not close (counted as silent_spells)"
    );
}

/// Start-up only (no state has come yet): `peer_counts` allocates.
#[cold]
fn say_no_first_state(waited_ns: u64, services: &Services) {
    eprintln!(
        "controller: no state {:.1} s after the driver's state publisher appeared; still waiting \
         on the state subscriber (registered now: {})",
        waited_ns as f64 * 1e-9,
        services.peer_counts()
    );
}

/// Waits for states until `stale_at_ns` and returns the newest; an older one waiting behind it
/// is skipped (the controller fell behind), and counted as rejected if it was invalid anyway.
#[inline]
fn next_state(
    ports: &mut Ports,
    supervisor: &mut Supervisor,
    stale_at_ns: u64,
) -> Result<Next, ControllerRunError> {
    let mut polls = 0u32;
    loop {
        let mut newest: Option<StateSample> = None;
        while let Some(sample) = ports.states.receive()? {
            if let Some(older) = newest {
                supervisor.on_skipped(&older);
            }
            newest = Some(*sample);
        }
        if let Some(state) = newest {
            return Ok(Next::State(state));
        }
        if let Some(listener) = &ports.listener {
            let left = stale_at_ns.saturating_sub(monotonic_ns()).max(1_000);
            listener.timed_wait(Duration::from_nanos(left))?;
        } else {
            polls = polls.wrapping_add(1);
            if ports.lockstep {
                // The driver may be waiting for this very core (lockstep_idle says why).
                common::rt::lockstep_idle(polls);
            } else {
                core::hint::spin_loop();
            }
            if !polls.is_multiple_of(256) {
                continue;
            }
        }
        if common::stop::requested() {
            return Ok(Next::Stop);
        }
        if monotonic_ns() >= stale_at_ns {
            return Ok(Next::Stale);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(seq: u64) -> StateSample {
        StateSample { seq, ..StateSample::zeroed() }
    }

    #[test]
    fn commands_that_reach_no_one_are_counted_and_a_long_run_of_them_is_a_silent_spell() {
        let mut summary = ControllerSummary::default();
        let mut silence = Silence::new(0, NO_FIRST_STATE_LINE_NS);
        silence.on_state(Some(2), &state(0), &mut summary);
        for seq in 1..=SILENT_AFTER_STATES {
            silence.on_state(Some(0), &state(seq), &mut summary);
        }
        assert_eq!((summary.undelivered, summary.silent_spells), (SILENT_AFTER_STATES, 1));
        silence.on_state(Some(0), &state(100), &mut summary);
        assert_eq!(summary.silent_spells, 1, "one spell, counted once");
        silence.on_state(Some(1), &state(101), &mut summary);
        for seq in 102..102 + SILENT_AFTER_STATES - 1 {
            silence.on_state(None, &state(seq), &mut summary);
        }
        assert_eq!(summary.silent_spells, 1, "a delivered command ended the spell; 7 unanswered are not one");
        silence.on_state(None, &state(200), &mut summary);
        assert_eq!((summary.undelivered, summary.silent_spells), (SILENT_AFTER_STATES + 1, 2));
    }
}
