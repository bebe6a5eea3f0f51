//! IPC figures for docs/performance.md, each beside a baseline measured in the same run.
//!
//! Run: `cargo build --release --workspace && cargo bench -p servo-loop --bench ipc`.
//!
//! The measurements are `servo-loop bench`'s — the code is `servo_loop::bench`, shared: the
//! calibration loop (and cyclictest when installed), raw iceoryx2 and Unix-socket ping-pongs
//! between two processes, the realtime loop, lockstep runs, the maths alone, the target ratios —
//! with five lockstep runs each way (without and with the record) instead of three.
//! Targets are printed with PASS/MISS; the bench never fails on them. Results in
//! `target/bench-ipc/` (`bench.json`, `bench.txt`, the loop's report folder).
//! `SERVO_BENCH_QUICK=1` runs the short version.

use common::config::Scenario;
use servo_loop::bench::{run, table, BenchOptions};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

fn main() -> ExitCode {
    // Built by cargo for this bench, beside plant-sim, controller and monitor once
    // `cargo build --release --workspace` has run (the loop runs say so if they are missing).
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_servo-loop"));
    let target_dir =
        exe.parent().and_then(Path::parent).map_or_else(|| PathBuf::from("target"), Path::to_path_buf);
    let scenario = match Scenario::builtin("paper-adaptive") {
        Ok(s) => s,
        Err(e) => {
            eprintln!("ipc bench: {e}");
            return ExitCode::from(2);
        }
    };
    let quick = std::env::var_os("SERVO_BENCH_QUICK").is_some_and(|v| v == "1");
    let opts = BenchOptions {
        exe,
        out: target_dir.join("bench-ipc"),
        scenario,
        quick,
        stress: false,
        duration_s: None,
        lockstep_runs: if quick { 1 } else { 5 },
        loads: Vec::new(),
        bus_dt_us: None,
        command: "cargo bench -p servo-loop --bench ipc".into(),
    };
    match run(&opts) {
        Ok(report) => {
            print!("{}", table(&report));
            println!("wrote {}/bench.json", opts.out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("ipc bench: {e}");
            ExitCode::from(1)
        }
    }
}
