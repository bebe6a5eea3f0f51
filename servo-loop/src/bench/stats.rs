//! Percentiles of one measurement, from an HdrHistogram (ns, 3 significant digits, as the
//! loop's own metrics), so every row of the bench table is computed the same way.

use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};

/// Highest value a bench histogram tracks (60 s, as the loop's).
pub const MAX_TRACKABLE_NS: u64 = monitor::latency::MAX_TRACKABLE_NS;

pub use monitor::latency::{histogram, us_3sig as us};

/// The median of a few repeated figures (the mean of the middle two for an even count), `None`
/// when there are none.
pub fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

/// Records `ns` (clamped into the histogram's range). No allocation.
#[inline]
pub fn record(h: &mut Histogram<u64>, ns: u64) {
    h.saturating_record(ns.clamp(1, MAX_TRACKABLE_NS));
}

/// The distribution of one measurement (ns).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Dist {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50: u64,
    /// 90th percentile.
    pub p90: u64,
    /// 99th percentile.
    pub p99: u64,
    /// 99.9th percentile.
    pub p999: u64,
    /// 99.99th percentile.
    pub p9999: u64,
    /// Worst sample (exact when `exact_max` was given, else the top of its bucket).
    pub max: u64,
    /// Mean.
    pub mean: f64,
}

impl Dist {
    /// The distribution of `h`, `None` if empty. Percentiles are capped at `exact_max` (the
    /// top of a 3-digit bucket can lie above the worst sample).
    pub fn of(h: &Histogram<u64>, exact_max: Option<u64>) -> Option<Self> {
        if h.is_empty() {
            return None;
        }
        let max = exact_max.unwrap_or_else(|| h.max());
        let at = |q: f64| h.value_at_quantile(q).min(max);
        Some(Self {
            count: h.len(),
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
            p999: at(0.999),
            p9999: at(0.9999),
            max,
            mean: h.mean(),
        })
    }

    /// From a loop metric of `report.json`.
    pub fn of_summary(s: &monitor::latency::LatencySummary) -> Self {
        Self {
            count: s.count,
            p50: s.p50,
            p90: s.p90,
            p99: s.p99,
            p999: s.p999,
            p9999: s.p9999,
            max: s.max,
            mean: f64::NAN,
        }
    }

    /// The columns of the table, in order: p50, p90, p99, p99.9, p99.99, max.
    pub fn columns(&self) -> [u64; 6] {
        [self.p50, self.p90, self.p99, self.p999, self.p9999, self.max]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_samples_give_known_percentiles_capped_at_the_max() {
        let mut h = histogram();
        for v in 1..=1000u64 {
            record(&mut h, v * 1000);
        }
        let d = Dist::of(&h, Some(1_000_000)).unwrap();
        assert_eq!(d.count, 1000);
        assert!((499_000..=501_000).contains(&d.p50), "{}", d.p50);
        assert!((989_000..=991_000).contains(&d.p99), "{}", d.p99);
        assert_eq!((d.p9999, d.max), (1_000_000, 1_000_000));
        assert!(Dist::of(&histogram(), None).is_none());
        assert_eq!((us(2_454), us(31_240), us(1_250_400)), ("2.45".into(), "31.2".into(), "1250".into()));
    }
}
