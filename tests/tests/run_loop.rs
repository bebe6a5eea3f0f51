//! The loop across real processes: lockstep equivalence with the offline run, realtime, start
//! orders, axes side by side, Ctrl-C, and bad input.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::config::BUILTIN_NAMES;
use servo_tests::{report, run, temp_dir, unique_prefix, wait_for, Proc, RUN_LIMIT};
use std::path::Path;

fn servo_loop(args: &[&str], logs: &Path) -> String {
    let (status, err) = run("servo-loop", args, logs, RUN_LIMIT);
    assert!(status.success(), "servo-loop {args:?}: {status}\n{err}");
    err
}

/// `run --mode lockstep` and `sim` of `scenario` (a built-in name or a file): the same
/// trace.csv, sensing.csv and figures, byte for byte. Returns the lockstep run's report.
fn lockstep_equals_sim(dir: &Path, label: &str, scenario: &str) -> serde_json::Value {
    let prefix = unique_prefix(label);
    let (ipc, sim) = (dir.join(format!("{label}-lockstep")), dir.join(format!("{label}-sim")));
    let (ipc_s, sim_s) = (ipc.to_str().unwrap(), sim.to_str().unwrap());
    servo_loop(
        &["run", "--scenario", scenario, "--mode", "lockstep", "--out", ipc_s, "--prefix", &prefix],
        dir,
    );
    servo_loop(&["sim", "--scenario", scenario, "--out", sim_s], dir);
    for file in ["trace.csv", "sensing.csv"] {
        let (a, b) = (std::fs::read(ipc.join(file)).unwrap(), std::fs::read(sim.join(file)).unwrap());
        assert!(a.len() > 1_000, "{label}: a real {file}");
        assert!(a == b, "{label}: lockstep {file} differs from sim");
    }
    let (ra, rb) = (report(&ipc), report(&sim));
    for key in ["tracking", "estimates", "sensing", "steps"] {
        assert_eq!(ra[key], rb[key], "{label}: {key}");
    }
    for counter in ["law_resets", "invalid_command_states", "invalid_state_commands"] {
        assert_eq!(ra["counters"][counter], rb["counters"][counter], "{label}: {counter}");
    }
    assert_eq!(ra["mode"], "lockstep");
    assert_eq!(ra["counters"]["lost_samples"], 0, "{label}");
    ra
}

#[test]
fn lockstep_is_bit_identical_to_the_offline_run_for_every_builtin_scenario() {
    let dir = temp_dir("lockstep-eq");
    for name in BUILTIN_NAMES {
        let r = lockstep_equals_sim(&dir, name, name);
        assert_eq!(r["steps"], 100_000, "{name}");
    }
}

/// The paper's law at periods it was not tuned for: its early transient asks for more than
/// the amplifier takes. The driver rejects those commands (0 V, flagged), the law diverges and
/// is reset once — and `sim`, stepping the processes' own Supervisor and CommandGate, does the
/// very same, to the byte.
#[test]
fn lockstep_is_bit_identical_to_the_offline_run_when_commands_are_rejected_and_the_law_resets() {
    let dir = temp_dir("lockstep-reject");
    for fixture in ["rejects-dt-250us", "rejects-dt-200us"] {
        let file = servo_tests::repo(&format!("tests/fixtures/{fixture}.toml"));
        let r = lockstep_equals_sim(&dir, fixture, file.to_str().unwrap());
        let c = &r["counters"];
        assert_eq!(c["law_resets"], 1, "{fixture}: {c}");
        assert!(c["invalid_command_states"].as_u64().unwrap() > 0, "{fixture}: {c}");
        let plant = &r["processes"]["plant-sim"];
        assert_eq!(plant["commands_rejected"], c["invalid_command_states"], "{fixture}: {plant}");
    }
}

/// Every stateful part of the sensor model and the observers at once — seeded noise, a filtered
/// velocity, a delay line, the Kalman filter's delay compensation — and still bit for bit.
#[test]
fn lockstep_is_bit_identical_to_the_offline_run_with_a_noisy_delayed_encoder_and_the_kalman_observer() {
    let dir = temp_dir("lockstep-sensor");
    let scenario = dir.join("noisy-encoder.toml");
    std::fs::write(
        &scenario,
        "[run]\nduration_s = 3.0\n\
         [sensor]\ncounts_per_rev = 4096\nvelocity = \"filtered\"\nvelocity_tau_s = 5e-4\n\
         noise_rad = 2e-4\nseed = 42\ndelay_periods = 2\n\
         [observer]\nkind = \"kalman\"\ndelay_periods = 2\n",
    )
    .unwrap();
    let sc = scenario.to_str().unwrap();
    let (ipc, sim) = (dir.join("lockstep"), dir.join("sim"));
    let prefix = unique_prefix("lockstep-sensor");
    servo_loop(
        &[
            &["run", "--scenario", sc, "--mode", "lockstep", "--trace-every", "1"][..],
            &["--out", ipc.to_str().unwrap(), "--prefix", &prefix],
        ]
        .concat(),
        &dir,
    );
    // Every row, the last one (the end of run) included.
    servo_loop(&["sim", "--scenario", sc, "--trace-every", "1", "--out", sim.to_str().unwrap()], &dir);
    for file in ["trace.csv", "sensing.csv"] {
        let (a, b) = (std::fs::read(ipc.join(file)).unwrap(), std::fs::read(sim.join(file)).unwrap());
        assert!(a.len() > 10_000 && a == b, "{file}: lockstep differs from sim");
    }
    let r = report(&ipc);
    assert_eq!(r["sensing"], report(&sim)["sensing"]);
    assert_eq!(r["sensing"]["counts_per_rev"], 4096);
    // The sensor really was noisy and late: the measurement is off by more than a count.
    let count_rad = std::f64::consts::TAU / 4096.0;
    assert!(r["sensing"]["max_abs_theta_meas_err_late"].as_f64().unwrap() > count_rad);
}

/// The drive's state across real processes: plant-sim's emulated drive in fault (with a CiA 402
/// code), then disabled, by the test knob; the controller answers 0 V while it is not enabled,
/// its estimates hold across the window bit for bit, the loop recovers, the monitor counts the
/// transitions — and `sim` with the same knob takes the very same decisions, to the byte.
#[test]
fn lockstep_is_bit_identical_to_the_offline_run_with_the_drive_in_fault_then_disabled() {
    let dir = temp_dir("lockstep-drive");
    let (ipc, sim) = (dir.join("lockstep"), dir.join("sim"));
    let prefix = unique_prefix("lockstep-drive");
    let knob = ["--drive-fault", "10000..15000:0x7500", "--drive-disable", "20000..20100"];
    let common = ["--scenario", "paper-adaptive", "--duration", "3", "--trace-every", "1"];
    let ipc_s = ipc.to_str().unwrap();
    servo_loop(
        &[&["run", "--mode", "lockstep", "--out", ipc_s, "--prefix", &prefix][..], &common, &knob].concat(),
        &dir,
    );
    let sim_common = ["--scenario", "paper-adaptive", "--set", "duration=3", "--trace-every", "1"];
    servo_loop(&[&["sim", "--out", sim.to_str().unwrap()][..], &sim_common, &knob].concat(), &dir);
    for file in ["trace.csv", "sensing.csv"] {
        let (a, b) = (std::fs::read(ipc.join(file)).unwrap(), std::fs::read(sim.join(file)).unwrap());
        assert!(a.len() > 100_000 && a == b, "{file}: lockstep differs from sim");
    }
    let text = std::fs::read_to_string(ipc.join("trace.csv")).unwrap();
    let rows: Vec<Vec<f64>> =
        text.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    // t,theta,theta_d,e,s,w,u,torque,j_hat,b_hat,d_plus_hat,d_minus_hat; row k is step k.
    let (w, u, est) = (5, 6, 8..12);
    for (from, to) in [(10_000, 15_000), (20_000, 20_100)] {
        assert!(rows[from..to].iter().all(|r| r[w] == 0.0), "the controller answered 0 V in {from}..{to}");
        assert!(rows[from - 1..to].iter().all(|r| r[u] == 0.0), "the amplifier put out 0 V in {from}..{to}");
        assert!(
            rows[from..=to].iter().all(|r| r[est.clone()] == rows[from][est.clone()]),
            "estimates held over {from}..{to}"
        );
        assert!(rows[to][u] != 0.0, "the law's output again at {to}");
    }
    let late = rows[27_000..].iter().map(|r| r[3].abs()).fold(0.0, f64::max);
    assert!(late < 0.05, "the loop recovered: late |e| {late}");
    let r = report(&ipc);
    assert_eq!(r["drive_state"], report(&sim)["drive_state"]);
    let d = &r["drive_state"];
    assert_eq!((d["transitions"].as_u64(), d["states_not_enabled"].as_u64()), (Some(4), Some(5_100)), "{d}");
    assert_eq!(d["into"], serde_json::json!({"enabled": 2, "disabled": 1, "quick_stop": 0, "fault": 1}));
    assert_eq!(
        d["first"][0],
        serde_json::json!({"step": 10000, "from": "enabled", "to": "fault", "error_code": 0x7500})
    );
    assert_eq!(
        d["first"][3],
        serde_json::json!({"step": 20100, "from": "disabled", "to": "enabled", "error_code": 0})
    );
    assert_eq!(r["processes"]["controller"]["drive_not_enabled"], 5_100);
    // The record carries every state's drive bits and code: replayed through the controller's
    // own code, it gives the very same commands, the 0 V answers of the windows included.
    let o =
        std::process::Command::new(servo_tests::bin("servo-loop")).args(["replay", ipc_s]).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && text.contains("0 differences"), "{text}");
    assert!(text.contains("compared 30000 commands"), "{text}");
}

/// Lockstep is unpinned, so on a busy machine the scheduler may put the driver and the
/// controller on one core, each spinning while it waits for the other. They must hand the core
/// over (a yield every few polls): without that each step cost a scheduler time slice and the
/// run of 100 000 steps took ~200 s (seen in CI beside `bench --stress`'s load; 2 s now). All
/// three processes on one core here; the run must end, and still equal `sim`. No time is
/// asserted, only the deadline.
#[test]
fn lockstep_with_the_whole_loop_on_one_core_runs_to_the_end_and_equals_sim() {
    let dir = temp_dir("lockstep-one-core");
    let Some(&core) = common::rt::allowed_cores().last() else {
        panic!("no core allowed to this test");
    };
    let (ipc, sim) = (dir.join("lockstep"), dir.join("sim"));
    let prefix = unique_prefix("lockstep-one-core");
    // The whole scenario: at a time slice per step it would outlast the deadline.
    let scenario = ["--scenario", "paper-adaptive"];
    let args =
        [&["run", "--mode", "lockstep", "--out", ipc.to_str().unwrap(), "--prefix", &prefix], &scenario[..]];
    let mut p = Proc::spawn_on_core("servo-loop", &args.concat(), core, &dir);
    let status = p.wait(RUN_LIMIT);
    let err = std::fs::read_to_string(dir.join("servo-loop.err")).unwrap_or_default();
    assert!(status.success(), "lockstep on core {core}: {status}\n{err}");
    servo_loop(&[&["sim", "--out", sim.to_str().unwrap()], &scenario[..]].concat(), &dir);
    assert_eq!(report(&ipc)["steps"], 100_000);
    for file in ["trace.csv", "sensing.csv"] {
        assert!(std::fs::read(ipc.join(file)).unwrap() == std::fs::read(sim.join(file)).unwrap(), "{file}");
    }
}

#[test]
fn realtime_one_second_reports_every_latency_metric_and_accounts_for_every_period() {
    let dir = temp_dir("realtime");
    let out = dir.join("out");
    let prefix = unique_prefix("realtime");
    let out_s = out.to_str().unwrap();
    let args = ["run", "--scenario", "paper-adaptive", "--mode", "realtime", "--duration", "1"];
    servo_loop(&[&args[..], &["--out", out_s, "--prefix", &prefix]].concat(), &dir);
    let r = report(&out);
    assert_eq!(r["mode"], "realtime");
    let steps = r["steps"].as_u64().unwrap();
    let lost = r["counters"]["lost_samples"].as_u64().unwrap();
    // Every period of the 1 s run (10 000 at 100 µs) is either a recorded step or a period
    // lost to an overrun, and nothing else.
    assert_eq!(steps + lost, 10_000, "steps {steps} + lost {lost}");
    for metric in ["wake_latency", "period_jitter", "ctrl_latency", "compute", "cmd_latency", "io_latency"] {
        let m = &r["latency_ns"][metric];
        let count = m["count"].as_u64().unwrap_or(0);
        assert!(count > 0 && count <= steps + 1, "{metric}: count {count} for {steps} steps");
        let (p50, p99, max) =
            (m["p50"].as_u64().unwrap(), m["p99"].as_u64().unwrap(), m["max"].as_u64().unwrap());
        assert!(p50 <= p99 && p99 <= max, "{metric}: percentiles ordered");
        assert!(m["max_at_step"].as_u64().unwrap() <= steps + lost, "{metric}: worst step within the run");
    }
    let misses = r["counters"]["deadline_misses"].as_u64().unwrap();
    assert!(misses <= steps, "deadline misses {misses} cannot exceed steps {steps}");
    for file in ["trace.csv", "scenario.toml", "tracking.png"] {
        assert!(out.join(file).is_file(), "{file}");
    }
    // The machine's share, per loop core: steal and everyone else's CPU, beside the tails.
    // Where the pinning was refused there is no core to speak of; where it took, each pinned
    // process's core has its own use, from the process's CPU time.
    let pinned: Vec<&serde_json::Value> = r["rt"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["setting"] == "core" && i["applied"] == true)
        .collect();
    let cores = r["cores"].as_array().map_or(&[][..], Vec::as_slice);
    for item in pinned {
        let core: u64 = item["detail"].as_str().unwrap().trim_start_matches("core ").parse().unwrap();
        let c =
            cores.iter().find(|c| c["core"] == core).unwrap_or_else(|| panic!("core {core} in {cores:?}"));
        assert!(c["processes"].as_array().unwrap().contains(&item["process"]), "{c}");
        assert!(c["loop_ms"].as_f64().unwrap() > 0.0, "{}'s own CPU time: {c}", item["process"]);
        assert!(c["steal_ms"].as_f64().unwrap() >= 0.0 && c["others_ms"].as_f64().unwrap() >= 0.0, "{c}");
    }
}

fn start_by_hand(order: [&str; 3], dir: &Path, prefix: &str) {
    let out = dir.join(order.join("-"));
    let out_s = out.to_str().unwrap().to_owned();
    let mut procs = Vec::new();
    for name in order {
        let mut args = vec![
            "--scenario",
            "paper-adaptive",
            "--mode",
            "lockstep",
            "--duration",
            "0.2",
            "--prefix",
            prefix,
        ];
        if name == "monitor" {
            args.extend(["--out", &out_s]);
        }
        procs.push(Proc::spawn(name, &args, dir));
    }
    for p in &mut procs {
        let status = p.wait(RUN_LIMIT);
        assert!(status.success(), "order {order:?}: {} {status}", p.name);
    }
    let r = report(&out);
    assert_eq!(r["steps"], 2_000, "order {order:?}");
    assert_eq!(r["counters"]["lost_samples"], 0, "order {order:?}");
}

#[test]
fn the_three_processes_find_each_other_in_every_start_order() {
    let dir = temp_dir("orders");
    let names = ["plant-sim", "controller", "monitor"];
    for (a, b, c) in [(0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)] {
        let order = [names[a], names[b], names[c]];
        start_by_hand(order, &dir, &unique_prefix(&order.join("-")));
    }
}

#[test]
fn two_axes_side_by_side_do_not_see_each_other() {
    let dir = temp_dir("axes");
    let prefix = unique_prefix("axes");
    // Same prefix, two axes, different scenarios: each monitor must record its own.
    let mut runs = Vec::new();
    for (axis, scenario) in [("x", "paper-pd"), ("y", "paper-adaptive")] {
        let out = dir.join(axis);
        let args: Vec<String> = ["run", "--scenario", scenario, "--mode", "lockstep", "--duration", "0.5"]
            .iter()
            .map(|s| s.to_string())
            .chain(
                ["--axis", axis, "--prefix", &prefix, "--out", out.to_str().unwrap()]
                    .iter()
                    .map(|s| s.to_string()),
            )
            .collect();
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let logs = dir.join(format!("logs-{axis}"));
        std::fs::create_dir_all(&logs).unwrap();
        runs.push((Proc::spawn("servo-loop", &args, &logs), out, scenario));
    }
    for (p, out, scenario) in &mut runs {
        assert!(p.wait(RUN_LIMIT).success(), "{scenario}");
        let r = report(out);
        assert_eq!(r["scenario"], *scenario);
        assert_eq!(r["steps"], 5_000);
        assert_eq!(r["counters"]["unmatched_commands"], 0, "{scenario}: a foreign command arrived");
        assert_eq!(r["counters"]["rejected_samples"], 0);
    }
    // PD has no estimates; had the y-axis commands leaked into x, Ĵ would be non-zero there.
    assert_eq!(report(&dir.join("x"))["estimates"]["j_hat"], 0.0);
    assert!(report(&dir.join("y"))["estimates"]["j_hat"].as_f64().unwrap() > 0.0);
}

#[test]
fn sigint_to_the_launcher_stops_all_three_and_the_report_is_written() {
    let dir = temp_dir("sigint");
    let prefix = unique_prefix("sigint");
    let out = dir.join("out");
    let out_s = out.to_str().unwrap().to_owned();
    let args = [
        "run",
        "--scenario",
        "paper-adaptive",
        "--mode",
        "realtime",
        "--duration",
        "30",
        "--out",
        &out_s,
        "--prefix",
        &prefix,
    ];
    let mut launcher = Proc::spawn("servo-loop", &args, &dir);
    // Wait until the loop is really running: the monitor flushes the trace every second.
    let trace = out.join("trace.csv");
    assert!(
        wait_for(RUN_LIMIT, || std::fs::read_to_string(&trace)
            .map(|t| t.lines().count() > 50)
            .unwrap_or(false)),
        "the loop never started"
    );
    launcher.signal(libc::SIGINT);
    let status = launcher.wait(RUN_LIMIT);
    assert!(status.success(), "launcher after SIGINT: {status}");
    let r = report(&out);
    let steps = r["steps"].as_u64().unwrap();
    assert!(steps > 0 && steps < 300_000, "stopped early with a record: {steps} steps");
    // Nothing stale blocks the next run on the same services.
    let out2 = dir.join("again");
    let again = [
        "run",
        "--scenario",
        "paper-adaptive",
        "--mode",
        "lockstep",
        "--duration",
        "0.1",
        "--out",
        out2.to_str().unwrap(),
        "--prefix",
        &prefix,
    ];
    servo_loop(&again, &dir);
    assert_eq!(report(&out2)["steps"], 1_000);
}

#[test]
fn an_invalid_scenario_is_refused_before_any_process_starts() {
    let dir = temp_dir("invalid");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[controller]\nphi_rad_s = 0.0\n").unwrap();
    let out = dir.join("out");
    let (status, err) = run(
        "servo-loop",
        &["run", "--scenario", bad.to_str().unwrap(), "--out", out.to_str().unwrap()],
        &dir,
        RUN_LIMIT,
    );
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(err.contains("controller.phi_rad_s"), "{err}");
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    assert!(!out.exists(), "nothing written");
    let out_s = out.to_str().unwrap();
    for (name, extra) in [("plant-sim", &[][..]), ("controller", &[]), ("monitor", &["--out", out_s])] {
        let args = [&["--scenario", "no-such-scenario"][..], extra].concat();
        let (status, err) = run(name, &args, &dir, RUN_LIMIT);
        assert_eq!(status.code(), Some(2), "{name}: {err}");
        assert!(err.contains("paper-adaptive"), "{name} lists the known names: {err}");
    }
    assert!(!out.exists(), "nothing written");
}

#[test]
fn set_changes_a_scenario_key_as_the_file_would_in_sim_and_run() {
    let dir = temp_dir("set");
    let file = dir.join("lambda20.toml");
    std::fs::write(&file, "name = \"paper-adaptive\"\n[controller]\nlambda_per_s = 20.0\n").unwrap();
    let out = |name: &str| dir.join(name).to_str().unwrap().to_owned();
    let trace = |name: &str| std::fs::read(dir.join(name).join("trace.csv")).unwrap();
    servo_loop(&["sim", "--scenario", "paper-adaptive", "--out", &out("default")], &dir);
    let set = ["--set", "controller.lambda_per_s=20"];
    servo_loop(&[&["sim", "--scenario", "paper-adaptive"][..], &set, &["--out", &out("set")]].concat(), &dir);
    servo_loop(&["sim", "--scenario", file.to_str().unwrap(), "--out", &out("file")], &dir);
    assert!(trace("set") != trace("default"), "--set changed nothing");
    assert!(trace("set") == trace("file"), "--set differs from the same key in a file");
    let (a, b) = (report(&dir.join("set")), report(&dir.join("file")));
    assert_eq!((&a["tracking"], &a["estimates"]), (&b["tracking"], &b["estimates"]));

    // `run` writes the overridden scenario for its children: lockstep equals sim with it.
    let prefix = unique_prefix("set");
    let run_args = ["run", "--scenario", "paper-adaptive", "--set", "lambda=20", "--mode", "lockstep"];
    let tail = ["--duration", "0.5", "--prefix", &prefix, "--out", &out("run")];
    servo_loop(&[&run_args[..], &tail].concat(), &dir);
    let written = std::fs::read_to_string(dir.join("run").join("scenario.toml")).unwrap();
    assert!(written.contains("lambda_per_s = 20.0"), "{written}");
    let sim = ["sim", "--scenario", "paper-adaptive", "--set", "lambda=20", "--set", "duration=0.5"];
    servo_loop(&[&sim[..], &["--out", &out("sim-short")]].concat(), &dir);
    assert!(trace("run") == trace("sim-short"), "run --set differs from sim --set");
}

#[test]
fn an_unknown_set_key_is_refused_by_name_with_a_suggestion() {
    let dir = temp_dir("set-unknown");
    let out = dir.join("out");
    let out_s = out.to_str().unwrap();
    for cmd in ["sim", "run"] {
        let args =
            [cmd, "--scenario", "paper-adaptive", "--set", "controller.lamda_per_s=20", "--out", out_s];
        let (status, err) = run("servo-loop", &args, &dir, RUN_LIMIT);
        assert_eq!(status.code(), Some(2), "{cmd}: {err}");
        assert!(
            err.contains("'controller.lamda_per_s'") && err.contains("did you mean controller.lambda_per_s?"),
            "{cmd}: {err}"
        );
        assert_eq!(err.lines().count(), 1, "{cmd}: one line: {err}");
        let args = [cmd, "--scenario", "paper-adaptive", "--set", "lambda=0", "--out", out_s];
        let (status, err) = run("servo-loop", &args, &dir, RUN_LIMIT);
        assert_eq!(status.code(), Some(2), "{cmd}: {err}");
        assert!(err.contains("controller.lambda_per_s") && err.contains("> 0"), "{cmd}: {err}");
    }
    assert!(!out.exists(), "nothing written");
}
