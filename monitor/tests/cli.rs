//! The monitor binary refuses bad input with exit code 2 and writes nothing.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use std::process::Command;

#[test]
fn an_invalid_scenario_file_is_exit_code_2_and_nothing_is_written() {
    let dir = std::env::temp_dir().join(format!("servo-monitor-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[plant]\nj = nan\n").unwrap();
    let out_dir = dir.join("out");
    let out = Command::new(env!("CARGO_BIN_EXE_monitor"))
        .args(["--scenario", bad.to_str().unwrap(), "--out", out_dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("plant.j = NaN"));
    assert!(!out_dir.exists());
}
