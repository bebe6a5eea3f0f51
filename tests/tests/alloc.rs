//! The hot-loop rule across real processes: after start-up, none of plant-sim, controller and
//! monitor allocates in its loop beyond iceoryx2 0.10's own box per sample loan (see
//! `common::alloc_count`). Each binary counts its allocations and its loans and, with
//! `SERVO_REPORT_ALLOCATIONS=1`, says at exit how many its steady-state loop made.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use servo_tests::{report, temp_dir, unique_prefix, Proc, RUN_LIMIT};

const PROCESSES: [&str; 3] = ["monitor", "controller", "plant-sim"];

/// Runs the three processes by hand in `mode` for `duration` seconds of `scenario` (a built-in
/// name, or a TOML text written to a file first); returns the report lines of those whose loop
/// allocated more than it loaned.
fn loops_that_allocate(tag: &str, scenario: &str, mode: &str, duration: &str) -> Vec<String> {
    let dir = temp_dir(&format!("alloc-{tag}-{mode}"));
    let prefix = unique_prefix(&format!("alloc-{tag}-{mode}"));
    let out = dir.join("out");
    let out_s = out.to_str().unwrap();
    let scenario = if scenario.contains('[') {
        let path = dir.join(format!("{tag}.toml"));
        std::fs::write(&path, scenario).unwrap();
        path.to_str().unwrap().to_owned()
    } else {
        scenario.to_owned()
    };
    let common = ["--scenario", &scenario, "--mode", mode, "--duration", duration, "--prefix", &prefix];
    let env = [("SERVO_REPORT_ALLOCATIONS", "1")];
    let mut procs: Vec<Proc> = PROCESSES
        .iter()
        .map(|&name| {
            let extra: &[&str] = if name == "monitor" { &["--out", out_s] } else { &[] };
            Proc::spawn_env(name, &[&common[..], extra].concat(), &env, &dir)
        })
        .collect();
    for p in &mut procs {
        let status = p.wait(RUN_LIMIT);
        let err = std::fs::read_to_string(dir.join(format!("{}.err", p.name))).unwrap_or_default();
        assert!(status.success(), "{mode}: {} {status}\n{err}", p.name);
    }
    let lines: Vec<String> = PROCESSES
        .iter()
        .map(|name| {
            let err = std::fs::read_to_string(dir.join(format!("{name}.err"))).expect("stderr log");
            let prefix = format!("{name}: allocations in the loop: ");
            let line = err.lines().find(|l| l.starts_with(&prefix));
            line.unwrap_or_else(|| panic!("{mode}: {name} reported no allocation count:\n{err}")).to_owned()
        })
        .collect();
    // The loop really ran: a record of it.
    let steps = report(&out)["steps"].as_u64().unwrap_or(0);
    assert!(steps > 0, "{mode}: the monitor recorded {steps} steps");
    lines.into_iter().filter(|l| !allocations_are_loans(l)).map(|l| format!("{mode}: {l}")).collect()
}

/// `…: allocations in the loop: N, iceoryx2 loans: L` with N = L.
fn allocations_are_loans(line: &str) -> bool {
    let number = |key: &str| {
        line.split(key)
            .nth(1)
            .and_then(|rest| rest.split(',').next())
            .and_then(|n| n.trim().parse::<u64>().ok())
    };
    matches!((number("allocations in the loop: "), number("iceoryx2 loans: ")), (Some(n), Some(l)) if n == l)
}

/// One test, lockstep then realtime, then every observer behind a noisy, delayed encoder: run
/// side by side, the loops would share the cores.
#[test]
fn no_process_allocates_in_its_loop_beyond_iceoryx2s_box_per_loan() {
    let mut allocating = loops_that_allocate("paper", "paper-adaptive", "lockstep", "1");
    // Past a second: the monitor's once-a-second work (CPU sampling) falls inside the run.
    allocating.extend(loops_that_allocate("paper", "paper-adaptive", "realtime", "1.5"));
    for observer in ["difference", "lowpass", "kalman"] {
        let toml = format!(
            "[sensor]\ncounts_per_rev = 16384\nvelocity = \"none\"\nnoise_rad = 1e-4\ndelay_periods = 3\n\
             [observer]\nkind = \"{observer}\"\ndelay_periods = 3\n"
        );
        allocating.extend(loops_that_allocate(observer, &toml, "lockstep", "0.5"));
    }
    assert!(allocating.is_empty(), "allocations in the steady-state loop:\n{allocating:#?}");
}
