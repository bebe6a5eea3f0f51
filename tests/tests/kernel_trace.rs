//! `run --break-us`: a SCHED_FIFO hog above the loop's priority spins on the driver's core
//! during a realtime run; the driver's first late period stops the kernel trace, and the report
//! names the hog by its comm and its pid (the thread's, as the kernel counts them), every run.
//! Needs root and tracefs: without them the test says so in one line and is skipped.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use servo_tests::{report, temp_dir, unique_prefix, wait_for, Proc, RUN_LIMIT};
use std::time::Duration;

/// Runs, each with its own hog: "10 out of 10", as the issue asks.
const RUNS: usize = 10;

/// The threshold (µs): the hog's 120 ms spins breach it by far. The machine's own hiccups must
/// not reach it first: a 2 ms threshold caught the hypervisor's steal (an idle core, the wake-up
/// 2.4 ms late) before the hog in 1 run of 10 here, and 30 ms caught a 30.5 ms steal once in a
/// full test run (the verdict said so: "nothing ran: the core was idle"); steals up to ~50 ms
/// are seen on this VM.
const BREAK_US: &str = "70000";

/// The tid of the hog's thread named `servo-hog`, once it exists.
fn hog_tid(pid: u32) -> Option<i64> {
    let tasks = std::fs::read_dir(format!("/proc/{pid}/task")).ok()?;
    tasks.flatten().find_map(|t| {
        let comm = std::fs::read_to_string(t.path().join("comm")).ok()?;
        (comm.trim() == "servo-hog").then(|| t.file_name().to_str()?.parse().ok()).flatten()
    })
}

#[test]
fn a_fifo_hog_on_the_loops_core_is_named_by_the_trace_every_run() {
    let dir = temp_dir("kernel-trace");
    // The scenario's plant core (paper-adaptive's `[rt]`: core 1).
    let core = "1";
    for run in 0..RUNS {
        let logs = dir.join(format!("run-{run}"));
        std::fs::create_dir_all(&logs).unwrap();
        let hog_args = ["bench-peer", "hog", "--core", core, "--spin-ms", "120", "--every-ms", "300"];
        let mut hog = Proc::spawn("servo-loop", &hog_args, &logs);
        let pid = hog.child.id();
        let mut tid = None;
        assert!(wait_for(Duration::from_secs(10), || {
            tid = hog_tid(pid);
            tid.is_some()
        }));
        let out = logs.join("out");
        let prefix = unique_prefix("kernel-trace");
        let args = [
            "run",
            "--mode",
            "realtime",
            "--scenario",
            "paper-adaptive",
            "--duration",
            "1",
            "--break-us",
            BREAK_US,
            "--out",
            out.to_str().unwrap(),
            "--prefix",
            &prefix,
        ];
        // The hog's log files are its own: the loop's go beside them under another name.
        let loop_logs = logs.join("loop");
        std::fs::create_dir_all(&loop_logs).unwrap();
        let mut p = Proc::spawn("servo-loop", &args, &loop_logs);
        let status = p.wait(RUN_LIMIT);
        hog.child.kill();
        let err = std::fs::read_to_string(loop_logs.join("servo-loop.err")).unwrap_or_default();
        assert!(status.success(), "run {run}: {status}\n{err}");
        if let Some(line) = err.lines().find(|l| l.contains("no kernel trace")) {
            assert_eq!(run, 0, "the trace was armed before: {line}");
            servo_tests::say(&format!("skipped: {line}"));
            return;
        }
        let r = report(&out);
        let k = &r["kernel_trace"];
        assert_eq!(k["triggered"], true, "run {run}: {k}");
        let verdict = k["verdict"].as_str().unwrap();
        let tid = tid.unwrap();
        assert!(
            verdict.starts_with(&format!("servo-hog (pid {tid}, real-time 90) held core {core}")),
            "run {run}: the hog (tid {tid}) is named: {verdict}\n{k}"
        );
        assert!(out.join("trace.txt").is_file(), "the ring is saved beside the report");
        check_trace_dat(&out, tid, run == 0);
        let summary = std::fs::read_to_string(loop_logs.join("servo-loop.out")).unwrap();
        assert!(summary.contains("kernel trace: step"), "the summary says it too:\n{summary}");
    }
}

/// With trace-cmd installed, the ring is also `trace.dat`, and trace-cmd's own reader finds the
/// hog's thread and the loop's marker in it; without, one line says so (first run only).
fn check_trace_dat(out: &std::path::Path, tid: i64, first: bool) {
    let dat = out.join("trace.dat");
    let report = std::process::Command::new("trace-cmd").arg("report").arg("-i").arg(&dat).output();
    match report {
        Err(_) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "CI installs trace-cmd (.ci/run), but it cannot be run"
            );
            assert!(!dat.exists(), "no trace-cmd, so no trace.dat");
            if first {
                servo_tests::say("trace.dat not checked: trace-cmd is not installed (Debian: trace-cmd)");
            }
        }
        Ok(o) => {
            assert!(
                o.status.success(),
                "trace-cmd report {}: {}",
                dat.display(),
                String::from_utf8_lossy(&o.stderr)
            );
            let text = String::from_utf8_lossy(&o.stdout);
            assert!(text.contains(&format!("servo-hog-{tid}")), "the hog's thread is in trace.dat");
            assert!(text.contains("servo-loop break"), "the loop's marker is in trace.dat");
        }
    }
}
