//! `latency.hlog`: an HdrHistogram interval log (the format of Java's `HistogramLogWriter`, read
//! by HdrHistogram's own log tools), one tag per metric of [`crate::latency::METRICS`], one
//! interval histogram per second of *sim time*.
//!
//! # Why the intervals are kept in memory and written at the end
//!
//! The monitor process must not write files per period, and its loop must not allocate (a test
//! counts). So [`IntervalStore::snapshot`] encodes each finished interval's histograms with the
//! uncompressed V2 encoding (run-length zig-zag varints: a few hundred bytes to a few KiB per
//! histogram, against ≈ 220 KiB for the histogram itself) into a buffer reserved up front, with
//! a serializer whose scratch space is also reserved up front: no allocation, no system call, once
//! a second. [`write_log`] decodes them at the end of the run and writes the log with the V2
//! *DEFLATE* encoding, which is what Java's `HistogramLogReader` and `HistogramLogProcessor`
//! require ("The buffer does not contain a compressed Histogram" otherwise); the hdrhistogram
//! crate's `Deserializer` reads both.
//!
//! Appending to the file from the monitor's once-a-second flush would have survived a monitor
//! crash with the log up to the last second, but it would put compression (which allocates its
//! zlib state on every call) and file output in the monitor's loop and spread the log's writing
//! over two modules; a monitor that dies loses its report anyway. Kept in memory, a 10 s run
//! holds ≈ 100–300 KiB of encoded intervals.
//!
//! # Timestamps
//!
//! Interval *k* covers steps `[k·N, (k+1)·N)` with `N = round(1 s / dt)` (10 000 at 100 µs): its
//! start timestamp is `k·N·dt` seconds of sim time, and its length `N·dt` (the last interval is
//! as long as the run's remainder). `BaseTime` and `StartTime` are the wall clock of the first
//! latency sample, so `BaseTime + timestamp` is the wall time of the interval in `realtime`
//! (where sim time runs at wall speed); in `lockstep` sim time runs faster than the wall clock and
//! the timestamps stay sim time. Values are nanoseconds; `Interval_Max` is in milliseconds
//! (`MaxValueDivisor` 10⁶, as the Java writer does by default).
//!
//! # Reading it back
//!
//! [`read`] is the one reader of the workspace (the offline delayed loop loads a measured delay
//! distribution with it, the monitor's tests check the writer with it): hdrhistogram's
//! `IntervalLogIterator` parses the lines, and each interval keeps its histogram encoded until
//! [`HlogInterval::histogram`] is asked for it, so a caller decodes only the tags it needs.

use crate::latency::{Metric, METRICS};
use hdrhistogram::serialization::interval_log::{
    IntervalLogIterator, IntervalLogWriterBuilder, IntervalLogWriterError, LogEntry, LogIteratorError, Tag,
};
use hdrhistogram::serialization::{
    DeserializeError, Deserializer, Serializer, V2DeflateSerializeError, V2DeflateSerializer, V2Serializer,
};
use hdrhistogram::Histogram;
use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// Length of one interval of the log, in sim time (s).
pub const INTERVAL_S: f64 = 1.0;

/// Encoded bytes reserved per histogram and interval: generous for 10 000 samples of a loop
/// latency at 3 significant digits (a few KiB in practice); a run that needs more grows the
/// buffer (an allocation in the monitor's loop, once per doubling).
const RESERVE_BYTES_PER_HISTOGRAM: usize = 16 * 1024;
/// At most this much is reserved up front (≈ 13 minutes of intervals); longer runs grow.
const MAX_RESERVED_BYTES: usize = 64 * 1024 * 1024;

/// One interval histogram, stored encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IntervalEntry {
    /// The metric.
    pub metric: Metric,
    /// The interval's number k, from 0.
    pub index: u64,
    /// Its first step (`k·N`).
    pub first_step: u64,
    /// One past its last step.
    pub end_step: u64,
    /// Where its V2 encoding is in the store's buffer.
    offset: usize,
    len: usize,
}

/// The finished intervals of a run, V2-encoded (see the module docs).
pub struct IntervalStore {
    steps_per_interval: u64,
    dt_s: f64,
    /// The interval being recorded now.
    current: u64,
    bytes: Vec<u8>,
    entries: Vec<IntervalEntry>,
    serializer: V2Serializer,
    /// Snapshots that could not be encoded (a count above `i64::MAX`: cannot happen).
    dropped: u64,
}

impl fmt::Debug for IntervalStore {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("IntervalStore")
            .field("steps_per_interval", &self.steps_per_interval)
            .field("dt_s", &self.dt_s)
            .field("current", &self.current)
            .field("entries", &self.entries.len())
            .field("bytes", &self.bytes.len())
            .field("dropped", &self.dropped)
            .finish()
    }
}

impl Clone for IntervalStore {
    fn clone(&self) -> Self {
        Self {
            steps_per_interval: self.steps_per_interval,
            dt_s: self.dt_s,
            current: self.current,
            bytes: self.bytes.clone(),
            entries: self.entries.clone(),
            serializer: V2Serializer::new(),
            dropped: self.dropped,
        }
    }
}

/// Steps in one [`INTERVAL_S`] of sim time at `dt_s` (at least 1).
pub fn steps_per_interval(dt_s: f64) -> u64 {
    let n = (INTERVAL_S / dt_s).round();
    if n.is_finite() && n >= 1.0 {
        n as u64
    } else {
        1
    }
}

impl IntervalStore {
    /// A store for a run of `steps` steps of `dt_s`, with room reserved for all of its intervals
    /// (up to a cap) so that snapshots do not allocate. `histogram` is one of the histograms that
    /// will be snapshot (all have the same bounds): the serializer's scratch space is sized for it.
    pub fn new(dt_s: f64, steps: u64, histogram: &Histogram<u64>) -> Self {
        let steps_per_interval = steps_per_interval(dt_s);
        let intervals = usize::try_from(steps / steps_per_interval + 2).unwrap_or(usize::MAX);
        let histograms = intervals.saturating_mul(METRICS.len());
        let reserve = histograms.saturating_mul(RESERVE_BYTES_PER_HISTOGRAM).min(MAX_RESERVED_BYTES);
        let mut store = Self {
            steps_per_interval,
            dt_s,
            current: 0,
            bytes: Vec::with_capacity(reserve),
            entries: Vec::with_capacity(histograms.min(MAX_RESERVED_BYTES / RESERVE_BYTES_PER_HISTOGRAM)),
            serializer: V2Serializer::new(),
            dropped: 0,
        };
        store.reserve_scratch(histogram);
        store
    }

    /// The serializer reserves `(index of max + 1) · 9` bytes of scratch per call: serialize a
    /// histogram holding its highest trackable value once, so that every later call fits.
    fn reserve_scratch(&mut self, like: &Histogram<u64>) {
        let mut widest = like.clone();
        widest.reset();
        widest.saturating_record(widest.high());
        // Only the scratch space matters; on an error the first snapshot reserves it instead.
        let _ = self.serializer.serialize(&widest, &mut std::io::sink());
    }

    /// Steps per interval (`N`).
    pub fn steps_per_interval(&self) -> u64 {
        self.steps_per_interval
    }

    /// The step at which the current interval ends.
    #[inline]
    pub fn next_boundary(&self) -> u64 {
        (self.current + 1).saturating_mul(self.steps_per_interval)
    }

    /// The interval being recorded: its number and first step.
    pub fn current(&self) -> (u64, u64) {
        (self.current, self.current.saturating_mul(self.steps_per_interval))
    }

    /// Stores `histograms` (in [`METRICS`] order) as the current interval, then starts the next
    /// one. No allocation while the reserved room lasts.
    pub fn snapshot(&mut self, histograms: &[Histogram<u64>; METRICS.len()]) {
        let first_step = self.current.saturating_mul(self.steps_per_interval);
        let end_step = self.next_boundary();
        for (metric, h) in METRICS.iter().zip(histograms) {
            let offset = self.bytes.len();
            match self.serializer.serialize(h, &mut self.bytes) {
                Ok(len) => self.entries.push(IntervalEntry {
                    metric: *metric,
                    index: self.current,
                    first_step,
                    end_step,
                    offset,
                    len,
                }),
                Err(_) => {
                    self.bytes.truncate(offset);
                    self.dropped += 1;
                }
            }
        }
        self.current += 1;
    }

    /// The stored intervals, in order.
    pub fn entries(&self) -> &[IntervalEntry] {
        &self.entries
    }

    /// Decodes one stored interval histogram.
    pub fn histogram(&self, entry: &IntervalEntry) -> Result<Histogram<u64>, IntervalDecodeError> {
        let mut bytes = self.bytes.get(entry.offset..entry.offset + entry.len).unwrap_or_default();
        Deserializer::new().deserialize(&mut bytes).map_err(|source| IntervalDecodeError {
            metric: entry.metric,
            index: entry.index,
            source,
        })
    }

    /// Makes interval `index` the current one, when later than the current (the intervals
    /// between, which no state reached, get no entry).
    pub fn skip_to(&mut self, index: u64) {
        self.current = self.current.max(index);
    }

    /// Sim time of a step (s).
    pub fn t_of_step(&self, step: u64) -> f64 {
        step as f64 * self.dt_s
    }

    /// Snapshots that could not be encoded (always 0 in practice).
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// A stored interval that does not decode (a bug: the store encoded it).
#[derive(Debug, thiserror::Error)]
#[error("interval {index} of {} does not decode: {source}", .metric.name())]
pub struct IntervalDecodeError {
    /// The metric.
    pub metric: Metric,
    /// The interval's number.
    pub index: u64,
    /// The decoder's reason.
    #[source]
    pub source: DeserializeError,
}

/// Why `latency.hlog` could not be written.
#[derive(Debug, thiserror::Error)]
pub enum HlogWriteError {
    /// The file could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A stored interval did not decode (a bug: the store encoded it).
    #[error("cannot write {path}: {source}")]
    Decode {
        /// The path.
        path: PathBuf,
        /// Which interval, and why.
        source: IntervalDecodeError,
    },
    /// An interval histogram could not be encoded.
    #[error("cannot write {path}: {message}")]
    Encode {
        /// The path.
        path: PathBuf,
        /// The encoder's reason.
        message: String,
    },
}

/// What [`write_log`] writes besides the intervals.
#[derive(Debug, Clone)]
pub struct LogHeader<'a> {
    /// The scenario's name.
    pub scenario: &'a str,
    /// `lockstep` or `realtime`.
    pub mode: &'a str,
    /// The wall clock of the first latency sample (`StartTime` and `BaseTime`).
    pub start: SystemTime,
}

/// One interval to write: the metric, its first step, one past its last, and its histogram.
pub type Interval<'h> = (Metric, u64, u64, std::borrow::Cow<'h, Histogram<u64>>);

/// Writes the interval log to `path`: the header, then `intervals` in the order given (by time,
/// every metric of an interval together), skipping the metrics in `skip` (those never recorded).
pub fn write_log<'h>(
    path: &Path,
    header: &LogHeader<'_>,
    dt_s: f64,
    intervals: impl IntoIterator<Item = Result<Interval<'h>, IntervalDecodeError>>,
    skip: &[Metric],
) -> Result<(), HlogWriteError> {
    let io = |source| HlogWriteError::Io { path: path.to_owned(), source };
    let mut text: Vec<u8> = Vec::new();
    let mut serializer = V2DeflateSerializer::new();
    {
        let mut builder = IntervalLogWriterBuilder::new();
        builder
            .add_comment(&format!(
                "[servo-loop latency log: scenario {}, mode {}, dt {} s]",
                header.scenario, header.mode, dt_s
            ))
            .add_comment(
                "[values in ns; one tag per metric; interval timestamps are sim time (s) since the \
                 first step, one interval per second of sim time]",
            )
            .add_comment("[Histogram log format version 1.3]")
            .with_start_time(header.start)
            .with_base_time(header.start)
            .with_max_value_divisor(1e6);
        builder.begin_log_with(&mut text, &mut serializer).map_err(io)?;
    }
    text.extend_from_slice(
        b"\"StartTimestamp\",\"Interval_Length\",\"Interval_Max\",\"Interval_Compressed_Histogram\"\n",
    );
    {
        // No headers this time: only continues the log.
        let mut writer = IntervalLogWriterBuilder::new()
            .with_max_value_divisor(1e6)
            .begin_log_with(&mut text, &mut serializer)
            .map_err(io)?;
        for interval in intervals {
            let (metric, first_step, end_step, h) =
                interval.map_err(|source| HlogWriteError::Decode { path: path.to_owned(), source })?;
            if skip.contains(&metric) {
                continue;
            }
            let start = Duration::from_secs_f64(first_step as f64 * dt_s);
            let length = Duration::from_secs_f64(end_step.saturating_sub(first_step) as f64 * dt_s);
            writer.write_histogram(&h, start, length, Tag::new(metric.name())).map_err(|e| match e {
                IntervalLogWriterError::IoError(source) => io(source),
                IntervalLogWriterError::SerializeError(e) => encode_error(path, &e),
            })?;
        }
    }
    // The divisor comment the builder writes on every begin: keep only the first one.
    let text = dedup_divisor_comment(text);
    let mut file = std::fs::File::create(path).map_err(io)?;
    file.write_all(&text).map_err(io)?;
    file.flush().map_err(io)
}

fn encode_error(path: &Path, e: &V2DeflateSerializeError) -> HlogWriteError {
    HlogWriteError::Encode { path: path.to_owned(), message: e.to_string() }
}

/// The second `begin_log_with` repeats `#[MaxValueDivisor: …]`; drop the repetition.
fn dedup_divisor_comment(text: Vec<u8>) -> Vec<u8> {
    const DIVISOR: &[u8] = b"#[MaxValueDivisor: ";
    let mut seen = false;
    let mut out = Vec::with_capacity(text.len());
    for line in text.split_inclusive(|&b| b == b'\n') {
        if line.starts_with(DIVISOR) {
            if seen {
                continue;
            }
            seen = true;
        }
        out.extend_from_slice(line);
    }
    out
}

/// A `latency.hlog` as [`read`] finds it: its header times and its intervals, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct HlogLog {
    /// The first `#[StartTime: …]`, since the epoch, if there is one.
    pub start_time: Option<Duration>,
    /// The first `#[BaseTime: …]`, since the epoch, if there is one.
    pub base_time: Option<Duration>,
    /// Every interval line, in file order.
    pub intervals: Vec<HlogInterval>,
}

/// One interval line of a log, its histogram still encoded.
#[derive(Debug, Clone, PartialEq)]
pub struct HlogInterval {
    /// Its `Tag=`, if it has one (the monitor tags each with its metric's name).
    pub tag: Option<String>,
    /// Its start timestamp (sim time since the first step, in the monitor's logs).
    pub start: Duration,
    /// Its length.
    pub length: Duration,
    /// Its `Interval_Max`, divided by the log's `MaxValueDivisor` (ms, in the monitor's logs).
    pub max: f64,
    /// The base64 of its V2 (or V2 DEFLATE) histogram encoding.
    encoded: String,
}

impl HlogInterval {
    /// Decodes the interval's histogram.
    pub fn histogram(&self) -> Result<Histogram<u64>, HlogDecodeError> {
        use base64::Engine as _;
        let raw = base64::engine::general_purpose::STANDARD.decode(&self.encoded)?;
        Deserializer::new().deserialize(&mut raw.as_slice()).map_err(HlogDecodeError::Histogram)
    }
}

/// Why `latency.hlog` could not be read.
#[derive(Debug, thiserror::Error)]
pub enum HlogReadError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line is neither a comment, a header nor an interval.
    #[error("{path} is not an HdrHistogram interval log (unreadable from byte {offset})")]
    Parse {
        /// The path.
        path: PathBuf,
        /// Where parsing stopped.
        offset: usize,
    },
}

/// Why an interval's histogram could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum HlogDecodeError {
    /// The encoding is not base64.
    #[error("base64: {0}")]
    Base64(#[from] base64::DecodeError),
    /// The bytes are not a V2 histogram. Shown with `Debug` (`InvalidCookie`, …), as the errors
    /// of `delay.from_hlog` always have.
    #[error("{0:?}")]
    Histogram(#[source] DeserializeError),
}

/// Reads the interval log at `path`: as the monitor writes it, or as HdrHistogram's own tools do.
/// Histograms are not decoded here ([`HlogInterval::histogram`]).
pub fn read(path: &Path) -> Result<HlogLog, HlogReadError> {
    let bytes = std::fs::read(path).map_err(|source| HlogReadError::Io { path: path.to_owned(), source })?;
    let mut log = HlogLog { start_time: None, base_time: None, intervals: Vec::new() };
    for entry in IntervalLogIterator::new(&bytes) {
        let entry = entry.map_err(|LogIteratorError::ParseError { offset }| HlogReadError::Parse {
            path: path.to_owned(),
            offset,
        })?;
        match entry {
            LogEntry::StartTime(t) => {
                log.start_time.get_or_insert(t);
            }
            LogEntry::BaseTime(t) => {
                log.base_time.get_or_insert(t);
            }
            LogEntry::Interval(h) => log.intervals.push(HlogInterval {
                tag: h.tag().map(|t| t.as_str().to_owned()),
                start: h.start_timestamp(),
                length: h.duration(),
                max: h.max(),
                encoded: h.encoded_histogram().to_owned(),
            }),
        }
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::borrow::Cow;

    fn histogram() -> Histogram<u64> {
        Histogram::new_with_bounds(1, crate::latency::MAX_TRACKABLE_NS, 3).unwrap()
    }

    #[test]
    fn intervals_are_one_second_of_sim_time() {
        assert_eq!(steps_per_interval(1e-4), 10_000);
        assert_eq!(steps_per_interval(1e-3), 1_000);
        assert_eq!(steps_per_interval(2.0), 1);
        assert_eq!(steps_per_interval(0.0), 1);
        let store = IntervalStore::new(1e-4, 100_000, &histogram());
        assert_eq!(store.next_boundary(), 10_000);
        assert_eq!(store.current(), (0, 0));
    }

    #[test]
    fn snapshots_decode_to_the_same_histograms_without_allocating_more_room() {
        let mut store = IntervalStore::new(1e-4, 30_000, &histogram());
        let capacity = store.bytes.capacity();
        let mut hs: [Histogram<u64>; METRICS.len()] = std::array::from_fn(|_| histogram());
        for round in 0..3u64 {
            for (i, h) in hs.iter_mut().enumerate() {
                for v in 0..10_000u64 {
                    h.record(1_000 + (v * 7919 + round * 13 + i as u64) % 90_000).unwrap();
                }
            }
            store.snapshot(&hs);
            for h in &mut hs {
                h.reset();
            }
        }
        assert_eq!(store.bytes.capacity(), capacity, "the reserved room sufficed");
        assert_eq!(store.entries().len(), 3 * METRICS.len());
        assert_eq!(store.dropped(), 0);
        let e = store.entries()[METRICS.len() + 2];
        assert_eq!((e.metric, e.index, e.first_step, e.end_step), (METRICS[2], 1, 10_000, 20_000));
        let h = store.histogram(&e).unwrap();
        assert_eq!(h.len(), 10_000);
        assert_eq!(store.next_boundary(), 40_000);
    }

    #[test]
    fn the_log_has_one_tagged_line_per_metric_and_interval() {
        let dir = std::env::temp_dir().join(format!("servo-hlog-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("latency.hlog");
        let mut h = histogram();
        h.record(5_000).unwrap();
        let header = LogHeader { scenario: "s", mode: "realtime", start: SystemTime::UNIX_EPOCH };
        let intervals = [
            Ok((Metric::IoLatency, 0, 10_000, Cow::Borrowed(&h))),
            Ok((Metric::Compute, 0, 10_000, Cow::Borrowed(&h))),
            Ok((Metric::IoLatency, 10_000, 15_000, Cow::Borrowed(&h))),
        ];
        write_log(&path, &header, 1e-4, intervals, &[Metric::Compute]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines.contains(&"#[Histogram log format version 1.3]"), "{text}");
        assert_eq!(text.matches("#[MaxValueDivisor: ").count(), 1, "{text}");
        assert!(lines.iter().any(|l| l.starts_with("\"StartTimestamp\"")), "{text}");
        let data: Vec<&&str> = lines.iter().filter(|l| l.starts_with("Tag=")).collect();
        assert_eq!(data.len(), 2, "{text}");
        assert!(data[0].starts_with("Tag=io_latency,0.000,1.000,0.005,HISTF"), "{}", data[0]);
        assert!(data[1].starts_with("Tag=io_latency,1.000,0.500,"), "{}", data[1]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_reader_gives_back_what_the_writer_wrote_and_names_what_it_cannot_read() {
        let dir = std::env::temp_dir().join(format!("servo-hlog-read-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("latency.hlog");
        let mut h = histogram();
        h.record(5_000).unwrap();
        h.record(7_000).unwrap();
        let start = SystemTime::UNIX_EPOCH + Duration::from_secs(1_700_000_000);
        let header = LogHeader { scenario: "s", mode: "realtime", start };
        let intervals = [
            Ok((Metric::IoLatency, 0, 10_000, Cow::Borrowed(&h))),
            Ok((Metric::Compute, 0, 10_000, Cow::Borrowed(&h))),
            Ok((Metric::IoLatency, 10_000, 15_000, Cow::Borrowed(&h))),
        ];
        write_log(&path, &header, 1e-4, intervals, &[]).unwrap();
        let log = read(&path).unwrap();
        assert_eq!(log.start_time, Some(Duration::from_secs(1_700_000_000)));
        assert_eq!(log.base_time, log.start_time);
        let seen: Vec<(Option<&str>, f64, f64)> = log
            .intervals
            .iter()
            .map(|i| (i.tag.as_deref(), i.start.as_secs_f64(), i.length.as_secs_f64()))
            .collect();
        assert_eq!(
            seen,
            [(Some("io_latency"), 0.0, 1.0), (Some("compute"), 0.0, 1.0), (Some("io_latency"), 1.0, 0.5)]
        );
        for i in &log.intervals {
            assert_eq!(i.histogram().unwrap(), h);
            assert_eq!(i.max, 0.007, "ms");
        }

        let e = read(&dir.join("missing.hlog")).unwrap_err();
        assert!(matches!(e, HlogReadError::Io { .. }) && e.to_string().contains("missing.hlog"), "{e}");
        let garbage = dir.join("garbage.hlog");
        std::fs::write(&garbage, "#[a comment]\nnot,an,interval\n").unwrap();
        let e = read(&garbage).unwrap_err();
        assert!(matches!(e, HlogReadError::Parse { offset: 13, .. }), "{e}");
        let mut bad = log.intervals[0].clone();
        bad.encoded = "not base64!".to_owned();
        assert!(bad.histogram().unwrap_err().to_string().starts_with("base64: "));
        bad.encoded = "AAAAAA==".to_owned();
        assert_eq!(bad.histogram().unwrap_err().to_string(), "InvalidCookie");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
