//! `servo-loop conform` against real driver processes: it passes for `plant-sim`, the Rust
//! example driver and the Python driver, fails naming the broken rule for each fault of the
//! broken example driver, handles a command that does not start, and leaves no process behind.
//! Then the Python driver closes the full loop with the unchanged Rust controller and monitor,
//! in lockstep and in realtime.
//!
//! The Python tests need `SERVO_PYTHON`, a Python with `pip install -r python/requirements.txt`
//! (`.ci/run` makes that venv); without it they are skipped with a message, except under CI,
//! where they must run.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use servo_tests::{
    bin, bin_dir, python, python_driver, report, temp_dir, unique_prefix, wait_for, Proc, RUN_LIMIT,
};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::Mutex;

/// One test at a time: each one runs a realtime loop, and two side by side on two cores would
/// judge the machine, not the driver.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn example(name: &str) -> PathBuf {
    let path = bin_dir().join("examples").join(name);
    assert!(path.is_file(), "{} missing: `cargo test --workspace` builds it", path.display());
    path
}

struct Outcome {
    status: ExitStatus,
    stdout: String,
    stderr: String,
}

impl Outcome {
    /// The report line of `check`.
    fn line(&self, check: &str) -> &str {
        self.stdout
            .lines()
            .find(|l| l.len() > 5 && l[5..].starts_with(check))
            .unwrap_or_else(|| panic!("no line for {check}:\n{}", self.stdout))
    }

    fn verdict(&self, check: &str) -> &str {
        &self.line(check)[..4]
    }
}

/// Runs `servo-loop conform ARGS` to the end.
fn conform(args: &[&str]) -> Outcome {
    let mut cmd = Command::new(bin("servo-loop"));
    let out = servo_loop::orphan::end_with_parent(&mut cmd)
        .arg("conform")
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("servo-loop runs");
    Outcome {
        status: out.status,
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn conform_driver(driver: &str, prefix: &str, extra: &[&str]) -> Outcome {
    conform(&[&["--driver", driver, "--prefix", prefix][..], extra].concat())
}

/// A realtime check of a good driver, run again (up to three times, each on a fresh prefix) while
/// conform could not judge: every failed check "too few to judge", the periods lost to this
/// VM's stalls (one CI run lost 1 148 of 3 461). A failed rule is returned at once.
fn conform_judged(driver: &str, name: &str) -> (Outcome, String) {
    let mut prefix = String::new();
    let o = until_judged(|attempt| {
        prefix = unique_prefix(&format!("{name}-{attempt}"));
        conform_driver(driver, &prefix, &[])
    });
    (o, prefix)
}

/// Runs `check` (given the attempt number) up to three times while every check it failed is
/// "too few to judge".
fn until_judged(mut check: impl FnMut(u32) -> Outcome) -> Outcome {
    let mut attempt = 0;
    loop {
        let o = check(attempt);
        let fails: Vec<&str> = o.stdout.lines().filter(|l| l.starts_with("FAIL")).collect();
        let unjudged = !fails.is_empty() && fails.iter().all(|l| l.contains("too few to judge"));
        attempt += 1;
        if !unjudged || attempt == 3 {
            return o;
        }
    }
}

/// Whether any process on the machine still has `needle` in its command line.
fn process_with(needle: &str) -> Option<String> {
    let me = std::process::id().to_string();
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.bytes().all(|b| b.is_ascii_digit()) || name == me {
            continue;
        }
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
        // A zombie has an empty command line: it is gone, only not reaped by its parent yet.
        if cmdline.contains(needle) {
            return Some(format!("pid {name}: {cmdline}"));
        }
    }
    None
}

fn assert_all_pass(o: &Outcome, what: &str) {
    assert!(o.status.success(), "{what}: conform {}\n{}{}", o.status, o.stdout, o.stderr);
    for check in ["start", "layout", "handshake", "seq", "period", "follows commands", "watchdog", "resumes"]
    {
        assert_eq!(o.verdict(check), "PASS", "{what}:\n{}", o.stdout);
    }
    assert_eq!(o.verdict("invalid commands"), "PASS", "{what}:\n{}", o.stdout);
    assert_eq!(o.verdict("drive state"), "PASS", "{what}:\n{}", o.stdout);
    assert_eq!(o.verdict("shutdown"), "PASS", "{what}:\n{}", o.stdout);
    assert!(o.stdout.contains("conform: 11 checks passed"), "{what}:\n{}", o.stdout);
}

#[test]
fn conform_passes_for_plant_sim() {
    let _serial = serial();
    let (o, prefix) =
        conform_judged(&format!("{} --scenario paper-adaptive", bin("plant-sim").display()), "conform-plant");
    assert_all_pass(&o, "plant-sim");
    assert!(process_with(&prefix).is_none(), "a process was left behind");
}

#[test]
fn conform_passes_for_the_minimal_rust_example_driver() {
    let _serial = serial();
    let (o, _) = conform_judged(&example("minimal_driver").display().to_string(), "conform-minimal");
    assert_all_pass(&o, "minimal_driver");
}

#[test]
fn conform_passes_for_the_python_driver() {
    let Some(python) = python() else { return };
    let _serial = serial();
    let (o, prefix) = conform_judged(&python_driver(&python), "conform-python");
    assert_all_pass(&o, "python/servo_driver.py");
    assert!(process_with(&prefix).is_none(), "a process was left behind");
}

/// A drive that measures position only: an encoder, no velocity (`VELOCITY_NOT_MEASURED`,
/// `omega_rad_s` meaningless). conform judges what the contract asks of every driver, so
/// plant-sim and the Python driver pass it measuring position only, as with every sensor.
#[test]
fn conform_passes_for_position_only_drivers() {
    let _serial = serial();
    let dir = temp_dir("conform-position-only");
    let scenario = dir.join("position-only.toml");
    let toml = "name = \"position-only\"\n[sensor]\ncounts_per_rev = 16384\nvelocity = \"none\"\n[observer]\nkind = \"kalman\"\n";
    std::fs::write(&scenario, toml).unwrap();
    let with_scenario = |driver: String| format!("{driver} --scenario {}", scenario.display());
    let mut drivers = vec![("plant-sim", with_scenario(bin("plant-sim").display().to_string()))];
    if let Some(python) = python() {
        drivers.push(("python", with_scenario(python_driver(&python))));
    }
    for (what, driver) in drivers {
        let (o, prefix) = conform_judged(&driver, &format!("conform-position-only-{what}"));
        assert_all_pass(&o, &format!("{what}, position only"));
        let layout = o.line("layout");
        assert!(
            layout.contains("16384-count encoder; position only (VELOCITY_NOT_MEASURED)"),
            "{what}: {layout}"
        );
        assert!(process_with(&prefix).is_none(), "{what}: a process was left behind");
    }
}

/// Lockstep: the three drivers wait for every answer, apply it for the period after it, turn
/// invalid answers into 0 V, and give up with 0 V and exit code 1 when answers stop.
#[test]
fn conform_in_lockstep_passes_for_all_three_drivers() {
    let python = python();
    let _serial = serial();
    let mut drivers = vec![
        ("plant-sim", bin("plant-sim").display().to_string()),
        ("minimal_driver", example("minimal_driver").display().to_string()),
    ];
    if let Some(python) = &python {
        drivers.push(("python", python_driver(python)));
    }
    for (what, driver) in drivers {
        let prefix = unique_prefix(&format!("conform-lockstep-{what}"));
        let o = conform_driver(&driver, &prefix, &["--mode", "lockstep"]);
        assert!(o.status.success(), "{what}: conform {}\n{}{}", o.status, o.stdout, o.stderr);
        for check in CHECKED_IN_LOCKSTEP {
            assert_eq!(o.verdict(check), "PASS", "{what}: {check}\n{}", o.stdout);
        }
        assert!(o.line("watchdog").contains("exit code 1"), "{what}:\n{}", o.stdout);
        for skipped in ["resumes", "shutdown"] {
            assert_eq!(o.verdict(skipped), "SKIP", "{what}: {skipped}\n{}", o.stdout);
        }
        assert!(process_with(&prefix).is_none(), "{what}: a process was left behind");
    }
}

const CHECKED_IN_LOCKSTEP: [&str; 9] = [
    "start",
    "layout",
    "handshake",
    "seq",
    "period",
    "follows commands",
    "watchdog",
    "invalid commands",
    "drive state",
];

/// A driver that says it has no drive state machine passes `drive state` as "enabled"; one whose
/// drive faults (plant-sim's knob: in realtime in the warm-up of conform's profile, where
/// conform answers 0 V anyway; in lockstep inside a command segment) passes every check, the
/// fault and its code named, in both modes.
#[test]
fn conform_judges_what_a_driver_says_of_its_drive_state() {
    let _serial = serial();
    let (o, _) = conform_judged(
        &format!("{} --scenario paper-adaptive", bin("plant-sim").display()),
        "conform-drive-enabled",
    );
    assert!(o.line("drive state").contains("enabled in all"), "{}", o.stdout);
    let faulted =
        format!("{} --scenario paper-adaptive --drive-fault 100..200:0x7500", bin("plant-sim").display());
    let (o, _) = conform_judged(&faulted, "conform-drive-fault");
    assert_all_pass(&o, "plant-sim with a drive fault");
    // Realtime: an overrun may skip a state or two of the window.
    assert!(o.line("drive state").contains("states (error codes 0x7500)"), "{}", o.stdout);
    // Lockstep, in the +0.5 V segment: the periods of a drive in fault take no command, and
    // `follows commands` judges the others.
    let prefix = unique_prefix("conform-drive-fault-lockstep");
    let faulted =
        format!("{} --scenario paper-adaptive --drive-fault 600..700:0x7500", bin("plant-sim").display());
    let o = conform_driver(&faulted, &prefix, &["--mode", "lockstep"]);
    for check in CHECKED_IN_LOCKSTEP {
        assert_eq!(o.verdict(check), "PASS", "lockstep: {check}\n{}", o.stdout);
    }
    assert!(o.line("drive state").contains("fault in 100 states (error codes 0x7500)"), "{}", o.stdout);
}

/// A driver that does not wait (plant-sim in realtime, checked as lockstep) is caught: it
/// publishes while an answer is held back, and its states do not follow the answers.
#[test]
fn a_driver_that_does_not_wait_fails_the_lockstep_checks_by_name() {
    let _serial = serial();
    let prefix = unique_prefix("conform-nowait");
    let plant = bin("plant-sim").display().to_string();
    let driver = format!("{plant} --mode realtime --scenario paper-adaptive --prefix {prefix} --duration 2");
    let o = conform(&["--driver", &driver, "--prefix", &prefix, "--mode", "lockstep", "--raw"]);
    assert_eq!(o.status.code(), Some(1), "{}{}", o.stdout, o.stderr);
    for check in ["period", "follows commands", "watchdog"] {
        assert_eq!(o.verdict(check), "FAIL", "{check}:\n{}", o.stdout);
        assert!(o.stderr.contains(check), "the error line names {check}: {}", o.stderr);
    }
    assert!(o.line("period").contains("held back"), "{}", o.stdout);
    assert_eq!(o.verdict("layout"), "PASS", "{}", o.stdout);
    assert!(process_with(&prefix).is_none(), "a process was left behind");
}

#[test]
fn conform_fails_each_broken_rule_by_name_and_leaves_nothing_behind() {
    let _serial = serial();
    let broken = example("broken_driver").display().to_string();
    for (fault, check) in [
        ("no-watchdog", "watchdog"),
        ("nan-passthrough", "invalid commands"),
        ("wrong-layout", "layout"),
        ("exit-early", "start"),
        ("slow-clock", "period"),
        ("ignore-sigterm", "shutdown"),
        ("no-end-of-run", "shutdown"),
    ] {
        let prefix = unique_prefix(&format!("conform-{fault}"));
        let o = conform_driver(&format!("{broken} --fault {fault}"), &prefix, &["--shutdown-timeout", "1"]);
        assert_eq!(o.status.code(), Some(1), "{fault}: exit code\n{}{}", o.stdout, o.stderr);
        assert_eq!(o.verdict(check), "FAIL", "{fault} must fail {check}:\n{}", o.stdout);
        assert!(o.stderr.contains(check), "{fault}: the error line names {check}: {}", o.stderr);
        // The rules it keeps still pass, so the failure is pinned on the right one.
        if !matches!(fault, "wrong-layout" | "exit-early") {
            for kept in ["start", "layout", "handshake", "seq"] {
                assert_eq!(o.verdict(kept), "PASS", "{fault}: {kept}\n{}", o.stdout);
            }
        }
        assert!(
            process_with(&prefix).is_none(),
            "{fault}: a process was left behind: {:?}",
            process_with(&prefix)
        );
    }
}

#[test]
fn a_driver_that_does_not_start_or_exits_early_is_named_and_bad_arguments_exit_2() {
    let _serial = serial();
    let prefix = unique_prefix("conform-bad");
    let o = conform_driver("/no/such/driver --flag", &prefix, &[]);
    assert_eq!(o.status.code(), Some(1), "{}", o.stdout);
    assert!(o.line("start").contains("cannot start `/no/such/driver`"), "{}", o.stdout);
    assert_eq!(o.verdict("watchdog"), "SKIP", "{}", o.stdout);

    let o = conform_driver("sh -c 'echo driver broke >&2; exit 4'", &prefix, &["--raw"]);
    assert_eq!(o.status.code(), Some(1), "{}", o.stdout);
    let start = o.line("start");
    assert!(start.contains("exited with code 4") && start.contains("driver broke"), "{start}");

    for args in [
        &["--driver", "plant-sim 'unterminated"][..],
        &["--driver", "plant-sim --mode fast"],
        &["--driver", "plant-sim --mode lockstep", "--mode", "realtime"],
        &["--driver", "plant-sim --prefix a", "--prefix", "b"],
        &["--driver", "plant-sim", "--scenario", "no-such-scenario"],
        &["--driver", "plant-sim", "--tolerance-v", "0"],
        &[],
    ] {
        let o = conform(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}{}", o.stdout, o.stderr);
        assert!(!o.stderr.trim().is_empty(), "{args:?}: an error message");
    }
    assert!(process_with(&prefix).is_none());
}

#[test]
fn conform_attaches_to_a_running_driver() {
    let _serial = serial();
    let dir = temp_dir("conform-attach");
    let o = conform(&["--attach", "--prefix", &unique_prefix("nobody"), "--start-timeout", "0.2"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(o.line("start").contains("no driver is running"), "{}", o.stdout);
    let prefix = unique_prefix("conform-attach");
    let mut plant = Proc::spawn(
        "plant-sim",
        &["--scenario", "paper-adaptive", "--mode", "realtime", "--duration", "60", "--prefix", &prefix],
        &dir,
    );
    // conform waits for its services to appear, then plays the peers plant-sim waits for. The
    // driver runs on, so a check this VM's stalls left unjudged attaches to it again.
    let retry = until_judged(|_| conform(&["--attach", "--prefix", &prefix, "--start-timeout", "60"]));
    assert!(retry.status.success(), "{}{}", retry.stdout, retry.stderr);
    assert_eq!(retry.verdict("handshake"), "SKIP");
    assert_eq!(retry.verdict("shutdown"), "SKIP");
    assert_eq!(retry.verdict("watchdog"), "PASS");
    plant.signal(libc::SIGTERM);
    assert!(plant.wait(RUN_LIMIT).success());
}

/// The Python driver in place of plant-sim, with the unchanged controller and monitor, all
/// three started by `servo-loop run --driver`; the report must be whole.
fn python_loop(python: &str, mode: &str, scenario: &Path, dir: &Path) -> serde_json::Value {
    let prefix = unique_prefix(&format!("python-{mode}"));
    let out = dir.join("out");
    let driver = python_driver(python);
    let args = ["run", "--driver", &driver, "--scenario", scenario.to_str().unwrap(), "--mode", mode];
    let (status, err) = servo_tests::run(
        "servo-loop",
        &[&args[..], &["--prefix", &prefix, "--out", out.to_str().unwrap()]].concat(),
        dir,
        RUN_LIMIT,
    );
    assert!(status.success(), "{mode}: servo-loop run --driver {status}\n{err}");
    let r = report(&out);
    // Whole: tracking, estimates against the truth, latency, counters, and what the real-time
    // settings did in the driver and in the controller (their status reports).
    assert!(r["tracking"]["max_abs_e"].as_f64().is_some(), "{}", r["tracking"]);
    assert!(
        r["estimates"]["j_hat"].as_f64().is_some() && r["estimates"]["truth"].is_object(),
        "{}",
        r["estimates"]
    );
    assert!(r["latency_ns"]["io_latency"]["count"].as_u64().unwrap_or(0) > 0, "{}", r["latency_ns"]);
    assert!(r["counters"]["deadline_misses"].is_u64(), "{}", r["counters"]);
    let rt = r["rt"].as_array().expect("an rt section");
    for process in ["servo-driver-py", "controller"] {
        assert!(
            rt.iter().any(|i| i["process"] == process && i["setting"] == "mlockall"),
            "{process}: {rt:?}"
        );
    }
    assert!(r["processes"]["servo-driver-py"]["periods"].as_u64().unwrap_or(0) > 0, "{}", r["processes"]);
    r
}

#[test]
fn the_python_driver_closes_the_loop_in_lockstep_with_the_rust_controller_and_monitor() {
    let Some(python) = python() else { return };
    let _serial = serial();
    let dir = temp_dir("python-lockstep");
    let scenario = dir.join("scenario.toml");
    // paper-adaptive, 2 s.
    std::fs::write(&scenario, "name = \"paper-adaptive\"\n[run]\nduration_s = 2.0\n").unwrap();
    let r = python_loop(&python, "lockstep", &scenario, &dir);
    assert_eq!(r["mode"], "lockstep");
    assert_eq!(r["steps"], 20_000);
    assert_eq!(r["counters"]["lost_samples"], 0);
    assert_eq!(r["counters"]["rejected_samples"], 0);
    // The adaptive law settles as in the paper (0.586 s with plant-sim) and holds the error
    // small (bit for bit as `sim`: tests/tests/python_sensing.rs).
    let settle = r["tracking"]["settle_time_s"].as_f64().expect("settles");
    assert!((0.5..0.7).contains(&settle), "settle time {settle}");
    let late = r["tracking"]["max_abs_e_late"].as_f64().unwrap();
    assert!(late < 1e-3, "late max|e| {late}");
}

#[test]
fn the_python_driver_closes_the_loop_in_realtime_at_the_paper_period() {
    let Some(python) = python() else { return };
    let _serial = serial();
    let dir = temp_dir("python-realtime");
    let scenario = dir.join("scenario.toml");
    // paper-adaptive at its 100 µs period, 2 s.
    std::fs::write(&scenario, "name = \"paper-adaptive\"\n[run]\nduration_s = 2.0\n").unwrap();
    let r = python_loop(&python, "realtime", &scenario, &dir);
    assert_eq!(r["mode"], "realtime");
    let steps = r["steps"].as_u64().unwrap();
    let lost = r["counters"]["lost_samples"].as_u64().unwrap();
    // Every period is a recorded step or one lost to an overrun, counted, never hidden. (Once
    // 19 999 of 20 000: a late first wake-up was skipped as an overrun, so the first state was
    // seq 1 and nobody could see the gap before it. The first state is now seq 0, as in Rust.)
    assert_eq!(steps + lost, 20_000, "steps {steps} + lost {lost}");
    // How many periods a Python driver keeps at 100 µs is this machine's figure, not the
    // contract's (9 048 of 20 000 once, in a noisy minute): said, not asserted.
    if lost > 0 {
        servo_tests::say(&format!(
            "python realtime: {steps} of 20000 periods recorded, {lost} lost to overruns"
        ));
    }
    for metric in ["wake_latency", "period_jitter", "ctrl_latency", "io_latency"] {
        assert!(r["latency_ns"][metric]["count"].as_u64().unwrap_or(0) > 0, "{metric}");
    }
    assert!(r["tracking"]["settle_time_s"].as_f64().is_some(), "the loop settles: {}", r["tracking"]);
    let late = r["tracking"]["max_abs_e_late"].as_f64().unwrap();
    assert!(late < 0.01, "late max|e| {late}");
}

/// A driver on the kit, run in this test process, that reads its own memory map when asked for
/// state 0 (`read` comes right before the state is published): the data segment of every
/// publisher it subscribes to — the controller's commands, the monitor's progress; iceoryx2
/// names a segment by its publisher's id — must be mapped already. A driver that maps them on
/// its first `receive()` after state 0 stalls there (10–15 ms under `mlockall`: a jump of 100+
/// periods in realtime).
struct MapCheckingDriver {
    services: common::service::Services,
    at_state_0: Option<Result<usize, String>>,
}

impl MapCheckingDriver {
    fn check(&self) -> Result<usize, String> {
        use iceoryx2::prelude::PortFactory;
        let mut ids = Vec::new();
        self.services.command().dynamic_config().list_publishers(|p| {
            ids.push(p.publisher_id.value().to_string());
            iceoryx2::prelude::CallbackProgression::Continue
        });
        self.services.progress().dynamic_config().list_publishers(|p| {
            ids.push(p.publisher_id.value().to_string());
            iceoryx2::prelude::CallbackProgression::Continue
        });
        let maps = std::fs::read_to_string("/proc/self/maps").map_err(|e| e.to_string())?;
        match ids.iter().find(|id| !maps.lines().any(|l| l.contains(id.as_str()))) {
            Some(id) => Err(format!("the data segment of publisher {id} is not mapped at state 0")),
            None => Ok(ids.len()),
        }
    }
}

impl common::driver::Driver for MapCheckingDriver {
    fn read(&mut self, seq: u64, _t_sim_s: f64) -> common::driver::Measurement {
        if seq == 0 {
            self.at_state_0 = Some(self.check());
        }
        common::driver::Measurement {
            theta_rad: 0.0,
            omega_rad_s: Some(0.0),
            encoder: None,
            true_state: None,
            u_applied_v: 0.0,
            torque_v: 0.0,
            cmd_seq_applied: common::sample::NONE,
            drive: common::sample::DriveState::Enabled,
        }
    }

    fn apply(&mut self, _u_v: f64, _cmd_seq: u64, _since_read_s: f64) {}
}

#[test]
fn the_driver_kit_connects_every_port_before_state_0() {
    use common::driver::{run_driver, DriverOptions};
    use common::rt::RtSettings;
    use common::service::{ServiceNames, ServoNode};
    let _serial = serial();
    let dir = temp_dir("startup");
    let prefix = unique_prefix("startup");
    let names = ServiceNames::new(&prefix, "x").unwrap();
    let node = ServoNode::create("map-check").unwrap();
    let services = node.open_services(&names).unwrap();
    // The peers start only once the driver's subscribers exist, so that their publishers come
    // after: a subscriber created when a publisher exists already maps its segment at once,
    // and the check would pass without the driver doing anything.
    let peers = {
        let (prefix, dir) = (prefix.clone(), dir.to_path_buf());
        std::thread::spawn(move || {
            let node = ServoNode::create("map-check-peers").unwrap();
            let services = node.open_services(&ServiceNames::new(&prefix, "x").unwrap()).unwrap();
            assert!(wait_for(RUN_LIMIT, || services.peer_counts().command_subscribers >= 1), "no driver");
            let args =
                ["--scenario", "paper-pd", "--mode", "lockstep", "--duration", "0.002", "--prefix", &prefix];
            let out = dir.join("out");
            let mut monitor =
                Proc::spawn("monitor", &[&args[..], &["--out", out.to_str().unwrap()]].concat(), &dir);
            let mut controller = Proc::spawn("controller", &args, &dir);
            // Waited for here: the kernel's parent-death signal follows the spawning thread.
            (controller.wait(RUN_LIMIT).success(), monitor.wait(RUN_LIMIT).success())
        })
    };
    let opts = DriverOptions {
        node_name: "startup-test".into(),
        mode: common::cli::Mode::Lockstep,
        names,
        steps: 20,
        dt_s: 1e-4,
        watchdog_periods: 3,
        wait_for_monitor: true,
        start_timeout: RUN_LIMIT,
        lockstep_timeout: RUN_LIMIT,
        rt: RtSettings { core: None, fifo_priority: None, lock_memory: false },
        u_limit_v: 10.0,
        inject: None,
        break_trace: None,
    };
    let mut driver = MapCheckingDriver { services, at_state_0: None };
    let summary = run_driver(&mut driver, &opts).expect("the loop runs");
    assert_eq!(summary.commands_applied, 20);
    assert_eq!(
        driver.at_state_0,
        Some(Ok(2)),
        "the controller's and the monitor's segments, mapped before state 0"
    );
    assert_eq!(peers.join().unwrap(), (true, true), "controller and monitor ended well");
}
