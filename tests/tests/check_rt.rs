//! `servo-loop check-rt` on this machine, and what each run records of its real-time settings.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use servo_tests::{report, run, temp_dir, unique_prefix, RUN_LIMIT};
use std::path::Path;

const ITEMS: [&str; 10] = [
    "cores",
    "isolated cores",
    "plant core",
    "controller core",
    "SCHED_FIFO",
    "RT throttling",
    "mlockall",
    "timer slack",
    "CPU governor",
    "/dev/cpu_dma_latency",
];

/// Runs `servo-loop check-rt ARGS`; returns its stdout (it must exit 0).
fn check_rt(args: &[&str], dir: &Path) -> String {
    let (status, err) = run("servo-loop", &[&["check-rt"][..], args].concat(), dir, RUN_LIMIT);
    assert!(status.success(), "check-rt {args:?}: {status}\n{err}");
    std::fs::read_to_string(dir.join("servo-loop.out")).expect("stdout log")
}

/// The verdict line of `item`.
fn line<'a>(out: &'a str, item: &str) -> &'a str {
    out.lines()
        .find(|l| {
            let mut words = l.splitn(2, char::is_whitespace);
            let verdict = words.next().unwrap_or_default();
            ["OK", "WARN", "REFUSED"].contains(&verdict)
                && words.next().is_some_and(|rest| rest.trim_start().starts_with(item))
        })
        .unwrap_or_else(|| panic!("no verdict line for {item:?}:\n{out}"))
}

#[test]
fn check_rt_reports_every_item_with_a_verdict_and_exits_0() {
    let dir = temp_dir("check-rt");
    let out = check_rt(&[], &dir);
    assert!(out.starts_with("servo-loop check-rt: scenario paper-adaptive"), "{out}");
    for item in ITEMS {
        let l = line(&out, item);
        assert!(l.len() > 30, "{item}: a verdict and what was found: {l:?}");
    }
    assert!(out.lines().any(|l| l.starts_with("summary: ")), "{out}");
    // Every refused item carries a fix.
    let lines: Vec<&str> = out.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        if l.starts_with("REFUSED") {
            assert!(lines.get(i + 1).is_some_and(|n| n.contains("fix: ")), "no fix after {l:?}");
        }
    }
    // JSON, for scripts: the same items.
    let json = check_rt(&["--json"], &dir);
    let items: serde_json::Value = serde_json::from_str(&json).expect("JSON");
    let names: Vec<&str> = items.as_array().unwrap().iter().map(|i| i["item"].as_str().unwrap()).collect();
    assert_eq!(names, ITEMS);
}

#[test]
fn an_impossible_core_is_refused_and_named() {
    let dir = temp_dir("check-rt-core");
    let out = check_rt(&["--core", "10000"], &dir);
    for item in ["plant core", "controller core"] {
        let l = line(&out, item);
        assert!(l.starts_with("REFUSED") && l.contains("core 10000"), "{l}");
    }
    let warning = out.lines().find(|l| l.starts_with("warning: refused: ")).expect("a warning line");
    assert!(warning.contains("core 10000"), "{warning}");

    // The same from a scenario file.
    let file = dir.join("far-core.toml");
    std::fs::write(&file, "[rt]\nplant_core = 10000\n").unwrap();
    let out = check_rt(&["--scenario", file.to_str().unwrap()], &dir);
    let l = line(&out, "plant core");
    assert!(l.starts_with("REFUSED") && l.contains("core 10000 for plant-sim"), "{l}");
    assert!(line(&out, "controller core").starts_with("OK"), "{out}");
}

#[test]
fn invalid_check_rt_input_is_exit_2() {
    let dir = temp_dir("check-rt-bad");
    let (status, err) = run("servo-loop", &["check-rt", "--scenario", "no-such"], &dir, RUN_LIMIT);
    assert_eq!(status.code(), Some(2), "{err}");
    let (status, err) = run("servo-loop", &["check-rt", "--priority", "100"], &dir, RUN_LIMIT);
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("--priority"), "{err}");
}

/// Realtime: a lockstep run pins nothing (`RtSettings::for_loop`), so only a realtime one asks
/// for the impossible core.
#[test]
fn each_run_records_what_took_effect_per_process() {
    let dir = temp_dir("rt-report");
    let file = dir.join("far-core.toml");
    std::fs::write(&file, "[rt]\nplant_core = 10000\n").unwrap();
    let out = dir.join("out");
    let prefix = unique_prefix("rt-report");
    let args = [
        "run",
        "--scenario",
        file.to_str().unwrap(),
        "--mode",
        "realtime",
        "--duration",
        "0.2",
        "--out",
        out.to_str().unwrap(),
        "--prefix",
        &prefix,
    ];
    let (status, err) = run("servo-loop", &args, &dir, RUN_LIMIT);
    assert!(status.success(), "{status}\n{err}");
    assert!(err.contains("core 10000"), "the plant's warning names the core:\n{err}");
    let r = report(&out);
    let rt = r["rt"].as_array().expect("rt array");
    let of = |process: &str| rt.iter().filter(|i| i["process"] == process).collect::<Vec<_>>();
    let (plant, controller) = (of("plant-sim"), of("controller"));
    assert!(!plant.is_empty() && !controller.is_empty(), "{rt:?}");
    let core = plant.iter().find(|i| i["setting"] == "core").expect("the plant's core item");
    assert_eq!(core["applied"], false);
    assert!(core["detail"].as_str().unwrap().starts_with("core 10000 (refused: not available"), "{core}");
    for item in rt {
        assert!(item["applied"].is_boolean() && item["detail"].is_string(), "{item}");
    }
    assert!(controller.iter().any(|i| i["setting"] == "timer_slack"), "{controller:?}");
    // Each process's counters, from its status report.
    let processes = &r["processes"];
    assert!(processes["plant-sim"]["periods"].as_u64().unwrap_or(0) > 0, "{processes}");
    assert!(processes["controller"]["answered"].as_u64().unwrap_or(0) > 0, "{processes}");
    // No side files: the monitor writes the whole report.
    let hidden: Vec<_> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with(".rt-"))
        .collect();
    assert!(hidden.is_empty(), "{hidden:?}");
}
