//! The period as practitioners read it: 1 µs linear histograms of the driver's wake latency and
//! of the **signed** period error (early and late), written in the layouts others' tools read —
//! cyclictest's `--histfile` and jitterdebugger's `results.json` — beside the HdrHistograms.
//! Realtime runs only; reserved at start-up, so recording does not allocate.

use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// The range kept in 1 µs bins (µs); beyond it a value counts as an overflow (cyclictest's word).
pub const RANGE_US: i64 = 10_000;

/// Counts per 1 µs bin over [lo, hi] µs, with what fell outside.
#[derive(Debug, Clone)]
pub struct LinearHist {
    lo_us: i64,
    bins: Vec<u64>,
    below: u64,
    above: u64,
    count: u64,
    sum_ns: i128,
    min_ns: i64,
    max_ns: i64,
    /// Values ≤ −1 µs and ≥ +1 µs (a signed histogram's early and late).
    early: u64,
    late: u64,
    /// The steps of the first overflows, as cyclictest lists their cycles.
    overflow_steps: [u64; OVERFLOW_STEPS],
}

/// Overflow steps kept (cyclictest lists its first 50 too, then counts the others).
const OVERFLOW_STEPS: usize = 50;

impl LinearHist {
    /// Bins for [lo_us, hi_us] (allocates them now).
    pub fn new(lo_us: i64, hi_us: i64) -> Self {
        let n = usize::try_from(hi_us - lo_us + 1).unwrap_or(1);
        Self {
            lo_us,
            bins: vec![0; n],
            below: 0,
            above: 0,
            count: 0,
            sum_ns: 0,
            min_ns: i64::MAX,
            max_ns: i64::MIN,
            early: 0,
            late: 0,
            overflow_steps: [0; OVERFLOW_STEPS],
        }
    }

    /// Records one value (ns) of `step`. Binned by flooring to the µs, as cyclictest does. No
    /// allocation.
    #[inline]
    pub fn record(&mut self, value_ns: i64, step: u64) {
        self.count += 1;
        self.sum_ns += i128::from(value_ns);
        self.min_ns = self.min_ns.min(value_ns);
        self.max_ns = self.max_ns.max(value_ns);
        self.early += u64::from(value_ns <= -1000);
        self.late += u64::from(value_ns >= 1000);
        let us = value_ns.div_euclid(1000);
        match usize::try_from(us - self.lo_us).ok().and_then(|i| self.bins.get_mut(i)) {
            Some(bin) => *bin += 1,
            None => {
                let seen = self.below + self.above;
                if let Some(slot) = usize::try_from(seen).ok().and_then(|i| self.overflow_steps.get_mut(i)) {
                    *slot = step;
                }
                if us < self.lo_us {
                    self.below += 1;
                } else {
                    self.above += 1;
                }
            }
        }
    }

    /// Values recorded.
    pub const fn count(&self) -> u64 {
        self.count
    }

    /// `(µs, count)` of every non-empty bin.
    pub fn nonzero(&self) -> impl Iterator<Item = (i64, u64)> + '_ {
        self.bins.iter().enumerate().filter(|(_, &c)| c > 0).map(|(i, &c)| (self.lo_us + i as i64, c))
    }

    fn mean_us(&self) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        self.sum_ns as f64 / self.count as f64 * 1e-3
    }

    /// cyclictest's `--histfile` layout, one thread: `# Histogram`, a line `%06d %06lu` per bin,
    /// then the totals (min, avg, max in whole µs, overflows). Bins below 0 print as `-00005`,
    /// which cyclictest itself never has; its plotting scripts read the same columns.
    pub fn cyclictest_text(&self) -> String {
        let mut out = String::from("# Histogram\n");
        for (i, c) in self.bins.iter().enumerate() {
            let _ = writeln!(out, "{:06} {c:06}", self.lo_us + i as i64);
        }
        let in_range: u64 = self.bins.iter().sum();
        let us = |ns: i64| if self.count == 0 { 0 } else { ns.div_euclid(1000) };
        let _ = writeln!(out, "# Total: {in_range:09}");
        let _ = writeln!(out, "# Min Latencies: {:05}", us(self.min_ns));
        let _ = writeln!(out, "# Avg Latencies: {:05}", self.mean_us().floor() as i64);
        let _ = writeln!(out, "# Max Latencies: {:05}", us(self.max_ns));
        let overflows = self.below + self.above;
        let _ = writeln!(out, "# Histogram Overflows: {overflows:05}");
        let _ = writeln!(out, "# Histogram Overflow at cycle number:");
        let _ = write!(out, "# Thread 0:");
        let listed = usize::try_from(overflows).unwrap_or(usize::MAX).min(OVERFLOW_STEPS);
        for step in &self.overflow_steps[..listed] {
            let _ = write!(out, " {step:05}");
        }
        if overflows > listed as u64 {
            let _ = write!(out, " # {:05} others", overflows - listed as u64);
        }
        out.push_str("\n\n");
        out
    }

    /// jitterdebugger's `results.json` layout (version 3), this histogram as its thread 0:
    /// `histogram` maps µs to counts (non-empty bins only), with `count`, `min`, `max`, `avg`.
    pub fn jitterdebugger_json(&self) -> serde_json::Value {
        let histogram: serde_json::Map<String, serde_json::Value> =
            self.nonzero().map(|(us, c)| (us.to_string(), c.into())).collect();
        let read =
            |path: &str| std::fs::read_to_string(path).map(|s| s.trim().to_owned()).unwrap_or_default();
        let us = |ns: i64| if self.count == 0 { 0 } else { ns.div_euclid(1000) };
        serde_json::json!({
            "version": 3,
            "sysinfo": {
                "sysname": read("/proc/sys/kernel/ostype"),
                "nodename": read("/proc/sys/kernel/hostname"),
                "release": read("/proc/sys/kernel/osrelease"),
                "version": read("/proc/sys/kernel/version"),
                "machine": std::env::consts::ARCH,
                "cpus_online": std::thread::available_parallelism().map_or(0, |n| n.get()),
                "resolution_in_ns": 1000,
            },
            "cpu": {
                "0": {
                    "histogram": histogram,
                    "count": self.count,
                    "min": us(self.min_ns),
                    "max": us(self.max_ns),
                    "avg": (self.mean_us() * 100.0).round() / 100.0,
                }
            }
        })
    }

    /// The summary of a signed histogram.
    pub fn signed_summary(&self) -> SignedSummary {
        let (early, late) = (self.early, self.late);
        let empty = self.count == 0;
        SignedSummary {
            count: self.count,
            min_us: if empty { 0.0 } else { self.min_ns as f64 * 1e-3 },
            max_us: if empty { 0.0 } else { self.max_ns as f64 * 1e-3 },
            mean_us: self.mean_us(),
            early,
            late,
            within_1us: self.count - early - late,
            beyond_range: self.below + self.above,
        }
    }
}

/// report.json's `period_error_us`: consecutive state publications' spacing − the period.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SignedSummary {
    /// Periods measured.
    pub count: u64,
    /// Earliest (most negative, µs).
    pub min_us: f64,
    /// Latest (µs).
    pub max_us: f64,
    /// Mean (µs; a clock that holds its grid averages 0).
    pub mean_us: f64,
    /// Periods 1 µs or more short.
    pub early: u64,
    /// Periods 1 µs or more long.
    pub late: u64,
    /// Within ±1 µs of the period.
    pub within_1us: u64,
    /// Beyond ±[`RANGE_US`].
    pub beyond_range: u64,
}

/// The two histograms of a realtime run.
#[derive(Debug, Clone)]
pub struct JitterHists {
    /// The driver's wake-up − its deadline (cyclictest's latency), 0 to [`RANGE_US`].
    pub wake: LinearHist,
    /// Publication spacing − period, −[`RANGE_US`] to [`RANGE_US`].
    pub period_error: LinearHist,
}

impl Default for JitterHists {
    fn default() -> Self {
        Self { wake: LinearHist::new(0, RANGE_US), period_error: LinearHist::new(-RANGE_US, RANGE_US) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_fall_in_floored_microsecond_bins_and_outside_is_overflow() {
        let mut h = LinearHist::new(-5, 5);
        for (step, ns) in [-5_000, -1, 0, 999, 1_000, 4_999, 5_999, 6_000, -5_001].into_iter().enumerate() {
            h.record(ns, step as u64);
        }
        let bins: Vec<(i64, u64)> = h.nonzero().collect();
        assert_eq!(bins, [(-5, 1), (-1, 1), (0, 2), (1, 1), (4, 1), (5, 1)]);
        let s = h.signed_summary();
        assert_eq!((s.count, s.early, s.late, s.within_1us, s.beyond_range), (9, 2, 4, 3, 2));
        assert_eq!((s.min_us, s.max_us), (-5.001, 6.0));
    }

    #[test]
    fn the_cyclictest_layout_is_cyclictests() {
        let mut h = LinearHist::new(0, 3);
        for (step, ns) in [1_200, 1_900, 3_000, 9_000].into_iter().enumerate() {
            h.record(ns, step as u64);
        }
        let text = h.cyclictest_text();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[..5],
            ["# Histogram", "000000 000000", "000001 000002", "000002 000000", "000003 000001"]
        );
        assert_eq!(
            lines[5..],
            [
                "# Total: 000000003",
                "# Min Latencies: 00001",
                "# Avg Latencies: 00003",
                "# Max Latencies: 00009",
                "# Histogram Overflows: 00001",
                "# Histogram Overflow at cycle number:",
                "# Thread 0: 00003",
                ""
            ]
        );
        let j = h.jitterdebugger_json();
        assert_eq!(j["cpu"]["0"]["histogram"]["1"], 2);
        assert_eq!((j["cpu"]["0"]["count"].as_u64(), j["cpu"]["0"]["max"].as_i64()), (Some(4), Some(9)));
    }
}
