//! `ecat-driver` (the ethercrab MainDevice that speaks the driver contract) against the
//! emulated drive on the lab's veth pair: `servo-loop conform` in lockstep and in realtime at
//! 1 ms, a lockstep run over the bus against `servo-loop sim` column by column (bit for bit with
//! an encoder; within the drive's roundings without one), and a link that goes silent.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

mod support;

use std::path::{Path, PathBuf};
use std::process::Output;
use support::{lab, lab_available, lab_turn, temp_dir, Sim};

/// A workspace binary beside `ecat-lab` (`cargo test --workspace` builds them all).
fn bin(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_BIN_EXE_ecat-lab")).parent().unwrap();
    let path = dir.join(name);
    assert!(path.exists(), "{} not built: run `cargo build --release --workspace` first", path.display());
    path
}

fn driver_cmd(extra: &str) -> String {
    format!("{} --iface {{iface}}{extra}", env!("CARGO_BIN_EXE_ecat-driver"))
}

/// The emulator's arguments: the drive is the hardware, above the loop's SCHED_FIFO 80.
fn drive_args<'a>(scenario: &'a str, mode: &'a str) -> [&'a str; 6] {
    ["--scenario", scenario, "--mode", mode, "--fifo-priority", "90"]
}

/// paper-adaptive at `dt_s`, as a file in `dir`, with `extra` TOML appended.
fn scenario_at(dir: &Path, dt_s: &str, extra: &str) -> String {
    let out =
        std::process::Command::new(bin("servo-loop")).args(["scenario", "paper-adaptive"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let text: String = text
        .lines()
        .map(|l| if l.starts_with("dt_s = ") { format!("dt_s = {dt_s}\n") } else { format!("{l}\n") })
        .collect();
    let path = dir.join(format!("paper-adaptive-{dt_s}.toml"));
    std::fs::write(&path, text + extra).unwrap();
    path.to_str().unwrap().to_owned()
}

/// `servo-loop run --driver "ecat-driver --iface {iface}" --mode MODE --scenario S
/// --prefix P --out OUT {extra}` in a lab whose emulator takes `sim`: the lab's output.
fn run_over_bus(sim: &[&str], mode: &str, scenario: &str, tag: &str, out: &Path, extra: &[&str]) -> Output {
    let sl = bin("servo-loop");
    let prefix = format!("ecat-{tag}-{}", std::process::id());
    let run =
        [sl.to_str().unwrap(), "run", "--driver", &driver_cmd(""), "--mode", mode, "--scenario", scenario];
    let tail = ["--prefix", &prefix, "--out", out.to_str().unwrap()];
    lab(Sim::Drive(sim), &[&run[..], &tail, extra].concat(), &[])
}

fn conform(test: &str, scenario: &str, mode: &str) {
    let sl = bin("servo-loop");
    let out = lab(
        Sim::Drive(&drive_args(scenario, mode)),
        &[
            sl.to_str().unwrap(),
            "conform",
            "--driver",
            &driver_cmd(""),
            "--mode",
            mode,
            "--scenario",
            scenario,
            "--prefix",
            &format!("ecat-{test}-{}", std::process::id()),
        ],
        &[],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "conform failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains("checks passed") && !stdout.contains("FAIL"), "{stdout}");
}

#[test]
fn ecat_driver_passes_conform_in_lockstep() {
    let test = "ecat_driver_passes_conform_in_lockstep";
    if lab_available(test) {
        conform("conform-lockstep", "paper-adaptive", "lockstep");
    }
}

/// The SM watchdog of these runs: 50 ms. This VM's host stalls the guest for milliseconds at
/// times, and a 3-period watchdog then faults the drive (a fault conform judges, but one that
/// leaves too few enabled states to judge the following); the 3-period watchdog has its own
/// test, the SIGKILL row of `servo-loop faults --bus`.
const CONFORM_WATCHDOG: &str = "\n[ethercat]\nwatchdog_ms = 50.0\n";

#[test]
fn ecat_driver_passes_conform_in_realtime_at_1_ms() {
    let test = "ecat_driver_passes_conform_in_realtime_at_1_ms";
    if lab_available(test) {
        let dir = temp_dir("conform-1ms");
        conform("conform-1ms", &scenario_at(&dir, "0.001", CONFORM_WATCHDOG), "realtime");
    }
}

#[test]
fn ecat_driver_passes_conform_in_realtime_at_250_us() {
    let test = "ecat_driver_passes_conform_in_realtime_at_250_us";
    if lab_available(test) {
        let dir = temp_dir("conform-250us");
        conform("conform-250us", &scenario_at(&dir, "0.00025", CONFORM_WATCHDOG), "realtime");
    }
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(str::to_owned).collect();
    (header, lines.map(|l| l.split(',').map(str::to_owned).collect()).collect())
}

/// `scenario` in lockstep over the bus and in `servo-loop sim`, both with the drive's torque
/// quantum and `sets` (`KEY=VALUE`): the folder, and the two output folders in it.
fn bus_and_sim(tag: &str, scenario: &str, sets: &[&str]) -> (support::TempDir, PathBuf, PathBuf) {
    let dir = temp_dir(tag);
    let (bus, sim) = (dir.join("bus"), dir.join("sim"));
    let mut set = vec!["--set", "amplifier.command_quantum_v=0.001"];
    for s in sets {
        set.extend(["--set", s]);
    }
    let out = run_over_bus(&drive_args(scenario, "lockstep"), "lockstep", scenario, tag, &bus, &set);
    assert!(out.status.success(), "run over the bus:\n{}", String::from_utf8_lossy(&out.stderr));
    let s = std::process::Command::new(bin("servo-loop"))
        .args(["sim", "--scenario", scenario])
        .args(&set)
        .arg("--out")
        .arg(&sim)
        .output()
        .unwrap();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    (dir, bus, sim)
}

/// Lockstep over the bus is `sim` with the drive's torque quantum, bit for bit, in every column
/// the loop computes: what differs is what a real drive cannot give (the plant's true θ and θ̇,
/// which `sim` knows and the bus does not carry: `theta`, `e` and `omega` there are the
/// measured ones) and the torque, which crosses as ‰ of rated (0x6077) and is read back
/// within a rounding of the exact D_d(u).
#[test]
fn lockstep_over_the_bus_equals_sim_in_every_column_the_loop_computes() {
    let test = "lockstep_over_the_bus_equals_sim_in_every_column_the_loop_computes";
    if !lab_available(test) {
        return;
    }
    let (_dir, bus, sim) = bus_and_sim("bus-vs-sim", "encoder-16k-observer", &["run.duration_s=1"]);
    let truth_only = ["theta", "e", "omega"];
    for file in ["trace.csv", "sensing.csv"] {
        let (h, a) = read_csv(&bus.join(file));
        let (h2, b) = read_csv(&sim.join(file));
        assert_eq!(h, h2);
        assert_eq!(a.len(), b.len(), "{file}: rows");
        assert!(a.len() > 900, "{file}: {} rows", a.len());
        for (j, name) in h.iter().enumerate() {
            let differ = a.iter().zip(&b).filter(|(x, y)| x[j] != y[j]).count();
            if truth_only.contains(&name.as_str()) {
                continue;
            }
            if name == "torque" {
                let worst = a
                    .iter()
                    .zip(&b)
                    .map(|(x, y)| (x[j].parse::<f64>().unwrap() - y[j].parse::<f64>().unwrap()).abs());
                let worst = worst.fold(0.0, f64::max);
                assert!(worst < 1e-12, "{file}: torque within a rounding of D_d(u): {worst}");
                continue;
            }
            assert_eq!(differ, 0, "{file}: column {name} differs in {differ} rows");
        }
    }
}

/// Without an encoder (paper-adaptive) the drive counts 2²⁰ per revolution and 0x606C is a
/// whole count/s: θ crosses floored to 6 µrad and θ̇ rounded to 6 µrad/s, so the run cannot
/// equal `sim` bit for bit, and the paper's law at its gains chatters by ~0.2 V from one step to
/// the next on exact data too, so a rounding moves the phase of that chatter and `u` differs row
/// by row. What the loop achieves is what must agree, over the whole 10 s run (measured
/// 2026-12-21: θ within 2.3e-5 rad, late max|e| 7.03e-5 vs 6.74e-5 rad, the same settling time,
/// Ĵ and B̂ within 1.1e-4 relative of sim's, d̂± within 3.3e-5 V): the docs give these figures
/// and the bounds asserted here.
#[test]
fn lockstep_over_the_bus_without_an_encoder_tracks_as_sim_within_the_drives_roundings() {
    let test = "lockstep_over_the_bus_without_an_encoder_tracks_as_sim_within_the_drives_roundings";
    if !lab_available(test) {
        return;
    }
    let (_dir, bus, sim) = bus_and_sim("bus-vs-sim-no-encoder", "paper-adaptive", &[]);
    let (h, a) = read_csv(&bus.join("trace.csv"));
    let (h2, b) = read_csv(&sim.join("trace.csv"));
    assert_eq!(h, h2);
    assert_eq!(a.len(), b.len(), "rows");
    let col = |name: &str| h.iter().position(|c| c == name).unwrap();
    for name in ["t", "theta_d"] {
        let j = col(name);
        assert!(a.iter().zip(&b).all(|(x, y)| x[j] == y[j]), "{name} is the same in every row");
    }
    let j = col("theta");
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x[j].parse::<f64>().unwrap() - y[j].parse::<f64>().unwrap()).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-4, "θ over the bus within 1e-4 rad of sim's in every row: {worst:.3e}");
    let report = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap()
    };
    let (rb, rs) = (report(&bus), report(&sim));
    let f = |r: &serde_json::Value, section: &str, key: &str| r[section][key].as_f64().unwrap();
    let (late_bus, late_sim) = (f(&rb, "tracking", "max_abs_e_late"), f(&rs, "tracking", "max_abs_e_late"));
    assert!(
        (late_bus - late_sim).abs() <= 0.1 * late_sim,
        "late max|e| within 10 %: bus {late_bus:.3e}, sim {late_sim:.3e}"
    );
    assert_eq!(rb["tracking"]["settle_time_s"], rs["tracking"]["settle_time_s"], "the same settling time");
    for key in ["j_hat", "b_hat"] {
        let (x, y) = (f(&rb, "estimates", key), f(&rs, "estimates", key));
        assert!((x - y).abs() <= 1e-3 * y.abs(), "{key}: bus {x:.6e}, sim {y:.6e}");
    }
    for key in ["d_plus_hat", "d_minus_hat"] {
        let (x, y) = (f(&rb, "estimates", key), f(&rs, "estimates", key));
        assert!((x - y).abs() <= 1e-4, "{key}: bus {x:.6e}, sim {y:.6e}");
    }
}

/// The emulator goes silent after 8000 frames (about 3 s into the loop): the driver counts the lost periods, says the
/// link is gone, and exits 1; the drive's SM watchdog had cut the torque by then.
#[test]
fn a_silent_link_puts_the_output_safe_and_the_driver_exits_1() {
    let test = "a_silent_link_puts_the_output_safe_and_the_driver_exits_1";
    if !lab_available(test) {
        return;
    }
    let dir = temp_dir("silent");
    let scenario = scenario_at(&dir, "0.001", "");
    let mut args = drive_args(&scenario, "realtime").to_vec();
    args.extend(["--silent-after", "8000"]);
    let out = run_over_bus(&args, "realtime", &scenario, "silent", &dir.join("run"), &["--duration", "20"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the run must fail:\n{stderr}");
    assert!(stderr.contains("the link is gone"), "{stderr}");
    assert!(stderr.contains("driver exited with code 1"), "{stderr}");
    let summary =
        stderr.lines().find(|l| l.starts_with("ecat-drive-sim: frames")).expect("the emulator's summary");
    assert!(summary.contains("held_per_mille: 0"), "the torque is off: {summary}");
    // The loop ran before the silence: commands were applied (report.json's steps).
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run/report.json")).unwrap()).unwrap();
    assert!(report["steps"].as_u64().unwrap() > 500, "the loop ran: {}", report["steps"]);
    let after = |key: &str| {
        let at = summary.find(key).unwrap() + key.len();
        summary[at..].split(|c: char| !c.is_ascii_digit()).next().unwrap().parse::<u64>().unwrap()
    };
    if after("off_since_ns: Some(") < after("last_write_ns: ") {
        support::say(&format!(
            "{test}: the silence came while the drive was in fault (this host stalled it): no torque to cut"
        ));
    }
    assert!(!summary.contains("watchdog expiries 0 "), "the SM watchdog fired: {summary}");
    assert!(dir.join("run/report.json").exists(), "what was recorded is written out");
}

/// `servo-loop faults --bus`, one run of each bus row (each its own lab): SIGKILL of the driver
/// (the SM watchdog cuts the torque within 3 periods, from the emulator's record), a drive fault
/// at step N, short working counters 1 in 100, the link going silent.
#[test]
fn the_bus_rows_of_servo_loop_faults_keep_their_rules() {
    let test = "the_bus_rows_of_servo_loop_faults_keep_their_rules";
    if !lab_available(test) {
        return;
    }
    let dir = temp_dir("faults-bus");
    let _turn = lab_turn();
    let out = std::process::Command::new(bin("servo-loop"))
        .args(["faults", "--bus", "--runs", "1", "--prefix", &format!("ecat-faults-{}", std::process::id())])
        .args(["--only", "bus-kill-driver", "--only", "bus-drive-fault", "--only", "bus-wkc-errors"])
        .args(["--only", "bus-link-silent", "--out"])
        .arg(dir.as_os_str())
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<&str> = stdout.lines().filter(|l| l.starts_with("bus: ")).collect();
    assert_eq!(rows.len(), 4, "{stdout}");
    for row in rows {
        assert!(!row.contains("skipped"), "{row}");
        // The name is 32 columns wide, then runs and failed.
        let fields: Vec<&str> = row[32..].split_whitespace().collect();
        assert_eq!((fields[0], fields[1]), ("1", "0"), "runs 1, failed 0: {row}");
    }
}

/// Bad input to `ecat-driver` is one line naming the option and exit code 2, before any bus
/// or shared-memory work (no root needed): an interface that does not exist, a zero frame
/// timeout, a link-lost time that is no time.
#[test]
fn ecat_driver_bad_input_is_one_line_and_exit_code_2() {
    let base = ["--scenario", "paper-adaptive", "--mode", "lockstep", "--prefix", "ecat-bad-input"];
    let cases: &[(&[&str], &str)] = &[
        (&["--iface", "no-such-if0"], "--iface = no-such-if0: no such network interface"),
        (&["--iface", "lo", "--frame-timeout-us", "0"], "--frame-timeout-us = 0"),
        (&["--iface", "lo", "--link-lost-ms", "0"], "--link-lost-ms = 0"),
    ];
    for (args, expected) in cases {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_ecat-driver"))
            .args(base)
            .args(*args)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{args:?}: one line: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
    }
}
