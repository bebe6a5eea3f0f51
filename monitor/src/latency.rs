//! Latency histograms of the IPC loop (docs/design.md, "Jitter metrics"): HdrHistogram, ns, three
//! significant digits, with the step of the worst sample kept beside each.

use crate::hlog::{write_log, HlogWriteError, Interval, IntervalDecodeError, IntervalStore, LogHeader};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::borrow::Cow;
use std::path::Path;
use std::time::SystemTime;

/// The metrics, in report order.
pub const METRICS: [Metric; 6] = [
    Metric::WakeLatency,
    Metric::PeriodJitter,
    Metric::CtrlLatency,
    Metric::Compute,
    Metric::CmdLatency,
    Metric::IoLatency,
];

/// One latency metric.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// Plant wake-up − its absolute deadline (cyclictest's latency).
    WakeLatency,
    /// |Δ between consecutive state publications − period|.
    PeriodJitter,
    /// State published → received by the controller.
    CtrlLatency,
    /// Controller receive → command published.
    Compute,
    /// Command published → received by the plant: with [`Self::CtrlLatency`] and
    /// [`Self::Compute`], the legs of [`Self::IoLatency`], in the same samples.
    CmdLatency,
    /// State published → its command received by the plant (sensor to actuator).
    IoLatency,
}

impl Metric {
    /// The report key.
    pub const fn name(self) -> &'static str {
        match self {
            Self::WakeLatency => "wake_latency",
            Self::PeriodJitter => "period_jitter",
            Self::CtrlLatency => "ctrl_latency",
            Self::Compute => "compute",
            Self::CmdLatency => "cmd_latency",
            Self::IoLatency => "io_latency",
        }
    }

    /// Its position in [`METRICS`].
    pub const fn index(self) -> usize {
        self as usize
    }
}

/// Highest value a histogram tracks (60 s); larger values are clamped to it and counted.
pub const MAX_TRACKABLE_NS: u64 = 60_000_000_000;

/// Percentile summary of one metric (`report.json`'s `latency_ns.<metric>`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Samples recorded.
    pub count: u64,
    /// Median (ns).
    pub p50: u64,
    /// 90th percentile (ns).
    pub p90: u64,
    /// 99th percentile (ns).
    pub p99: u64,
    /// 99.9th percentile (ns).
    pub p999: u64,
    /// 99.99th percentile (ns).
    pub p9999: u64,
    /// Worst sample (ns, exact).
    pub max: u64,
    /// The step of the worst sample.
    pub max_at_step: u64,
}

/// Microseconds, three significant figures or more (`2.45`, `31.2`, `1250`): how every table
/// a person reads (bench, live view) shows a latency.
pub fn us_3sig(ns: u64) -> String {
    let v = ns as f64 * 1e-3;
    // Chosen on the value as rounded, so 9.999 shows as `10.0`, not `10.00`.
    if v < 9.995 {
        format!("{v:.2}")
    } else if v < 99.95 {
        format!("{v:.1}")
    } else {
        format!("{v:.0}")
    }
}

/// Worst sample per metric in one bin of the timeline (ns; 0 = no sample in the bin).
pub type TimelineBin = [u64; METRICS.len()];

/// Length of one timeline bin in sim time (s): fine enough to show a 1–50 ms stall of the host
/// beside the tracking error it caused (a 1 s interval of the log would hide which one it was).
pub const TIMELINE_BIN_S: f64 = 0.01;
/// Most timeline bins reserved (8 MB); a longer run gets wider bins.
const MAX_TIMELINE_BINS: u64 = 200_000;

/// One histogram per metric over the whole run, the same over the current interval of the
/// interval log (1 s of sim time, see [`crate::hlog`]), the encoded finished intervals, and the
/// worst sample per [`TIMELINE_BIN_S`] of sim time, all allocated up front.
#[derive(Debug, Clone)]
pub struct LatencySet {
    total: [Histogram<u64>; METRICS.len()],
    interval: [Histogram<u64>; METRICS.len()],
    max: [(u64, u64); METRICS.len()],
    intervals: IntervalStore,
    dt_s: f64,
    timeline: Vec<TimelineBin>,
    steps_per_bin: u64,
    last_step: Option<u64>,
    first_wall: Option<SystemTime>,
}

/// A histogram with the loop's bounds (1 ns to [`MAX_TRACKABLE_NS`], 3 significant digits),
/// shared by the recorder and the benchmarks so every figure is binned alike.
#[allow(clippy::expect_used, reason = "constant bounds hdrhistogram accepts: cannot fail")]
pub fn histogram() -> Histogram<u64> {
    // Bounds are constants that hdrhistogram accepts (1 ≤ low, high ≥ 2·low, sigfig ≤ 5).
    Histogram::new_with_bounds(1, MAX_TRACKABLE_NS, 3).expect("constant histogram bounds are valid")
}

impl Default for LatencySet {
    /// A set for a run of unknown length at 100 µs (no timeline; the interval store grows).
    fn default() -> Self {
        Self::for_run(1e-4, 0)
    }
}

impl LatencySet {
    /// A set for a run of `steps` steps of `dt_s`: the interval store and the timeline are
    /// reserved for that length, so recording such a run does not allocate.
    pub fn for_run(dt_s: f64, steps: u64) -> Self {
        Self::with_histograms(dt_s, steps, histogram)
    }

    /// A set for a run whose samples carry no timestamps (the offline runner records no
    /// latency): the same metrics and binning, but each histogram starts at 16 KB and grows
    /// (allocating) only if a value ever arrives, instead of the ~2 ms of start-up that ten
    /// histograms of [`MAX_TRACKABLE_NS`] range take — a tenth of a 10 s paper run offline.
    #[allow(clippy::expect_used, reason = "constant bounds hdrhistogram accepts: cannot fail")]
    pub fn untimed(dt_s: f64, steps: u64) -> Self {
        // The resolution of histogram() (1 ns, 3 significant digits), auto-resizing from [1, 2].
        Self::with_histograms(dt_s, steps, || Histogram::new(3).expect("constant histogram bounds are valid"))
    }

    fn with_histograms(dt_s: f64, steps: u64, histogram: impl Fn() -> Histogram<u64>) -> Self {
        let total: [Histogram<u64>; METRICS.len()] = std::array::from_fn(|_| histogram());
        let intervals = IntervalStore::new(dt_s, steps, &total[0]);
        let per_bin = (TIMELINE_BIN_S / dt_s).round();
        let per_bin = if per_bin.is_finite() && per_bin >= 1.0 { per_bin as u64 } else { 1 };
        let steps_per_bin = per_bin.max(steps.div_ceil(MAX_TIMELINE_BINS));
        let bins = if steps == 0 { 0 } else { steps / steps_per_bin + 2 };
        Self {
            total,
            interval: std::array::from_fn(|_| histogram()),
            max: [(0, 0); METRICS.len()],
            intervals,
            dt_s,
            timeline: vec![[0; METRICS.len()]; usize::try_from(bins).unwrap_or(0)],
            steps_per_bin,
            last_step: None,
            first_wall: None,
        }
    }

    /// Records one value (ns) of `metric` at `step`. No allocation.
    #[inline]
    pub fn record(&mut self, metric: Metric, value_ns: u64, step: u64) {
        let i = metric.index();
        let v = value_ns.clamp(1, MAX_TRACKABLE_NS);
        for h in [&mut self.total[i], &mut self.interval[i]] {
            // In range of a reserved histogram, so `record` cannot fail there; an untimed one
            // grows (`saturating_record` would clamp it to its first size instead).
            if h.record(v).is_err() {
                h.saturating_record(v);
            }
        }
        if value_ns > self.max[i].0 || self.total[i].len() == 1 {
            self.max[i] = (value_ns, step);
        }
        if let Some(bin) =
            usize::try_from(step / self.steps_per_bin).ok().and_then(|b| self.timeline.get_mut(b))
        {
            bin[i] = bin[i].max(value_ns);
        }
        self.last_step = Some(self.last_step.map_or(step, |s| s.max(step)));
        if self.first_wall.is_none() {
            self.first_wall = Some(SystemTime::now());
        }
    }

    /// Ends the current interval of the log once `step` is past it: its histograms go to the
    /// interval store (encoded, no allocation) and the next interval starts empty. Call it with
    /// each state's step before recording that state's samples; intervals with no state at all
    /// (a stall longer than an interval) are skipped, not stored empty.
    #[inline]
    pub fn roll_interval(&mut self, step: u64) {
        if step < self.intervals.next_boundary() {
            return;
        }
        self.intervals.snapshot(&self.interval);
        for h in &mut self.interval {
            if !h.is_empty() {
                h.reset();
            }
        }
        let next = step / self.intervals.steps_per_interval();
        self.intervals.skip_to(next);
    }

    /// The whole-run histogram of `metric`.
    pub fn histogram(&self, metric: Metric) -> &Histogram<u64> {
        &self.total[metric.index()]
    }

    /// The current interval's histograms, in [`METRICS`] order.
    pub fn interval(&self) -> &[Histogram<u64>; METRICS.len()] {
        &self.interval
    }

    /// The finished intervals.
    pub fn intervals(&self) -> &IntervalStore {
        &self.intervals
    }

    /// The worst sample per metric in each timeline bin, from step 0, and the bin's length in
    /// steps.
    pub fn timeline(&self) -> (&[TimelineBin], u64) {
        let used = self.last_step.map_or(0, |s| (s / self.steps_per_bin + 1) as usize);
        (&self.timeline[..used.min(self.timeline.len())], self.steps_per_bin)
    }

    /// The period the set was built for (s).
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Whether any sample of any metric was recorded.
    pub fn is_empty(&self) -> bool {
        self.total.iter().all(Histogram::is_empty)
    }

    /// The interval log's histograms, by time: the stored intervals, then the current one.
    pub fn log_intervals(&self) -> impl Iterator<Item = Result<Interval<'_>, IntervalDecodeError>> + '_ {
        let stored = self.intervals.entries().iter().map(move |e| {
            self.intervals.histogram(e).map(|h| (e.metric, e.first_step, e.end_step, Cow::Owned(h)))
        });
        let (_, first_step) = self.intervals.current();
        let end_step = self.last_step.map_or(first_step, |s| (s + 1).max(first_step));
        let has_current = self.interval.iter().any(|h| !h.is_empty());
        let current = METRICS
            .iter()
            .zip(&self.interval)
            .filter(move |_| has_current)
            .map(move |(&m, h)| Ok((m, first_step, end_step, Cow::Borrowed(h))));
        stored.chain(current)
    }

    /// Writes `latency.hlog` (see [`crate::hlog`]); metrics never recorded get no tag.
    pub fn write_hlog(&self, path: &Path, scenario: &str, mode: &str) -> Result<(), HlogWriteError> {
        let skip: Vec<Metric> = METRICS.iter().copied().filter(|&m| self.histogram(m).is_empty()).collect();
        let header = LogHeader { scenario, mode, start: self.first_wall.unwrap_or_else(SystemTime::now) };
        write_log(path, &header, self.dt_s, self.log_intervals(), &skip)
    }

    /// The percentile summary of `metric`, or `None` if nothing was recorded.
    pub fn summary(&self, metric: Metric) -> Option<LatencySummary> {
        let h = &self.total[metric.index()];
        if h.is_empty() {
            return None;
        }
        let (max, max_at_step) = self.max[metric.index()];
        // A percentile is the top of its bucket (3 significant digits): never above the exact max.
        let at = |q: f64| h.value_at_quantile(q).min(max);
        Some(LatencySummary {
            count: h.len(),
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            p999: at(0.999),
            p9999: at(0.9999),
            max,
            max_at_step,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_untimed_set_grows_to_the_same_figures_as_a_reserved_one() {
        let (mut reserved, mut untimed) =
            (LatencySet::for_run(1e-4, 30_000), LatencySet::untimed(1e-4, 30_000));
        for step in 0..30_000u64 {
            // From 1 ns to past the histogram's range (clamped alike), across interval rolls.
            let v = (step * step * 7919) % 90_000_000_000 + 1;
            for set in [&mut reserved, &mut untimed] {
                set.roll_interval(step);
                set.record(Metric::IoLatency, v, step);
            }
        }
        assert_eq!(reserved.summary(Metric::IoLatency), untimed.summary(Metric::IoLatency));
        assert!(reserved.summary(Metric::IoLatency).is_some_and(|s| s.max > MAX_TRACKABLE_NS));
        let encoded = |set: &LatencySet| {
            set.log_intervals()
                .map(|i| i.map(|(m, a, b, h)| (m.name(), a, b, h.len(), h.max())))
                .collect::<Vec<_>>()
        };
        assert_eq!(encoded(&reserved).len(), 3 * METRICS.len(), "two stored intervals and the current one");
        assert_eq!(
            format!("{:?}", encoded(&reserved)),
            format!("{:?}", encoded(&untimed)),
            "the interval log's histograms"
        );
    }

    #[test]
    fn microseconds_keep_three_significant_digits_across_the_decades() {
        let cases = [
            (2_454, "2.45"),
            (9_994, "9.99"),
            (9_999, "10.0"),
            (31_240, "31.2"),
            (99_960, "100"),
            (1_250_400, "1250"),
        ];
        for (ns, text) in cases {
            assert_eq!(us_3sig(ns), text, "{ns} ns");
        }
    }

    #[test]
    fn known_latencies_give_the_expected_percentiles_and_worst_step() {
        let mut set = LatencySet::default();
        // 1..=10_000 µs-ish values: p50 ≈ 5000, p99 ≈ 9900 (3 significant digits).
        for k in 1..=10_000u64 {
            set.record(Metric::IoLatency, k * 1000, k);
        }
        set.record(Metric::IoLatency, 50_000_000, 77); // one stall
        let s = set.summary(Metric::IoLatency).unwrap();
        assert_eq!(s.count, 10_001);
        assert!((4_990_000..=5_010_000).contains(&s.p50), "{}", s.p50);
        assert!((9_890_000..=9_910_000).contains(&s.p99), "{}", s.p99);
        assert_eq!((s.max, s.max_at_step), (50_000_000, 77));
        assert!(set.summary(Metric::Compute).is_none());
    }

    /// Decodes every interval of an interval log with [`crate::hlog::read`] (hdrhistogram's own
    /// log parser); returns the total count per tag and the number of intervals per tag.
    pub(crate) fn read_back(path: &Path) -> std::collections::BTreeMap<String, (u64, usize)> {
        let log = crate::hlog::read(path).unwrap();
        assert!(log.start_time.is_some() && log.base_time.is_some(), "StartTime and BaseTime");
        let mut out = std::collections::BTreeMap::new();
        for interval in &log.intervals {
            let h = interval.histogram().unwrap();
            let e = out.entry(interval.tag.clone().unwrap()).or_insert((0, 0));
            e.0 += h.len();
            e.1 += 1;
        }
        out
    }

    #[test]
    fn intervals_snapshot_every_second_of_sim_time_and_add_up_to_the_run() {
        // 3.5 s at 100 µs: intervals [0, 10k), [10k, 20k), [20k, 30k) stored, [30k, 35k) current.
        let mut set = LatencySet::for_run(1e-4, 35_000);
        for k in 0..35_000u64 {
            set.roll_interval(k);
            set.record(Metric::WakeLatency, 1_000 + k % 500, k);
            if k % 2 == 0 {
                set.record(Metric::IoLatency, 3_000 + k % 700, k);
            }
        }
        let stored = set.intervals().entries();
        assert_eq!(stored.len(), 3 * METRICS.len());
        let n = METRICS.len();
        assert_eq!((stored[n].index, stored[n].first_step, stored[n].end_step), (1, 10_000, 20_000));
        let mut counts = [0u64; METRICS.len()];
        let mut intervals = [0usize; METRICS.len()];
        for item in set.log_intervals() {
            let (m, first, end, h) = item.unwrap();
            assert!(end > first);
            counts[m.index()] += h.len();
            intervals[m.index()] += 1;
        }
        assert_eq!(intervals, [4; METRICS.len()], "3 stored + the current one, per metric");
        for m in METRICS {
            assert_eq!(counts[m.index()], set.histogram(m).len(), "{}", m.name());
        }
        assert_eq!(counts[Metric::WakeLatency.index()], 35_000);
        assert_eq!(counts[Metric::IoLatency.index()], 17_500);
    }

    #[test]
    fn a_stall_longer_than_an_interval_skips_it() {
        let mut set = LatencySet::for_run(1e-4, 50_000);
        set.record(Metric::IoLatency, 5_000, 1);
        set.roll_interval(35_000); // nothing from 1 to 35 000
        set.record(Metric::IoLatency, 7_000, 35_000);
        let firsts: Vec<u64> = set.log_intervals().map(|r| r.unwrap().1).collect();
        assert_eq!(firsts, [[0; METRICS.len()], [30_000; METRICS.len()]].concat());
    }

    #[test]
    fn the_timeline_keeps_the_worst_sample_per_bin() {
        let mut set = LatencySet::for_run(1e-4, 10_000);
        let (bins, per_bin) = set.timeline();
        assert!(bins.is_empty());
        assert_eq!(per_bin, 100, "10 ms at 100 µs");
        set.record(Metric::CtrlLatency, 2_000, 150);
        set.record(Metric::CtrlLatency, 9_000, 199);
        set.record(Metric::CtrlLatency, 4_000, 120);
        set.record(Metric::IoLatency, 40_000_000, 250);
        let (bins, _) = set.timeline();
        assert_eq!(bins.len(), 3);
        assert_eq!(bins[1][Metric::CtrlLatency.index()], 9_000);
        assert_eq!(bins[2][Metric::IoLatency.index()], 40_000_000);
        assert_eq!(bins[0], [0; METRICS.len()]);
        // Past the reserved bins: recorded in the histograms, not in the timeline.
        set.record(Metric::Compute, 1_000, 1_000_000);
        assert_eq!(set.histogram(Metric::Compute).len(), 1);
    }

    #[test]
    fn the_interval_log_reads_back_with_hdrhistograms_reader_with_the_same_counts() {
        let mut set = LatencySet::for_run(1e-4, 25_000);
        for k in 0..25_000u64 {
            set.roll_interval(k);
            set.record(Metric::CtrlLatency, 1_500 + (k * 7919) % 3_000, k);
            set.record(Metric::Compute, 300 + k % 100, k);
            if k % 1000 == 0 {
                set.record(Metric::IoLatency, 120_000 + k, k);
            }
        }
        let dir = std::env::temp_dir().join(format!("servo-latency-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("latency.hlog");
        set.write_hlog(&path, "unit", "realtime").unwrap();
        let back = read_back(&path);
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(back.len(), 3, "metrics never recorded get no tag: {back:?}");
        for m in [Metric::CtrlLatency, Metric::Compute, Metric::IoLatency] {
            assert_eq!(back[m.name()], (set.histogram(m).len(), 3), "{}", m.name());
        }
    }
}
