//! `record.mcap`'s writer: a thread of its own, fed by the monitor's drain through a bounded
//! channel allocated once at start-up. The drain only copies a sample into a free slot
//! ([`RecordWriter::offer_state`]). In realtime it never waits: with the channel full (the disk
//! stalls for longer than [`RING_SLOTS`] samples take) a sample is dropped from the record and
//! counted, the loop and the rest of the monitor go on. In lockstep ([`Full::Wait`]) there is no
//! deadline to keep and the loop runs as fast as IPC allows, faster than the writer: the drain
//! waits for a free slot, so the monitor's progress report (sent after the drain) counts only
//! samples the writer holds, and the lockstep driver, which waits for that progress, waits for
//! the writer too. Nothing is dropped. The thread wakes every [`WAKE_INTERVAL`] and takes
//! what is waiting, so the drain never has a sleeping thread to wake (no system call per
//! sample), and ends a chunk every [`CHUNK_INTERVAL`]: a killed monitor loses at most that.

use super::proto::{
    command_words, encode, encode_status, file_descriptor_set, state_words, RecordedCommand, RecordedState,
    COMMAND_FIELDS, PACKAGE, STATE_FIELDS,
};
use super::{topic, Record, RecordCounts, Topic, METADATA_RECORD, METADATA_REPORT, METADATA_SCENARIO};
use mcap::records::{MessageHeader, Metadata};
use mcap::{Compression, WriteOptions, Writer};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Samples the channel holds: 1.6 s of a 10 kHz loop's states and commands.
pub const RING_SLOTS: usize = 32_768;
/// Overrides [`RING_SLOTS`] (a positive number): a small channel makes a slow writer, and so
/// lockstep's back-pressure and realtime's counted drops, show in a short test run.
pub const RING_SLOTS_ENV: &str = "SERVO_RECORD_RING_SLOTS";
/// How often the writer thread takes what is waiting.
pub const WAKE_INTERVAL: Duration = Duration::from_millis(5);
/// How often a chunk is ended and reaches the file, whatever its size.
pub const CHUNK_INTERVAL: Duration = Duration::from_secs(1);

/// What [`RecordWriter::offer_state`] does when the channel is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Full {
    /// Drop the sample, counted (realtime: the monitor must never fall behind the loop).
    Drop,
    /// Wait for a free slot (lockstep: the driver waits for the monitor's progress anyway).
    Wait,
}

/// How long a lockstep drain sleeps between two tries at a full channel: a fraction of the
/// writer's [`WAKE_INTERVAL`], short beside the driver's `MONITOR_STALL_LIMIT`. A sleep, not
/// the channel's blocking `send`: that allocates its waiter on first use, in the counted loop.
const FULL_RETRY: Duration = Duration::from_micros(100);

/// What the run is, for the record's metadata.
#[derive(Debug, Clone)]
pub struct RecordInfo {
    /// The scenario, as TOML (the exact one every process ran).
    pub scenario_toml: String,
    /// The scenario's name.
    pub scenario_name: String,
    /// lockstep or realtime.
    pub mode: String,
    /// The axis.
    pub axis: String,
    /// The service prefix.
    pub prefix: String,
}

/// What the monitor hands over at the end of the run.
#[derive(Debug, Clone, Default)]
pub struct RecordEnd {
    /// The status reports as received: (monitor's CLOCK_MONOTONIC ns, text).
    pub statuses: Vec<(u64, String)>,
    /// `report.json`'s text.
    pub report_json: String,
    /// States dropped because the writer was behind (filled in by [`RecordWriter::finish`]).
    pub dropped_states: u64,
    /// Commands dropped because the writer was behind (filled in by [`RecordWriter::finish`]).
    pub dropped_commands: u64,
}

enum Item {
    State(RecordedState),
    Command(RecordedCommand),
    End(Box<RecordEnd>),
}

/// Why the record could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordWriteError {
    /// The file.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP library refused.
    #[error("cannot write {path}: {source}")]
    Mcap {
        /// The path.
        path: PathBuf,
        /// Its error.
        source: mcap::McapError,
    },
    /// [`RING_SLOTS_ENV`] is not a positive number.
    #[error("{RING_SLOTS_ENV}={0:?}: must be a positive whole number of samples")]
    RingSlots(String),
    /// The writer thread could not start, or panicked.
    #[error("the record's writer thread failed: {0}")]
    Thread(String),
}

/// The monitor's side of the record: a slot to offer samples through, and the thread.
#[derive(Debug)]
pub struct RecordWriter {
    tx: Option<SyncSender<Item>>,
    thread: Option<JoinHandle<Result<RecordCounts, RecordWriteError>>>,
    dropped_states: u64,
    dropped_commands: u64,
    full: Full,
    /// How often a lockstep drain found the channel full and waited.
    waits: u64,
}

struct Channels {
    state: u16,
    command: u16,
    status: u16,
}

impl RecordWriter {
    /// Creates `path` (MCAP header, schemas, channels, the scenario as metadata) and starts the
    /// writer thread; `full` says what a full channel does to a sample. The channel holds
    /// [`RING_SLOTS`] samples, or [`RING_SLOTS_ENV`]'s.
    pub fn start(path: &Path, info: &RecordInfo, full: Full) -> Result<Self, RecordWriteError> {
        let slots = match std::env::var(RING_SLOTS_ENV) {
            Ok(v) => v.parse().ok().filter(|&n: &usize| n > 0).ok_or(RecordWriteError::RingSlots(v))?,
            Err(_) => RING_SLOTS,
        };
        Self::start_with(path, info, full, slots)
    }

    /// [`RecordWriter::start`] with a channel of `slots` samples.
    pub(crate) fn start_with(
        path: &Path,
        info: &RecordInfo,
        full: Full,
        slots: usize,
    ) -> Result<Self, RecordWriteError> {
        let file = RecordFile::create(path, info)?;
        let (tx, rx) = sync_channel(slots);
        let thread = std::thread::Builder::new()
            .name("record-writer".to_owned())
            .spawn(move || write_loop(file, &rx))
            .map_err(|e| RecordWriteError::Thread(e.to_string()))?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            dropped_states: 0,
            dropped_commands: 0,
            full,
            waits: 0,
        })
    }

    /// Offers a state to the record: with the channel full, drops it (counted) or waits, as
    /// [`Full`] says.
    #[inline]
    pub fn offer_state(&mut self, state: RecordedState) {
        if !self.offer(Item::State(state)) {
            self.dropped_states += 1;
        }
    }

    /// Offers a command to the record, as [`RecordWriter::offer_state`].
    #[inline]
    pub fn offer_command(&mut self, command: RecordedCommand) {
        if !self.offer(Item::Command(command)) {
            self.dropped_commands += 1;
        }
    }

    fn offer(&mut self, item: Item) -> bool {
        let Some(tx) = &self.tx else { return false };
        let mut item = item;
        // One wait per sample that found the channel full, however many retries it took.
        let mut waited = false;
        loop {
            match tx.try_send(item) {
                Ok(()) => return true,
                Err(TrySendError::Full(back)) if self.full == Full::Wait => {
                    self.waits += u64::from(!waited);
                    waited = true;
                    item = back;
                    std::thread::sleep(FULL_RETRY);
                }
                // Full in realtime: the writer is behind. Disconnected: it stopped on an
                // error, which `finish` reports. Either way the sample is not in the record.
                Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => return false,
            }
        }
    }

    /// How often a lockstep drain waited for the writer ([`Full::Wait`]).
    pub const fn waits(&self) -> u64 {
        self.waits
    }

    /// Samples dropped so far because the writer was behind: (states, commands).
    pub const fn dropped(&self) -> (u64, u64) {
        (self.dropped_states, self.dropped_commands)
    }

    /// Hands over the end of the run, waits for the thread to write the rest and the summary,
    /// and returns what the record holds.
    pub fn finish(mut self, end: RecordEnd) -> Result<RecordCounts, RecordWriteError> {
        let mut end = end;
        let dropped = self.dropped();
        (end.dropped_states, end.dropped_commands) = dropped;
        if let Some(tx) = self.tx.take() {
            // Waits for a free slot: the loop is over, nothing else to keep up with.
            let _ = tx.send(Item::End(Box::new(end)));
        }
        let thread = self.thread.take().ok_or_else(|| RecordWriteError::Thread("finished twice".into()))?;
        let mut counts = thread.join().map_err(|_| RecordWriteError::Thread("it panicked".into()))??;
        counts.dropped_states = dropped.0;
        counts.dropped_commands = dropped.1;
        counts.writer_waits = self.waits;
        Ok(counts)
    }
}

impl Drop for RecordWriter {
    /// Without [`RecordWriter::finish`] (the monitor left on an error): the thread ends the
    /// file as it is, summary included.
    fn drop(&mut self) {
        self.tx.take();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

fn write_loop(mut file: RecordFile, rx: &Receiver<Item>) -> Result<RecordCounts, RecordWriteError> {
    // Off the loop: its allocations (chunk buffers, indexes) are not the hot loop's.
    common::alloc_count::exempt_this_thread();
    let mut last_chunk = Instant::now();
    let end = loop {
        match rx.try_recv() {
            Ok(Item::State(s)) => file.write_state(&s)?,
            Ok(Item::Command(c)) => file.write_command(&c)?,
            Ok(Item::End(end)) => break *end,
            // The monitor left on an error: end the file as it is.
            Err(TryRecvError::Disconnected) => break RecordEnd::default(),
            Err(TryRecvError::Empty) => {
                if last_chunk.elapsed() >= CHUNK_INTERVAL {
                    file.end_chunk()?;
                    last_chunk = Instant::now();
                }
                std::thread::sleep(WAKE_INTERVAL);
            }
        }
    };
    file.finish(&end)
}

/// A record being written, synchronously: what the writer thread drives, and what a tool that
/// writes a record itself ([`write_record`]) uses.
pub struct RecordFile {
    w: Writer<BufWriter<File>>,
    channels: Channels,
    buf: Vec<u8>,
    sequence: [u32; 3],
    counts: RecordCounts,
    path: PathBuf,
}

impl std::fmt::Debug for RecordFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordFile").field("path", &self.path).field("counts", &self.counts).finish()
    }
}

impl RecordFile {
    /// Creates `path`: the MCAP header, schemas, channels, and the scenario as metadata, flushed.
    pub fn create(path: &Path, info: &RecordInfo) -> Result<Self, RecordWriteError> {
        let io = |source| RecordWriteError::Io { path: path.to_owned(), source };
        let mcap = |source| RecordWriteError::Mcap { path: path.to_owned(), source };
        let file = BufWriter::with_capacity(1 << 20, File::create(path).map_err(io)?);
        let options = WriteOptions::new()
            .compression(Some(Compression::Lz4))
            .profile("")
            .library(format!("servo-loop monitor {}", env!("CARGO_PKG_VERSION")));
        let mut w = options.create(file).map_err(mcap)?;
        let schema = file_descriptor_set();
        let schema_id =
            |w: &mut Writer<_>, name: &str| w.add_schema(&format!("{PACKAGE}.{name}"), "protobuf", &schema);
        let (s, c, st) = (
            schema_id(&mut w, "State").map_err(mcap)?,
            schema_id(&mut w, "Command").map_err(mcap)?,
            schema_id(&mut w, "Status").map_err(mcap)?,
        );
        let none = BTreeMap::new();
        let channels = Channels {
            state: w.add_channel(s, &topic(&info.axis, Topic::State), "protobuf", &none).map_err(mcap)?,
            command: w.add_channel(c, &topic(&info.axis, Topic::Command), "protobuf", &none).map_err(mcap)?,
            status: w.add_channel(st, &topic(&info.axis, Topic::Status), "protobuf", &none).map_err(mcap)?,
        };
        let scenario = BTreeMap::from([
            ("scenario.toml".to_owned(), info.scenario_toml.clone()),
            ("name".to_owned(), info.scenario_name.clone()),
            ("mode".to_owned(), info.mode.clone()),
            ("axis".to_owned(), info.axis.clone()),
            ("prefix".to_owned(), info.prefix.clone()),
            ("layout_version".to_owned(), common::sample::LAYOUT_VERSION.to_string()),
            ("servo_loop_version".to_owned(), env!("CARGO_PKG_VERSION").to_owned()),
        ]);
        // First, outside any chunk: a record cut short by a killed monitor still says what ran.
        w.write_metadata(&Metadata { name: METADATA_SCENARIO.to_owned(), metadata: scenario })
            .map_err(mcap)?;
        w.flush().map_err(mcap)?;
        Ok(Self {
            w,
            channels,
            buf: Vec::with_capacity(512),
            sequence: [0; 3],
            counts: RecordCounts::default(),
            path: path.to_owned(),
        })
    }

    fn mcap_error(&self) -> impl FnOnce(mcap::McapError) -> RecordWriteError + '_ {
        move |source| RecordWriteError::Mcap { path: self.path.clone(), source }
    }

    fn write(&mut self, slot: usize, time: u64) -> Result<(), mcap::McapError> {
        let channel_id = [self.channels.state, self.channels.command, self.channels.status][slot];
        self.sequence[slot] = self.sequence[slot].wrapping_add(1);
        let header =
            MessageHeader { channel_id, sequence: self.sequence[slot], log_time: time, publish_time: time };
        self.w.write_to_known_channel(&header, &self.buf)
    }

    /// Writes one state (log time its `t_publish_ns`).
    pub fn write_state(&mut self, s: &RecordedState) -> Result<(), RecordWriteError> {
        encode(&STATE_FIELDS, &state_words(s), &mut self.buf);
        let written = self.write(0, s.sample.t_publish_ns);
        written.map_err(self.mcap_error())?;
        self.counts.states += 1;
        Ok(())
    }

    /// Writes one command (log time its `t_publish_ns`).
    pub fn write_command(&mut self, c: &RecordedCommand) -> Result<(), RecordWriteError> {
        encode(&COMMAND_FIELDS, &command_words(c), &mut self.buf);
        let written = self.write(1, c.sample.t_publish_ns);
        written.map_err(self.mcap_error())?;
        self.counts.commands += 1;
        Ok(())
    }

    /// Ends the current chunk and flushes it to the file: what a killed writer leaves is whole.
    pub fn end_chunk(&mut self) -> Result<(), RecordWriteError> {
        let flushed = self.w.flush();
        flushed.map_err(self.mcap_error())
    }

    /// Writes the status reports and the end-of-run metadata, then the summary; returns what
    /// the file holds.
    pub fn finish(mut self, end: &RecordEnd) -> Result<RecordCounts, RecordWriteError> {
        for (time, text) in &end.statuses {
            encode_status(text, &mut self.buf);
            let written = self.write(2, *time);
            written.map_err(self.mcap_error())?;
            self.counts.statuses += 1;
        }
        let c = self.counts;
        let record = BTreeMap::from([
            ("states".to_owned(), c.states.to_string()),
            ("commands".to_owned(), c.commands.to_string()),
            ("statuses".to_owned(), c.statuses.to_string()),
            ("dropped_states".to_owned(), end.dropped_states.to_string()),
            ("dropped_commands".to_owned(), end.dropped_commands.to_string()),
        ]);
        let path = self.path.clone();
        let mcap = |source| RecordWriteError::Mcap { path: path.clone(), source };
        self.w
            .write_metadata(&Metadata { name: METADATA_RECORD.to_owned(), metadata: record })
            .map_err(mcap)?;
        let report = BTreeMap::from([("report.json".to_owned(), end.report_json.clone())]);
        self.w
            .write_metadata(&Metadata { name: METADATA_REPORT.to_owned(), metadata: report })
            .map_err(mcap)?;
        self.w.finish().map_err(mcap)?;
        let file = self.w.into_inner();
        let file = file
            .into_inner()
            .map_err(|e| RecordWriteError::Io { path: path.clone(), source: e.into_error() })?;
        let mut counts = self.counts;
        counts.bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
        Ok(counts)
    }
}

/// Writes `record` (as read back by [`crate::record::read_record`], perhaps changed) to `path`,
/// with its own scenario metadata and end of run: what a test uses to alter a record.
pub fn write_record(path: &Path, record: &Record) -> Result<RecordCounts, RecordWriteError> {
    let info = |k: &str| record.info(k).unwrap_or_default().to_owned();
    let mut file = RecordFile::create(
        path,
        &RecordInfo {
            scenario_toml: record.scenario_toml().unwrap_or_default().to_owned(),
            scenario_name: info("name"),
            mode: info("mode"),
            axis: info("axis"),
            prefix: info("prefix"),
        },
    )?;
    for s in &record.states {
        file.write_state(s)?;
    }
    for c in &record.commands {
        file.write_command(c)?;
    }
    let meta = |k: &str| {
        record.metadata.get(METADATA_RECORD).and_then(|m| m.get(k)).and_then(|v| v.parse().ok()).unwrap_or(0)
    };
    let end = RecordEnd {
        statuses: record.statuses.clone(),
        report_json: record
            .metadata
            .get(METADATA_REPORT)
            .and_then(|m| m.get("report.json"))
            .cloned()
            .unwrap_or_default(),
        dropped_states: meta("dropped_states"),
        dropped_commands: meta("dropped_commands"),
    };
    file.finish(&end)
}
