//! Running a plan: each job is one [`crate::sim::simulate_with`], on workers that take jobs from
//! one queue; a run that blew up is classified, never fatal.

use super::{LawChoice, Plan, RunResult, Status};
use crate::sim::simulate_with;
use controller::{KnownInverse, Law};
use monitor::Report;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Whether a run stayed bounded: every figure finite, max |e| within `limits.theta_max_rad`
/// (the range the controller process accepts a state in), and the law never diverged (the
/// supervisor resets a diverged law and the loop goes on, as the controller process does; the
/// run's figures are then those of a recovery, not of the law).
pub fn classify(report: &Report, theta_max_rad: f64) -> Status {
    let t = &report.tracking;
    let finite = |v: Option<f64>| v.is_none_or(f64::is_finite);
    let estimates_finite = report
        .estimates
        .is_none_or(|e| [e.j_hat, e.b_hat, e.d_plus_hat, e.d_minus_hat].iter().all(|v| v.is_finite()));
    let all_finite = finite(t.max_abs_e)
        && finite(t.rms_e)
        && finite(t.rms_e_late)
        && finite(report.input.rms_u)
        && estimates_finite;
    if !all_finite {
        Status::Diverged("NaN or Inf in the error or the estimates")
    } else if t.max_abs_e.is_some_and(|e| e > theta_max_rad) {
        Status::Diverged("runaway: max |e| beyond limits.theta_max_rad")
    } else if report.counters.law_resets > 0 {
        Status::Diverged("the law diverged and was reset (LAW_RESET)")
    } else {
        Status::Ok
    }
}

/// Runs one job of `plan`.
pub fn run_job(plan: &Plan, job: usize) -> RunResult {
    let j = &plan.jobs[job];
    let s = &j.scenario;
    let table = j.delay_table.clone();
    let (recorder, report, delay) = match j.law {
        LawChoice::Scenario => simulate_with(s, Law::new(s.controller(), s.dt_s()), table, plan.trace_every),
        LawChoice::KnownInverse => simulate_with(s, KnownInverse::new(s), table, plan.trace_every),
    };
    let rows = if plan.trace_every == u64::MAX { Vec::new() } else { recorder.rows().to_vec() };
    RunResult { job, status: classify(&report, s.limits().theta_max_rad), report, delay, rows }
}

/// Runs every job on `threads` workers taking jobs from one queue; `on_done` is called as each
/// run finishes (from the worker's thread). Returns the results in job order.
pub fn run_plan(plan: &Plan, threads: usize, on_done: &(dyn Fn(&RunResult) + Sync)) -> Vec<RunResult> {
    let n = plan.jobs.len();
    let threads = threads.clamp(1, n.max(1));
    let next = AtomicUsize::new(0);
    let work = || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= n {
                return done;
            }
            let r = run_job(plan, i);
            on_done(&r);
            done.push(r);
        }
    };
    let mut all: Vec<RunResult> = if threads == 1 {
        work()
    } else {
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads).map(|_| scope.spawn(work)).collect();
            // A worker can only end by returning (panic = abort in release); a panic in a test
            // build is re-raised here.
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
                .collect()
        })
    };
    all.sort_by_key(|r| r.job);
    all
}
