//! The loop's side of a kernel trace on a threshold (docs/jitter.md): `servo-loop run` arms an
//! ftrace instance (sched, irq and timer events on the loop's cores) and names it with
//! `--break-trace DIR`; the driver opens the instance's `trace_marker` and `tracing_on` at
//! start-up and, on the first period that breaches `[rt] break_us`, writes one marker line and
//! stops the tracer, in that period. The ring then holds what ran before the breach.
//!
//! In the hot loop this is one comparison per metric; the two writes happen once.

use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::path::Path;

/// The marker's text up to its fields: `servo-loop break: step=K metric=M value_ns=V limit_ns=L`.
pub const MARKER_PREFIX: &str = "servo-loop break:";

/// The first period checked: those before are start-up (first touch of every page and cache
/// line of the IPC path, peers still settling), which a loop's report counts apart too.
pub const ARMED_FROM_STEP: u64 = 100;

/// What breached.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BreachMetric {
    /// The driver's wake-up − its absolute deadline (the period started late).
    WakeLatency,
    /// State published → its command received.
    IoLatency,
}

impl BreachMetric {
    /// The metric's name, as in report.json's `latency_ns`.
    pub const fn name(self) -> &'static str {
        match self {
            Self::WakeLatency => "wake_latency",
            Self::IoLatency => "io_latency",
        }
    }
}

/// The breach that stopped the trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Breach {
    /// The period.
    pub step: u64,
    /// Which metric.
    pub metric: BreachMetric,
    /// Its value (ns).
    pub value_ns: u64,
}

/// The armed trigger: the instance's marker and switch, opened, and the threshold.
#[derive(Debug)]
pub struct TraceBreak {
    marker: File,
    tracing_on: File,
    limit_ns: u64,
    fired: Option<Breach>,
}

impl TraceBreak {
    /// Opens `instance/trace_marker` and `instance/tracing_on` (start-up: allocates).
    pub fn open(instance: &Path, limit_us: u32) -> std::io::Result<Self> {
        let open = |name: &str| OpenOptions::new().write(true).open(instance.join(name));
        Ok(Self {
            marker: open("trace_marker")?,
            tracing_on: open("tracing_on")?,
            limit_ns: u64::from(limit_us) * 1000,
            fired: None,
        })
    }

    /// The threshold (ns).
    pub const fn limit_ns(&self) -> u64 {
        self.limit_ns
    }

    /// The breach that fired it, if one did.
    pub const fn fired(&self) -> Option<Breach> {
        self.fired
    }

    /// Checks one value; on the first above the threshold, writes the marker and stops the
    /// tracer (two `write`s, once; no allocation: the line is formatted on the stack).
    /// Returns whether this call fired it.
    #[inline]
    pub fn check(&mut self, step: u64, metric: BreachMetric, value_ns: u64) -> bool {
        if value_ns <= self.limit_ns || self.fired.is_some() || step < ARMED_FROM_STEP {
            return false;
        }
        self.fire(Breach { step, metric, value_ns });
        true
    }

    #[cold]
    fn fire(&mut self, breach: Breach) {
        self.fired = Some(breach);
        let mut line = [0u8; 160];
        let len = {
            let mut w = &mut line[..];
            let _ = writeln!(
                w,
                "{MARKER_PREFIX} step={} metric={} value_ns={} limit_ns={}",
                breach.step,
                breach.metric.name(),
                breach.value_ns,
                self.limit_ns
            );
            160 - w.len()
        };
        // The marker first, so the ring ends with it. A failed write loses the capture only.
        let _ = self.marker.write(&line[..len]);
        let _ = self.tracing_on.write(b"0");
    }
}

/// A marker line's fields, or `None` if `text` (a `tracing_mark_write` payload) is not one.
pub fn parse_marker(text: &str) -> Option<(u64, String, u64, u64)> {
    let rest = text.trim().strip_prefix(MARKER_PREFIX)?;
    let mut step = None;
    let mut metric = None;
    let mut value = None;
    let mut limit = None;
    for field in rest.split_whitespace() {
        match field.split_once('=') {
            Some(("step", v)) => step = v.parse().ok(),
            Some(("metric", v)) => metric = Some(v.to_owned()),
            Some(("value_ns", v)) => value = v.parse().ok(),
            Some(("limit_ns", v)) => limit = v.parse().ok(),
            _ => {}
        }
    }
    Some((step?, metric?, value?, limit?))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fake instance: two plain files stand for tracefs's.
    fn instance(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("servo-ktrace-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("trace_marker"), "").unwrap();
        std::fs::write(dir.join("tracing_on"), "").unwrap();
        dir
    }

    #[test]
    fn fires_once_on_the_first_value_above_the_limit_and_writes_a_marker_that_parses() {
        let dir = instance("fire");
        let mut b = TraceBreak::open(&dir, 100).unwrap();
        let k = ARMED_FROM_STEP;
        assert!(!b.check(k - 1, BreachMetric::WakeLatency, 9_000_000), "start-up is not checked");
        assert!(!b.check(k, BreachMetric::WakeLatency, 100_000), "at the limit is not above it");
        assert!(b.check(k + 1, BreachMetric::IoLatency, 100_001));
        assert!(!b.check(k + 2, BreachMetric::WakeLatency, 9_000_000), "once only");
        assert_eq!(
            b.fired(),
            Some(Breach { step: k + 1, metric: BreachMetric::IoLatency, value_ns: 100_001 })
        );
        let marker = std::fs::read_to_string(dir.join("trace_marker")).unwrap();
        assert_eq!(parse_marker(&marker), Some((k + 1, "io_latency".into(), 100_001, 100_000)));
        assert_eq!(std::fs::read_to_string(dir.join("tracing_on")).unwrap(), "0");
        assert_eq!(parse_marker("something else"), None);
    }
}
