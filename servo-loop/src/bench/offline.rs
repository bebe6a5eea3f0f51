//! The arithmetic the loop's overheads are measured against, run in a peer process of its own
//! (`servo-loop bench-peer offline`) on the controller's core with its settings:
//!
//! - **the law's step offline**: [`Supervisor::on_state`] — the gate's validation, the
//!   observer, the recovery, the reference, the law and the divergence check, everything the
//!   controller process does between receiving a state and loaning its answer — timed per step
//!   with the same clock the process stamps `t_state_rx_ns` and `t_publish_ns` with, on the
//!   states of a closed-loop run of the scenario against its emulator. The loop's `compute` p50
//!   over its p50 is the controller's own cost on top of the maths;
//! - **the offline closed loop** ([`OfflineLoop`]: plant, law, observer, recorder statistics)
//!   and, as its baseline, a loop that only evaluates the reference trajectory, each the whole
//!   scenario, the median of a few repeats (`cargo bench --bench offline` prints the same per
//!   built-in scenario).

use super::peer::{announce_ready, rt_items, PeerError, RtArgs};
use super::proc::{MeasureError, Proc};
use super::stats::{histogram, median, record, Dist};
use crate::sim::OfflineLoop;
use common::config::Scenario;
use common::rt::{apply_rt, monotonic_ns};
use controller::supervisor::{Reply, Supervisor};
use monitor::report::RtItem;
use plant_sim::Emulator;
use serde::{Deserialize, Serialize};
use std::hint::black_box;
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

/// What the offline peer measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OfflineResult {
    /// The real-time settings and what the OS did with them.
    pub rt: Vec<RtItem>,
    /// [`Supervisor::on_state`] per step (ns), every step of the scenario.
    pub law_step: Option<Dist>,
    /// The whole offline closed loop, median over the repeats (s).
    pub closed_loop_s: f64,
    /// The trajectory-only loop over the same steps, median over the repeats (s).
    pub trajectory_s: f64,
    /// Steps per run.
    pub steps: u64,
    /// Repeats of each loop.
    pub repeats: usize,
}

/// The trace stride of the closed loop, as `cargo bench --bench offline` and `sim` keep it.
const TRACE_EVERY: u64 = 10;

/// The reference alone, every step: the floor of any closed loop that follows it.
pub fn trajectory_only(scenario: &Scenario) -> f64 {
    let trajectory = *scenario.reference();
    let start = Instant::now();
    let mut acc = 0.0;
    for k in 0..scenario.steps() {
        acc += trajectory.at(black_box(scenario.t_of_step(k))).alpha_rad_s2;
    }
    black_box(acc);
    start.elapsed().as_secs_f64()
}

/// [`Supervisor::on_state`] timed on every state of a closed-loop run (ns per call).
fn law_steps(scenario: &Scenario) -> Option<Dist> {
    let mut h = histogram();
    let mut plant = Emulator::new(scenario);
    let mut supervisor = Supervisor::new(scenario);
    let dt_s = scenario.dt_s();
    let mut max = 0;
    for k in 0..scenario.steps() {
        let t_s = scenario.t_of_step(k);
        let state = plant.state(k, t_s);
        let t0 = monotonic_ns();
        let reply = supervisor.on_state(black_box(&state));
        let ns = monotonic_ns() - t0;
        record(&mut h, ns);
        max = max.max(ns);
        let u_v = match reply {
            Reply::Send(cmd) => cmd.u_v,
            Reply::Nothing | Reply::Finish => 0.0,
        };
        plant.hold(u_v, k, t_s, dt_s);
    }
    Dist::of(&h, Some(max))
}

/// The peer: measures, prints `result <OfflineResult as JSON>`.
pub fn peer(rt: &RtArgs, scenario: &str, repeats: usize) -> Result<(), PeerError> {
    let scenario = Scenario::load(scenario).map_err(|e| PeerError::Args(e.to_string()))?;
    let repeats = repeats.max(1);
    let items = rt_items("offline", &apply_rt(&rt.settings()));
    announce_ready(&items)?;
    // Warm up (page faults, caches), then alternate the two loops so that a noisy neighbour
    // hits both alike.
    OfflineLoop::new(&scenario, TRACE_EVERY).run();
    let (mut closed, mut baseline) = (Vec::new(), Vec::new());
    for _ in 0..repeats {
        baseline.push(trajectory_only(&scenario));
        closed.push(OfflineLoop::new(&scenario, TRACE_EVERY).run());
    }
    let result = OfflineResult {
        rt: items,
        law_step: law_steps(&scenario),
        // `repeats` ≥ 1: never empty.
        closed_loop_s: median(closed).unwrap_or(f64::NAN),
        trajectory_s: median(baseline).unwrap_or(f64::NAN),
        steps: scenario.steps(),
        repeats,
    };
    let json = serde_json::to_string(&result).map_err(|e| PeerError::Protocol(e.to_string()))?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "result {json}")
        .and_then(|()| out.flush())
        .map_err(|source| PeerError::Io { what: "stdout", source })
}

/// Runs the offline peer as `servo-loop bench-peer offline` and returns what it measured.
pub fn measure(
    exe: &Path,
    log_dir: &Path,
    rt: &RtArgs,
    scenario_file: &Path,
    repeats: usize,
) -> Result<OfflineResult, MeasureError> {
    let mut args: Vec<String> = vec!["bench-peer".into(), "offline".into()];
    args.extend(rt.to_args());
    args.extend([
        "--scenario".into(),
        scenario_file.display().to_string(),
        "--repeats".into(),
        repeats.to_string(),
    ]);
    let what = "the offline loop".to_owned();
    let mut p = Proc::spawn(&what, exe, &args, log_dir, "offline")?;
    p.expect("ready", Duration::from_secs(30))?;
    let line = p.expect("result", Duration::from_secs(300))?;
    p.finish(Duration::from_secs(10))?;
    serde_json::from_str(&line).map_err(|e| MeasureError::Protocol { what, line, reason: e.to_string() })
}
