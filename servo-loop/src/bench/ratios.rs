//! The ratios the targets are set on: the loop's latencies over this machine's best (the
//! calibration loop, the raw iceoryx2 round trip), and the transport baseline over iceoryx2.
//! Each has its bound and a verdict; a miss is a finding, never a failing exit.

use super::stats::Dist;
use super::Row;
use serde::Serialize;

/// Loop `wake_latency` p99 over the calibration loop's p99: at most this.
pub const TARGET_WAKE_RATIO: f64 = 1.25;
/// Loop `io_latency` p50 over the raw iceoryx2 busy round trip p50: at most this.
pub const TARGET_IO_RATIO: f64 = 1.5;
/// UDS round trip p50 over the iceoryx2 one: at least this.
pub const TARGET_TRANSPORT_RATIO: f64 = 1.5;
/// Lockstep real-time factor (cargo bench only): at least this.
pub const TARGET_LOCKSTEP_RTF: f64 = 20.0;
/// Lockstep per-step cost over the raw busy round trip mean (cargo bench only): at most this.
pub const TARGET_LOCKSTEP_STEP_RATIO: f64 = 1.5;

/// One ratio with its target.
#[derive(Debug, Clone, Serialize)]
pub struct Ratio {
    /// Stable key: `wake_p99_over_calibration_p99`, `io_p50_over_iceoryx2_busy_p50`,
    /// `uds_busy_p50_over_iceoryx2_busy_p50`, `uds_blocking_p50_over_iceoryx2_event_p50`.
    pub id: String,
    /// For people.
    pub label: String,
    /// The ratio, absent when a side is missing.
    pub value: Option<f64>,
    /// The target's bound.
    pub limit: f64,
    /// `<=` or `>=`.
    pub op: String,
    /// Whether the target is met.
    pub pass: Option<bool>,
}

impl Ratio {
    pub(super) fn new(id: &str, label: &str, value: Option<f64>, op: &str, limit: f64) -> Self {
        let pass = value.map(|v| if op == "<=" { v <= limit } else { v >= limit });
        Self { id: id.into(), label: label.into(), value, limit, op: op.into(), pass }
    }

    /// `PASS`, `MISS` or `n/a`.
    pub fn verdict(&self) -> &'static str {
        match self.pass {
            Some(true) => "PASS",
            Some(false) => "MISS",
            None => "n/a",
        }
    }
}

pub(super) fn dist_of<'a>(rows: &'a [Row], id: &str) -> Option<&'a Dist> {
    rows.iter().find(|r| r.id == id).and_then(|r| r.dist_ns.as_ref())
}

fn quotient(a: Option<u64>, b: Option<u64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b > 0 => Some(a as f64 / b as f64),
        _ => None,
    }
}

/// The ratios the targets are set on.
pub fn ratios(rows: &[Row]) -> Vec<Ratio> {
    let p50 = |id| dist_of(rows, id).map(|d| d.p50);
    let p99 = |id| dist_of(rows, id).map(|d| d.p99);
    vec![
        Ratio::new(
            "wake_p99_over_calibration_p99",
            "loop wake_latency p99 / calibration (plant's wait) p99",
            quotient(p99("loop_wake_latency"), p99("calibration_hybrid")),
            "<=",
            TARGET_WAKE_RATIO,
        ),
        Ratio::new(
            "io_p50_over_iceoryx2_busy_p50",
            "loop io_latency p50 / iceoryx2 busy round trip p50",
            quotient(p50("loop_io_latency"), p50("iceoryx2_busy")),
            "<=",
            TARGET_IO_RATIO,
        ),
        Ratio::new(
            "uds_busy_p50_over_iceoryx2_busy_p50",
            "UDS busy round trip p50 / iceoryx2 busy p50",
            quotient(p50("uds_busy"), p50("iceoryx2_busy")),
            ">=",
            TARGET_TRANSPORT_RATIO,
        ),
        Ratio::new(
            "uds_blocking_p50_over_iceoryx2_event_p50",
            "UDS blocking round trip p50 / iceoryx2 event p50",
            quotient(p50("uds_blocking"), p50("iceoryx2_event")),
            ">=",
            TARGET_TRANSPORT_RATIO,
        ),
    ]
}
