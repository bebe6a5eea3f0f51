//! Study throughput: a 100-run grid of the 10 s paper scenario (λ = 5..14 × k = 5..50, 10 × 10)
//! on one worker thread (the baseline, measured in the same run) and on every core, then the
//! whole `study` command end to end (plan, runs, study.csv, study.md, the plot).
//! Run: `cargo bench -p servo-loop --bench study`.
#![allow(clippy::expect_used, reason = "a benchmark: a failed set-up ends it with its message")]

use common::config::Scenario;
use servo_loop::study::{plan, run_plan, run_study, StudyOptions};
use std::time::Instant;

const ROUNDS: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let base = Scenario::builtin("paper-adaptive").expect("built-in");
    let opts = StudyOptions {
        vary: vec!["lambda=5..14:1".into(), "k=5..50:5".into()],
        threads: None,
        ..Default::default()
    };
    let plan = plan(&base, &opts).expect("a valid grid");
    let runs = plan.jobs.len();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    // Warm up (page faults, frequency scaling), then alternate single and all-core rounds so a
    // noisy neighbour on the host hits both alike.
    let warm = run_plan(&plan, cores, &|_| {});
    let diverged = warm.iter().filter(|r| !r.status.is_ok()).count();
    let (mut single, mut multi) = (Vec::new(), Vec::new());
    for _ in 0..ROUNDS {
        let t = Instant::now();
        run_plan(&plan, 1, &|_| {});
        single.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        run_plan(&plan, cores, &|_| {});
        multi.push(t.elapsed().as_secs_f64());
    }
    let (single, multi) = (median(single), median(multi));
    let dir = std::env::temp_dir().join(format!("servo-study-bench-{}", std::process::id()));
    let whole = median(
        (0..ROUNDS)
            .map(|_| {
                let t = Instant::now();
                run_study(&base, &opts, &dir).expect("the study runs and writes");
                t.elapsed().as_secs_f64()
            })
            .collect(),
    );
    let _ = std::fs::remove_dir_all(&dir);

    println!(
        "machine: {cores} cores; grid: {runs} runs of {} ({} steps each, {diverged} diverged); \
         {ROUNDS} rounds, median",
        base.name(),
        base.steps()
    );
    println!("{:<34} {:>10} {:>10} {:>12}", "", "wall", "runs/s", "vs 1 thread");
    println!(
        "{:<34} {:>9.3}s {:>10.1} {:>12}",
        "run_plan, 1 thread (baseline)",
        single,
        runs as f64 / single,
        "1.00x"
    );
    println!(
        "{:<34} {:>9.3}s {:>10.1} {:>11.2}x",
        format!("run_plan, {cores} threads"),
        multi,
        runs as f64 / multi,
        single / multi
    );
    println!(
        "{:<34} {:>9.3}s {:>10.1} {:>11.2}x",
        format!("whole study + files, {cores} threads"),
        whole,
        runs as f64 / whole,
        single / whole
    );
    let speedup_ok = single / multi >= 1.8 || cores < 2;
    println!(
        "targets: >= 1.8x single-core throughput on all cores: {} ({:.2}x); \
         100-run study < 2 s: {} ({:.2} s)",
        if speedup_ok { "met" } else { "MISSED" },
        single / multi,
        if whole < 2.0 { "met" } else { "MISSED" },
        whole
    );
}
