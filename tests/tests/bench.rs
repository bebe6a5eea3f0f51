//! `servo-loop bench --quick` end to end, idle and with `--stress`: well-formed `bench.json`
//! with every row and ratio. No figure is asserted: they are this machine's, not the code's.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use serde_json::Value;
use servo_tests::{run, temp_dir, RUN_LIMIT};
use std::path::Path;

const ROWS: [&str; 13] = [
    "calibration_hybrid",
    "calibration_sleep",
    "cyclictest",
    "iceoryx2_busy",
    "iceoryx2_event",
    "uds_busy",
    "uds_blocking",
    "loop_wake_latency",
    "loop_period_jitter",
    "loop_ctrl_latency",
    "loop_compute",
    "loop_io_latency",
    "offline_law_step",
];

const RATIOS: [&str; 7] = [
    "wake_p99_over_calibration_p99",
    "io_p50_over_iceoryx2_busy_p50",
    "compute_p50_over_law_step_p50",
    "lockstep_per_step_over_iceoryx2_busy_mean",
    "offline_loop_over_trajectory",
    "uds_busy_p50_over_iceoryx2_busy_p50",
    "uds_blocking_p50_over_iceoryx2_event_p50",
];

fn bench(args: &[&str], dir: &Path) -> Value {
    let (status, err) = run("servo-loop", &[&["bench", "--quick"][..], args].concat(), dir, RUN_LIMIT);
    let out = std::fs::read_to_string(dir.join("servo-loop.out")).unwrap_or_default();
    assert!(status.success(), "bench {args:?}: {status}\n{err}\n{out}");
    assert!(out.contains("ratio") && out.contains("loop io_latency"), "the table on stdout:\n{out}");
    let target = Path::new(args[1]);
    let text = std::fs::read_to_string(target.join("bench.json")).expect("bench.json");
    let txt = std::fs::read_to_string(target.join("bench.txt")).expect("bench.txt");
    assert!(txt.contains("ratio") && out.starts_with(&txt), "bench.txt is the table printed");
    serde_json::from_str(&text).expect("bench.json is JSON")
}

fn check_rows(doc: &Value) {
    let rows = doc["rows"].as_array().expect("rows");
    let ids: Vec<&str> = rows.iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ROWS);
    for r in rows {
        let id = r["id"].as_str().unwrap();
        assert!(r["error"].is_null(), "{id}: {}", r["error"]);
        let d = &r["dist_ns"];
        if id == "cyclictest" && d.is_null() {
            assert!(r["note"].as_str().unwrap().contains("not installed"), "{r}");
            continue;
        }
        let count = d["count"].as_u64().unwrap_or(0);
        assert!(count > 0, "{id}: {d}");
        let cols: Vec<u64> =
            ["p50", "p90", "p99", "p999", "p9999", "max"].iter().map(|k| d[k].as_u64().unwrap()).collect();
        assert!(cols.windows(2).all(|w| w[0] <= w[1]), "{id}: percentiles ordered: {cols:?}");
        assert!(!r["rt"].as_array().unwrap().is_empty(), "{id}: its real-time settings");
    }
    let ratios = doc["ratios"].as_array().expect("ratios");
    let ids: Vec<&str> = ratios.iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids, RATIOS);
    for q in ratios {
        assert!(q["value"].as_f64().is_some_and(|v| v > 0.0), "{q}");
        assert!(q["pass"].is_boolean() && q["limit"].is_number(), "{q}");
        assert!(q["op"] == "<=" || q["op"] == ">=", "{q}");
    }
    assert_eq!(doc["failures"], 0);
    assert!(doc["machine"]["nproc"].as_u64().unwrap() >= 1);
    assert!(doc["loop_run"]["steps"].as_u64().unwrap() > 0);
    let lockstep = &doc["lockstep"];
    let runs = lockstep["runs"].as_array().unwrap();
    let recorded: Vec<bool> = runs.iter().map(|r| r["record"].as_bool().unwrap()).collect();
    assert_eq!(recorded, [false, true], "--quick: one lockstep run without the record, one with: {lockstep}");
    assert!(runs.iter().all(|r| r["steps"].as_u64().unwrap() > 0), "{lockstep}");
    assert!(lockstep["median_per_step_with_record_us"].as_f64().is_some(), "{lockstep}");
    let offline = &doc["offline"];
    assert!(
        offline["closed_loop_s"].as_f64().unwrap() > offline["trajectory_s"].as_f64().unwrap(),
        "{offline}"
    );
    assert_eq!(offline["steps"], doc["lockstep"]["runs"][0]["steps"], "the same scenario, the same steps");
}

/// One test, idle then stressed: run side by side they would load each other.
#[test]
fn bench_quick_runs_end_to_end_with_every_row_idle_and_under_stress() {
    let dir = temp_dir("bench");
    let idle = dir.join("idle");
    let doc = bench(&["--out", idle.to_str().unwrap()], &dir);
    check_rows(&doc);
    assert!(doc["stress"].is_null());
    assert_eq!(doc["quick"], true);
    for file in ["latency.hlog", "latency.txt", "latency.png", "timeline.png", "report.json"] {
        assert!(idle.join("loop").join(file).is_file(), "loop/{file}");
    }

    let stressed = dir.join("stress");
    let doc = bench(&["--out", stressed.to_str().unwrap(), "--stress"], &dir);
    check_rows(&doc);
    let tool = doc["stress"]["tool"].as_str().expect("the load is named");
    assert!(tool == "stress-ng" || tool == "built-in", "{tool}");
}

/// `servo-loop record-cost`: both monitors of the side-by-side run saw the loop, one recorded it; four alternated runs follow. No figure is asserted, only that each was measured.
#[test]
fn record_cost_measures_two_monitors_of_one_loop_and_four_alternated_runs() {
    let dir = temp_dir("bench-record-cost");
    let out = dir.join("out");
    let args = ["record-cost", "--duration", "0.5", "--out", out.to_str().unwrap()];
    let (status, err) = run("servo-loop", &args, &dir, RUN_LIMIT);
    assert!(status.success(), "{status}\n{err}");
    let printed = std::fs::read_to_string(dir.join("servo-loop.out")).unwrap();
    let v: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("record-cost.json")).unwrap()).unwrap();
    let [on, off] = [&v["side_by_side"][0], &v["side_by_side"][1]];
    assert_eq!((on["record"].as_bool(), off["record"].as_bool()), (Some(true), Some(false)));
    assert!(
        on["steps"].as_u64().unwrap() > 0 && off["steps"].as_u64().unwrap() > 0,
        "both saw the loop: {v}"
    );
    assert!(on["record_bytes"].as_u64().unwrap() > 100_000 && off["record_bytes"] == 0, "{v}");
    assert!(on["cpu_s"].as_f64().unwrap() > 0.0 && off["cpu_s"].as_f64().unwrap() > 0.0, "{v}");
    assert!(v["cpu_ratio"].as_f64().unwrap().is_finite(), "{v}");
    let alt: Vec<bool> =
        v["alternated"].as_array().unwrap().iter().map(|r| r["record"].as_bool().unwrap()).collect();
    assert_eq!(alt, [true, false, true, false]);
    assert!(printed.contains("extra") && printed.contains("% of one core"), "{printed}");
    assert!(out.join("side-by-side/record/record.mcap").is_file());
}
