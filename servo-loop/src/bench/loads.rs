//! `bench --load cpu|io|mem|all`: the loop and cyclictest under one defined load at a time,
//! side by side with the idle figures, as OSADL's latency plots compare a system under its
//! load profiles.
//!
//! Each load runs on the core `--stress` would take (one the loop does not use, else the
//! controller's), for the length of one cyclictest run and one realtime loop run; then it
//! stops before the next begins, so each column has one load only.

use super::calibrate::{self, Cyclictest};
use super::machine::{CpuSnap, Noise};
use super::stats::Dist;
use super::stress::{self, LoadKind};
use super::{loop_run, Bench, LoopSummary, Row};
use monitor::record::RecordKind;
use serde::Serialize;

/// The loop and cyclictest under one load (or none: the bench's own rows).
#[derive(Debug, Clone, Serialize)]
pub struct LoadResult {
    /// `none`, `cpu`, `io` or `mem`.
    pub load: String,
    /// The load's command (`stress-ng …` or the built-in load), absent for `none`.
    pub command: Option<String>,
    /// cyclictest's wake-up latency (ns), absent when not installed or it failed.
    pub cyclictest_ns: Option<Dist>,
    /// The loop's `wake_latency` (ns).
    pub loop_wake_ns: Option<Dist>,
    /// The loop's `io_latency` (ns).
    pub loop_io_ns: Option<Dist>,
    /// The loop's signed period error, latest (µs).
    pub loop_period_error_max_us: Option<f64>,
    /// The loop's deadline misses.
    pub loop_deadline_misses: Option<u64>,
    /// What the rest of the machine did meanwhile (steal, other processes).
    pub machine_meanwhile: Option<Noise>,
    /// The loop run's report folder.
    pub loop_out: Option<String>,
    /// What failed, if anything.
    pub errors: Vec<String>,
}

/// The idle column, from the bench's own rows and loop run.
pub(super) fn idle(rows: &[Row], loop_run: Option<&LoopSummary>) -> LoadResult {
    let dist = |id: &str| rows.iter().find(|r| r.id == id).and_then(|r| r.dist_ns);
    LoadResult {
        load: "none".into(),
        command: None,
        cyclictest_ns: dist("cyclictest"),
        loop_wake_ns: dist("loop_wake_latency"),
        loop_io_ns: dist("loop_io_latency"),
        loop_period_error_max_us: loop_run.and_then(|l| l.period_error_max_us),
        loop_deadline_misses: loop_run.map(|l| l.counters.deadline_misses),
        machine_meanwhile: rows.iter().find(|r| r.id == "loop_io_latency").and_then(|r| r.machine_meanwhile),
        loop_out: None,
        errors: Vec::new(),
    }
}

/// Runs cyclictest and the realtime loop under each of `kinds`, one at a time.
pub(super) fn under_loads(bench: &Bench<'_>, kinds: &[LoadKind]) -> Vec<LoadResult> {
    let (opts, plan, settings) = (bench.opts, &bench.plan, &bench.settings);
    let allowed = common::rt::allowed_cores();
    let (core, note) = stress::pick_core(&allowed, settings.rt.plant_core, settings.rt.controller_core);
    let mut results = Vec::new();
    for &kind in kinds {
        let name = kind.name();
        eprintln!(
            "bench: --load {name} on {note}: cyclictest {} s, the loop {} s",
            plan.calibration_s, plan.loop_s
        );
        let mut res = LoadResult {
            load: name.into(),
            command: None,
            cyclictest_ns: None,
            loop_wake_ns: None,
            loop_io_ns: None,
            loop_period_error_max_us: None,
            loop_deadline_misses: None,
            machine_meanwhile: None,
            loop_out: None,
            errors: Vec::new(),
        };
        let load =
            match stress::start(&opts.exe, &bench.logs, core, note.clone(), &[kind], &format!("-{name}")) {
                Ok(load) => load,
                Err(e) => {
                    res.errors.push(format!("the {name} load: {e}"));
                    results.push(res);
                    continue;
                }
            };
        res.command = Some(load.info.command.clone());
        let before = CpuSnap::take();
        let logs = bench.logs.join(format!("load-{name}"));
        if let Err(e) = std::fs::create_dir_all(&logs) {
            res.errors.push(format!("{}: {e}", logs.display()));
        }
        match calibrate::cyclictest(&logs, &bench.plant(true), settings.period_ns, plan.calibration_s) {
            Ok(Some(Cyclictest { dist, .. })) => res.cyclictest_ns = dist,
            Ok(None) => {}
            Err(e) => res.errors.push(format!("cyclictest: {e}")),
        }
        let out = opts.out.join(format!("load-{name}"));
        match loop_run::run(
            &opts.exe,
            &bench.scenario_file,
            "realtime",
            Some(plan.loop_s),
            &out,
            &bench.prefix(&format!("load-{name}")),
            RecordKind::None,
        ) {
            Ok(run) => {
                let r = &run.report;
                res.loop_wake_ns = r.latency_ns.get("wake_latency").map(Dist::of_summary);
                res.loop_io_ns = r.latency_ns.get("io_latency").map(Dist::of_summary);
                res.loop_period_error_max_us = r.period_error_us.as_ref().map(|p| p.max_us);
                res.loop_deadline_misses = Some(r.counters.deadline_misses);
                res.loop_out = Some(run.out.display().to_string());
            }
            Err(e) => res.errors.push(format!("the loop: {e}")),
        }
        res.machine_meanwhile = Some(Noise::between(&before, &CpuSnap::take()));
        drop(load);
        results.push(res);
    }
    results
}
