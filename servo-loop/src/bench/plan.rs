//! What a bench runs: how long each part runs ([`Plan`], `--quick` and `--duration`), and the
//! real-time settings every part shares ([`Settings`], the scenario's).

use super::BenchOptions;
use common::config::Scenario;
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
    /// The plant's core (calibration, the ping side).
    pub plant_core: Option<usize>,
    /// The controller's core (the echo side).
    pub controller_core: Option<usize>,
    /// SCHED_FIFO priority where the part sleeps (0 = off).
    pub fifo_priority: i32,
    /// mlockall.
    pub lock_memory: bool,
}

impl Settings {
    /// The period and `[rt]` of `scenario`.
    pub fn of(scenario: &Scenario) -> Self {
        let rt = scenario.rt();
        Self {
            period_ns: scenario.period_ns(),
            plant_core: rt.plant_core,
            controller_core: rt.controller_core,
            fifo_priority: rt.fifo_priority,
            lock_memory: rt.lock_memory,
        }
    }
}
