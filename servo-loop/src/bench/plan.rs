//! What a bench runs: how long each part runs ([`Plan`], `--quick` and `--duration`), and the
//! real-time settings every part shares ([`Settings`], the scenario's).

use super::BenchOptions;
use common::config::{RtConfig, Scenario};
use serde::Serialize;

/// How long each part runs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Plan {
    /// Each calibration loop (s).
    pub calibration_s: f64,
    /// The realtime loop (s).
    pub loop_s: f64,
    /// Measured round trips per ping-pong.
    pub round_trips: u64,
    /// Round trips before those.
    pub warmup: u64,
}

impl Plan {
    /// The plan of `opts`.
    pub fn of(opts: &BenchOptions) -> Self {
        let mut plan = if opts.quick {
            Self { calibration_s: 0.5, loop_s: 1.0, round_trips: 2_000, warmup: 200 }
        } else {
            Self { calibration_s: 10.0, loop_s: 10.0, round_trips: 100_000, warmup: 10_000 }
        };
        if let Some(d) = opts.duration_s {
            plan.calibration_s = d;
            plan.loop_s = d;
        }
        plan
    }
}

/// The settings every part shares.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Settings {
    /// The period (ns).
    pub period_ns: u64,
    /// The scenario's `[rt]`: the plant's core (calibration, the ping side), the controller's
    /// (the echo side), SCHED_FIFO where a part sleeps, mlockall.
    #[serde(flatten)]
    pub rt: RtConfig,
}

impl Settings {
    /// The period and `[rt]` of `scenario`.
    pub fn of(scenario: &Scenario) -> Self {
        Self { period_ns: scenario.period_ns(), rt: *scenario.rt() }
    }
}
