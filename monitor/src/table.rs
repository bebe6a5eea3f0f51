//! `latency.txt`: the latency percentiles a person reads — one summary line per metric, the
//! counters, what each metric measures, then each metric's full percentile distribution in
//! HdrHistogram's `.hgrm` layout (what its `outputPercentileDistribution` prints, and what its
//! online plotter reads).

use crate::latency::{LatencySet, Metric, METRICS};
use crate::report::Report;
use hdrhistogram::Histogram;
use std::fmt::Write as _;

/// What each metric measures, as `latency.txt` explains it.
pub const fn meaning(metric: Metric) -> &'static str {
    match metric {
        Metric::WakeLatency => "plant wake-up − its absolute deadline (cyclictest's latency)",
        Metric::PeriodJitter => "|Δ between consecutive state publications − period|",
        Metric::CtrlLatency => "state published → received by the controller",
        Metric::Compute => "controller receive → command published",
        Metric::CmdLatency => "command published → received by the plant",
        Metric::IoLatency => "state published → its command received by the plant (sensor to actuator)",
    }
}

/// Microseconds with three decimals (the histograms resolve ns).
fn us(ns: u64) -> String {
    format!("{:.3}", ns as f64 * 1e-3)
}

/// The text of `latency.txt`.
pub fn latency_text(set: &LatencySet, report: &Report) -> String {
    let mut out = String::new();
    let dt_us = report.dt_s * 1e6;
    let _ = writeln!(
        out,
        "servo-loop latency: scenario {}, mode {}, {} steps of {dt_us} µs ({:.3} s of sim time)",
        report.scenario,
        report.mode,
        report.steps,
        report.steps as f64 * report.dt_s
    );
    let _ = writeln!(
        out,
        "HdrHistogram, 3 significant digits (max exact); values in µs; `worst at` is the step (and sim \
         time) of the max.\nThe same histograms per second of sim time: latency.hlog.\n"
    );
    let _ = writeln!(
        out,
        "{:<14} {:>9} {:>10} {:>10} {:>10} {:>10} {:>10} {:>11}  worst at",
        "metric", "count", "p50", "p90", "p99", "p99.9", "p99.99", "max"
    );
    let mut recorded = Vec::new();
    for m in METRICS {
        match set.summary(m) {
            Some(s) => {
                recorded.push(m);
                let _ = writeln!(
                    out,
                    "{:<14} {:>9} {:>10} {:>10} {:>10} {:>10} {:>10} {:>11}  step {} (t = {:.4} s)",
                    m.name(),
                    s.count,
                    us(s.p50),
                    us(s.p90),
                    us(s.p99),
                    us(s.p999),
                    us(s.p9999),
                    us(s.max),
                    s.max_at_step,
                    s.max_at_step as f64 * report.dt_s
                );
            }
            None => {
                let why = match (m, report.mode.as_str()) {
                    (Metric::WakeLatency | Metric::PeriodJitter, "lockstep") => {
                        "not recorded: lockstep has no period"
                    }
                    _ => "no sample",
                };
                let _ = writeln!(out, "{:<14} {:>9}  {why}", m.name(), 0);
            }
        }
    }
    let _ = writeln!(out, "\ncounters:");
    if let Ok(serde_json::Value::Object(counters)) = serde_json::to_value(report.counters) {
        for (name, value) in counters {
            let _ = writeln!(out, "  {name:<24} {value}");
        }
    }
    let _ =
        writeln!(out, "  (a deadline miss: io_latency above one period of {dt_us} µs, or no command at all)");
    let _ = writeln!(out, "\nwhat each metric is:");
    for m in METRICS {
        let _ = writeln!(out, "  {:<14} {}", m.name(), meaning(m));
    }
    for m in recorded {
        let _ = writeln!(out, "\n# {} (µs)", m.name());
        hgrm(&mut out, set.histogram(m));
    }
    out
}

/// HdrHistogram's percentile distribution of `h` in µs (5 ticks per half distance), as Java's
/// `outputPercentileDistribution(out, 5, 1000.0)` prints it.
fn hgrm(out: &mut String, h: &Histogram<u64>) {
    let _ = writeln!(
        out,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    let mut total = 0u64;
    for v in h.iter_quantiles(5) {
        total += v.count_since_last_iteration();
        let q = v.quantile_iterated_to();
        let value = h.highest_equivalent(v.value_iterated_to()) as f64 * 1e-3;
        if q < 1.0 {
            let _ = writeln!(out, "{value:12.3} {q:2.12} {total:10} {:14.2}", 1.0 / (1.0 - q));
        } else {
            let _ = writeln!(out, "{value:12.3} {q:2.12} {total:10}");
        }
    }
    let _ =
        writeln!(out, "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]", h.mean() * 1e-3, h.stdev() * 1e-3);
    let _ = writeln!(out, "#[Max     = {:12.3}, Total count    = {:12}]", h.max() as f64 * 1e-3, h.len());
    let _ = writeln!(out, "#[Buckets = {:12}, SubBuckets     = {:12}]", h.buckets(), sub_buckets(h));
}

/// HdrHistogram's sub-bucket count: the power of two ≥ 2·10^sigfig.
fn sub_buckets(h: &Histogram<u64>) -> u64 {
    (2 * 10u64.pow(u32::from(h.sigfig()))).next_power_of_two()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_table_has_a_line_per_metric_and_a_distribution_per_recorded_one() {
        let scenario = common::config::Scenario::builtin("paper-adaptive").unwrap();
        let mut recorder = crate::Recorder::new(&scenario, 10);
        recorder.set_realtime(false);
        let mut report = recorder.report("lockstep", 1.0);
        let mut set = LatencySet::for_run(1e-4, 10_000);
        for k in 1..=1000u64 {
            set.record(Metric::IoLatency, 2_000 + k, k);
        }
        report.steps = 1000;
        let text = latency_text(&set, &report);
        assert!(text.contains("io_latency"), "{text}");
        let line = text.lines().find(|l| l.starts_with("io_latency ")).unwrap();
        assert!(line.contains("1000") && line.contains("3.000") && line.contains("step 1000"), "{line}");
        assert!(text.contains("wake_latency           0  not recorded: lockstep has no period"), "{text}");
        assert!(text.contains("# io_latency (µs)"));
        assert!(!text.contains("# compute (µs)"));
        assert!(text.contains("deadline_misses"), "{text}");
        assert!(text.contains("#[Max     =        3.001, Total count    =         1000]"), "{text}");
        assert!(text.contains("#[Buckets =           26, SubBuckets     =         2048]"), "{text}");
        // A percentile never exceeds the exact worst sample.
        assert!(line.ends_with("3.000       3.000  step 1000 (t = 0.1000 s)"), "{line}");
    }
}
