//! `servo-loop conform` against real driver processes: it passes for `plant-sim`, the Rust
//! example driver and the Python driver, fails naming the broken rule for each fault of the
//! broken example driver, handles a command that does not start, and leaves no process behind.
//! Then the Python driver closes the full loop with the unchanged Rust controller and monitor,
//! in lockstep and in realtime.
//!
//! The Python tests need `SERVO_PYTHON`, a Python with `pip install -r python/requirements.txt`
//! (`.ci/run` makes that venv); without it they are skipped with a message, except under CI,
//! where they must run.

use servo_tests::{bin, bin_dir, report, temp_dir, unique_prefix, Proc, RUN_LIMIT};
use std::io::Write;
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

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// The Python of the venv with iceoryx2, or `None` (test skipped, said on stderr).
fn python() -> Option<String> {
    match std::env::var("SERVO_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ if std::env::var_os("CI").is_some() => {
            panic!("CI is set but SERVO_PYTHON is not: .ci/run must install the Python driver's venv")
        }
        _ => {
            // Straight to stderr, past the test harness's capture, so the skip is seen.
            let _ = writeln!(
                std::io::stderr(),
                "skipped: SERVO_PYTHON is not set (a python with `pip install -r python/requirements.txt`)"
            );
            None
        }
    }
}

/// The Python driver's command line, as one string for `--driver`.
fn python_driver(python: &str) -> String {
    format!("{python} {}", repo("python/servo_driver.py").display())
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
    let out = Command::new(bin("servo-loop"))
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
    let mut attempt = 0;
    loop {
        let prefix = unique_prefix(&format!("{name}-{attempt}"));
        let o = conform_driver(driver, &prefix, &[]);
        let fails: Vec<&str> = o.stdout.lines().filter(|l| l.starts_with("FAIL")).collect();
        let unjudged = !fails.is_empty() && fails.iter().all(|l| l.contains("too few to judge"));
        attempt += 1;
        if !unjudged || attempt == 3 {
            return (o, prefix);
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
    assert_eq!(o.verdict("shutdown"), "PASS", "{what}:\n{}", o.stdout);
    assert!(o.stdout.contains("conform: 10 checks passed"), "{what}:\n{}", o.stdout);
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

const CHECKED_IN_LOCKSTEP: [&str; 8] =
    ["start", "layout", "handshake", "seq", "period", "follows commands", "watchdog", "invalid commands"];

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
    // conform waits for its services to appear, then plays the peers plant-sim waits for.
    let retry = conform(&["--attach", "--prefix", &prefix, "--start-timeout", "60"]);
    assert!(retry.status.success(), "{}{}", retry.stdout, retry.stderr);
    assert_eq!(retry.verdict("handshake"), "SKIP");
    assert_eq!(retry.verdict("shutdown"), "SKIP");
    assert_eq!(retry.verdict("watchdog"), "PASS");
    plant.signal(libc::SIGTERM);
    assert!(plant.wait(RUN_LIMIT).success());
}

/// Spawns a program that is not a workspace binary, logs in `dir`, killed on drop.
fn spawn(name: &str, program: &str, args: &[&str], dir: &Path) -> Proc {
    let log = |ext: &str| std::fs::File::create(dir.join(format!("{name}.{ext}"))).expect("log file");
    let child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(log("out"))
        .stderr(log("err"))
        .spawn()
        .unwrap_or_else(|e| panic!("cannot start {program}: {e}"));
    Proc { child, name: name.to_owned() }
}

/// The Python driver in place of plant-sim, with the unchanged controller and monitor.
fn python_loop(python: &str, mode: &str, scenario: &Path, dir: &Path) -> serde_json::Value {
    let prefix = unique_prefix(&format!("python-{mode}"));
    let out = dir.join("out");
    let (scenario, out_s) = (scenario.to_str().unwrap(), out.to_str().unwrap());
    let common = ["--scenario", scenario, "--mode", mode, "--prefix", &prefix];
    let mut monitor = Proc::spawn("monitor", &[&common[..], &["--out", out_s]].concat(), dir);
    let mut controller = Proc::spawn("controller", &common, dir);
    let script = repo("python/servo_driver.py");
    let mut driver = spawn("servo_driver", python, &[&[script.to_str().unwrap()][..], &common].concat(), dir);
    for p in [&mut driver, &mut controller, &mut monitor] {
        let status = p.wait(RUN_LIMIT);
        let err = std::fs::read_to_string(dir.join(format!("{}.err", p.name))).unwrap_or_default();
        assert!(status.success(), "{mode}: {} {status}\n{err}", p.name);
    }
    report(&out)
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
    // Euler instead of RK4, so not bit-identical to `sim`; the same loop all the same: the
    // adaptive law settles as in the paper (0.586 s with plant-sim) and holds the error small.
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
    assert!(steps > 10_000, "most periods recorded: {steps}");
    for metric in ["wake_latency", "period_jitter", "ctrl_latency", "io_latency"] {
        assert!(r["latency_ns"][metric]["count"].as_u64().unwrap_or(0) > 0, "{metric}");
    }
    assert!(r["tracking"]["settle_time_s"].as_f64().is_some(), "the loop settles: {}", r["tracking"]);
    let late = r["tracking"]["max_abs_e_late"].as_f64().unwrap();
    assert!(late < 0.01, "late max|e| {late}");
}
