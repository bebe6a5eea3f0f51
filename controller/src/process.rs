//! The controller process's loop: wait for a state, step the law, publish the command.
//!
//! It reacts to states; it never runs a clock of its own (the driver is the clock master). The
//! reference is evaluated at the state's own `t_sim_s`, so lockstep is deterministic.

use crate::{respond, ControlLaw, Law};
use common::cli::Mode;
use common::config::{Scenario, WaitKind};
use common::rt::{apply_rt, monotonic_ns, sleep_until_ns, RtReport, RtSettings};
use common::sample::{flags, CommandSample, StateSample, LAYOUT_VERSION};
use common::service::{
    CommandPublisher, EventListener, NodeCreateError, PeerCounts, PeersWaitError, PortCreateError,
    ServiceNames, ServiceOpenError, ServoNode, StateSubscriber, CONTROLLER_BUFFER_SIZE,
};
use common::trajectory::Trajectory;
use iceoryx2::port::listener::ListenerWaitError;
use iceoryx2::port::{LoanError, ReceiveError, SendError};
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
    /// States answered with a command.
    pub answered: u64,
    /// States skipped because a newer one was already waiting (the controller fell behind).
    pub skipped: u64,
    /// States rejected (wrong layout, non-finite, `seq` not increasing).
    pub rejected: u64,
    /// The run ended on a stop request rather than the driver's end of run.
    pub stopped_early: bool,
    /// What the real-time settings did.
    pub rt: RtReport,
}

/// Why a controller run failed.
#[derive(Debug, thiserror::Error)]
pub enum ControllerRunError {
    /// The node could not be created.
    #[error(transparent)]
    Node(#[from] NodeCreateError),
    /// The services could not be opened (a layout version mismatch lands here).
    #[error(transparent)]
    Open(#[from] ServiceOpenError),
    /// A port could not be created.
    #[error(transparent)]
    Port(#[from] PortCreateError),
    /// No driver appeared in time.
    #[error(transparent)]
    Wait(#[from] PeersWaitError),
    /// Receiving states failed.
    #[error("cannot receive states: {0}")]
    Receive(#[from] ReceiveError),
    /// Loaning a command sample failed.
    #[error("cannot loan a command sample: {0}")]
    Loan(#[from] LoanError),
    /// Sending a command failed.
    #[error("cannot send a command: {0}")]
    Send(#[from] SendError),
    /// Waiting on the state event failed.
    #[error("cannot wait on the state event: {0}")]
    Listen(#[from] ListenerWaitError),
}

/// Whether a state may reach the law.
#[inline]
pub fn is_valid_state(s: &StateSample, last_seq: Option<u64>) -> bool {
    s.layout_version == LAYOUT_VERSION
        && s.theta_rad.is_finite()
        && s.omega_rad_s.is_finite()
        && s.t_sim_s.is_finite()
        && last_seq.is_none_or(|last| s.seq > last)
}

struct Ports {
    states: StateSubscriber,
    listener: Option<EventListener>,
}

/// Runs the controller until the driver's end of run or a stop request.
pub fn run(scenario: &Scenario, opts: &ControllerOptions) -> Result<ControllerSummary, ControllerRunError> {
    let node = ServoNode::create("controller")?;
    let services = node.open_services(&opts.names)?;
    // Order matters (service.rs): state subscriber, then listener, then the command publisher
    // the driver's handshake waits for, which proves the ports before it are registered. A
    // monitor that joins later is connected by the publisher's next send.
    let states = services.state_subscriber(CONTROLLER_BUFFER_SIZE)?;
    let listener = match opts.wait {
        WaitKind::Event => Some(services.state_listener()?),
        WaitKind::Spin | WaitKind::Hybrid => None,
    };
    let commands = services.command_publisher()?;
    let mut ports = Ports { states, listener };
    services.wait_for_peers(
        PeerCounts { state_publishers: 1, ..PeerCounts::NONE },
        Instant::now() + opts.start_timeout,
    )?;
    let mut summary = ControllerSummary { rt: apply_rt(&opts.rt), ..Default::default() };
    if let Some(line) = summary.rt.warning_line("controller") {
        eprintln!("{line}");
    }
    let mut law = Law::new(scenario.controller(), scenario.dt_s());
    let trajectory = *scenario.reference();
    let period_ns = scenario.period_ns();
    let hybrid = opts.wait == WaitKind::Hybrid && opts.mode == Mode::Realtime;
    let mut last_seq: Option<u64> = None;
    let mut next_due_ns: Option<u64> = None;
    loop {
        if hybrid {
            if let Some(due) = next_due_ns {
                let wake = due.saturating_sub(opts.spin_margin_ns);
                if monotonic_ns() < wake {
                    sleep_until_ns(wake);
                }
            }
        }
        let Some(state) = next_state(&mut ports, &mut summary, period_ns)? else {
            summary.stopped_early = true;
            break;
        };
        let rx_ns = monotonic_ns();
        if state.is_end_of_run() {
            break;
        }
        if !is_valid_state(&state, last_seq) {
            summary.rejected += 1;
            continue;
        }
        last_seq = Some(state.seq);
        next_due_ns = Some(state.t_publish_ns + period_ns);
        answer(&commands, &mut law, &trajectory, &state, rx_ns)?;
        summary.answered += 1;
        if summary.answered == 1 {
            common::alloc_count::loop_started();
        }
    }
    common::alloc_count::loop_finished();
    Ok(summary)
}

/// Waits for states and returns the newest (older ones waiting behind it are skipped), or
/// `None` on a stop request.
#[inline]
fn next_state(
    ports: &mut Ports,
    summary: &mut ControllerSummary,
    period_ns: u64,
) -> Result<Option<StateSample>, ControllerRunError> {
    let mut polls = 0u32;
    loop {
        let mut newest: Option<StateSample> = None;
        while let Some(sample) = ports.states.receive()? {
            if newest.is_some() {
                summary.skipped += 1;
            }
            newest = Some(*sample);
        }
        if newest.is_some() {
            return Ok(newest);
        }
        if let Some(listener) = &ports.listener {
            listener.timed_wait(|_| {}, Duration::from_nanos(period_ns.max(1_000) * 10))?;
        } else {
            polls = polls.wrapping_add(1);
            if !polls.is_multiple_of(4096) {
                core::hint::spin_loop();
                continue;
            }
        }
        if common::stop::requested() {
            return Ok(None);
        }
    }
}

/// Steps the law on `state` and publishes the command, zero-copy.
#[inline]
fn answer<L: ControlLaw>(
    publisher: &CommandPublisher,
    law: &mut L,
    trajectory: &Trajectory,
    state: &StateSample,
    rx_ns: u64,
) -> Result<(), ControllerRunError> {
    let mut cmd: CommandSample = respond(law, trajectory, state, true);
    cmd.t_state_rx_ns = rx_ns;
    cmd.flags &= !flags::SAFE_OUTPUT;
    common::alloc_count::note_loan();
    let sample = publisher.loan_uninit()?;
    cmd.t_publish_ns = monotonic_ns();
    sample.write_payload(cmd).send()?;
    Ok(())
}
