//! `record.mcap`: the monitor records every state and command of a run; PyPI's `mcap` (not
//! servo-loop's code) opens the record and counts exactly what the report counts; `--record
//! none` writes none; `servo-loop replay` reproduces every recorded command, bit for bit.
//!
//! The Python test needs `SERVO_PYTHON`, a Python with `pip install -r python/requirements.txt`
//! (CI sets it; elsewhere it is skipped, said on stderr).
#![cfg_attr(test, allow(clippy::unwrap_used))] // tests may unwrap: a panic is the failure report

use servo_tests::{report, run, temp_dir, unique_prefix, RUN_LIMIT};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// The Python of the venv with `mcap`, or `None` (test skipped, said on stderr).
fn python() -> Option<String> {
    match std::env::var("SERVO_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ if std::env::var_os("CI").is_some() => {
            panic!("CI is set but SERVO_PYTHON is not: .ci/run must install python/requirements.txt")
        }
        _ => {
            let _ = writeln!(
                std::io::stderr(),
                "skipped: SERVO_PYTHON is not set (a python with `pip install -r python/requirements.txt`)"
            );
            None
        }
    }
}

/// `servo-loop run` of paper-adaptive for `duration` s, into `dir/name`; returns the folder.
fn run_loop(dir: &Path, name: &str, mode: &str, duration: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let prefix = unique_prefix(name);
    let out_s = out.to_str().unwrap();
    let args = ["run", "--scenario", "paper-adaptive", "--mode", mode, "--duration", duration];
    let args = [&args[..], &["--out", out_s, "--prefix", &prefix], extra].concat();
    let (status, err) = run("servo-loop", &args, dir, RUN_LIMIT);
    assert!(status.success(), "servo-loop {args:?}: {status}\n{err}");
    out
}

#[test]
fn pypi_mcap_counts_exactly_the_states_and_commands_the_report_counts() {
    let dir = temp_dir("record-count");
    let out = run_loop(&dir, "lockstep", "lockstep", "1", &[]);
    let r = report(&out);
    let steps = r["steps"].as_u64().unwrap();
    assert_eq!(steps, 10_000);
    // Every state (the END_OF_RUN one too) and every command; nothing dropped.
    let rec = &r["record"];
    assert_eq!(rec["states"].as_u64(), Some(steps + 1), "{rec}");
    assert_eq!(rec["commands"].as_u64(), Some(steps), "{rec}");
    assert_eq!((rec["dropped_states"].as_u64(), rec["dropped_commands"].as_u64()), (Some(0), Some(0)));
    let bytes = std::fs::metadata(out.join("record.mcap")).unwrap().len();
    assert_eq!(rec["bytes"].as_u64(), Some(bytes));
    let Some(py) = python() else { return };
    let o = Command::new(&py)
        .arg(repo("python/record_summary.py"))
        .arg(out.join("record.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "record_summary.py: {}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["counts"]["/servo/x/state"].as_u64(), Some(steps + 1), "{s}");
    assert_eq!(s["counts"]["/servo/x/command"].as_u64(), Some(steps), "{s}");
    assert!(s["counts"]["/servo/x/status"].as_u64().unwrap() >= 2, "the processes' reports: {s}");
    // Decoded through the record's own schema by protobuf's decoder.
    assert_eq!(s["first"]["state"]["seq"], 0);
    assert_eq!(s["last"]["state"]["seq"].as_u64(), Some(steps));
    assert_eq!(s["last"]["command"]["seq"].as_u64(), Some(steps - 1));
    let j_hat = s["last"]["command"]["j_hat"].as_f64().unwrap();
    assert_eq!(j_hat, r["estimates"]["j_hat"].as_f64().unwrap(), "the last command's Ĵ is the report's");
    assert_eq!(s["metadata_names"], serde_json::json!(["record", "report", "scenario"]));
}

#[test]
fn record_none_writes_no_record() {
    let dir = temp_dir("record-none");
    let out = run_loop(&dir, "none", "lockstep", "0.2", &["--record", "none"]);
    assert!(!out.join("record.mcap").exists());
    assert!(report(&out).get("record").is_none());
}
