//! The transport between controller and amplifier, emulated: the delay each command takes to
//! reach the amplifier, fixed or drawn from a recorded distribution ([`DelayTable`], the
//! buckets of an HdrHistogram, e.g. the `io_latency` of a monitor's `latency.hlog`) by a seeded
//! generator ([`SplitMix64`]), so a drawn delay is reproducible.
//!
//! ```
//! use hdrhistogram::Histogram;
//! use plant_sim::delay::{DelayTable, SplitMix64};
//!
//! let mut h = Histogram::<u64>::new(3).unwrap();
//! h.record_n(20_000, 10).unwrap();
//! let table = DelayTable::from_histogram(&h).unwrap();
//! let d = table.draw(&mut SplitMix64::new(1));
//! assert!(h.equivalent(d, 20_000));
//! ```

use common::config::Scenario;
use hdrhistogram::Histogram;
use std::sync::Arc;

/// A recorded delay distribution to draw from: the buckets of an HdrHistogram (3 significant
/// digits), each drawn with its recorded frequency and uniformly within its value range.
#[derive(Debug, Clone, PartialEq)]
pub struct DelayTable {
    /// (cumulative count up to and including the bucket, lowest value, highest value), in ns.
    buckets: Vec<(u64, u64, u64)>,
    total: u64,
    max_ns: u64,
}

impl DelayTable {
    /// The non-empty buckets of `histogram` (ns); `None` if it recorded nothing.
    pub fn from_histogram(histogram: &Histogram<u64>) -> Option<Self> {
        let mut buckets = Vec::new();
        let mut total = 0u64;
        for v in histogram.iter_recorded() {
            let value = v.value_iterated_to();
            total += v.count_at_value();
            let lo = histogram.lowest_equivalent(value);
            buckets.push((total, lo, histogram.highest_equivalent(value).max(lo)));
        }
        (total > 0).then(|| Self { buckets, total, max_ns: histogram.max() })
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The largest value recorded (ns).
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// One draw (ns).
    #[inline]
    pub fn draw(&self, rng: &mut SplitMix64) -> u64 {
        let r = rng.below(self.total);
        let i = self.buckets.partition_point(|&(cum, _, _)| cum <= r).min(self.buckets.len() - 1);
        let (_, lo, hi) = self.buckets[i];
        lo + rng.below(hi - lo + 1)
    }
}

/// SplitMix64 (Steele, Lea, Flood 2014): a tiny, fast, well-mixed generator; any seed, 0
/// included, gives a full-period stream. Seeded, so a drawn delay is reproducible.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n ≥ 1`), by Lemire's multiply-shift (bias below 2⁻⁶⁴·n, negligible).
    #[inline]
    pub fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next_u64()) * u128::from(n)) >> 64) as u64
    }
}

/// Where each command's delay comes from.
#[derive(Debug, Clone)]
pub enum DelaySource {
    /// The same delay for every command (ns).
    Fixed(u64),
    /// A draw per command from a recorded distribution (shared between runs of a study).
    Drawn {
        /// The distribution.
        table: Arc<DelayTable>,
        /// The seeded generator.
        rng: SplitMix64,
    },
}

impl DelaySource {
    /// The scenario's `[delay]`; `table` must be the distribution of its `from_hlog` if it has
    /// one (read once, shared by every run that uses it).
    pub fn for_scenario(scenario: &Scenario, table: Option<Arc<DelayTable>>) -> Self {
        let d = scenario.delay();
        match (&d.from_hlog, table) {
            (Some(_), Some(table)) => Self::Drawn { table, rng: SplitMix64::new(d.seed) },
            _ => Self::Fixed((d.fixed_us * 1e3).round() as u64),
        }
    }

    /// The delay of the next command (ns).
    #[inline]
    pub fn next_ns(&mut self) -> u64 {
        match self {
            Self::Fixed(ns) => *ns,
            Self::Drawn { table, rng } => table.draw(rng),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_follow_the_recorded_frequencies_and_stay_in_their_buckets() {
        let mut h = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
        h.record_n(20_000, 900).unwrap();
        h.record_n(400_000, 100).unwrap();
        let table = DelayTable::from_histogram(&h).unwrap();
        let mut rng = SplitMix64::new(42);
        let draws: Vec<u64> = (0..100_000).map(|_| table.draw(&mut rng)).collect();
        let long = draws.iter().filter(|&&d| d > 100_000).count();
        assert!((9_000..11_000).contains(&long), "{long}");
        for d in draws {
            let near = |v: u64| h.equivalent(d, v);
            assert!(near(20_000) || near(400_000), "{d}");
        }
    }
}
