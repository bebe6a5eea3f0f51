//! The bus's figures: counted and histogrammed without allocation in the loop, printed and
//! written (`--bus-report`) at the end.

use std::time::Duration;

use hdrhistogram::Histogram;

use crate::PROCESS;

/// The bus's figures, kept without allocation in the loop.
pub(crate) struct BusStats {
    pub(crate) frames: u64,
    pub(crate) timeouts: u64,
    pub(crate) short_wkc: u64,
    pub(crate) errors: u64,
    pub(crate) lost_periods: u64,
    pub(crate) al_recoveries: u64,
    pub(crate) not_op_frames: u64,
    pub(crate) drive_faults: u64,
    pub(crate) rtt_ns: Histogram<u64>,
    pub(crate) dc_offset_ns: Histogram<u64>,
}

impl BusStats {
    pub(crate) fn new() -> Result<Self, String> {
        let h = || Histogram::new_with_bounds(1, 60_000_000_000, 3).map_err(|e| format!("histogram: {e}"));
        Ok(Self {
            frames: 0,
            timeouts: 0,
            short_wkc: 0,
            errors: 0,
            lost_periods: 0,
            al_recoveries: 0,
            not_op_frames: 0,
            drive_faults: 0,
            rtt_ns: h()?,
            dc_offset_ns: h()?,
        })
    }

    fn quantiles_us(h: &Histogram<u64>) -> serde_json::Value {
        if h.is_empty() {
            return serde_json::Value::Null;
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        serde_json::json!({
            "count": h.len(),
            "p50": us(h.value_at_quantile(0.5)),
            "p99": us(h.value_at_quantile(0.99)),
            "max": us(h.max()),
        })
    }

    /// The summary line printed at the end.
    pub(crate) fn line(&self) -> String {
        let q = |h: &Histogram<u64>, p: f64| h.value_at_quantile(p) as f64 / 1000.0;
        let dc = if self.dc_offset_ns.is_empty() {
            "no DC".to_owned()
        } else {
            format!(
                "DC offset p50 {:.1} µs p99 {:.1} µs",
                q(&self.dc_offset_ns, 0.5),
                q(&self.dc_offset_ns, 0.99)
            )
        };
        format!(
            "{PROCESS}: {} frames, {} lost ({} timeouts, {} short working counters, {} errors), {} lost periods, {} AL recoveries, {} drive faults; round trip p50 {:.1} µs p99 {:.1} µs max {:.1} µs; {dc}",
            self.frames,
            self.timeouts + self.short_wkc + self.errors,
            self.timeouts,
            self.short_wkc,
            self.errors,
            self.lost_periods,
            self.al_recoveries,
            self.drive_faults,
            q(&self.rtt_ns, 0.5),
            q(&self.rtt_ns, 0.99),
            self.rtt_ns.max() as f64 / 1000.0,
        )
    }

    /// The figures as JSON (`--bus-report`).
    pub(crate) fn report(&self, dc: bool, frame_timeout: Duration) -> String {
        let s = self;
        let report = serde_json::json!({
            "frames": s.frames,
            "lost_frames": s.timeouts + s.short_wkc + s.errors,
            "timeouts": s.timeouts,
            "short_working_counters": s.short_wkc,
            "errors": s.errors,
            "lost_periods": s.lost_periods,
            "al_recoveries": s.al_recoveries,
            "frames_not_op": s.not_op_frames,
            "drive_faults": s.drive_faults,
            "dc": dc,
            "frame_timeout_us": frame_timeout.as_secs_f64() * 1e6,
            "round_trip_us": BusStats::quantiles_us(&s.rtt_ns),
            "dc_sync_offset_us": BusStats::quantiles_us(&s.dc_offset_ns),
        });
        serde_json::to_string_pretty(&report).unwrap_or_default()
    }
}
