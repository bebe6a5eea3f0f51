//! The offline runner: the closed loop in one process, feeding the same [`Recorder`] the
//! monitor feeds, through the processes' own decision path — the controller's [`Supervisor`]
//! (state gate, divergence reset, recovery) and the driver's [`CommandGate`] (a rejected command
//! is zero volts, flagged on the next state) — so `run --mode lockstep` equals it bit for bit,
//! rejected commands and law resets included.
//!
//! Without a `[delay]` the loop is [`OfflineLoop`]: each command acts from the instant its state
//! was sampled (docs/paper-notes.md #5). With one it is [`DelayedLoop`]: each command reaches the
//! amplifier a sensor-to-actuator delay after its state was sampled — fixed, or drawn from the
//! `io_latency` histograms of a recorded `latency.hlog` ([`read_delay_table`]; the draw is
//! `plant_sim::delay`'s) — and the plant is integrated exactly over every piece of a period the
//! voltage is held, by the very [`EmulatedDriver`] the `plant-sim` process runs.
//!
//! ```
//! use common::config::{Scenario, ScenarioFile};
//! use servo_loop::sim::simulate;
//!
//! let mut file = ScenarioFile::builtin("paper-adaptive").expect("a built-in scenario parses");
//! file.run.duration_s = 1.0;
//! let (_, prompt) = simulate(&Scenario::validate(file.clone()).expect("the built-in scenario is valid"), 100);
//! file.delay.fixed_us = 250.0; // 2.5 periods
//! let (_, late) = simulate(&Scenario::validate(file).expect("2.5 periods of delay is within MAX_DELAY_PERIODS"), 100);
//! assert!(late.tracking.rms_e != prompt.tracking.rms_e);
//! ```

use common::config::{Scenario, MAX_DELAY_PERIODS};
use common::driver::Driver;
use common::gate::{CommandGate, CommandVerdict, GateMode};
use common::sample::{CommandSample, Flags, StateSample, NONE};
use controller::{ControlLaw, Law, Reply, Supervisor};
use hdrhistogram::Histogram;
use monitor::hlog::{self, HlogReadError};
use monitor::latency::Metric;
use monitor::{Recorder, Report};
use plant_sim::delay::{DelaySource, DelayTable};
use plant_sim::drive::{DriveArgs, DriveSchedule};
use plant_sim::{EmulatedDriver, Emulator};
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Everything the loop needs, built before the first step.
#[derive(Debug)]
pub struct OfflineLoop<L = Law> {
    scenario: Scenario,
    plant: Emulator,
    supervisor: Supervisor<L>,
    gate: CommandGate,
    recorder: Recorder,
}

impl OfflineLoop {
    /// Builds plant, the scenario's law and recorder (all allocation happens here).
    pub fn new(scenario: &Scenario, trace_every: u64) -> Self {
        Self::with_law(scenario, Law::new(scenario.controller(), scenario.dt_s()), trace_every)
    }
}

impl<L: ControlLaw> OfflineLoop<L> {
    /// Builds plant and recorder around another law (e.g. an ablation's).
    pub(crate) fn with_law(scenario: &Scenario, law: L, trace_every: u64) -> Self {
        Self {
            scenario: scenario.clone(),
            plant: Emulator::new(scenario),
            supervisor: Supervisor::with_law(scenario, law),
            gate: CommandGate::new(GateMode::Lockstep, scenario.limits().u_max_cmd_v),
            recorder: Recorder::untimed(scenario, trace_every),
        }
    }

    /// The same loop, its emulated drive following `schedule` (`--drive-*`), as plant-sim's
    /// does with the same flags.
    #[must_use]
    pub fn with_drive(mut self, schedule: DriveSchedule) -> Self {
        self.plant = Emulator::new(&self.scenario).with_drive(schedule);
        self
    }

    /// Runs every step and returns the wall time of the loop alone (s). Allocation-free.
    pub fn run(&mut self) -> f64 {
        let steps = self.scenario.steps();
        let dt_s = self.scenario.dt_s();
        let start = Instant::now();
        for k in 0..steps {
            let t_s = self.scenario.t_of_step(k);
            let mut state = self.plant.state(k, t_s);
            // The lockstep driver's rules: no watchdog; what the last period earned (an
            // invalid command) is flagged on this state.
            let period = self.gate.start_period(k);
            state.flags |= self.gate.state_flags(period);
            self.recorder.on_state(&state);
            let (u_v, seq) = match answer(&mut self.supervisor, &mut self.recorder, &state) {
                Some(cmd) => match self.gate.on_command(&cmd, k) {
                    CommandVerdict::Apply { .. } => (cmd.u_v, cmd.seq),
                    // The lockstep driver's answer to an unusable command: zero volts for
                    // this period. (Stale cannot happen: the supervisor answers state k.)
                    CommandVerdict::Invalid { .. } | CommandVerdict::Stale => (0.0, NONE),
                },
                None => (0.0, NONE),
            };
            self.plant.hold(u_v, seq, t_s, dt_s);
        }
        // The driver's end of run: the last period held to its end, then zero volts at once.
        let t_end = self.scenario.t_of_step(steps);
        self.plant.hold(0.0, NONE, t_end, 0.0);
        let mut last = self.plant.state(steps, t_end);
        last.flags |= Flags::END_OF_RUN | Flags::SAFE_OUTPUT;
        self.recorder.on_state(&last);
        self.recorder.finish();
        start.elapsed().as_secs_f64()
    }

    /// The recorder, with what the run recorded.
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }
}

/// The controller's side of one step, as the controller process takes it: the supervisor's
/// answer to `state`, recorded as the monitor records a published command. `None` when it
/// answers nothing — never for a plant's own states, which are new and not the end of the run
/// (a driver given no answer would wait, then go safe: zero volts here).
#[inline]
fn answer<L: ControlLaw>(
    supervisor: &mut Supervisor<L>,
    recorder: &mut Recorder,
    state: &StateSample,
) -> Option<CommandSample> {
    match supervisor.on_state(state) {
        Reply::Send(cmd) => {
            match supervisor.theta_d_rad() {
                // The law's θd, which the recorder would evaluate again for the row.
                Some(theta_d) => recorder.on_command_with_reference(&cmd, theta_d),
                None => recorder.on_command(&cmd),
            }
            Some(cmd)
        }
        Reply::Nothing | Reply::Finish => None,
    }
}

/// Why a scenario's delay could not be set up: its `latency.hlog` could not be used.
#[derive(Debug, thiserror::Error)]
pub enum DelayLoadError {
    /// The file could not be read.
    #[error("delay.from_hlog: cannot read {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line is not an HdrHistogram interval log line.
    #[error("delay.from_hlog: {path} is not an HdrHistogram interval log (unreadable from byte {offset})")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Where parsing stopped.
        offset: usize,
    },
    /// An interval's histogram could not be decoded.
    #[error(
        "delay.from_hlog: {path}: the {tag} histogram of interval {interval} cannot be decoded: {reason}"
    )]
    Decode {
        /// The file.
        path: PathBuf,
        /// The tag.
        tag: &'static str,
        /// 0-based index of the interval among those with the tag.
        interval: usize,
        /// What failed (base64 or the histogram encoding).
        reason: String,
    },
    /// No interval carries the tag, or all are empty.
    #[error("delay.from_hlog: {path} has no recorded {tag} values (tags present: {found})")]
    NoSamples {
        /// The file.
        path: PathBuf,
        /// The tag looked for.
        tag: &'static str,
        /// The tags that are there, comma-separated.
        found: String,
    },
}

/// The tag of the sensor-to-actuator latency in a monitor's `latency.hlog` (docs/design.md,
/// "Jitter metrics"): state published → its command received by the plant.
pub(crate) const IO_LATENCY_TAG: &str = Metric::IoLatency.name();

/// Reads every interval tagged `io_latency` of an HdrHistogram interval log (as written by the
/// monitor, or by HdrHistogram's own tools) and merges them into one [`DelayTable`].
pub fn read_delay_table(path: &Path) -> Result<DelayTable, DelayLoadError> {
    let log = hlog::read(path).map_err(|e| match e {
        HlogReadError::Io { path, source } => DelayLoadError::Read { path, source },
        HlogReadError::Parse { path, offset } => DelayLoadError::Parse { path, offset },
    })?;
    let mut merged = Histogram::<u64>::new(3).map_err(|e| DelayLoadError::Decode {
        path: path.to_owned(),
        tag: IO_LATENCY_TAG,
        interval: 0,
        reason: e.to_string(),
    })?;
    let mut found: Vec<&str> = Vec::new();
    let mut interval = 0usize;
    for h in &log.intervals {
        let tag = h.tag.as_deref().unwrap_or("");
        if tag != IO_LATENCY_TAG {
            if !found.contains(&tag) {
                found.push(tag);
            }
            continue;
        }
        let decode_error = |reason: String| DelayLoadError::Decode {
            path: path.to_owned(),
            tag: IO_LATENCY_TAG,
            interval,
            reason,
        };
        let histogram = h.histogram().map_err(|e| decode_error(e.to_string()))?;
        merged.add(&histogram).map_err(|e| decode_error(format!("{e:?}")))?;
        interval += 1;
    }
    DelayTable::from_histogram(&merged).ok_or_else(|| DelayLoadError::NoSamples {
        path: path.to_owned(),
        tag: IO_LATENCY_TAG,
        found: if found.is_empty() { "none".to_owned() } else { found.join(", ") },
    })
}

/// What the delay did over a run.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DelayStats {
    /// Commands that reached the amplifier.
    pub applied: u64,
    /// Commands overtaken by a newer one that arrived first (the driver keeps only the newest,
    /// as `run_driver` does): never applied.
    pub superseded: u64,
    /// Commands applied more than one period after their state, plus those never applied
    /// (docs/design.md's deadline miss, "Jitter metrics").
    pub deadline_misses: u64,
    /// Commands the driver's gate rejected (non-finite, or beyond `limits.u_max_cmd_v`): 0 V
    /// from their arrival, as a realtime driver does.
    pub rejected: u64,
    /// Times the driver's watchdog set the output to zero (no fresh command for more than
    /// `loop.watchdog_periods` periods).
    pub watchdog_trips: u64,
    /// Draws longer than [`MAX_DELAY_PERIODS`] periods, clamped to it.
    pub clamped: u64,
    /// Mean delay over all commands (ns).
    pub mean_ns: f64,
    /// Largest delay of a command (ns).
    pub max_ns: u64,
}

/// A command on its way to the amplifier.
#[derive(Debug, Clone, Copy)]
struct Pending {
    /// Absolute arrival time on the period grid (ns since t = 0).
    arrival_ns: u64,
    seq: u64,
    u_v: f64,
}

/// The closed loop with a sensor-to-actuator delay: state k is sampled at `t_k`, its command
/// reaches the amplifier at `t_k + delay_k` and acts from then on, the plant integrated exactly
/// (RK4 over each piece a voltage is held) by [`EmulatedDriver`]. Commands in flight wait in a
/// queue sized once for the longest delay ([`MAX_DELAY_PERIODS`]); a command overtaken by a
/// newer one that arrives first is dropped, and the driver's watchdog zeroes the output when no
/// command arrived for more than `loop.watchdog_periods` periods — the same rules as
/// `common::driver::run_driver` in realtime.
///
/// Row k of the trace keeps the voltage held at the end of period k (`u_applied` of state k+1).
#[derive(Debug)]
pub struct DelayedLoop<L = Law> {
    scenario: Scenario,
    driver: EmulatedDriver,
    supervisor: Supervisor<L>,
    recorder: Recorder,
    delay: DelaySource,
    queue: VecDeque<Pending>,
    max_delay_ns: u64,
    stats: DelayStats,
}

impl DelayedLoop {
    /// The scenario's law, delayed by `delay`.
    pub fn new(scenario: &Scenario, delay: DelaySource, trace_every: u64) -> Self {
        Self::with_law(scenario, Law::new(scenario.controller(), scenario.dt_s()), delay, trace_every)
    }
}

impl<L: ControlLaw> DelayedLoop<L> {
    /// Another law, delayed by `delay`. All allocation happens here.
    pub(crate) fn with_law(scenario: &Scenario, law: L, delay: DelaySource, trace_every: u64) -> Self {
        Self {
            scenario: scenario.clone(),
            driver: EmulatedDriver::new(scenario),
            supervisor: Supervisor::with_law(scenario, law),
            recorder: Recorder::untimed(scenario, trace_every),
            delay,
            queue: VecDeque::with_capacity(MAX_DELAY_PERIODS as usize + 2),
            max_delay_ns: (MAX_DELAY_PERIODS as u64) * scenario.period_ns(),
            stats: DelayStats::default(),
        }
    }

    /// The same loop, its emulated drive following `schedule` (`--drive-*`).
    #[must_use]
    pub fn with_drive(mut self, schedule: DriveSchedule) -> Self {
        self.driver = EmulatedDriver::with_drive(&self.scenario, schedule);
        self
    }

    /// Runs every step and returns the wall time of the loop alone (s). Allocation-free.
    ///
    /// Long because it is the loop: one period top to bottom (the driver's read and gate, the
    /// supervisor's answer, the delay queue, the driver's apply), in the order the processes run it.
    pub fn run(&mut self) -> f64 {
        let steps = self.scenario.steps();
        let period_ns = self.scenario.period_ns();
        let watchdog_periods = self.scenario.loop_config().watchdog_periods;
        let mut gate =
            CommandGate::new(GateMode::Realtime { watchdog_periods }, self.scenario.limits().u_max_cmd_v);
        let mut sum_delay_ns = 0.0;
        let start = Instant::now();
        for k in 0..steps {
            let t_s = self.scenario.t_of_step(k);
            let mut state = self.driver.read(k, t_s).state(k, t_s);
            // The driver's rules, checked at the read as `run_driver` does.
            let period = gate.start_period(k);
            if period.trip {
                self.driver.go_safe(0.0);
                self.stats.watchdog_trips += 1;
                // Read again, as `run_driver` does: no time has passed, the output has
                // changed, and the state flagged stale must show the zero volts.
                state = self.driver.read(k, t_s).state(k, t_s);
            }
            state.flags |= gate.state_flags(period);
            self.recorder.on_state(&state);
            let period_start_ns = k * period_ns;
            // A state the supervisor answers nothing (never a plant's own) sends nothing: the
            // commands in flight still arrive.
            if let Some(cmd) = answer(&mut self.supervisor, &mut self.recorder, &state) {
                let mut delay_ns = self.delay.next_ns();
                if delay_ns > self.max_delay_ns {
                    delay_ns = self.max_delay_ns;
                    self.stats.clamped += 1;
                }
                sum_delay_ns += delay_ns as f64;
                self.stats.max_ns = self.stats.max_ns.max(delay_ns);
                let arrival_ns = period_start_ns + delay_ns;
                // A command in flight that would arrive no earlier than this one is overtaken:
                // the driver keeps only the newest, so it will never act. The queue stays
                // ordered by arrival and by seq, and holds at most MAX_DELAY_PERIODS + 2 entries.
                while self.queue.back().is_some_and(|p| p.arrival_ns >= arrival_ns) {
                    self.queue.pop_back();
                    self.stats.superseded += 1;
                }
                self.queue.push_back(Pending { arrival_ns, seq: cmd.seq, u_v: cmd.u_v });
            }
            let period_end_ns = period_start_ns + period_ns;
            while let Some(p) = self.queue.front().copied().filter(|p| p.arrival_ns < period_end_ns) {
                self.queue.pop_front();
                let since_read_s = (p.arrival_ns - period_start_ns) as f64 * 1e-9;
                let cmd = CommandSample { seq: p.seq, u_v: p.u_v, ..CommandSample::zeroed() };
                match gate.on_command(&cmd, k) {
                    CommandVerdict::Apply { .. } => {
                        self.driver.apply(p.u_v, p.seq, since_read_s);
                        self.stats.applied += 1;
                        if p.arrival_ns - p.seq * period_ns > period_ns {
                            self.stats.deadline_misses += 1;
                        }
                    }
                    // A diverged law's NaN: zero volts, as the driver would.
                    CommandVerdict::Invalid { .. } => {
                        self.driver.go_safe(since_read_s);
                        self.stats.rejected += 1;
                    }
                    // Cannot happen (the queue is in seq order, each at or after its period);
                    // the driver would drop it.
                    CommandVerdict::Stale => {}
                }
            }
        }
        let t_end = self.scenario.t_of_step(steps);
        // The driver's end of run, as `run_driver` does it: the last period held to its end,
        // then zero volts at once.
        let _ = self.driver.read(steps, t_end);
        self.driver.go_safe(0.0);
        let mut last = self.driver.read(steps, t_end).state(steps, t_end);
        last.flags |= Flags::END_OF_RUN | Flags::SAFE_OUTPUT;
        self.recorder.on_state(&last);
        self.recorder.finish();
        let loop_s = start.elapsed().as_secs_f64();
        // Overtaken commands never acted; those still in flight at the end count by their delay.
        let late_in_flight =
            self.queue.iter().filter(|p| p.arrival_ns - p.seq * period_ns > period_ns).count();
        self.stats.deadline_misses += self.stats.superseded + late_in_flight as u64;
        self.stats.mean_ns = if steps > 0 { sum_delay_ns / steps as f64 } else { 0.0 };
        // The recorder counted the watchdog's trips from the stale flags, as for any driver;
        // the deadline misses it cannot see (there are no wall-clock stamps offline).
        self.recorder.counters_mut().deadline_misses += self.stats.deadline_misses;
        loop_s
    }

    /// The recorder, with what the run recorded.
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }

    /// What the delay did (the tests').
    #[cfg(test)]
    pub(crate) fn stats(&self) -> &DelayStats {
        &self.stats
    }
}

/// One offline run of `scenario` with `law`: [`OfflineLoop`] when the scenario has no delay
/// (exactly the loop `sim` always ran), else [`DelayedLoop`] with `table` as the distribution of
/// its `delay.from_hlog`. Returns the recorder, the report and what the delay did.
pub(crate) fn simulate_with<L: ControlLaw>(
    scenario: &Scenario,
    law: L,
    table: Option<Arc<DelayTable>>,
    trace_every: u64,
) -> (Recorder, Report, DelayStats) {
    simulate_with_drive(scenario, law, table, trace_every, DriveSchedule::enabled())
}

/// [`simulate_with`], the emulated drive following `drive` (`--drive-*`).
fn simulate_with_drive<L: ControlLaw>(
    scenario: &Scenario,
    law: L,
    table: Option<Arc<DelayTable>>,
    trace_every: u64,
    drive: DriveSchedule,
) -> (Recorder, Report, DelayStats) {
    if scenario.delay().is_zero() {
        let mut run = OfflineLoop::with_law(scenario, law, trace_every).with_drive(drive);
        let loop_s = run.run();
        let report = run.recorder.report("sim", loop_s);
        (run.recorder, report, DelayStats::default())
    } else {
        let delay = DelaySource::for_scenario(scenario, table);
        let mut run = DelayedLoop::with_law(scenario, law, delay, trace_every).with_drive(drive);
        let loop_s = run.run();
        let report = run.recorder.report("sim", loop_s);
        (run.recorder, report, run.stats)
    }
}

/// The distribution a scenario's `delay.from_hlog` names, read; `None` without one.
pub(crate) fn delay_table(scenario: &Scenario) -> Result<Option<Arc<DelayTable>>, DelayLoadError> {
    scenario.delay().from_hlog.as_deref().map(|p| read_delay_table(p).map(Arc::new)).transpose()
}

/// Runs `scenario` offline, its `[delay]` included; fails only if its `delay.from_hlog` cannot
/// be read.
pub fn try_simulate(scenario: &Scenario, trace_every: u64) -> Result<(Recorder, Report), DelayLoadError> {
    try_simulate_with_drive(scenario, trace_every, DriveSchedule::enabled())
}

/// [`try_simulate`], the emulated drive following `drive` (`sim --drive-*`).
pub fn try_simulate_with_drive(
    scenario: &Scenario,
    trace_every: u64,
    drive: DriveSchedule,
) -> Result<(Recorder, Report), DelayLoadError> {
    let table = delay_table(scenario)?;
    let law = Law::new(scenario.controller(), scenario.dt_s());
    let (recorder, report, _) = simulate_with_drive(scenario, law, table, trace_every, drive);
    Ok((recorder, report))
}

/// Runs `scenario` offline; returns the recorder and the report.
///
/// A scenario whose `delay.from_hlog` cannot be read gives an empty run (no steps, null
/// figures): call [`try_simulate`] to learn why. Every other scenario runs in full.
pub fn simulate(scenario: &Scenario, trace_every: u64) -> (Recorder, Report) {
    try_simulate(scenario, trace_every).unwrap_or_else(|_| {
        let recorder = Recorder::untimed(scenario, trace_every);
        let report = recorder.report("sim", 0.0);
        (recorder, report)
    })
}

/// `servo-loop sim`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct SimArgs {
    /// A built-in scenario name or a .toml file.
    #[arg(long)]
    pub scenario: String,
    /// `--set KEY=VALUE`.
    #[command(flatten)]
    pub set: crate::scenarios::SetArgs,
    /// Output folder (created if needed; other files in it are left alone).
    #[arg(long)]
    pub out: PathBuf,
    /// Keep every N-th step in trace.csv (1 keeps all).
    #[arg(long, default_value_t = 10)]
    pub trace_every: u64,
    /// `--drive-disable`, `--drive-quick-stop`, `--drive-fault`: the emulated drive's state,
    /// as plant-sim takes them.
    #[command(flatten)]
    pub drive: DriveArgs,
}

/// Why `servo-loop sim` failed.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scenario or a `--set` (exit 2).
    #[error(transparent)]
    Scenario(#[from] crate::scenarios::ScenarioArgError),
    /// Its `delay.from_hlog` cannot be used (exit 2).
    #[error(transparent)]
    Delay(#[from] DelayLoadError),
    /// Two `--drive-*` windows overlap (exit 2).
    #[error(transparent)]
    Drive(#[from] plant_sim::drive::OverlappingWindows),
    /// The output could not be written (exit 1).
    #[error(transparent)]
    Write(#[from] monitor::output::OutputWriteError),
}

impl common::exit::Fault for SimError {
    fn is_input(&self) -> bool {
        !matches!(self, Self::Write(_))
    }
}

/// `servo-loop sim`: runs the scenario offline, writes `DIR/`, prints the report's summary.
pub fn main(args: &SimArgs) -> Result<(), SimError> {
    let scenario = crate::scenarios::load_with(&args.scenario, &args.set)?;
    let drive = args.drive.schedule()?;
    let (recorder, report) = try_simulate_with_drive(&scenario, args.trace_every, drive)?;
    monitor::output::write_run(&args.out, &recorder, &report)?;
    print!("{}", report.summary());
    println!("  wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::ScenarioFile;
    use plant_sim::delay::SplitMix64;

    fn short(name: &str, duration_s: f64) -> ScenarioFile {
        let mut f = ScenarioFile::builtin(name).unwrap();
        f.run.duration_s = duration_s;
        f
    }

    #[test]
    fn the_delayed_loop_with_zero_delay_is_the_offline_loop_to_the_bit() {
        for name in ["paper-adaptive", "paper-saturated", "paper-pd"] {
            let s = Scenario::validate(short(name, 3.0)).unwrap();
            let mut plain = OfflineLoop::new(&s, 1);
            plain.run();
            let mut delayed = DelayedLoop::new(&s, DelaySource::Fixed(0), 1);
            delayed.run();
            assert_eq!(plain.recorder().rows(), delayed.recorder().rows(), "{name}");
            assert_eq!(delayed.stats().applied, s.steps());
            assert_eq!(delayed.stats().deadline_misses, 0);
        }
    }

    /// The drive in fault over steps 10 000..15 000: the loop answers 0 V, the amplifier puts
    /// out 0 V, the estimates hold bit for bit, and the loop comes back to the reference — in
    /// the plain loop and in the delayed one (whose driver is the realtime one).
    #[test]
    fn a_faulted_drive_gets_zero_volts_the_estimates_hold_and_the_loop_recovers() {
        use plant_sim::drive::parse_fault;
        let s = Scenario::validate(short("paper-adaptive", 3.0)).unwrap();
        let (from, to) = (10_000usize, 15_000usize);
        let schedule = || DriveSchedule::new(vec![parse_fault("10000..15000:0x7500").unwrap()]).unwrap();
        let mut plain = OfflineLoop::new(&s, 1).with_drive(schedule());
        plain.run();
        let mut delayed = DelayedLoop::new(&s, DelaySource::Fixed(0), 1).with_drive(schedule());
        delayed.run();
        let mut enabled = OfflineLoop::new(&s, 1);
        enabled.run();
        for (what, rows) in [("plain", plain.recorder().rows()), ("delayed", delayed.recorder().rows())] {
            // Row k holds what the amplifier put out over period k: 0 V from the sample that
            // reported the fault (row from − 1 ends there) to the one that reported it gone.
            assert!(rows[from - 1..to].iter().all(|r| r.u_v == 0.0 && r.torque_v == 0.0), "{what}");
            // The controller's answers to the states in fault: 0 V.
            assert!(rows[from..to].iter().all(|r| r.w_v == 0.0), "{what}");
            assert!(rows[from - 2].u_v != 0.0 && rows[to].u_v != 0.0, "{what}: before and after, the law's");
            let est = |r: &monitor::trace::TraceRow| (r.j_hat, r.b_hat, r.d_plus_hat_v, r.d_minus_hat_v);
            assert!(rows[from..=to].iter().all(|r| est(r) == est(&rows[from])), "{what}: frozen bit for bit");
            assert_ne!(est(&rows[to + 1]), est(&rows[to]), "{what}: adapting again");
            // The motor coasted off the reference; the law brings it back.
            assert!(rows[to].e_rad.abs() > 0.1, "{what}: {}", rows[to].e_rad);
            let late = rows[25_000..].iter().map(|r| r.e_rad.abs()).fold(0.0, f64::max);
            assert!(late < 0.05, "{what}: recovered to {late} rad");
        }
        assert_eq!(
            plain.recorder().rows(),
            delayed.recorder().rows(),
            "the delayed loop with no delay is the loop"
        );
        assert_eq!(
            plain.recorder().rows()[..from - 1],
            enabled.recorder().rows()[..from - 1],
            "nothing changes before"
        );
        let report = plain.recorder().report("sim", 0.0);
        let d = report.drive_state.expect("states were recorded");
        assert_eq!((d.transitions, d.into.fault, d.into.enabled, d.states_not_enabled), (2, 1, 1, 5_000));
        assert_eq!((d.first[0].step, d.first[0].error_code), (10_000, 0x7500));
    }

    #[test]
    fn a_half_period_delay_splits_each_period_in_two() {
        let s = Scenario::validate(short("paper-adaptive", 0.01)).unwrap();
        let mut run = DelayedLoop::new(&s, DelaySource::Fixed(50_000), 1);
        run.run();
        let rows = run.recorder().rows();
        // The first state is at rest; command 0 acts only from 50 µs on, so θ(t1) is smaller
        // than a full period of it would give.
        let mut full = OfflineLoop::new(&s, 1);
        full.run();
        assert!(rows[1].theta_rad > 0.0 && rows[1].theta_rad < full.recorder().rows()[1].theta_rad);
        assert_eq!(run.stats().deadline_misses, 0);
    }

    #[test]
    fn an_overtaken_command_is_dropped_and_the_watchdog_zeroes_a_silent_line() {
        // Hand-made distribution: half the draws 10 µs, half 900 µs (9 periods).
        let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
        h.record_n(10_000, 50).unwrap();
        h.record_n(900_000, 50).unwrap();
        let table = Arc::new(DelayTable::from_histogram(&h).unwrap());
        let s = Scenario::validate(short("paper-adaptive", 1.0)).unwrap();
        let source = DelaySource::Drawn { table, rng: SplitMix64::new(3) };
        let mut run = DelayedLoop::new(&s, source, 10);
        run.run();
        let st = *run.stats();
        assert!(st.superseded > 1000, "{st:?}");
        assert!(st.watchdog_trips > 0, "four long draws in a row happen in 10 000 steps: {st:?}");
        assert_eq!(run.recorder().rows().len(), 1000);
    }
}
