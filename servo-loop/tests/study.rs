//! `servo-loop study` and the offline delay: the grid against individual runs, divergence as a
//! row, and the delay model against hand-built loops — all asserted in simulated time.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report
#![allow(unsafe_code, reason = "a counting global allocator")]

use common::config::{Scenario, ScenarioFile};
use common::sample::{Flags, NONE};
use controller::{Reply, Supervisor};
use monitor::latency::{LatencySet, Metric};
use monitor::Recorder;
use plant_sim::delay::{DelaySource, SplitMix64};
use plant_sim::Emulator;
use servo_loop::sim::{read_delay_table, simulate, try_simulate, DelayedLoop};
use servo_loop::study::{csv, plan, run_plan, write, Status, StudyOptions, StudyOutcome};
use std::path::PathBuf;

/// Counts this thread's allocations (the tests of this binary run on threads of their own).
struct Counting;

thread_local! {
    static ALLOCATIONS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

// SAFETY: every call is forwarded to the system allocator with the caller's arguments; the
// count is a thread-local integer, which allocates nothing.
unsafe impl std::alloc::GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: the caller's contract for `alloc`, passed on unchanged.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: `ptr` came from this allocator, i.e. from `System`, with `layout`.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
        // SAFETY: `ptr` came from `System` with `layout`; the caller's contract, passed on.
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(std::cell::Cell::get)
}

fn short(name: &str, duration_s: f64) -> ScenarioFile {
    let mut f = ScenarioFile::builtin(name).unwrap();
    f.run.duration_s = duration_s;
    f
}

fn temp_dir(what: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("servo-study-{what}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn study(base: &ScenarioFile, vary: &[&str]) -> StudyOutcome {
    let base = Scenario::validate(base.clone()).unwrap();
    let opts = StudyOptions { vary: vary.iter().map(|s| (*s).to_owned()).collect(), ..Default::default() };
    let plan = plan(&base, &opts).unwrap();
    let results = run_plan(&plan, 2, &|_| {});
    StudyOutcome { plan, results, threads: 2, wall_s: 1.0, files: Vec::new() }
}

#[test]
fn a_small_grid_gives_one_row_per_combination_equal_to_individual_runs() {
    let base = short("paper-adaptive", 2.0);
    let outcome = study(&base, &["lambda=5,10,20", "k=5,50"]);
    assert_eq!(outcome.results.len(), 6);
    let mut seen = Vec::new();
    for r in &outcome.results {
        let job = &outcome.plan.jobs[r.job];
        let (lambda, k) = (job.scenario.controller().lambda_per_s, job.scenario.controller().sigma_k);
        seen.push((lambda, k));
        // The same settings, built by hand and run alone.
        let mut f = base.clone();
        f.controller.lambda_per_s = lambda;
        f.controller.sigma_k = k;
        let (_, alone) = simulate(&Scenario::validate(f).unwrap(), 10);
        assert_eq!(r.report.tracking, alone.tracking, "λ {lambda} k {k}");
        assert_eq!(r.report.estimates, alone.estimates, "λ {lambda} k {k}");
        assert_eq!(r.report.input, alone.input, "λ {lambda} k {k}");
        assert_eq!(r.status, Status::Ok);
    }
    // First axis slowest, every combination once.
    let expect = [(5.0, 5.0), (5.0, 50.0), (10.0, 5.0), (10.0, 50.0), (20.0, 5.0), (20.0, 50.0)];
    assert_eq!(seen, expect);

    // study.csv: a header and one row per run; its numbers read back to the very same values.
    let text = csv(&outcome);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 7);
    let header: Vec<&str> = lines[0].split(',').collect();
    assert_eq!(&header[..6], ["run", "lambda", "k", "status", "reason", "steps"]);
    for key in ["max_abs_e", "rms_e_late", "settle_time_s", "j_hat", "d_minus_hat", "truth_d_plus"] {
        assert!(header.contains(&key), "{key} in {header:?}");
    }
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    for (line, r) in lines[1..].iter().zip(&outcome.results) {
        let cells: Vec<&str> = line.split(',').collect();
        assert_eq!(cells.len(), header.len());
        assert_eq!(cells[col("status")], "ok");
        let v: f64 = cells[col("rms_e_late")].parse().unwrap();
        assert_eq!(Some(v), r.report.tracking.rms_e_late);
    }

    let dir = temp_dir("grid");
    let files = write(&dir, &outcome).unwrap();
    for name in ["study.csv", "study.md", "max_abs_e_late_vs_lambda.png"] {
        assert!(files.contains(&dir.join(name)) && dir.join(name).is_file(), "{name}: {files:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_diverging_grid_point_is_a_row_and_leaves_the_others_untouched() {
    // docs/paper-notes.md #1: the Euler d̂ law is unstable while |s_Δ| > 2/(dt·Γ·k) = 40, and
    // s(0) = 3.5 + 2λ. At λ = 100 the d̂ step multiplies by |1 − dt·Γ·k·|s_Δ|| ≈ 9 at start.
    // (λ = 40 is *not* a reliable divergence in this discretisation: it recovers; the sweep in
    // docs/paper-notes.md #1 shows which λ blow up.)
    let base = short("paper-adaptive", 1.0);
    let outcome = study(&base, &["lambda=10,100,15"]);
    let status: Vec<Status> = outcome.results.iter().map(|r| r.status).collect();
    assert_eq!(status[0], Status::Ok);
    assert!(matches!(status[1], Status::Diverged(_)), "{status:?}");
    assert_eq!(status[2], Status::Ok);
    for (i, lambda) in [(0, 10.0), (2, 15.0)] {
        let mut f = base.clone();
        f.controller.lambda_per_s = lambda;
        let (_, alone) = simulate(&Scenario::validate(f).unwrap(), 10);
        assert_eq!(outcome.results[i].report.tracking, alone.tracking, "λ = {lambda}");
        assert_eq!(outcome.results[i].report.estimates, alone.estimates, "λ = {lambda}");
    }
    let text = csv(&outcome);
    let row = text.lines().nth(2).unwrap();
    assert!(row.starts_with("1,100,diverged,"), "{row}");
    // The files are still written; the plot leaves the diverged point out.
    let dir = temp_dir("diverge");
    write(&dir, &outcome).unwrap();
    let md = std::fs::read_to_string(dir.join("study.md")).unwrap();
    assert!(md.contains("**diverged**"), "{md}");
    assert!(dir.join("max_abs_e_late_vs_lambda.png").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn zero_delay_reproduces_sim_exactly() {
    let mut f = short("paper-disturbance", 3.0);
    let (plain, plain_report) = simulate(&Scenario::validate(f.clone()).unwrap(), 1);
    // An explicit [delay] of 0 is the loop without it.
    f.delay.fixed_us = 0.0;
    f.delay.seed = 99;
    let s = Scenario::validate(f).unwrap();
    let (explicit, explicit_report) = simulate(&s, 1);
    assert_eq!(plain.rows(), explicit.rows());
    assert_eq!(plain_report.tracking, explicit_report.tracking);
    // And the delayed loop's machinery (driver, queue, watchdog) at zero delay is too.
    let mut delayed = DelayedLoop::new(&s, DelaySource::Fixed(0), 1);
    delayed.run();
    assert_eq!(plain.rows(), delayed.recorder().rows());
    // A study row with delay_us = 0 as well.
    let outcome = study(&short("paper-disturbance", 3.0), &["delay_us=0,100"]);
    assert_eq!(outcome.results[0].report.tracking, plain_report.tracking);
    assert_ne!(outcome.results[1].report.tracking, plain_report.tracking);
}

#[test]
fn a_delay_of_one_period_is_the_command_applied_one_step_late() {
    let mut f = short("paper-adaptive", 2.0);
    f.delay.fixed_us = 100.0; // dt = 100 µs
    let s = Scenario::validate(f).unwrap();
    let (delayed, delayed_report) = try_simulate(&s, 1).unwrap();

    // By hand: command k is held over [t_{k+1}, t_{k+2}); zero volts over the first period.
    let mut plant = Emulator::new(&s);
    let mut supervisor = Supervisor::new(&s);
    let mut rec = Recorder::new(&s, 1);
    let (mut held_u, mut held_seq) = (0.0, NONE);
    for k in 0..s.steps() {
        let t = s.t_of_step(k);
        let state = plant.state(k, t);
        rec.on_state(&state);
        let Reply::Send(cmd) = supervisor.on_state(&state) else { panic!("state {k} unanswered") };
        rec.on_command(&cmd);
        plant.hold(held_u, held_seq, t, s.dt_s());
        (held_u, held_seq) = (cmd.u_v, cmd.seq);
    }
    plant.hold(0.0, NONE, s.t_of_step(s.steps()), 0.0);
    let mut last = plant.state(s.steps(), s.t_of_step(s.steps()));
    last.flags |= Flags::END_OF_RUN;
    rec.on_state(&last);
    rec.finish();

    assert_eq!(delayed.rows(), rec.rows(), "bit for bit");
    assert_eq!(delayed_report.tracking, rec.report("sim", 0.0).tracking);
    assert_eq!(delayed_report.counters.deadline_misses, 0, "exactly one period is not a miss");
    // And it is not the undelayed run.
    let (prompt, _) = simulate(&Scenario::builtin("paper-adaptive").unwrap().with_duration(2.0).unwrap(), 1);
    assert_ne!(prompt.rows(), rec.rows());
}

/// A `latency.hlog` as the monitor writes it, with io_latency values of 20–80 µs and a stall
/// of 350 µs every 1000 steps, over 3 s of 100 µs steps (three intervals).
fn monitor_hlog(dir: &std::path::Path) -> PathBuf {
    let steps = 30_000u64;
    let mut set = LatencySet::for_run(1e-4, steps);
    for k in 0..steps {
        set.roll_interval(k);
        let io = if k % 1000 == 999 { 350_000 } else { 20_000 + (k * 7919) % 60_000 };
        set.record(Metric::IoLatency, io, k);
        set.record(Metric::WakeLatency, 3_000 + k % 500, k);
    }
    let path = dir.join("latency.hlog");
    set.write_hlog(&path, "paper-adaptive", "realtime").unwrap();
    path
}

#[test]
fn the_monitors_latency_log_is_read_back_as_its_io_latency() {
    let dir = temp_dir("hlog-read");
    let path = monitor_hlog(&dir);
    let table = read_delay_table(&path).unwrap();
    assert_eq!(table.count(), 30_000, "every interval of the io_latency tag, and only those");
    assert!((349_000..=351_000).contains(&table.max_ns()), "{}", table.max_ns());
    // A log with no io_latency says which tags it has.
    let mut set = LatencySet::for_run(1e-4, 100);
    set.record(Metric::Compute, 1_000, 1);
    let other = dir.join("other.hlog");
    set.write_hlog(&other, "s", "realtime").unwrap();
    let e = read_delay_table(&other).unwrap_err().to_string();
    assert!(e.contains("io_latency") && e.contains("compute"), "{e}");
    let e = read_delay_table(&dir.join("missing.hlog")).unwrap_err().to_string();
    assert!(e.contains("missing.hlog"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_standard_interval_log_written_by_hdrhistogram_itself_is_read_too() {
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    use hdrhistogram::serialization::V2Serializer;
    use std::time::{Duration, SystemTime};
    let mut h = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).unwrap();
    h.record_n(40_000, 500).unwrap();
    let mut text = Vec::new();
    let mut serializer = V2Serializer::new();
    {
        let mut w = IntervalLogWriterBuilder::new()
            .add_comment("written by hdrhistogram")
            .with_base_time(SystemTime::UNIX_EPOCH)
            .begin_log_with(&mut text, &mut serializer)
            .unwrap();
        for i in 0..4 {
            let tag = Tag::new(if i % 2 == 0 { "io_latency" } else { "compute" });
            w.write_histogram(&h, Duration::from_secs(i), Duration::from_secs(1), tag).unwrap();
        }
    }
    let dir = temp_dir("hlog-std");
    let path = dir.join("std.hlog");
    std::fs::write(&path, text).unwrap();
    let table = read_delay_table(&path).unwrap();
    assert_eq!(table.count(), 1000);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_seeded_delay_from_a_recorded_log_gives_the_same_run_twice() {
    let dir = temp_dir("hlog-seed");
    let path = monitor_hlog(&dir);
    let mut f = short("paper-adaptive", 2.0);
    f.delay.from_hlog = Some(path.clone());
    f.delay.seed = 7;
    let s = Scenario::validate(f.clone()).unwrap();
    let (a, ra) = try_simulate(&s, 1).unwrap();
    let (b, rb) = try_simulate(&s, 1).unwrap();
    assert_eq!(a.rows(), b.rows());
    assert_eq!(ra.tracking, rb.tracking);
    assert_eq!(ra.counters, rb.counters);
    // Another seed is another draw; no delay at all is another run again.
    f.delay.seed = 8;
    let (c, _) = try_simulate(&Scenario::validate(f).unwrap(), 1).unwrap();
    assert_ne!(a.rows(), c.rows());
    let (none, _) = simulate(&Scenario::builtin("paper-adaptive").unwrap().with_duration(2.0).unwrap(), 1);
    assert_ne!(a.rows(), none.rows());
    // The stalls of the log are longer than a period: those commands miss their deadline.
    assert!(ra.counters.deadline_misses > 0, "{:?}", ra.counters);
    // A study over seeds (`--delay-from`) reads the log once and reproduces each run.
    let base = Scenario::builtin("paper-adaptive").unwrap().with_duration(2.0).unwrap();
    let opts = StudyOptions { vary: vec!["seed=7,8".into()], delay_from: Some(path), ..Default::default() };
    let plan = plan(&base, &opts).unwrap();
    let tables: Vec<_> = plan.jobs.iter().map(|j| j.delay_table.clone().unwrap()).collect();
    assert!(std::sync::Arc::ptr_eq(&tables[0], &tables[1]));
    let results = run_plan(&plan, 2, &|_| {});
    assert_eq!(results[0].report.tracking, ra.tracking);
    assert_eq!(results[0].rows.len(), 0, "a grid keeps no trace");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_delayed_loop_does_not_allocate_per_step() {
    let dir = temp_dir("hlog-alloc");
    let table = std::sync::Arc::new(read_delay_table(&monitor_hlog(&dir)).unwrap());
    let s = Scenario::builtin("paper-adaptive").unwrap();
    let before = allocations();
    drop(std::hint::black_box(vec![1u8; 64]));
    assert!(allocations() > before, "the counter counts");
    let sources = [
        DelaySource::Fixed(30_000),
        DelaySource::Fixed(250_000),
        DelaySource::Fixed(100_000_000), // the longest delay: 1000 periods in flight
        DelaySource::Drawn { table, rng: SplitMix64::new(1) },
    ];
    for source in sources {
        let what = format!("{source:?}").chars().take(40).collect::<String>();
        let mut run = DelayedLoop::new(&s, source, 10);
        let before = allocations();
        run.run();
        assert_eq!(allocations() - before, 0, "{what}: allocations in 100 000 steps");
        assert_eq!(run.recorder().steps(), 100_000);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
