//! `servo-loop identify` as a user runs it: on a record.mcap (made offline, the emulator's
//! lockstep loop in process), its three files, the scenario it writes running, a record without
//! excitation in one direction refused by name, and SciPy's fit of the same data agreeing.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::config::{Scenario, ScenarioFile};
use servo_loop::identify::synth::offline_record;
use servo_tests::{python, repo, run, temp_dir, RUN_LIMIT};
use std::path::Path;
use std::process::Command;

/// `scenario`'s offline record written as `dir/record.mcap`.
fn record_into(dir: &Path, scenario: &Scenario) {
    std::fs::create_dir_all(dir).unwrap();
    monitor::record::write_record(&dir.join("record.mcap"), &offline_record(scenario)).unwrap();
}

#[test]
fn identify_writes_a_scenario_that_runs_and_every_figure() {
    let dir = temp_dir("identify-cli");
    let rec = dir.join("run");
    record_into(&rec, &Scenario::builtin("identify").unwrap());
    let (status, err) = run("servo-loop", &["identify", rec.to_str().unwrap()], &dir, RUN_LIMIT);
    assert!(status.success(), "identify: {status}\n{err}");
    for f in ["identified.toml", "identify.json", "identify.png"] {
        assert!(rec.join(f).is_file(), "{f} missing");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec.join("identify.json")).unwrap()).unwrap();
    for p in ["j", "b", "coulomb_v", "d_plus_v", "d_minus_v", "delay_periods"] {
        let e = &json["parameters"][p];
        let (lo, hi, x) =
            (e["ci95"][0].as_f64().unwrap(), e["ci95"][1].as_f64().unwrap(), e["estimate"].as_f64().unwrap());
        assert!(lo < x && x < hi, "{p}: {e}");
    }
    assert!(json["online_estimates"]["j"].is_number(), "{}", json["online_estimates"]);
    // The benchmark figures, printed and in the file: identifying against reading the record.
    assert!(json["timing_s"]["identify"].is_number() && json["timing_s"]["read_record"].is_number());
    assert!(json["validation"]["nrmse_velocity"].as_f64().unwrap() < 0.1, "{}", json["validation"]);
    // The scenario loads, with the law's projection ranges the intervals of J and B.
    let identified = Scenario::load(rec.join("identified.toml").to_str().unwrap()).unwrap();
    let c = identified.controller();
    assert_eq!(c.j_min, json["parameters"]["j"]["ci95"][0].as_f64().unwrap());
    assert_eq!(c.b_max, json["parameters"]["b"]["ci95"][1].as_f64().unwrap());
    assert_eq!(c.law, common::config::LawKind::Adaptive);
    // And runs: the paper's law on the identified plant, offline.
    let out = dir.join("sim");
    let (status, err) = run(
        "servo-loop",
        &["sim", "--scenario", rec.join("identified.toml").to_str().unwrap(), "--out", out.to_str().unwrap()],
        &dir,
        RUN_LIMIT,
    );
    assert!(status.success(), "sim identified.toml: {status}\n{err}");
}

#[test]
fn a_record_without_negative_motion_names_d_minus_and_why() {
    let dir = temp_dir("identify-one-way");
    let mut f = ScenarioFile::builtin("identify").unwrap();
    // θd ≈ t (a sine of 100 rad at 0.01 rad/s) with a small chirp: the axis never turns back.
    f.reference.ramp_rad_s = 0.0;
    f.reference.a1_rad = 100.0;
    f.reference.w1_rad_s = 0.01;
    f.reference.chirp_a_rad = 0.02;
    f.limits.theta_max_rad = 50.0;
    record_into(&dir, &Scenario::validate(f).unwrap());
    let (status, err) = run("servo-loop", &["identify", dir.to_str().unwrap()], &dir, RUN_LIMIT);
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("cannot identify d_minus_v") && err.contains("negative direction"), "{err}");
    assert!(!dir.join("identified.toml").exists(), "no scenario from a failed fit");
}

#[test]
fn scipy_least_squares_on_the_same_record_agrees_within_1e_3() {
    let Some(py) = python() else { return };
    let dir = temp_dir("identify-scipy");
    record_into(&dir, &Scenario::builtin("identify").unwrap());
    let (status, err) = run("servo-loop", &["identify", dir.to_str().unwrap()], &dir, RUN_LIMIT);
    assert!(status.success(), "identify: {status}\n{err}");
    let out = Command::new(&py).arg(repo("python/identify_check.py")).arg(dir.as_os_str()).output().unwrap();
    assert!(out.status.success(), "identify_check.py: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    println!("{text}");
    let json: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (name, diff) in json["relative_difference"].as_object().unwrap() {
        let d = diff.as_f64().unwrap();
        assert!(
            d < 1e-3,
            "{name}: scipy {} vs servo-loop {} ({d:.2e})",
            json["scipy"][name],
            json["servo_loop"][name]
        );
    }
}
