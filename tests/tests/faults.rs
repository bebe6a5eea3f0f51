//! Faults across real processes (issue: watchdogs, dead and hung peers, bad samples,
//! restarts). Each test starts the three processes by hand with its own service prefix, makes
//! the fault happen at a moment chosen from the clock (not a fixed one), and checks what the
//! record shows. Conditions are awaited with deadlines; no wall-clock figure is asserted.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report
#![allow(unsafe_code, reason = "kill: the faults injected, and survivors stopped")]

use servo_tests::{report, spin_until, temp_dir, unique_prefix, wait_for, Proc, TempDir, RUN_LIMIT};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// One loop started by hand: monitor (trace of every step), controller, plant-sim.
struct Loop {
    out: PathBuf,
    prefix: String,
    monitor: Proc,
    controller: Proc,
    plant: Proc,
    /// Last: fields drop in order, so the processes are gone before their folder is.
    dir: TempDir,
}

fn logs(dir: &Path, tag: &str) -> PathBuf {
    let d = dir.join(tag);
    std::fs::create_dir_all(&d).expect("log dir");
    d
}

fn common_args<'a>(mode: &'a str, duration: &'a str, prefix: &'a str) -> Vec<&'a str> {
    scenario_args("paper-adaptive", mode, duration, prefix)
}

fn scenario_args<'a>(scenario: &'a str, mode: &'a str, duration: &'a str, prefix: &'a str) -> Vec<&'a str> {
    vec!["--scenario", scenario, "--mode", mode, "--duration", duration, "--prefix", prefix]
}

impl Loop {
    fn start(test: &str, mode: &str, duration: &str, plant_extra: &[&str]) -> Self {
        Self::start_scenario(test, "paper-adaptive", mode, duration, plant_extra)
    }

    fn start_scenario(test: &str, scenario: &str, mode: &str, duration: &str, plant_extra: &[&str]) -> Self {
        let dir = temp_dir(test);
        let out = dir.join("out");
        let prefix = unique_prefix(test);
        let args = scenario_args(scenario, mode, duration, &prefix);
        let out_s = out.to_str().expect("utf-8 path");
        let monitor = Proc::spawn(
            "monitor",
            &[&args[..], &["--out", out_s, "--trace-every", "1"]].concat(),
            &logs(&dir, "m"),
        );
        let controller = Proc::spawn("controller", &args, &logs(&dir, "c"));
        let plant = Proc::spawn("plant-sim", &[&args[..], plant_extra].concat(), &logs(&dir, "p"));
        Self { dir, out, prefix, monitor, controller, plant }
    }

    /// Rows the monitor has flushed to trace.csv so far (it flushes every second).
    fn rows(&self) -> usize {
        std::fs::read_to_string(self.out.join("trace.csv"))
            .map(|t| t.lines().count().saturating_sub(1))
            .unwrap_or(0)
    }

    /// Waits until the monitor has flushed more than `n` rows.
    fn wait_rows(&self, n: usize) {
        assert!(wait_for(RUN_LIMIT, || self.rows() > n), "the loop never recorded {n} rows");
    }

    fn stderr(&self, tag: &str, name: &str) -> String {
        std::fs::read_to_string(self.dir.join(tag).join(format!("{name}.err"))).unwrap_or_default()
    }
}

/// A moment "at random": some hundreds of rows into the run, from the clock's nanoseconds.
fn random_rows() -> usize {
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    2_000 + (nanos as usize % 5_000)
}

/// The `u` column of trace.csv, with `t`.
fn applied_u(out: &Path) -> Vec<(f64, f64)> {
    let text = std::fs::read_to_string(out.join("trace.csv")).expect("trace.csv");
    text.lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some((f.first()?.parse().ok()?, f.get(6)?.parse().ok()?))
        })
        .collect()
}

/// How many rows after the longest spell of zero volts (a stopped controller) are driven.
fn driven_after_longest_zero_spell(u: &[(f64, f64)]) -> (usize, usize) {
    let (mut longest, mut end, mut run) = (0, 0, 0);
    for (i, &(_, u)) in u.iter().enumerate() {
        run = if u == 0.0 { run + 1 } else { 0 };
        if run > longest {
            (longest, end) = (run, i + 1);
        }
    }
    (longest, driven(&u[end..]))
}

/// How many rows after the longest gap in time (a stopped plant) are driven.
fn driven_after_longest_gap(u: &[(f64, f64)]) -> (f64, usize) {
    let (mut gap, mut end) = (0.0, 0);
    for (i, w) in u.windows(2).enumerate() {
        if w[1].0 - w[0].0 > gap {
            (gap, end) = (w[1].0 - w[0].0, i + 1);
        }
    }
    (gap, driven(&u[end..]))
}

/// Rows with a voltage applied.
fn driven(u: &[(f64, f64)]) -> usize {
    u.iter().filter(|&&(_, u)| u != 0.0).count()
}

#[test]
fn killing_the_controller_puts_the_plant_at_zero_volts_within_four_periods() {
    let mut lp = Loop::start("kill-controller", "realtime", "3", &[]);
    lp.wait_rows(random_rows());
    lp.controller.signal(libc::SIGKILL);
    assert!(lp.plant.wait(RUN_LIMIT).success(), "plant: {}", lp.stderr("p", "plant-sim"));
    assert!(lp.monitor.wait(RUN_LIMIT).success(), "monitor: {}", lp.stderr("m", "monitor"));
    let r = report(&lp.out);
    let c = &r["counters"];
    assert!(c["stale_command_states"].as_u64().unwrap() > 100, "the plant flagged the stale command: {c}");
    let worst = c["worst_time_to_safe_periods"].as_u64().unwrap();
    assert!((1..=4).contains(&worst), "zero volts {worst} periods after the last command: {c}");
    assert_eq!(c["stale_states_with_output"], 0, "every stale state shows 0 V: {c}");
    // And the trace agrees: the run's tail is at zero volts.
    let u = applied_u(&lp.out);
    assert!(u.iter().rev().take(1_000).all(|&(_, u)| u == 0.0), "the last 1000 rows are at 0 V");
}

#[test]
fn killing_the_plant_makes_the_controller_publish_only_safe_commands_and_a_new_plant_resumes() {
    let mut lp = Loop::start("kill-plant", "realtime", "30", &[]);
    lp.wait_rows(random_rows());
    lp.plant.signal(libc::SIGKILL);
    let _ = lp.plant.wait(RUN_LIMIT);
    // A new plant on the same services, no clean-up by hand: it finds the controller and the
    // monitor, runs 1 s and ends the run.
    let args = common_args("realtime", "1", &lp.prefix);
    let mut plant2 = Proc::spawn("plant-sim", &args, &logs(&lp.dir, "p2"));
    assert!(plant2.wait(RUN_LIMIT).success(), "restarted plant: {}", lp.stderr("p2", "plant-sim"));
    assert!(lp.controller.wait(RUN_LIMIT).success(), "controller: {}", lp.stderr("c", "controller"));
    assert!(lp.monitor.wait(RUN_LIMIT).success(), "monitor: {}", lp.stderr("m", "monitor"));
    let ctl = lp.stderr("c", "controller");
    assert!(ctl.contains("the driver restarted"), "the controller saw the restart: {ctl}");
    let r = report(&lp.out);
    let c = &r["counters"];
    assert!(c["stale_state_commands"].as_u64().unwrap() >= 1, "the controller went safe: {c}");
    assert_eq!(c["driver_restarts"], 1, "{c}");
    // Three processes started by hand, no launcher: each one's own report still reaches
    // report.json through the status service.
    assert_eq!(r["processes"]["controller"]["driver_restarts"], 1, "{}", r["processes"]);
    assert!(r["processes"]["plant-sim"]["periods"].as_u64().unwrap_or(0) > 0, "{}", r["processes"]);
    let rt = r["rt"].as_array().expect("an rt section");
    for process in ["plant-sim", "controller"] {
        assert!(rt.iter().any(|i| i["process"] == process), "{process}: {rt:?}");
    }
    // The restarted plant's second is recorded and driven to its end.
    let u = applied_u(&lp.out);
    assert!(
        u.iter().rev().take(2_000).filter(|&&(_, u)| u != 0.0).count() > 1_000,
        "driven after the restart"
    );
    assert_eq!(c["stale_states_with_output"], 0, "{c}");
}

#[test]
fn a_stopped_controller_is_a_dead_one_until_it_continues() {
    let mut lp = Loop::start("stop-controller", "realtime", "4", &[]);
    let at = random_rows();
    lp.wait_rows(at);
    lp.controller.signal(libc::SIGSTOP);
    // Stopped for at least one more flush of the monitor (a second of the loop).
    lp.wait_rows(at + 10_000);
    lp.controller.signal(libc::SIGCONT);
    assert!(lp.plant.wait(RUN_LIMIT).success());
    assert!(lp.controller.wait(RUN_LIMIT).success(), "controller: {}", lp.stderr("c", "controller"));
    assert!(lp.monitor.wait(RUN_LIMIT).success());
    let c = report(&lp.out)["counters"].clone();
    assert!((1..=4).contains(&c["worst_time_to_safe_periods"].as_u64().unwrap()), "{c}");
    assert_eq!(c["stale_states_with_output"], 0, "{c}");
    // Recovered: after the stop (the longest spell at zero volts, a second or more) the loop is
    // driven again. Not "the last n rows": on two shared cores the other tests' loops can starve
    // this controller for stretches right to the end, and the watchdog zeroes those too.
    let (spell, driven) = driven_after_longest_zero_spell(&applied_u(&lp.out));
    assert!(spell >= 5_000, "the stop shows as a spell at zero volts: {spell} rows");
    assert!(driven > 1_000, "the loop resumed after SIGCONT: {driven} rows driven after the stop");
}

/// With PD: a 300 ms hang on a loaded machine can leave the plant radians off its reference,
/// and the paper's forward-Euler d̂ law is numerically unstable while |s_Δ| > 2/(dt·Γ·k) =
/// 40 rad/s (docs/paper-notes.md #1), so how the adaptive law comes back is the law's
/// matter, tested deterministically by `a_diverging_law_is_reset_…` below. Here the loop's
/// recovery is under test.
#[test]
fn a_stopped_plant_makes_the_controller_safe_and_the_loop_recovers() {
    let mut lp = Loop::start_scenario("stop-plant", "paper-pd", "realtime", "4", &[]);
    let at = random_rows();
    lp.wait_rows(at);
    lp.plant.signal(libc::SIGSTOP);
    // The fault itself is a hang of a given length, not a synchronisation: 300 ms stopped.
    std::thread::sleep(Duration::from_millis(300));
    lp.plant.signal(libc::SIGCONT);
    assert!(lp.plant.wait(RUN_LIMIT).success());
    assert!(lp.controller.wait(RUN_LIMIT).success());
    assert!(lp.monitor.wait(RUN_LIMIT).success());
    let r = report(&lp.out);
    let c = &r["counters"];
    assert!(c["stale_state_commands"].as_u64().unwrap() >= 1, "the controller flagged the hung plant: {c}");
    assert!(c["lost_samples"].as_u64().unwrap() > 1_000, "the hang shows as lost periods: {c}");
    let (gap_s, driven) = driven_after_longest_gap(&applied_u(&lp.out));
    assert!(gap_s >= 0.25, "the hang shows as a gap in time: {gap_s} s");
    assert!(driven > 1_000, "driven again after the hang: {driven} rows");
}

#[test]
fn killing_the_monitor_leaves_a_readable_trace_and_a_new_monitor_records_again() {
    let mut lp = Loop::start("kill-monitor", "realtime", "6", &[]);
    lp.wait_rows(random_rows());
    lp.monitor.signal(libc::SIGKILL);
    let _ = lp.monitor.wait(RUN_LIMIT);
    // What it flushed is a well-formed trace: header, complete rows of 12 numbers.
    let text = std::fs::read_to_string(lp.out.join("trace.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,theta,theta_d,e,s,w,u,torque,j_hat,b_hat,d_plus_hat,d_minus_hat"));
    let rows: Vec<&str> = lines.collect();
    assert!(rows.len() > 1_000);
    for row in &rows[..rows.len() - 1] {
        assert_eq!(row.split(',').filter(|f| f.parse::<f64>().is_ok()).count(), 12, "{row}");
    }
    let out2 = lp.dir.join("out2");
    let args = common_args("realtime", "6", &lp.prefix);
    let mut monitor2 = Proc::spawn(
        "monitor",
        &[&args[..], &["--out", out2.to_str().unwrap()]].concat(),
        &logs(&lp.dir, "m2"),
    );
    assert!(lp.plant.wait(RUN_LIMIT).success(), "the loop ran on: {}", lp.stderr("p", "plant-sim"));
    assert!(lp.controller.wait(RUN_LIMIT).success());
    assert!(monitor2.wait(RUN_LIMIT).success(), "new monitor: {}", lp.stderr("m2", "monitor"));
    let r = report(&out2);
    assert!(r["steps"].as_u64().unwrap() > 0, "the new monitor recorded: {r}");
    // (Stale-command spells may show even here: the tests share two cores with other loops,
    // and a controller starved for 3 periods is exactly what the watchdog is for.)
    assert_eq!(r["counters"]["stale_states_with_output"], 0, "{r}");
}

fn injected(kind: &str, duration: &str, every: u64) {
    let every_s = every.to_string();
    let mut lp = Loop::start(
        &format!("inject-{kind}"),
        "lockstep",
        duration,
        &["--inject", kind, "--inject-every", &every_s],
    );
    assert!(lp.plant.wait(RUN_LIMIT).success(), "{}", lp.stderr("p", "plant-sim"));
    assert!(lp.controller.wait(RUN_LIMIT).success());
    assert!(lp.monitor.wait(RUN_LIMIT).success());
    let steps: u64 = (duration.parse::<f64>().unwrap() * 1e4).round() as u64;
    let expected = steps / every;
    let plant = lp.stderr("p", "plant-sim");
    assert!(plant.contains(&format!("{expected} states injected")), "{kind}: {plant}");
    let r = report(&lp.out);
    let c = &r["counters"];
    assert_eq!(
        c["rejected_samples"].as_u64().unwrap(),
        expected,
        "{kind}: the monitor rejected each one: {c}"
    );
    assert_eq!(
        c["invalid_state_commands"].as_u64().unwrap(),
        expected,
        "{kind}: the controller answered each safe: {c}"
    );
    for (t, u) in applied_u(&lp.out) {
        assert!(u.is_finite() && u.abs() <= 10.0, "{kind}: u = {u} at t = {t}");
    }
    assert!(r["tracking"]["max_abs_e"].as_f64().unwrap().is_finite());
}

#[test]
fn ten_thousand_nan_states_are_each_rejected_and_counted() {
    injected("nan", "10", 10);
}

#[test]
fn infinite_and_out_of_range_states_are_each_rejected_and_counted() {
    injected("inf", "1", 7);
    injected("out-of-range", "1", 13);
}

/// A plant held 6 rad off its reference (|s_Δ| ≈ 60 rad/s, beyond the forward-Euler limit of
/// the paper's d̂ law, 40): the law diverges, and the controller answers that state with zero
/// volts flagged `LAW_RESET`, starts the estimates over and keeps them frozen while the plant
/// stays that far off (finite commands, no second divergence); once the plant is back on the
/// reference, adaptation resumes. This test is the (lockstep) driver.
#[test]
fn a_diverging_law_is_reset_and_never_sends_a_non_finite_command() {
    use common::config::Scenario;
    use common::sample::{CommandSample, Flags, StateSample, LAYOUT_VERSION};
    use common::service::{PeerCounts, ServiceNames, ServoNode};
    use std::time::Instant;
    let dir = temp_dir("law-reset");
    let prefix = unique_prefix("law-reset");
    let scenario = Scenario::builtin("paper-adaptive").unwrap();
    let names = ServiceNames::new(&prefix, "x").unwrap();
    let node = ServoNode::create("law-reset-test").unwrap();
    let services = node.open_services(&names).unwrap();
    let commands = services.command_subscriber(64).unwrap();
    let mut controller = Proc::spawn(
        "controller",
        &scenario_args("paper-adaptive", "lockstep", "10", &prefix),
        &logs(&dir, "c"),
    );
    let need = PeerCounts { state_subscribers: 1, command_publishers: 1, ..PeerCounts::NONE };
    let states = services.connect_state_publisher(need, Instant::now() + RUN_LIMIT).unwrap();
    let publish = |state: StateSample| states.loan_uninit().unwrap().write_payload(state).send().unwrap();
    // One lockstep period: the state `off_rad` below the reference, and its answer.
    let step = |k: u64, off_rad: f64| -> CommandSample {
        let t = k as f64 * scenario.dt_s();
        let r = scenario.reference().at(t);
        publish(StateSample {
            seq: k,
            t_sim_s: t,
            theta_rad: r.theta_rad - off_rad,
            omega_rad_s: r.omega_rad_s,
            layout_version: LAYOUT_VERSION,
            ..StateSample::zeroed()
        });
        // Busy-polls for the answer, as a lockstep driver does.
        let mut answer = None;
        assert!(
            spin_until(RUN_LIMIT, || {
                answer = commands.receive().unwrap().filter(|c| c.seq == k).map(|c| *c);
                answer.is_some()
            }),
            "no answer to state {k}: {}",
            std::fs::read_to_string(dir.join("c/controller.err")).unwrap_or_default()
        );
        let c = answer.unwrap();
        assert!(c.u_v.is_finite() && c.d_plus_hat_v.is_finite(), "state {k}: a non-finite command was sent");
        c
    };
    let frozen = |c: &CommandSample| c.flags.contains(Flags::ADAPTATION_FROZEN);
    // 6 rad off until the law diverges.
    let reset_at = (0..20_000u64)
        .find(|&k| {
            let c = step(k, 6.0);
            let reset = c.flags.contains(Flags::LAW_RESET);
            assert!(!reset || (c.u_v == 0.0 && c.flags.contains(Flags::SAFE_OUTPUT)), "state {k}: {c:?}");
            reset
        })
        .expect("the law diverges 6 rad off");
    // Still 6 rad off: finite, frozen, no second reset.
    for k in reset_at + 1..reset_at + 2_001 {
        let c = step(k, 6.0);
        assert!(frozen(&c) && !c.flags.contains(Flags::LAW_RESET), "state {k}: {c:?}");
    }
    // Back on the reference: learning resumes.
    let resumed = (reset_at + 2_001..reset_at + 2_101).map(|k| step(k, 0.0)).filter(|c| !frozen(c)).count();
    assert!(resumed >= 99, "adaptation resumed on {resumed} of 100 states on the reference");
    // The end of the run: the controller finishes and says what happened.
    publish(StateSample {
        seq: reset_at + 10_000,
        flags: Flags::END_OF_RUN | Flags::SAFE_OUTPUT,
        layout_version: LAYOUT_VERSION,
        ..StateSample::zeroed()
    });
    assert!(controller.wait(RUN_LIMIT).success());
    let err = std::fs::read_to_string(dir.join("c/controller.err")).unwrap();
    assert!(err.contains(&format!("the law diverged at step {reset_at}")), "{err}");
    assert!(err.contains("law resets: 1"), "{err}");
}

/// The pids of the processes whose parent is `parent` (from /proc), with their names.
fn children_of(parent: u32) -> Vec<(u32, String)> {
    let mut kids = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        // "pid (comm) state ppid …": comm may hold spaces, so split after the last ')'.
        let Some((head, tail)) = stat.rsplit_once(')') else { continue };
        let name = head.split_once('(').map_or("", |(_, n)| n).to_owned();
        let ppid = tail.split_whitespace().nth(1).and_then(|p| p.parse::<u32>().ok());
        if ppid == Some(parent) {
            kids.push((pid, name));
        }
    }
    kids
}

/// Whether `pid` is gone (or a zombie waiting for init to reap it).
fn gone(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat.rsplit_once(')').is_some_and(|(_, t)| t.trim_start().starts_with('Z')),
        Err(_) => true,
    }
}

/// A second controller and a second driver on a running lockstep axis are refused (exit 2,
/// one line naming the role and the holder); a second monitor is welcome. The loop never
/// notices: its trace is still byte-identical to `servo-loop sim`.
#[test]
fn a_second_controller_or_driver_is_refused_and_the_loop_runs_on_undisturbed() {
    let dir = temp_dir("roles");
    // paper-adaptive, long enough in lockstep (~10 s quiet) that the intruders come while it runs.
    let file = dir.join("scenario.toml");
    std::fs::write(&file, "name = \"paper-adaptive\"\n[run]\nduration_s = 200.0\n").unwrap();
    let scenario = file.to_str().unwrap();
    let prefix = unique_prefix("roles");
    let out = dir.join("out");
    let args = ["--scenario", scenario, "--mode", "lockstep", "--prefix", &prefix];
    // No record: 200 s of it is ~500 MB per monitor, and the trace is what is compared.
    let trace = ["--trace-every", "100", "--record", "none"];
    let mut monitor = Proc::spawn(
        "monitor",
        &[&args[..], &["--out", out.to_str().unwrap()], &trace[..]].concat(),
        &logs(&dir, "m"),
    );
    let mut controller = Proc::spawn("controller", &args, &logs(&dir, "c"));
    let mut plant = Proc::spawn("plant-sim", &args, &logs(&dir, "p"));
    let rows = || std::fs::read_to_string(out.join("trace.csv")).map_or(0, |t| t.lines().count());
    assert!(wait_for(RUN_LIMIT, || rows() > 1), "the loop never recorded a row");
    let out2 = dir.join("out2");
    let mut monitor2 = Proc::spawn(
        "monitor",
        &[&args[..], &["--out", out2.to_str().unwrap(), "--record", "none"]].concat(),
        &logs(&dir, "m2"),
    );
    for (name, role, holder) in
        [("controller", "controller role", "controller"), ("plant-sim", "driver role", "plant-sim")]
    {
        let logs2 = logs(&dir, &format!("{name}-2"));
        let (status, err) = servo_tests::run(name, &args, &logs2, RUN_LIMIT);
        assert_eq!(status.code(), Some(2), "a second {name} is refused with exit code 2: {err}");
        assert!(
            err.contains(role) && err.contains(&format!("node '{holder}'")) && err.contains("pid"),
            "one line naming the role and the holder: {err}"
        );
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            plant.child.try_wait().unwrap().is_none(),
            "the loop ended before the second {name} was refused"
        );
    }
    assert!(
        plant.wait(RUN_LIMIT).success(),
        "{}",
        std::fs::read_to_string(dir.join("p/plant-sim.err")).unwrap()
    );
    assert!(controller.wait(RUN_LIMIT).success());
    assert!(monitor.wait(RUN_LIMIT).success());
    assert!(monitor2.wait(RUN_LIMIT).success(), "the second monitor is welcome");
    assert!(report(&out2)["steps"].as_u64().unwrap() > 0, "the second monitor recorded");
    let sim = dir.join("sim");
    let (status, err) = servo_tests::run(
        "servo-loop",
        &["sim", "--scenario", scenario, "--out", sim.to_str().unwrap(), "--trace-every", "100"],
        &logs(&dir, "sim"),
        RUN_LIMIT,
    );
    assert!(status.success(), "{err}");
    let (ours, offline) =
        (std::fs::read(out.join("trace.csv")).unwrap(), std::fs::read(sim.join("trace.csv")).unwrap());
    assert!(ours == offline, "the loop's trace differs from sim's: the intruders disturbed it");
}

/// SIGKILL of `servo-loop run` leaves no loop process behind: each gets SIGTERM from the
/// kernel, the plant ends at 0 V and the monitor writes its report.
#[test]
fn killing_the_launcher_stops_the_loop_safely_and_the_report_is_written() {
    let dir = temp_dir("kill-launcher");
    let out = dir.join("out");
    let prefix = unique_prefix("kill-launcher");
    // Longer than the deadline below: a loop that outlives its launcher is caught.
    let args = [
        "run",
        "--scenario",
        "paper-adaptive",
        "--mode",
        "realtime",
        "--duration",
        "300",
        "--trace-every",
        "1",
    ];
    let mut launcher = Proc::spawn(
        "servo-loop",
        &[&args[..], &["--prefix", &prefix, "--out", out.to_str().unwrap()]].concat(),
        &dir,
    );
    let rows = || std::fs::read_to_string(out.join("trace.csv")).map_or(0, |t| t.lines().count());
    assert!(wait_for(RUN_LIMIT, || rows() > random_rows()), "the loop never recorded");
    let kids = children_of(launcher.child.id());
    let names: Vec<&str> = kids.iter().map(|(_, n)| n.as_str()).collect();
    for name in ["monitor", "controller", "plant-sim"] {
        assert!(names.contains(&name), "{name} among the launcher's children: {names:?}");
    }
    launcher.signal(libc::SIGKILL);
    let _ = launcher.wait(RUN_LIMIT);
    let survivors: Vec<&(u32, String)> =
        kids.iter().filter(|(pid, _)| !wait_for(RUN_LIMIT, || gone(*pid))).collect();
    for (pid, _) in &survivors {
        // SAFETY: kill has no memory preconditions; the pid is a loop process this test started.
        unsafe { libc::kill(*pid as libc::pid_t, libc::SIGKILL) };
    }
    assert!(survivors.is_empty(), "{survivors:?} outlived their launcher");
    let r = report(&out);
    assert!(r["steps"].as_u64().unwrap() > 1_000, "the report holds the run: {}", r["steps"]);
    let u = applied_u(&out);
    assert_eq!(u.last().map(|&(_, u)| u), Some(0.0), "the last state shows 0 V");
}

/// Two drivers started at the same instant, before their peers: both pass the check made
/// before any port (neither has its state publisher yet), and the one-publisher limit of the
/// state service settles it: exactly one runs the loop, the other exits 2 naming it.
#[test]
fn of_two_drivers_racing_through_start_up_exactly_one_runs() {
    let dir = temp_dir("race");
    let prefix = unique_prefix("race");
    let args = scenario_args("paper-pd", "lockstep", "0.5", &prefix);
    let mut drivers = [
        Proc::spawn("plant-sim", &args, &logs(&dir, "p1")),
        Proc::spawn("plant-sim", &args, &logs(&dir, "p2")),
    ];
    let out = dir.join("out");
    let mut monitor =
        Proc::spawn("monitor", &[&args[..], &["--out", out.to_str().unwrap()]].concat(), &logs(&dir, "m"));
    let mut controller = Proc::spawn("controller", &args, &logs(&dir, "c"));
    let mut codes: Vec<Option<i32>> = drivers.iter_mut().map(|d| d.wait(RUN_LIMIT).code()).collect();
    codes.sort();
    let err = |tag: &str| std::fs::read_to_string(dir.join(tag).join("plant-sim.err")).unwrap_or_default();
    assert_eq!(codes, [Some(0), Some(2)], "one runs, one is refused: {} | {}", err("p1"), err("p2"));
    let refusal = if err("p1").contains("driver role") { err("p1") } else { err("p2") };
    assert!(refusal.contains("node 'plant-sim'"), "the refused one names the holder: {refusal}");
    assert!(controller.wait(RUN_LIMIT).success());
    assert!(monitor.wait(RUN_LIMIT).success());
    assert_eq!(report(&out)["steps"], 5_000, "the loop ran whole");
}
