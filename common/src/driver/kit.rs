//! The driver kit: [`run_driver`], the loop every driver gets — start-up and the handshake, the
//! clock, the state publisher, command reception through the gate, the watchdog, the status
//! reports and the end-of-run state — in lockstep and in realtime.

use super::{Driver, Injection};
use crate::cli::Mode;
use crate::gate::{CommandGate, CommandVerdict, GateMode};
use crate::ktrace::{BreachMetric, TraceBreak};
use crate::role::{self, Role};
use crate::rt::{apply_rt, monotonic_ns, wait_until_ns, PeriodicClock, RtReport, RtSettings, WaitStrategy};
use crate::sample::{CommandSample, Flags, StateSample, NONE};
use crate::service::{
    self, CommandSubscriber, EventNotifier, LoanedPublisher, PeerCounts, PortIoError, ProgressSubscriber,
    ServiceNames, Services, ServoNode, SetupError, CONTROLLER_BUFFER_SIZE,
};
use crate::status::StatusReporter;
use iceoryx2::port::update_connections::{ConnectionFailure, UpdateConnections};
use std::time::{Duration, Instant};

/// How [`run_driver`] runs.
#[derive(Debug, Clone)]
pub struct DriverOptions {
    /// The iceoryx2 node name (e.g. `plant-sim`).
    pub node_name: String,
    /// lockstep or realtime.
    pub mode: Mode,
    /// The services of the axis.
    pub names: ServiceNames,
    /// Periods to run; the state after the last one carries `END_OF_RUN`.
    pub steps: u64,
    /// The period dt (s).
    pub dt_s: f64,
    /// A command older than this many periods makes the output zero (realtime).
    pub watchdog_periods: u32,
    /// Wait for a monitor at start-up (two state subscribers, two command subscribers).
    pub wait_for_monitor: bool,
    /// How long to wait for the peers at start-up.
    pub start_timeout: Duration,
    /// lockstep: how long a missing command may take before the controller is declared dead.
    pub lockstep_timeout: Duration,
    /// Core, SCHED_FIFO, mlockall for the loop thread.
    pub rt: RtSettings,
    /// Largest |u| a command may ask for (V); beyond it the command is rejected.
    pub u_limit_v: f64,
    /// Corrupt some published states on purpose (tests and demos), or `None`.
    pub inject: Option<Injection>,
    /// Realtime: the armed ftrace instance and `[rt] break_us`, the threshold whose first
    /// breach stops it (crate::ktrace), or `None`.
    pub break_trace: Option<(std::path::PathBuf, u32)>,
}

impl DriverOptions {
    /// The options every driver process derives from its scenario and `LoopArgs`: the period,
    /// length, watchdog and limits of the scenario, and its `[rt]` plant core and mlockall —
    /// SCHED_FIFO in realtime only, since a lockstep loop spins and the kernel throttles a
    /// spinning FIFO thread. No fault injection; set `inject` after if wanted.
    pub fn from_scenario(
        node_name: &str,
        scenario: &crate::config::Scenario,
        names: ServiceNames,
        args: &crate::cli::LoopArgs,
        wait_for_monitor: bool,
    ) -> Self {
        let rt = scenario.rt();
        let realtime = args.mode == Mode::Realtime;
        Self {
            node_name: node_name.to_owned(),
            mode: args.mode,
            names,
            steps: scenario.steps(),
            dt_s: scenario.dt_s(),
            watchdog_periods: scenario.loop_config().watchdog_periods,
            wait_for_monitor,
            start_timeout: args.start_timeout(),
            lockstep_timeout: crate::timeouts::LOCKSTEP_ANSWER_TIMEOUT,
            rt: RtSettings::for_loop(rt, rt.plant_core, args.mode, realtime),
            u_limit_v: scenario.limits().u_max_cmd_v,
            inject: None,
            break_trace: args.break_trace.clone().zip(rt.break_us).filter(|_| realtime),
        }
    }
}

/// What a driver run did.
#[derive(Debug, Clone, Default)]
pub struct DriverSummary {
    /// Periods run (states published, the final one included).
    pub periods: u64,
    /// Commands applied.
    pub commands_applied: u64,
    /// Commands rejected (non-finite, out of range, wrong layout, not answering a state).
    pub commands_rejected: u64,
    /// Times the watchdog put the output to zero.
    pub watchdog_trips: u64,
    /// Periods lost to overruns (realtime).
    pub overrun_periods: u64,
    /// The run ended on a stop request (SIGINT/SIGTERM) before its last period.
    pub stopped_early: bool,
    /// What the real-time settings did.
    pub rt: RtReport,
    /// The `seq` the next state would carry (that of the end-of-run state).
    pub next_seq: u64,
    /// States corrupted on purpose ([`DriverOptions::inject`]).
    pub injected: u64,
}

impl DriverSummary {
    /// `process: N periods, … commands rejected, …` when anything went wrong (rejected
    /// commands, watchdog trips, injected states), else `None`.
    pub fn fault_line(&self, process: &str) -> Option<String> {
        (self.commands_rejected > 0 || self.watchdog_trips > 0 || self.injected > 0).then(|| {
            format!(
                "{process}: {} periods, {} commands rejected, {} watchdog trips, {} periods lost to overruns, {} states injected",
                self.periods, self.commands_rejected, self.watchdog_trips, self.overrun_periods, self.injected
            )
        })
    }

    /// The counters for the run's status report.
    pub fn counters(&self) -> [(&'static str, u64); 7] {
        [
            ("periods", self.periods),
            ("commands_applied", self.commands_applied),
            ("commands_rejected", self.commands_rejected),
            ("watchdog_trips", self.watchdog_trips),
            ("overrun_periods", self.overrun_periods),
            ("injected", self.injected),
            ("stopped_early", u64::from(self.stopped_early)),
        ]
    }
}

/// Why a driver run failed.
#[derive(Debug, thiserror::Error)]
pub enum DriverRunError {
    /// Start-up failed: node, services, role, ports or the handshake.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// An iceoryx2 call of the loop failed.
    #[error(transparent)]
    Io(#[from] PortIoError),
    /// A port could not connect to its peers before the first state.
    #[error("cannot connect to the peers' ports before the first state: {0}")]
    ConnectPorts(ConnectionFailure),
    /// lockstep: the controller stopped answering.
    #[error("no command answered state {seq} within {waited:?}: the controller is gone (output set to 0 V)")]
    ControllerGone {
        /// The unanswered state.
        seq: u64,
        /// How long the driver waited.
        waited: Duration,
    },
}

impl crate::exit::Fault for DriverRunError {
    /// A peer of another layout version, or the role already held: the user must act first.
    fn is_input(&self) -> bool {
        matches!(self, Self::Setup(e) if e.is_input())
    }
}

struct Ports {
    states: LoanedPublisher<StateSample>,
    state_event: EventNotifier,
    commands: CommandSubscriber,
    progress: ProgressSubscriber,
}

/// Start-up: the driver's place on the axis, its ports, and the handshake that makes the first
/// state reach every peer counted.
fn start(opts: &DriverOptions) -> Result<(ServoNode, Services, Ports), SetupError> {
    let (node, services) = service::join(&opts.node_name, &opts.names, Some(Role::Driver))?;
    let commands = services.command_subscriber(CONTROLLER_BUFFER_SIZE)?;
    let progress = services.progress_subscriber()?;
    let monitor = usize::from(opts.wait_for_monitor);
    let need = PeerCounts {
        state_subscribers: 1 + monitor,
        command_publishers: 1,
        command_subscribers: 1 + monitor,
        ..PeerCounts::NONE
    };
    // The state service takes one publisher: of two drivers racing through start-up, exactly one
    // gets it, and the other is told who did (role.rs).
    let states =
        services.connect_state_publisher(need, Instant::now() + opts.start_timeout).map_err(|e| {
            if e.is_publisher_limit() {
                SetupError::from(role::held(&services, Role::Driver, &node))
            } else {
                e.into()
            }
        })?;
    // Created after the handshake: a notifier made earlier could miss a listener (service/mod.rs).
    let state_event = services.state_notifier()?;
    Ok((node, services, Ports { states: LoanedPublisher::new(states), state_event, commands, progress }))
}

impl Ports {
    /// Connects every port to every peer counted by the handshake, *before* state 0, and drains
    /// the commands sent before it (there is no state for them to answer yet): returns how many.
    /// A subscriber maps a publisher's data segment on its first `receive()` after the publisher
    /// appears; under `mlockall` that took 10–15 ms here, a stall of 100+ periods if it came
    /// after state 0.
    fn connect_before_first_state(&self) -> Result<u64, DriverRunError> {
        self.states.publisher().update_connections().map_err(DriverRunError::ConnectPorts)?;
        self.state_event.update_connections().map_err(DriverRunError::ConnectPorts)?;
        self.commands.update_connections().map_err(DriverRunError::ConnectPorts)?;
        self.progress.update_connections().map_err(DriverRunError::ConnectPorts)?;
        let mut drained = 0;
        while self.commands.receive()?.is_some() {
            drained += 1;
        }
        while self.progress.receive()?.is_some() {}
        Ok(drained)
    }

    /// Publishes `state`, stamped with the time of publication, in the sample loaned ahead;
    /// then loans the next one, while the controller works on this state.
    #[inline]
    fn publish(&mut self, state: StateSample) -> Result<(), DriverRunError> {
        let _reached = self.states.send(state, |state| state.t_publish_ns = monotonic_ns())?;
        // Wakes a controller using the `event` strategy; without listeners it costs nothing.
        self.state_event.notify()?;
        self.states.prepare()?;
        Ok(())
    }
}

/// Runs `driver` until its last period or a stop request, then publishes an `END_OF_RUN`
/// state and leaves the output at zero. Errors leave the output at zero too.
pub fn run_driver<D: Driver>(driver: &mut D, opts: &DriverOptions) -> Result<DriverSummary, DriverRunError> {
    // The node lives as long as its ports.
    let (_node, services, mut ports) = start(opts)?;
    let status = StatusReporter::new(&services, &opts.node_name);
    let mut summary = DriverSummary { rt: apply_rt(&opts.rt), ..DriverSummary::default() };
    if let Some(line) = summary.rt.warning_line(&opts.node_name) {
        eprintln!("{line}");
    }
    status.rt(&summary.rt);
    // After mlockall, so that every page the mappings bring is locked now, not in period 0.
    // A failure here still ends with the END_OF_RUN state below, or the peers would wait.
    let result = ports.connect_before_first_state().and_then(|early| {
        summary.commands_rejected += early;
        match opts.mode {
            Mode::Lockstep => lockstep(driver, opts, &mut ports, &mut summary),
            Mode::Realtime => realtime(driver, opts, &mut ports, &mut summary),
        }
    });
    crate::alloc_count::loop_finished();
    // The last period runs to its end with its command held, as every period does (`sim`'s
    // too); the output goes to zero volts at that instant, which the END_OF_RUN state shows.
    let last = summary.next_seq;
    let t = last as f64 * opts.dt_s;
    let _ = driver.read(last, t);
    driver.go_safe(0.0);
    let m = driver.read(last, t);
    // The END_OF_RUN state is a period too; its counters go before it, on which the monitor
    // finishes.
    summary.periods += 1;
    status.counters(&summary.counters());
    let mut end = m.state(last, t);
    end.flags |= Flags::END_OF_RUN | Flags::SAFE_OUTPUT;
    end.t_wake_ns = monotonic_ns();
    // Best effort: the peers may be gone already.
    let _ = ports.publish(end);
    result.map(|()| summary)
}

use crate::timeouts::{PROGRESS_CHECK_EVERY, REALTIME_START_PERIODS};

use super::pacing::{Monitors, Pace, PACE_POLL};

fn lockstep<D: Driver>(
    driver: &mut D,
    opts: &DriverOptions,
    ports: &mut Ports,
    summary: &mut DriverSummary,
) -> Result<(), DriverRunError> {
    let mut monitors = Monitors::default();
    let mut monitor_alive = opts.wait_for_monitor;
    let mut cmd_rx_ns = NONE;
    let mut gate = CommandGate::new(GateMode::Lockstep, opts.u_limit_v);
    for k in 0..opts.steps {
        if k == 1 {
            // The first command is applied: start-up is over.
            crate::alloc_count::loop_started();
        }
        if crate::stop::requested() {
            summary.stopped_early = true;
            return Ok(());
        }
        if monitor_alive && k % PROGRESS_CHECK_EVERY == 0 {
            monitor_alive = wait_for_monitor(ports, k, &mut monitors, &opts.node_name)?;
        }
        let t = k as f64 * opts.dt_s;
        let m = driver.read(k, t);
        let mut state = m.state(k, t);
        state.t_wake_ns = monotonic_ns();
        state.t_cmd_rx_ns = cmd_rx_ns;
        let start = gate.start_period(k);
        state.flags |= gate.state_flags(start);
        if opts.inject.is_some_and(|i| i.apply(k, &mut state)) {
            summary.injected += 1;
        }
        ports.publish(state)?;
        summary.periods += 1;
        // State k is out: a run that ends while waiting for its answer (a stop, a controller
        // gone) must not give the END_OF_RUN state k's seq too.
        summary.next_seq = k + 1;
        let waited_from = Instant::now();
        let mut polls = 0u32;
        let cmd = loop {
            if let Some(sample) = ports.commands.receive()? {
                let c = *sample;
                match gate.on_command(&c, k) {
                    CommandVerdict::Stale => {
                        summary.commands_rejected += 1;
                        continue;
                    }
                    CommandVerdict::Apply { .. } => {
                        cmd_rx_ns = monotonic_ns();
                        break c;
                    }
                    CommandVerdict::Invalid { .. } => {
                        // The answer to this state is unusable: zero volts for this period,
                        // flagged on the next state.
                        cmd_rx_ns = monotonic_ns();
                        summary.commands_rejected += 1;
                        break CommandSample { u_v: 0.0, seq: NONE, ..c };
                    }
                }
            }
            polls = polls.wrapping_add(1);
            // Look at the wall clock only now and then: the common case answers in µs.
            if polls.is_multiple_of(1024) {
                if crate::stop::requested() {
                    summary.stopped_early = true;
                    return Ok(());
                }
                let waited = waited_from.elapsed();
                if waited > opts.lockstep_timeout {
                    return Err(DriverRunError::ControllerGone { seq: k, waited });
                }
            }
            crate::rt::lockstep_idle(polls);
        };
        driver.apply(cmd.u_v, cmd.seq, 0.0);
        summary.commands_applied += 1;
    }
    Ok(())
}

/// Holds a lockstep run back while the slowest monitor is more than
/// [`crate::timeouts::MONITOR_LEAD_LIMIT`] states behind, and before state 0 until a first
/// progress report has come ([`Monitors::pace`] decides; this does the receiving, the waiting
/// and the line). Returns whether any monitor is still waited for.
///
/// Why the first report: the handshake counts the monitor's subscribers, but a subscriber
/// connects to the state publisher only in its first `receive()`, after the monitor has seen
/// the publisher (its own handshake polls every 200 µs). A short run on a loaded machine can
/// publish every state and drop its publisher before that: the monitor then never connects and
/// waits for a driver until its start timeout (1 run in ~400 under load, 50 ms lockstep runs).
/// A monitor reports progress only after a drain, so its first report says it is connected.
fn wait_for_monitor(
    ports: &Ports,
    k: u64,
    monitors: &mut Monitors,
    node_name: &str,
) -> Result<bool, DriverRunError> {
    let started = Instant::now();
    loop {
        while let Some(p) = ports.progress.receive()? {
            monitors.note(p.header().publisher_id().value(), p.state_seq, Instant::now());
        }
        match monitors.pace(k, started, Instant::now()) {
            Pace::Go => return Ok(true),
            Pace::NoneLeft => return Ok(false),
            Pace::Wait => std::thread::sleep(PACE_POLL),
            Pace::LeaveBehind { slot, seq } => {
                eprintln!(
                    "{node_name}: a monitor stopped recording at state {seq}; lockstep goes on without it"
                );
                match slot {
                    Some(slot) => monitors.leave_behind(slot),
                    // No monitor ever reported: leave the (only) one behind.
                    None => return Ok(false),
                }
            }
        }
    }
}

pub use crate::timeouts::LAST_LOOK_DIVISOR;

/// The realtime loop: wait for the period's deadline, read, watchdog, publish, then poll for
/// the answer and apply it the moment it arrives. Long because it is one period top to bottom,
/// kept in one piece so the hot path reads in the order it runs.
fn realtime<D: Driver>(
    driver: &mut D,
    opts: &DriverOptions,
    ports: &mut Ports,
    summary: &mut DriverSummary,
) -> Result<(), DriverRunError> {
    let period_ns = ((opts.dt_s * 1e9).round() as u64).max(1);
    // The controller may burn at most half a period of our spinning before we sleep: a FIFO
    // thread must sleep part of every period or the kernel throttles it.
    let poll_spin_ns = period_ns / 2;
    let mut clock = PeriodicClock::new(monotonic_ns() + REALTIME_START_PERIODS * period_ns, period_ns);
    let strategy = WaitStrategy::Hybrid { spin_margin_ns: period_ns / 5 };
    let mut gate =
        CommandGate::new(GateMode::Realtime { watchdog_periods: opts.watchdog_periods }, opts.u_limit_v);
    let mut trace_break = opts.break_trace.as_ref().and_then(|(instance, limit_us)| {
        TraceBreak::open(instance, *limit_us)
            .map_err(|e| {
                eprintln!("{}: --break-trace {}: {e}; no capture", opts.node_name, instance.display())
            })
            .ok()
    });
    let mut k = 0u64;
    let mut cmd_rx_ns = NONE;
    while k < opts.steps {
        if crate::stop::requested() {
            summary.stopped_early = true;
            return Ok(());
        }
        let tick = clock.wait(strategy);
        if let Some(b) = &mut trace_break {
            b.check(k, BreachMetric::WakeLatency, tick.wake_ns.saturating_sub(tick.deadline_ns));
        }
        // The first state is seq 0 whatever start-up cost: there is nothing to catch up yet.
        let overrun = tick.overrun_periods > 0 && summary.periods > 0;
        if overrun {
            // Periods past the run's last are not lost, they were never the run's: an overrun
            // over the end ends the run at N, and the END_OF_RUN state is seq N (steps + lost
            // = N, always).
            let lost = tick.overrun_periods.min(opts.steps - k);
            summary.overrun_periods += lost;
            k += lost;
            summary.next_seq = k;
            if k >= opts.steps {
                break;
            }
        }
        let t = k as f64 * opts.dt_s;
        let mut m = driver.read(k, t);
        let start = gate.start_period(k);
        if start.trip {
            // The watchdog: no fresh command for `watchdog_periods`. Zero volts now, and the
            // state says so (read again: no time has passed, the output has changed).
            driver.go_safe(0.0);
            summary.watchdog_trips += 1;
            m = driver.read(k, t);
        }
        let mut state = m.state(k, t);
        state.t_deadline_ns = tick.deadline_ns;
        state.t_wake_ns = tick.wake_ns;
        state.t_cmd_rx_ns = cmd_rx_ns;
        state.flags |= gate.state_flags(start);
        if overrun {
            state.flags |= Flags::OVERRUN;
        }
        if opts.inject.is_some_and(|i| i.apply(k, &mut state)) {
            summary.injected += 1;
        }
        ports.publish(state)?;
        summary.periods += 1;
        // State k is out (as in lockstep): an error while waiting for its answer must not give
        // the END_OF_RUN state k's seq too.
        summary.next_seq = k + 1;
        cmd_rx_ns = NONE;
        // Poll for the command answering this state: spin for up to half a period, then one
        // last look just before the next deadline. An older command arriving late is applied
        // and the wait goes on: stopping there would leave this state's answer to the next
        // period, and the next, a one-period lag that keeps itself going.
        let read_ns = tick.wake_ns;
        let spin_until = read_ns + poll_spin_ns;
        let last_look = clock.next_deadline_ns().saturating_sub(period_ns / LAST_LOOK_DIVISOR);
        let mut looked_last = false;
        loop {
            let mut answered = false;
            while let Some(sample) = ports.commands.receive()? {
                let c = *sample;
                let verdict = gate.on_command(&c, k);
                if verdict == CommandVerdict::Stale {
                    summary.commands_rejected += 1;
                    continue;
                }
                let now = monotonic_ns();
                let since_s = (now.saturating_sub(read_ns) as f64 * 1e-9).min(opts.dt_s);
                if let CommandVerdict::Invalid { answers } = verdict {
                    // Never reaches the amplifier: zero volts from now, flagged. This state's
                    // answer, if it is the one, is unusable: no other will come for it.
                    summary.commands_rejected += 1;
                    driver.go_safe(since_s);
                    answered |= answers;
                    continue;
                }
                driver.apply(c.u_v, c.seq, since_s);
                summary.commands_applied += 1;
                if verdict.answers() {
                    cmd_rx_ns = now;
                    answered = true;
                }
            }
            if answered || looked_last {
                break;
            }
            let now = monotonic_ns();
            if now >= spin_until {
                // Hybrid, as the clock: a plain sleep wakes ~20 µs late, which would make the
                // next period late too.
                wait_until_ns(last_look, strategy);
                looked_last = true;
            } else {
                core::hint::spin_loop();
            }
        }
        // From the wake-up: a little more than the monitor's io_latency (from the publish).
        if let (Some(b), true) = (&mut trace_break, cmd_rx_ns != NONE) {
            b.check(k, BreachMetric::IoLatency, cmd_rx_ns.saturating_sub(read_ns));
        }
        k += 1;
        summary.next_seq = k;
        if summary.periods == 1 {
            // The first period is over: start-up is too.
            crate::alloc_count::loop_started();
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::LoopArgs;
    use crate::config::Scenario;
    use crate::driver::Measurement;
    use crate::sample::{MonitorProgress, LAYOUT_VERSION};
    use crate::service::{unique_prefix, MONITOR_BUFFER_SIZE};

    fn options(mode: &str) -> DriverOptions {
        use clap::Parser;
        #[derive(Parser)]
        struct Args {
            #[command(flatten)]
            common: LoopArgs,
        }
        let args = Args::parse_from(["plant-sim", "--scenario", "paper-adaptive", "--mode", mode]);
        let (scenario, names) = args.common.resolve().expect("a built-in");
        DriverOptions::from_scenario("plant-sim", &scenario, names, &args.common, true)
    }

    #[test]
    fn sched_fifo_and_a_core_only_in_realtime() {
        let rt = *Scenario::builtin("paper-adaptive").expect("a built-in").rt();
        let realtime = options("realtime");
        assert_eq!(realtime.rt, RtSettings::for_loop(&rt, rt.plant_core, Mode::Realtime, true));
        assert!(realtime.rt.fifo_priority.is_some() && realtime.rt.core == rt.plant_core);
        let lockstep = options("lockstep");
        assert_eq!(lockstep.rt.fifo_priority, None, "a lockstep driver spins");
        assert_eq!(lockstep.rt.core, None, "and may move off a core a real-time thread holds");
        assert_eq!(lockstep.rt.lock_memory, rt.lock_memory);
        assert_eq!(lockstep.steps, 100_000);
    }

    /// A plant that never moves.
    struct Still;

    impl Driver for Still {
        fn read(&mut self, _seq: u64, _t_sim_s: f64) -> Measurement {
            Measurement {
                theta_rad: 0.0,
                omega_rad_s: Some(0.0),
                encoder: None,
                true_state: None,
                u_applied_v: 0.0,
                torque_v: 0.0,
                cmd_seq_applied: NONE,
                drive: crate::sample::DriveState::Enabled,
            }
        }

        fn apply(&mut self, _u_v: f64, _cmd_seq: u64, _since_read_s: f64) {}
    }

    /// A controller thread on `names` that answers each state for which `answers(seq)` holds,
    /// until the END_OF_RUN state; returns every state's (seq, END_OF_RUN) in arrival order.
    fn controller(
        names: &ServiceNames,
        answers: fn(u64) -> bool,
    ) -> std::thread::JoinHandle<Vec<(u64, bool)>> {
        let names = names.clone();
        let deadline = Instant::now() + Duration::from_secs(20);
        std::thread::spawn(move || {
            let node = ServoNode::create("controller").unwrap();
            let services = node.open_services(&names).unwrap();
            let states = services.state_subscriber(CONTROLLER_BUFFER_SIZE).unwrap();
            let commands = services.command_publisher().unwrap();
            let mut seen = Vec::new();
            while Instant::now() < deadline {
                let Some(state) = states.receive().unwrap() else {
                    std::thread::yield_now();
                    continue;
                };
                seen.push((state.seq, state.is_end_of_run()));
                if state.is_end_of_run() {
                    return seen;
                }
                if answers(state.seq) {
                    let cmd =
                        CommandSample { seq: state.seq, t_sim_s: state.t_sim_s, ..CommandSample::zeroed() };
                    commands.send_copy(cmd).unwrap();
                }
            }
            panic!("no END_OF_RUN state: {seen:?}");
        })
    }

    /// A 20-step lockstep run of paper-adaptive's period on `names`, no real-time settings.
    fn lockstep_options(
        names: ServiceNames,
        wait_for_monitor: bool,
        lockstep_timeout: Duration,
    ) -> DriverOptions {
        DriverOptions {
            node_name: "plant-sim".into(),
            mode: Mode::Lockstep,
            names,
            steps: 20,
            dt_s: 1e-4,
            watchdog_periods: 3,
            wait_for_monitor,
            start_timeout: Duration::from_secs(20),
            lockstep_timeout,
            rt: RtSettings { core: None, fifo_priority: None, lock_memory: false },
            u_limit_v: 10.0,
            inject: None,
            break_trace: None,
        }
    }

    /// A monitor that first looks 300 ms after its ports exist (descheduled on a loaded
    /// machine) still records a lockstep run that takes far less than that: the driver waits for
    /// its first progress report before state 0. Without that wait the driver publishes all 21
    /// states and drops its publisher before the monitor's first `receive()` connects to it,
    /// and the monitor gets nothing (`servo-loop run` then hangs until its start timeout).
    #[test]
    fn a_late_monitor_still_records_a_short_lockstep_run() {
        let names = ServiceNames::new(&unique_prefix("late-monitor"), "x").unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        let controller = controller(&names, |_| true);
        let monitor = {
            let names = names.clone();
            std::thread::spawn(move || {
                let node = ServoNode::create("monitor").unwrap();
                let services = node.open_services(&names).unwrap();
                let states = services.state_subscriber(MONITOR_BUFFER_SIZE).unwrap();
                let _commands = services.command_subscriber(MONITOR_BUFFER_SIZE).unwrap();
                let progress = services.progress_publisher().unwrap();
                // The premise, not a timing: a monitor that looks only after the driver could
                // have run all 20 states. The driver must wait for its first report; the test
                // asserts what was recorded, never how long anything took.
                std::thread::sleep(Duration::from_millis(300));
                let (mut taken, mut highest) = (0u64, 0u64);
                while Instant::now() < deadline {
                    while let Some(state) = states.receive().unwrap() {
                        taken += 1;
                        highest = highest.max(state.seq);
                        if state.is_end_of_run() {
                            return taken;
                        }
                    }
                    let report =
                        MonitorProgress { state_seq: highest, layout_version: LAYOUT_VERSION, _reserved: 0 };
                    progress.send_copy(report).unwrap();
                    // The monitor process's own drain interval.
                    std::thread::sleep(Duration::from_millis(1));
                }
                taken
            })
        };
        let opts = lockstep_options(names, true, Duration::from_secs(20));
        let summary = run_driver(&mut Still, &opts).expect("the loop runs");
        assert_eq!(summary.commands_applied, 20);
        controller.join().unwrap();
        assert_eq!(monitor.join().unwrap(), 21, "the monitor took states 0..=19 and the END_OF_RUN state");
    }

    /// A lockstep run that ends while waiting for an answer (the controller stopped answering
    /// state 5) ends with the END_OF_RUN state 6: state 5 was published, and its seq is not
    /// given twice.
    #[test]
    fn a_lockstep_run_ended_while_waiting_gives_no_seq_twice() {
        let names = ServiceNames::new(&unique_prefix("end-seq"), "x").unwrap();
        let controller = controller(&names, |seq| seq < 5);
        // Long enough that a stalled machine does not end the run before state 5.
        let opts = lockstep_options(names, false, Duration::from_secs(2));
        let err = run_driver(&mut Still, &opts).expect_err("the controller stopped answering");
        assert!(matches!(err, DriverRunError::ControllerGone { seq: 5, .. }), "{err}");
        let seen = controller.join().unwrap();
        let expected: Vec<(u64, bool)> = (0..=5).map(|k| (k, false)).chain([(6, true)]).collect();
        assert_eq!(seen, expected);
    }
}
