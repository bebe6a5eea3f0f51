//! The plant-sim binary refuses bad input with exit code 2 and one line.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use std::process::Command;

#[test]
fn a_bad_duration_is_exit_code_2_naming_the_rule() {
    let out = Command::new(env!("CARGO_BIN_EXE_plant-sim"))
        .args(["--scenario", "paper-pd", "--duration=-1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("run.duration_s") && err.contains("> 0"), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
}
