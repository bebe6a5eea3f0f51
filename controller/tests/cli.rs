//! The controller binary refuses bad input with exit code 2 and one line.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use std::process::Command;

#[test]
fn an_unknown_scenario_is_exit_code_2_naming_the_known_ones() {
    let out = Command::new(env!("CARGO_BIN_EXE_controller")).args(["--scenario", "nope"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("controller: unknown scenario 'nope'") && err.contains("paper-pd"), "{err}");
}

#[test]
fn a_bad_axis_is_exit_code_2() {
    let out = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(["--scenario", "paper-pd", "--axis", "a b"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--axis"));
}
