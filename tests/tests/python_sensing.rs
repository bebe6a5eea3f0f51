//! The Python driver's plant and `[sensor]` model against plant-sim's: in lockstep with the
//! unchanged Rust controller and monitor it records `trace.csv` and `sensing.csv` byte for byte
//! as plant-sim and `servo-loop sim` do — noise, encoder, filtered velocity and delay on the drive's side, the
//! Kalman observer compensating the delay on the controller's — and a position-only Python
//! drive (`velocity = "none"`, `VELOCITY_NOT_MEASURED`) closes the loop through the observer.
//! The amplifier's command quantum rounds as plant-sim's does. A bad `[sensor]` is refused by
//! both, naming the key.
//!
//! Needs `SERVO_PYTHON` (a Python with `pip install -r python/requirements.txt`); skipped with a
//! message without it, except under CI.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use servo_tests::{python, python_driver, report, run, temp_dir, unique_prefix, TempDir, RUN_LIMIT};
use std::path::{Path, PathBuf};

fn servo_loop(args: &[&str], logs: &Path) {
    let (status, err) = run("servo-loop", args, logs, RUN_LIMIT);
    assert!(status.success(), "servo-loop {args:?}: {status}\n{err}");
}

/// A noisy 4096-count encoder, velocity differenced through a low-pass, two periods late, and
/// the Kalman observer that compensates those two periods.
const NOISY_DELAYED: &str = "name = \"python-sensing\"
[run]
duration_s = 1.0
[sensor]
counts_per_rev = 4096
velocity = \"filtered\"
velocity_tau_s = 5e-4
noise_rad = 2e-4
seed = 42
delay_periods = 2
[observer]
kind = \"kalman\"
delay_periods = 2
";

/// encoder-16k measuring position only: the controller's observer estimates θ̇.
const POSITION_ONLY: &str = "name = \"python-position-only\"
[run]
duration_s = 2.0
[sensor]
counts_per_rev = 16384
velocity = \"none\"
[observer]
kind = \"kalman\"
";

/// paper-adaptive behind a drive's torque unit: the amplifier takes the nearest 1 mV.
const QUANTISED: &str = "name = \"python-quantum\"
[run]
duration_s = 1.0
[amplifier]
command_quantum_v = 0.001
";

/// Where one scenario's runs went.
struct Runs {
    python: PathBuf,
    plant_sim: PathBuf,
    sim: PathBuf,
    /// The folder the three are in, removed when the test passes.
    _dir: TempDir,
}

/// The scenario run in lockstep by the Python driver and by plant-sim, and by `servo-loop
/// sim`, every step recorded.
fn three_runs(python: &str, name: &str, toml: &str) -> Runs {
    let dir = temp_dir(name);
    let scenario = dir.join("scenario.toml");
    std::fs::write(&scenario, toml).unwrap();
    let scenario = scenario.to_str().unwrap();
    let (python_out, plant_sim, sim_out) = (dir.join("python"), dir.join("plant-sim"), dir.join("sim"));
    let every = ["--trace-every", "1"];
    let lockstep = |driver: Option<&str>, out: &Path| {
        let prefix = unique_prefix(name);
        let run = ["run", "--scenario", scenario, "--mode", "lockstep", "--prefix", &prefix];
        let driver = driver.map_or(Vec::new(), |d| vec!["--driver", d]);
        servo_loop(&[&run[..], &driver, &every, &["--out", out.to_str().unwrap()]].concat(), &dir);
    };
    lockstep(Some(&python_driver(python)), &python_out);
    lockstep(None, &plant_sim);
    let sim = ["sim", "--scenario", scenario];
    servo_loop(&[&sim[..], &every, &["--out", sim_out.to_str().unwrap()]].concat(), &dir);
    Runs { python: python_out, plant_sim, sim: sim_out, _dir: dir }
}

fn csv(dir: &Path, file: &str) -> String {
    std::fs::read_to_string(dir.join(file)).unwrap()
}

/// The column `name` of a CSV text, every row.
fn column(text: &str, name: &str) -> Vec<f64> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("no column {name}"));
    lines.map(|l| l.split(',').nth(i).unwrap().parse().unwrap()).collect()
}

/// `a` and `b` byte for byte; the first differing row shown.
fn assert_same(a: &str, b: &str, what: &str) {
    let rows = |t: &str| t.lines().count();
    assert!(rows(a) > 10_000, "{what}: every step recorded");
    assert_eq!(rows(a), rows(b), "{what}: the number of rows");
    if a != b {
        let row = a.lines().zip(b.lines()).position(|(p, q)| p != q).unwrap_or(0);
        let show = |t: &str| t.lines().nth(row).unwrap_or("(missing)").to_owned();
        panic!("{what}: differ first at row {row}:\n  {}\n  {}", show(a), show(b));
    }
}

/// The Python driver's records are plant-sim's and `sim`'s, byte for byte, every row (the
/// shutdown included: the last period held to its end, then zero volts, in all three).
fn assert_same_records(runs: &Runs, what: &str) {
    for file in ["trace.csv", "sensing.csv"] {
        let py = csv(&runs.python, file);
        assert_same(&py, &csv(&runs.plant_sim, file), &format!("{what}: {file}, python vs plant-sim"));
        assert_same(&py, &csv(&runs.sim, file), &format!("{what}: {file}, python vs sim"));
    }
}

#[test]
fn the_python_drivers_sensor_model_records_what_plant_sim_and_sim_record_bit_for_bit() {
    let Some(python) = python() else { return };
    let runs = three_runs(&python, "python-sensing", NOISY_DELAYED);
    assert_same_records(&runs, "noisy delayed encoder");
    let (py, sim) = (&runs.python, &runs.sim);
    // The sensor model was at work: θ as measured is whole counts, noisy, two periods late, so
    // it differs from the true θ; θ̇ was measured (filtered), so it is a number.
    let s = csv(py, "sensing.csv");
    let (theta, meas) = (column(&s, "theta"), column(&s, "theta_meas"));
    let q = std::f64::consts::TAU / 4096.0;
    let off_count = meas.iter().filter(|m| ((*m / q) - (*m / q).round()).abs() > 1e-6).count();
    assert_eq!(off_count, 0, "every measured θ is a whole count");
    assert!(theta.iter().zip(&meas).filter(|(t, m)| t != m).count() > theta.len() / 2);
    assert!(column(&s, "omega_meas").iter().all(|w| w.is_finite()), "a velocity was measured");
    let (rp, rs) = (report(py), report(sim));
    assert_eq!(rp["tracking"], rs["tracking"]);
    assert_eq!(rp["sensing"], rs["sensing"]);
    assert_eq!(rp["counters"]["lost_samples"], 0);
}

#[test]
fn a_position_only_python_drive_closes_the_loop_through_the_observer() {
    let Some(python) = python() else { return };
    let runs = three_runs(&python, "python-position-only", POSITION_ONLY);
    assert_same_records(&runs, "position only");
    let s = csv(&runs.python, "sensing.csv");
    // VELOCITY_NOT_MEASURED on every state: the record has no measured θ̇ at all.
    assert!(column(&s, "omega_meas").iter().all(|w| w.is_nan()), "no velocity measured");
    let r = report(&runs.python);
    assert_eq!(r["steps"], 20_000);
    assert_eq!(r["sensing"]["velocity_measured"], false, "{}", r["sensing"]);
    // It settles as with the exact sensor (0.586 s; this run: 0.5865 s, late max|e| 3.1e-4
    // rad): the observer's θ̇ serves the law as a measured one would.
    let settle = r["tracking"]["settle_time_s"].as_f64().expect("the loop settles");
    assert!((0.5..0.7).contains(&settle), "settle time {settle}");
    let late = r["tracking"]["max_abs_e_late"].as_f64().unwrap();
    assert!(late < 1e-3, "late max|e| {late}");
}

/// The amplifier's command quantum, half away from zero as plant-sim rounds (Python's own
/// `round` is half to even): the records are plant-sim's and `sim`'s, byte for byte.
#[test]
fn the_python_drivers_amplifier_quantises_the_command_as_plant_sim_does() {
    let Some(python) = python() else { return };
    let runs = three_runs(&python, "python-quantum", QUANTISED);
    assert_same_records(&runs, "command quantum");
    // The quantum was at work: every applied u is a whole number of millivolts.
    let u = column(&csv(&runs.python, "trace.csv"), "u");
    assert!(u.iter().all(|u| ((u / 1e-3) - (u / 1e-3).round()).abs() < 1e-6), "u in whole mV");
    assert!(u.iter().filter(|u| **u != 0.0).count() > u.len() / 2, "the loop drove the motor");
}

/// A bad `[sensor]` (or a negative command quantum) is refused before anything starts, naming the key, by the Python driver
/// with the rules plant-sim applies (exit 2 both).
#[test]
fn the_python_driver_refuses_a_bad_sensor_section_as_plant_sim_does() {
    let Some(python) = python() else { return };
    let dir = temp_dir("python-bad-sensor");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../python/servo_driver.py");
    let cases = [
        ("counts_per_rev = -1", "counts_per_rev"),
        ("counts_per_rev = 1.5", "counts_per_rev"),
        ("velocity = \"fast\"", "velocity"),
        ("velocity_tau_s = 0.0", "sensor.velocity_tau_s"),
        ("noise_rad = -1e-3", "sensor.noise_rad"),
        ("seed = -1", "seed"),
        ("delay_periods = 1001", "sensor.delay_periods"),
        ("bogus = 1", "bogus"),
        ("velocity = \"none\"", "observer.kind"),
        ("[amplifier]\ncommand_quantum_v = -0.001", "amplifier.command_quantum_v"),
    ];
    for (i, (line, key)) in cases.iter().enumerate() {
        let file = dir.join(format!("bad-{i}.toml"));
        std::fs::write(&file, format!("[sensor]\n{line}\n")).unwrap();
        let file = file.to_str().unwrap();
        let py =
            std::process::Command::new(&python).arg(&script).args(["--scenario", file]).output().unwrap();
        let rust = std::process::Command::new(servo_tests::bin("plant-sim"))
            .args(["--scenario", file])
            .output()
            .unwrap();
        for (who, out) in [("python", &py), ("plant-sim", &rust)] {
            let err = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{who}, {line}: {err}");
            assert!(err.contains("invalid scenario") && err.contains(key), "{who}, {line}: {err}");
        }
    }
}
