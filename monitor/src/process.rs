//! The monitor process's loop: passive. It wakes every millisecond, drains its subscriber
//! buffers (sized for thousands of samples), feeds the [`Recorder`] in stream order, flushes the
//! trace every second, and reports its progress (read only by a lockstep driver). It never
//! publishes anything the loop waits for in realtime, so it can never slow the loop.

use crate::foxglove::{FoxgloveFeed, FoxgloveOptions, FoxgloveStartError};
use crate::live::{LiveFrame, LiveStartError, LiveView, Phase, LIVE_INTERVAL};
use crate::output::{write_report_files, OutputWriteError};
use crate::record::proto::publisher_key;
use crate::record::{
    Full, RecordEnd, RecordInfo, RecordKind, RecordWriteError, RecordWriter, RecordedCommand, RecordedState,
    RECORD_FILE,
};
use crate::status::StatusBook;
use crate::trace::TraceWriter;
use crate::{Recorder, Report};
use common::cli::Mode;
use common::config::{LimitsConfig, Scenario};
use common::rt::{monotonic_ns, sleep_until_ns};
use common::sample::{CommandSample, MonitorProgress, StateSample, LAYOUT_VERSION, NONE};
use common::service::{
    self, CommandSubscriber, LoanedPublisher, PeerCounts, PortIoError, ServiceNames, Services, ServoNode,
    SetupError, StateSubscriber, StatusSubscriber, MONITOR_BUFFER_SIZE,
};
use common::timeouts::MONITOR_STOP_GRACE;
use common::validate::check_state;
use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How the monitor runs.
#[derive(Debug, Clone)]
pub struct MonitorOptions {
    /// The services of the axis.
    pub names: ServiceNames,
    /// lockstep or realtime (as written in the report).
    pub mode: Mode,
    /// The output folder.
    pub out: PathBuf,
    /// Keep every N-th step in `trace.csv`.
    pub trace_every: u64,
    /// How long to wait for the driver at start-up.
    pub start_timeout: Duration,
    /// Draw the live view on the terminal (`--live`).
    pub live: bool,
    /// Write `record.mcap` (`--record`).
    pub record: RecordKind,
    /// Realtime: the ftrace instance `servo-loop run` armed and `[rt] break_us`; at the end the
    /// monitor saves and explains what it caught (crate::ktrace).
    pub break_trace: Option<(PathBuf, u32)>,
    /// Serve the live view for Foxglove (`--foxglove`).
    pub foxglove: Option<FoxgloveOptions>,
}

/// Why a monitor run failed.
#[derive(Debug, thiserror::Error)]
pub enum MonitorRunError {
    /// Start-up failed: node, services, ports or the wait for the driver.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// An iceoryx2 call of the loop failed.
    #[error(transparent)]
    Io(#[from] PortIoError),
    /// The output could not be written.
    #[error(transparent)]
    Output(#[from] OutputWriteError),
    /// The live view could not start.
    #[error(transparent)]
    Live(#[from] LiveStartError),
    /// The record could not be started.
    #[error(transparent)]
    Record(#[from] RecordWriteError),
    /// The Foxglove server could not start.
    #[error(transparent)]
    Foxglove(#[from] FoxgloveStartError),
}

impl common::exit::Fault for MonitorRunError {
    /// A peer of another layout version, or `--live` without a terminal: the user must act
    /// first.
    fn is_input(&self) -> bool {
        matches!(self, Self::Setup(e) if e.is_input())
            || matches!(self, Self::Live(LiveStartError::NotATerminal))
    }
}

/// How often the monitor drains its buffers.
const DRAIN_INTERVAL_NS: u64 = 1_000_000;
/// How often the Foxglove server is sent the report (latency, counters, estimates).
const FOXGLOVE_REPORT_INTERVAL: Duration = Duration::from_secs(1);
/// How often the trace reaches the file.
const FLUSH_INTERVAL: Duration = Duration::from_secs(1);
/// A state whose command has not come while this many newer states wait is recorded as
/// unanswered (the plant held the previous command).
const ANSWER_WAIT_STATES: usize = 4;

struct Ports {
    states: StateSubscriber,
    commands: CommandSubscriber,
    /// Lockstep only: a realtime driver never reads it, and the progress service has room for
    /// only `MAX_PROGRESS_PUBLISHERS` publishers, which would cap the number of realtime monitors.
    progress: Option<LoanedPublisher<MonitorProgress>>,
    status: StatusSubscriber,
}

/// Samples taken out of iceoryx2, waiting to be fed in stream order.
struct Queues {
    states: VecDeque<StateSample>,
    commands: VecDeque<CommandSample>,
    highest_state_seq: u64,
    first_publish_ns: Option<u64>,
    last_publish_ns: u64,
    end_seen: bool,
    limits: LimitsConfig,
}

impl Queues {
    /// Wall time from the first state's publication to the newest's (s).
    fn loop_s(&self) -> f64 {
        self.first_publish_ns.map_or(0.0, |first| self.last_publish_ns.saturating_sub(first) as f64 * 1e-9)
    }

    fn drain(
        &mut self,
        ports: &Ports,
        recorder: &mut Recorder,
        mut record: Option<&mut RecordWriter>,
        mut live: Option<&mut FoxgloveFeed>,
    ) -> Result<(), MonitorRunError> {
        while let Some(sample) = ports.states.receive()? {
            let s = *sample;
            // Every state as it came, before any check: the record is what crossed the memory.
            let recorded = RecordedState { sample: s, publisher: publisher_key(sample.origin().value()) };
            if let Some(r) = record.as_deref_mut() {
                r.offer_state(recorded);
            }
            if let Some(f) = live.as_deref_mut() {
                f.offer_state(recorded);
            }
            // A state the controller would reject is not the plant's: never recorded. (A `seq`
            // that does not increase is the recorder's to reject.)
            if check_state(&s, None, &self.limits).is_some() {
                recorder.counters_mut().rejected_samples += 1;
                continue;
            }
            self.highest_state_seq = self.highest_state_seq.max(s.seq);
            self.first_publish_ns.get_or_insert(s.t_publish_ns);
            self.last_publish_ns = s.t_publish_ns;
            self.end_seen |= s.is_end_of_run();
            self.states.push_back(s);
        }
        // Commands after states: a command answering a drained state was sent before the next
        // state was, so it is here already unless it is truly late.
        while let Some(sample) = ports.commands.receive()? {
            let c = *sample;
            let recorded = RecordedCommand { sample: c, publisher: publisher_key(sample.origin().value()) };
            if let Some(r) = record.as_deref_mut() {
                r.offer_command(recorded);
            }
            if let Some(f) = live.as_deref_mut() {
                f.offer_command(recorded);
            }
            if c.layout_version != LAYOUT_VERSION {
                recorder.counters_mut().rejected_samples += 1;
                continue;
            }
            if c.seq == NONE {
                // Answers no state (the controller's STALE_STATE command): nothing to pair it
                // with, and it must not wait in the queue for a state that may never come.
                recorder.on_command(&c);
                continue;
            }
            self.commands.push_back(c);
        }
        Ok(())
    }

    /// Feeds the recorder state k, command k, state k+1, …; `all` feeds every state even if
    /// its command has not come (end of the run).
    fn feed(&mut self, recorder: &mut Recorder, all: bool) {
        while let Some(s) = self.states.front().copied() {
            while self.commands.front().is_some_and(|c| c.seq < s.seq) {
                if let Some(c) = self.commands.pop_front() {
                    recorder.on_command(&c);
                }
            }
            let answered = self.commands.front().is_some_and(|c| c.seq == s.seq);
            if !(answered || s.is_end_of_run() || all || self.states.len() > ANSWER_WAIT_STATES) {
                return;
            }
            self.states.pop_front();
            recorder.on_state(&s);
            if answered {
                if let Some(c) = self.commands.pop_front() {
                    recorder.on_command(&c);
                }
            }
        }
        if all {
            while let Some(c) = self.commands.pop_front() {
                recorder.on_command(&c);
            }
        }
    }
}

/// The monitor between start-up and the end of its run: its ports, what it has taken out of
/// them, and the files it writes as it goes.
struct Monitor {
    /// The node lives as long as its ports.
    _node: ServoNode,
    services: Services,
    ports: Ports,
    status: StatusBook,
    queues: Queues,
    recorder: Recorder,
    trace: TraceWriter,
    trace_path: PathBuf,
    flushed_rows: usize,
    last_flush: Instant,
    record: Option<RecordWriter>,
    foxglove: Option<FoxgloveFeed>,
    /// When the Foxglove server was last offered the report (once a second).
    last_report: Instant,
    live: Option<LiveView>,
    last_frame: Instant,
    mode: &'static str,
    /// When a stop was asked for (SIGINT/SIGTERM: Ctrl-C, or a launcher that died): the driver,
    /// stopped by the same signal, is about to publish its 0 V END_OF_RUN state; record it too,
    /// unless the driver is gone or the grace is over.
    stop_asked: Option<Instant>,
    /// [`MonitorOptions::break_trace`], and the period it explains a breach against.
    break_trace: Option<(PathBuf, u32)>,
    period_ns: u64,
    /// Realtime: steal and everyone else's CPU on the loop's cores (crate::cpustat).
    cores: crate::cpustat::CoreSampler,
}

/// Runs the monitor until the driver's end of run or a stop request, then writes the report.
/// Whatever was recorded is written even when the run ends early.
pub fn run(scenario: &Scenario, opts: &MonitorOptions) -> Result<(Recorder, Report), MonitorRunError> {
    let mut monitor = start(scenario, opts)?;
    let mut next_drain_ns = monotonic_ns();
    while !monitor.step()? {
        next_drain_ns += DRAIN_INTERVAL_NS;
        let now = monotonic_ns();
        if next_drain_ns < now {
            next_drain_ns = now;
        }
        sleep_until_ns(next_drain_ns);
    }
    monitor.finish(&opts.out)
}

/// The monitor's place on the axis and its ports. The status subscriber first: it exists before
/// the handshake lets the driver and the controller start, so their start-up reports reach it
/// directly.
fn join(opts: &MonitorOptions) -> Result<(ServoNode, Services, Ports), SetupError> {
    let (node, services) = service::join("monitor", &opts.names, None)?;
    let status = services.status_subscriber()?;
    let ports = Ports {
        states: services.state_subscriber(MONITOR_BUFFER_SIZE)?,
        commands: services.command_subscriber(MONITOR_BUFFER_SIZE)?,
        progress: match opts.mode {
            Mode::Lockstep => Some(LoanedPublisher::new(services.progress_publisher()?)),
            Mode::Realtime => None,
        },
        status,
    };
    Ok((node, services, ports))
}

/// Start-up: the ports, the output folder with the trace and the record begun, the live view,
/// and the wait for the driver.
fn start(scenario: &Scenario, opts: &MonitorOptions) -> Result<Monitor, MonitorRunError> {
    let (node, services, ports) = join(opts)?;
    std::fs::create_dir_all(&opts.out)
        .map_err(|source| OutputWriteError::Io { path: opts.out.clone(), source })?;
    let trace_path = opts.out.join("trace.csv");
    let trace = TraceWriter::create(&trace_path)
        .map_err(|source| OutputWriteError::Io { path: trace_path.clone(), source })?;
    let record = match opts.record {
        RecordKind::Mcap => Some(RecordWriter::start(
            &opts.out.join(RECORD_FILE),
            &RecordInfo {
                scenario_toml: scenario.file().to_toml(),
                scenario_name: scenario.name().to_owned(),
                mode: opts.mode.name().to_owned(),
                axis: opts.names.axis().to_owned(),
                prefix: opts.names.prefix().to_owned(),
            },
            // Lockstep keeps every sample: its driver waits for our progress, which the drain
            // sends only once the writer holds what it took. Realtime never waits.
            match opts.mode {
                Mode::Lockstep => Full::Wait,
                Mode::Realtime => Full::Drop,
            },
        )?),
        RecordKind::None => None,
    };
    let mut recorder = Recorder::new(scenario, opts.trace_every);
    recorder.set_realtime(opts.mode == Mode::Realtime);
    let foxglove = match &opts.foxglove {
        Some(fox) => {
            let info = std::collections::HashMap::from([
                ("scenario".to_owned(), scenario.name().to_owned()),
                ("mode".to_owned(), opts.mode.name().to_owned()),
                ("axis".to_owned(), opts.names.axis().to_owned()),
                ("scenario.toml".to_owned(), scenario.file().to_toml()),
            ]);
            Some(FoxgloveFeed::start(fox, opts.names.axis(), recorder.latency().dt_s(), info)?)
        }
        None => None,
    };
    // Dropped on every way out: the terminal is always given back.
    let live = if opts.live { Some(LiveView::start()?) } else { None };
    let mode = opts.mode.name();
    if let Some(view) = &live {
        view.offer(LiveFrame::of(&recorder, mode, 0.0, Phase::Waiting));
    }
    services
        .wait_for_peers(
            PeerCounts { state_publishers: 1, ..PeerCounts::NONE },
            Instant::now() + opts.start_timeout,
        )
        .map_err(SetupError::from)?;
    let capacity = 2 * MONITOR_BUFFER_SIZE;
    let queues = Queues {
        states: VecDeque::with_capacity(capacity),
        commands: VecDeque::with_capacity(capacity),
        highest_state_seq: 0,
        first_publish_ns: None,
        last_publish_ns: 0,
        end_seen: false,
        limits: *scenario.limits(),
    };
    Ok(Monitor {
        _node: node,
        services,
        ports,
        status: StatusBook::default(),
        queues,
        recorder,
        trace,
        trace_path,
        flushed_rows: 0,
        last_flush: Instant::now(),
        record,
        foxglove,
        last_report: Instant::now(),
        live,
        last_frame: Instant::now(),
        mode,
        stop_asked: None,
        break_trace: opts.break_trace.clone().filter(|_| opts.mode == Mode::Realtime),
        period_ns: scenario.period_ns(),
        cores: crate::cpustat::CoreSampler::start(match opts.mode {
            Mode::Realtime => {
                let mut cores: Vec<usize> =
                    [scenario.rt().plant_core, scenario.rt().controller_core].into_iter().flatten().collect();
                cores.sort_unstable();
                cores.dedup();
                cores
            }
            Mode::Lockstep => Vec::new(),
        }),
    })
}

impl Monitor {
    fn trace_error(&self, source: std::io::Error) -> OutputWriteError {
        OutputWriteError::Io { path: self.trace_path.clone(), source }
    }

    /// Writes the rows recorded since the last flush to trace.csv.
    fn flush_trace(&mut self) -> Result<(), OutputWriteError> {
        let rows = self.recorder.rows();
        let written = self.trace.write_rows(&rows[self.flushed_rows..]).and_then(|()| self.trace.flush());
        written.map_err(|e| self.trace_error(e))?;
        self.flushed_rows = self.recorder.rows().len();
        self.last_flush = Instant::now();
        Ok(())
    }

    /// One drain: every sample waiting, fed to the recorder in stream order; the progress a
    /// lockstep driver reads; the trace flushed once a second; a live frame offered. Returns
    /// whether the run is over (the driver's end of run, or a stop and its grace).
    fn step(&mut self) -> Result<bool, MonitorRunError> {
        self.queues.drain(&self.ports, &mut self.recorder, self.record.as_mut(), self.foxglove.as_mut())?;
        self.status.drain(&self.ports.status);
        if self.stop_asked.is_none() && common::stop::requested() {
            self.stop_asked = Some(Instant::now());
        }
        let done = self.queues.end_seen
            || self.stop_asked.is_some_and(|t| {
                t.elapsed() >= MONITOR_STOP_GRACE || self.services.peer_counts().state_publishers == 0
            });
        let queued = self.queues.states.len();
        self.queues.feed(&mut self.recorder, done);
        if self.queues.states.len() < queued {
            // A drain fed a state: start-up is over (only the first call counts).
            common::alloc_count::loop_started();
        }
        if let Some(publisher) = &mut self.ports.progress {
            // Only a lockstep driver reads it (to stay within the monitor's buffer).
            let progress = MonitorProgress {
                state_seq: self.queues.highest_state_seq,
                layout_version: LAYOUT_VERSION,
                _reserved: 0,
            };
            publisher.send(progress, |_| {})?;
        }
        if done || self.last_flush.elapsed() >= FLUSH_INTERVAL {
            self.flush_trace()?;
        }
        if done {
            return Ok(true);
        }
        if let Some(fox) =
            self.foxglove.as_mut().filter(|_| self.last_report.elapsed() >= FOXGLOVE_REPORT_INTERVAL)
        {
            fox.offer_report(self.recorder.report(self.mode, self.queues.loop_s()));
            self.last_report = Instant::now();
        }
        if let Some(view) = self.live.as_ref().filter(|_| self.last_frame.elapsed() >= LIVE_INTERVAL) {
            let phase = if self.recorder.steps() == 0 { Phase::Waiting } else { Phase::Running };
            view.offer(LiveFrame::of(&self.recorder, self.mode, self.queues.loop_s(), phase));
            self.last_frame = Instant::now();
        }
        Ok(false)
    }

    /// The end of the run: the last rows, the processes' counters (within the stop's grace),
    /// the report, the record's end and every report file in `out`.
    fn finish(mut self, out: &std::path::Path) -> Result<(Recorder, Report), MonitorRunError> {
        common::alloc_count::loop_finished();
        self.recorder.finish();
        self.flush_trace()?;
        let loop_s = self.queues.loop_s();
        if let Some(view) = &self.live {
            view.show(LiveFrame::of(&self.recorder, self.mode, loop_s, Phase::Ended));
        }
        // The controller sends its counters after the END_OF_RUN state: wait a little for them,
        // within the same grace as a stop (the whole exit stays within ORPHAN_EXIT_LIMIT).
        let until = self.stop_asked.unwrap_or_else(Instant::now) + MONITOR_STOP_GRACE;
        while !self.status.counters_complete() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(2));
            self.status.drain(&self.ports.status);
        }
        let mut report = self.recorder.report(self.mode, loop_s);
        self.status.fill(&mut report);
        report.cores = self.cores.finish(&pinned_processes(&report), &cpu_us(&report));
        if let Some((dir, break_us)) = &self.break_trace {
            match crate::ktrace::read_instance(dir, out, self.period_ns, *break_us) {
                Ok(k) => report.kernel_trace = Some(k),
                Err(e) => eprintln!("monitor: the kernel trace: {e}"),
            }
        }
        if let Some(writer) = self.record.take() {
            let end = RecordEnd {
                statuses: self.status.texts(),
                report_json: serde_json::to_string(&report).unwrap_or_default(),
                ..RecordEnd::default()
            };
            // A record that cannot be finished does not cost the run its other files.
            match writer.finish(end) {
                Ok(counts) => {
                    if counts.dropped_states + counts.dropped_commands > 0 {
                        eprintln!(
                            "monitor: {RECORD_FILE} misses {} states and {} commands: its writer fell behind",
                            counts.dropped_states, counts.dropped_commands
                        );
                    }
                    report.record = Some(counts);
                }
                Err(e) => eprintln!("monitor: {e}"),
            }
        }
        if let Some(fox) = self.foxglove.take() {
            report.foxglove = Some(fox.finish());
        }
        report.monitor_cpu_s = Some(common::rt::process_cpu_ns() as f64 * 1e-9);
        write_report_files(out, &self.recorder, &report)?;
        Ok((self.recorder, report))
    }
}

/// The loop processes pinned to each core, from their status reports (`core` applied).
fn pinned_processes(report: &Report) -> std::collections::BTreeMap<usize, Vec<String>> {
    let mut by_core: std::collections::BTreeMap<usize, Vec<String>> = std::collections::BTreeMap::new();
    for item in report.rt.iter().filter(|i| i.setting == "core" && i.applied) {
        if let Some(core) = item.detail.strip_prefix("core ").and_then(|c| c.trim().parse().ok()) {
            by_core.entry(core).or_default().push(item.process.clone());
        }
    }
    by_core
}

/// Each process's CPU time (µs) as its end-of-run status said.
fn cpu_us(report: &Report) -> std::collections::BTreeMap<String, u64> {
    report.processes.iter().filter_map(|(name, c)| Some((name.clone(), *c.get("cpu_us")?))).collect()
}
