//! The ratios the targets are set on: the loop's latencies over this machine's best (the
//! calibration loop, the raw iceoryx2 round trip), the transport baseline over iceoryx2, and
//! the loop's own cost over the transport and the maths (the controller's `compute` over the
//! law's step offline, a lockstep step over a raw round trip, the offline loop over the
//! trajectory alone). Each has its bound and a verdict; a miss is a finding, never a failing
//! exit.

use super::blocks::{BlockSummary, Spread};
use super::offline::OfflineResult;
use super::stats::Dist;
use super::{LockstepSummary, Row};
use serde::Serialize;

/// Loop `wake_latency` p99 over the calibration loop's p99: at most this.
pub const TARGET_WAKE_RATIO: f64 = 1.25;
/// Loop `io_latency` p50 over the raw iceoryx2 busy round trip p50: at most this.
pub const TARGET_IO_RATIO: f64 = 1.2;
/// The controller's `compute` p50 over the law's step offline p50: at most this.
pub const TARGET_COMPUTE_RATIO: f64 = 2.0;
/// The offline closed loop over the trajectory alone: at most this.
pub const TARGET_OFFLINE_RATIO: f64 = 3.0;
/// UDS round trip p50 over the iceoryx2 one: at least this.
pub const TARGET_TRANSPORT_RATIO: f64 = 1.5;
/// Lockstep real-time factor: at least this.
pub const TARGET_LOCKSTEP_RTF: f64 = 20.0;
/// Lockstep per-step cost (median of the runs) over the raw busy round trip mean: at most this.
pub const TARGET_LOCKSTEP_STEP_RATIO: f64 = 1.3;

/// One ratio with its target.
#[derive(Debug, Clone, Serialize)]
pub struct Ratio {
    /// Stable key: `wake_p99_over_calibration_p99`, `io_p50_over_iceoryx2_busy_p50`,
    /// `io_p50_over_iceoryx2_busy_p50_blocks`, `io_p50_over_transport_legs_p50`,
    /// `compute_p50_over_law_step_p50`, `lockstep_per_step_over_iceoryx2_busy_mean`,
    /// `offline_loop_over_trajectory`, `uds_busy_p50_over_iceoryx2_busy_p50`,
    /// `uds_blocking_p50_over_iceoryx2_event_p50` (and in the lockstep summary
    /// `lockstep_real_time_factor`).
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
    /// A ratio of alternated blocks: the per-block ratios' spread (`value` is their median).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spread: Option<Spread>,
}

impl Ratio {
    pub(super) fn new(id: &str, label: &str, value: Option<f64>, op: &str, limit: f64) -> Self {
        let pass = value.map(|v| if op == "<=" { v <= limit } else { v >= limit });
        Self { id: id.into(), label: label.into(), value, limit, op: op.into(), pass, spread: None }
    }

    /// The median of per-block ratios, with their spread.
    fn of_blocks(id: &str, label: &str, spread: Option<Spread>, op: &str, limit: f64) -> Self {
        Self { spread, ..Self::new(id, label, spread.map(|s| s.median), op, limit) }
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
pub fn ratios(
    rows: &[Row],
    lockstep: Option<&LockstepSummary>,
    offline: Option<&OfflineResult>,
    blocks: &BlockSummary,
) -> Vec<Ratio> {
    let p50 = |id| dist_of(rows, id).map(|d| d.p50);
    // The transport's two legs of the loop's own samples: state and command, without compute.
    let legs = p50("loop_ctrl_latency").zip(p50("loop_cmd_latency")).map(|(a, b)| a + b);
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
        Ratio::of_blocks(
            "io_p50_over_iceoryx2_busy_p50_blocks",
            "the same, median of alternated blocks (spread below)",
            blocks.io_over_ping,
            "<=",
            TARGET_IO_RATIO,
        ),
        Ratio::new(
            "io_p50_over_transport_legs_p50",
            "loop io_latency p50 / its ctrl + cmd legs' p50 (same run)",
            quotient(p50("loop_io_latency"), legs),
            "<=",
            TARGET_IO_RATIO,
        ),
        Ratio::new(
            "compute_p50_over_law_step_p50",
            "loop compute p50 / the law's step offline p50",
            quotient(p50("loop_compute"), p50("offline_law_step")),
            "<=",
            TARGET_COMPUTE_RATIO,
        ),
        Ratio::new(
            "lockstep_per_step_over_iceoryx2_busy_mean",
            "lockstep time per step (no record) / iceoryx2 busy mean",
            lockstep.and_then(|l| l.per_step_over_raw_mean),
            "<=",
            TARGET_LOCKSTEP_STEP_RATIO,
        ),
        Ratio::new(
            "offline_loop_over_trajectory",
            "offline closed loop / trajectory alone",
            offline.and_then(|o| (o.trajectory_s > 0.0).then(|| o.closed_loop_s / o.trajectory_s)),
            "<=",
            TARGET_OFFLINE_RATIO,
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
