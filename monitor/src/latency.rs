//! Latency histograms of the IPC loop (DESIGN.md, "Jitter metrics"): HdrHistogram, ns, three
//! significant digits, with the step of the worst sample kept beside each.

use hdrhistogram::Histogram;
use serde::Serialize;

/// The metrics, in report order.
pub const METRICS: [Metric; 5] =
    [Metric::WakeLatency, Metric::PeriodJitter, Metric::CtrlLatency, Metric::Compute, Metric::IoLatency];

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
            Self::IoLatency => "io_latency",
        }
    }

    const fn index(self) -> usize {
        self as usize
    }
}

/// Highest value a histogram tracks (60 s); larger values are clamped to it and counted.
pub const MAX_TRACKABLE_NS: u64 = 60_000_000_000;

/// Percentile summary of one metric (`report.json`'s `latency_ns.<metric>`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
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

/// One histogram per metric, over the whole run, plus the same over the current interval (for
/// the interval log), allocated once up front.
#[derive(Debug, Clone)]
pub struct LatencySet {
    total: [Histogram<u64>; 5],
    interval: [Histogram<u64>; 5],
    max: [(u64, u64); 5],
}

fn histogram() -> Histogram<u64> {
    // Bounds are constants that hdrhistogram accepts (1 ≤ low, high ≥ 2·low, sigfig ≤ 5).
    Histogram::new_with_bounds(1, MAX_TRACKABLE_NS, 3).expect("constant histogram bounds are valid")
}

impl Default for LatencySet {
    fn default() -> Self {
        Self {
            total: std::array::from_fn(|_| histogram()),
            interval: std::array::from_fn(|_| histogram()),
            max: [(0, 0); 5],
        }
    }
}

impl LatencySet {
    /// Records one value (ns) of `metric` at `step`. No allocation.
    #[inline]
    pub fn record(&mut self, metric: Metric, value_ns: u64, step: u64) {
        let i = metric.index();
        let v = value_ns.clamp(1, MAX_TRACKABLE_NS);
        self.total[i].saturating_record(v);
        self.interval[i].saturating_record(v);
        if value_ns > self.max[i].0 || self.total[i].len() == 1 {
            self.max[i] = (value_ns, step);
        }
    }

    /// The whole-run histogram of `metric`.
    pub fn histogram(&self, metric: Metric) -> &Histogram<u64> {
        &self.total[metric.index()]
    }

    /// The current interval's histograms, in [`METRICS`] order; call [`Self::reset_interval`]
    /// after writing them out.
    pub fn interval(&self) -> &[Histogram<u64>; 5] {
        &self.interval
    }

    /// Starts a new interval.
    pub fn reset_interval(&mut self) {
        for h in &mut self.interval {
            h.reset();
        }
    }

    /// The percentile summary of `metric`, or `None` if nothing was recorded.
    pub fn summary(&self, metric: Metric) -> Option<LatencySummary> {
        let h = &self.total[metric.index()];
        if h.is_empty() {
            return None;
        }
        let (max, max_at_step) = self.max[metric.index()];
        Some(LatencySummary {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max,
            max_at_step,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
