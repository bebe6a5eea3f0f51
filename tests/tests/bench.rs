//! `servo-loop bench --quick` end to end, idle and with `--stress`: well-formed `bench.json`
//! with every row and ratio. No figure is asserted: they are this machine's, not the code's.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use serde_json::Value;
use servo_tests::{run, temp_dir, RUN_LIMIT};
use std::path::Path;

const ROWS: [&str; 15] = [
    "calibration_hybrid",
    "calibration_sleep",
    "cyclictest",
    "jitterdebugger",
    "iceoryx2_busy",
    "iceoryx2_event",
    "uds_busy",
    "uds_blocking",
    "loop_wake_latency",
    "loop_period_jitter",
    "loop_ctrl_latency",
    "loop_compute",
    "loop_cmd_latency",
    "loop_io_latency",
    "offline_law_step",
];

const RATIOS: [&str; 9] = [
    "wake_p99_over_calibration_p99",
    "io_p50_over_iceoryx2_busy_p50",
    "io_p50_over_iceoryx2_busy_p50_blocks",
    "io_p50_over_transport_legs_p50",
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
        if (id == "cyclictest" || id == "jitterdebugger") && d.is_null() {
            assert!(std::env::var_os("CI").is_none(), "{id}: CI installs it (.ci/run): {r}");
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
    check_blocks(&doc["blocks"]);
}

/// The alternated blocks: each measured the raw round trip and the loop; the median ratio is
/// the median of theirs; the armed runs are compared, or say why not.
fn check_blocks(b: &Value) {
    let blocks = b["blocks"].as_array().expect("blocks");
    assert_eq!(blocks.len(), 3, "--quick: three blocks: {b}");
    let mut ratios: Vec<f64> = Vec::new();
    for k in blocks {
        let (io, ping) = (k["loop_io_p50_ns"].as_u64().unwrap(), k["ping_p50_ns"].as_u64().unwrap());
        let ratio = k["io_over_ping"].as_f64().unwrap();
        assert!((ratio - io as f64 / ping as f64).abs() < 1e-9, "{k}");
        ratios.push(ratio);
    }
    ratios.sort_by(f64::total_cmp);
    let s = &b["io_over_ping"];
    assert_eq!(s["median"].as_f64().unwrap(), ratios[1], "{s}");
    assert_eq!((s["min"].as_f64().unwrap(), s["max"].as_f64().unwrap()), (ratios[0], ratios[2]), "{s}");
    match b["armed"].as_object() {
        Some(a) => {
            let aw = &a["armed_wake_p99_us"];
            assert!(aw["n"].as_u64().unwrap() >= 1, "{b}");
            assert!(a["within_spread"].is_boolean(), "{b}");
        }
        None => {
            let note = b["armed_note"].as_str().unwrap();
            assert!(!note.is_empty(), "no armed comparison, and no reason: {b}");
            servo_tests::say(&format!("bench: no armed comparison: {note}"));
        }
    }
}

/// `--bus`: the loop over EtherCAT (a lab: root and `ip`) and over shared memory, both
/// measured, the bus's own figures beside them; without root it says why, in one entry.
fn check_bus(doc: &Value, out: &Path) {
    let bus = &doc["bus"];
    let errors: Vec<&str> =
        bus["errors"].as_array().expect("bus errors").iter().filter_map(Value::as_str).collect();
    if let Some(skip) = errors.iter().find(|e| e.starts_with("skipped")) {
        assert!(std::env::var_os("CI").is_none(), "CI runs as root with iproute2: {skip}");
        servo_tests::say(&format!("bench --bus: {skip}"));
        return;
    }
    assert!(errors.is_empty(), "{bus}");
    assert_eq!(bus["dt_us"], 1000.0);
    for transport in ["bus", "shm"] {
        assert!(bus[transport]["io_ns"]["count"].as_u64().unwrap() > 0, "{transport}: {bus}");
    }
    let f = &bus["bus_figures"];
    assert!(f["frames"].as_u64().unwrap() > 0, "{bus}");
    assert!(f["dc_sync_offset_us"].is_array(), "realtime runs DC: {bus}");
    let ratio = bus["io_p50_bus_over_shm"].as_f64().unwrap();
    let (b, m) = (bus["bus"]["io_ns"]["p50"].as_f64().unwrap(), bus["shm"]["io_ns"]["p50"].as_f64().unwrap());
    assert!((ratio - b / m).abs() < 1e-9, "{bus}");
    let table = std::fs::read_to_string(out.join("bench.txt")).unwrap();
    assert!(table.contains("the loop over EtherCAT") && table.contains("frame round trip"), "{table}");
}

/// One test, idle then stressed: run side by side they would load each other.
#[test]
fn bench_quick_runs_end_to_end_with_every_row_idle_and_under_stress() {
    let dir = temp_dir("bench");
    let idle = dir.join("idle");
    let doc =
        bench(&["--out", idle.to_str().unwrap(), "--load", "all", "--bus", "--bus-dt-us", "1000"], &dir);
    check_rows(&doc);
    assert!(doc["stress"].is_null());
    check_bus(&doc, &idle);
    // --load all: the idle column, then cpu, io and mem, each with the loop and cyclictest.
    let loads = doc["loads"].as_array().expect("loads");
    let names: Vec<&str> = loads.iter().map(|l| l["load"].as_str().unwrap()).collect();
    assert_eq!(names, ["none", "cpu", "io", "mem"]);
    for l in loads {
        assert!(l["errors"].as_array().unwrap().is_empty(), "{l}");
        assert!(l["loop_wake_ns"]["count"].as_u64().unwrap() > 0, "{l}");
        assert!(l["loop_io_ns"]["count"].as_u64().unwrap() > 0, "{l}");
        assert!(l["load"] == "none" || l["command"].is_string(), "{l}");
    }
    let table = std::fs::read_to_string(idle.join("bench.txt")).unwrap();
    assert!(table.contains("under load") && table.contains("alternated blocks"), "{table}");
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

/// `--stress` and `--load` would load each other's figures: refused at once, exit code 2.
#[test]
fn stress_and_load_together_are_refused_with_exit_2() {
    let dir = temp_dir("bench-stress-load");
    let out = dir.join("out");
    let args = ["bench", "--quick", "--stress", "--load", "cpu", "--out", out.to_str().unwrap()];
    let (status, err) = run("servo-loop", &args, &dir, RUN_LIMIT);
    assert_eq!(status.code(), Some(2), "{status}\n{err}");
    assert!(err.contains("--stress and --load"), "{err}");
    assert!(!out.join("bench.json").exists(), "nothing ran");
}
