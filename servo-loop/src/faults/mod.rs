//! `servo-loop faults`: the fault-injection matrix of the test suite, run many times at random
//! instants, with the figures a user quotes: worst time-to-safe in periods, rejects counted
//! against injected, samples lost. Each run uses its own service prefix and output folder.
#![allow(unsafe_code, reason = "kill: the loop processes that outlived their launcher are stopped")]

mod bus;

use crate::child::{Child, Group};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// `servo-loop faults` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct FaultsArgs {
    /// Runs of each row (the kill rows at random instants).
    #[arg(long, default_value_t = 100)]
    pub runs: u32,
    /// Folder for the runs' output (each run's folder is removed once read, unless it failed).
    #[arg(long)]
    pub out: PathBuf,
    /// Service prefix; each run adds its own level.
    #[arg(long, default_value = "servo-faults")]
    pub prefix: String,
    /// Run only these rows (repeatable): kill-controller, stop-controller, kill-plant,
    /// kill-monitor, inject-nan, second-controller, second-driver, second-monitor, kill-launcher,
    /// and the bus rows bus-kill-driver, bus-drive-fault, bus-wkc-errors, bus-link-silent.
    #[arg(long, value_name = "ROW", value_parser = parse_row)]
    pub only: Vec<Row>,
    /// Add the EtherCAT rows: `ecat-driver` against `ecat-drive-sim` in a lab each run (root).
    #[arg(long)]
    pub bus: bool,
}

fn parse_row(name: &str) -> Result<Row, String> {
    ROWS.into_iter().chain(BUS_ROWS).find(|r| r.id() == name).ok_or_else(|| {
        let ids: Vec<&str> = ROWS.iter().chain(&BUS_ROWS).map(|r| r.id()).collect();
        format!("no row {name:?}; the rows are {}", ids.join(", "))
    })
}

/// Why the matrix could not run.
#[derive(Debug, thiserror::Error)]
pub enum FaultsRunError {
    /// A binary is missing.
    #[error("{0} not found beside servo-loop: build with `cargo build --release --workspace`")]
    MissingBinary(&'static str),
    /// A process could not be started or the folder written.
    #[error("{what}: {source}")]
    Io {
        /// What failed.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// At least one run broke its row's rule.
    #[error("{0} of the runs broke the rule of their row (their folders are kept)")]
    Failed(u32),
}

/// One row of the matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Row {
    /// SIGKILL the controller at a random instant.
    KillController,
    /// SIGSTOP the controller, SIGCONT it later.
    StopController,
    /// SIGKILL the plant, start a new one.
    KillPlantRestart,
    /// SIGKILL the monitor, start a new one.
    KillMonitorRestart,
    /// NaN states from the plant.
    InjectNan,
    /// A second controller on the running axis.
    SecondController,
    /// A second driver on the running axis.
    SecondDriver,
    /// A second monitor on the running axis.
    SecondMonitor,
    /// SIGKILL `servo-loop run` at a random instant.
    KillLauncher,
    /// SIGKILL `ecat-driver` at a random instant: the drive's SM watchdog must cut the torque.
    BusKillDriver,
    /// A drive fault at a random step (lockstep): 0 V and frozen estimates, then reset and on.
    BusDriveFault,
    /// One frame in 100 answered with a short working counter: the loop survives, counted.
    BusWkcErrors,
    /// The link goes silent at a random frame: the driver goes safe and exits 1.
    BusLinkSilent,
}

/// The EtherCAT rows (`--bus`).
const BUS_ROWS: [Row; 4] = [Row::BusKillDriver, Row::BusDriveFault, Row::BusWkcErrors, Row::BusLinkSilent];

const ROWS: [Row; 9] = [
    Row::KillController,
    Row::StopController,
    Row::KillPlantRestart,
    Row::KillMonitorRestart,
    Row::InjectNan,
    Row::SecondController,
    Row::SecondDriver,
    Row::SecondMonitor,
    Row::KillLauncher,
];

impl Row {
    const fn name(self) -> &'static str {
        match self {
            Self::KillController => "SIGKILL controller",
            Self::StopController => "SIGSTOP/SIGCONT controller",
            Self::KillPlantRestart => "SIGKILL plant, restart it",
            Self::KillMonitorRestart => "SIGKILL monitor, restart it",
            Self::InjectNan => "NaN states (1 in 10, lockstep)",
            Self::SecondController => "a second controller",
            Self::SecondDriver => "a second driver",
            Self::SecondMonitor => "a second monitor",
            Self::KillLauncher => "SIGKILL servo-loop run",
            Self::BusKillDriver => "bus: SIGKILL ecat-driver",
            Self::BusDriveFault => "bus: drive fault at step N",
            Self::BusWkcErrors => "bus: short WKC 1 in 100 frames",
            Self::BusLinkSilent => "bus: link goes silent",
        }
    }

    /// Its name for `--only`.
    const fn id(self) -> &'static str {
        match self {
            Self::KillController => "kill-controller",
            Self::StopController => "stop-controller",
            Self::KillPlantRestart => "kill-plant",
            Self::KillMonitorRestart => "kill-monitor",
            Self::InjectNan => "inject-nan",
            Self::SecondController => "second-controller",
            Self::SecondDriver => "second-driver",
            Self::SecondMonitor => "second-monitor",
            Self::KillLauncher => "kill-launcher",
            Self::BusKillDriver => "bus-kill-driver",
            Self::BusDriveFault => "bus-drive-fault",
            Self::BusWkcErrors => "bus-wkc-errors",
            Self::BusLinkSilent => "bus-link-silent",
        }
    }
}

/// The figures of one row over its runs.
#[derive(Debug, Default, Clone)]
struct Tally {
    runs: u32,
    failed: u32,
    worst_time_to_safe: u64,
    stale_with_output: u64,
    injected: u64,
    rejected: u64,
    lost: u64,
    /// kill-launcher: the longest from the launcher's death to its last child's exit.
    worst_exit: Duration,
    /// bus-kill-driver: the longest the drive held torque after the driver's last frame
    /// (periods).
    worst_torque_periods: f64,
    /// bus-kill-driver: the torque-on time after the last frame of each kill that found
    /// torque to cut (periods).
    torque_periods: Vec<f64>,
    /// bus-kill-driver: kills that found no torque to cut (the drive not enabled then).
    no_torque: u32,
}

/// Waits at most `limit`; its exit code if it exited with one.
fn wait_code(kid: &mut Child, limit: Duration) -> Option<i32> {
    kid.wait_timeout(limit).ok().flatten().and_then(|status| status.code())
}

/// Waits at most `limit`; `true` if it exited successfully.
fn wait_ok(kid: &mut Child, limit: Duration) -> bool {
    kid.wait_timeout(limit).ok().flatten().is_some_and(|status| status.success())
}

struct Ctx {
    bin: PathBuf,
    rng: u64,
}

impl Ctx {
    fn random_ms(&mut self, lo: u64, hi: u64) -> Duration {
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 7;
        self.rng ^= self.rng << 17;
        Duration::from_millis(lo + self.rng % (hi - lo))
    }

    fn spawn(&self, name: &str, args: &[&str], logs: &Path) -> Result<Child, FaultsRunError> {
        let io = |source| FaultsRunError::Io { what: format!("cannot start {name}"), source };
        let err = std::fs::File::create(logs.join(format!("{name}-{}.err", logs_count(logs)))).map_err(io)?;
        let mut cmd = Command::new(self.bin.join(name));
        cmd.args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(err);
        Child::spawn(name, &mut cmd, Group::Inherit).map_err(io)
    }

    /// `servo-loop run` of a 30 s realtime loop, every step in the trace.
    fn spawn_launcher(&self, out: &str, prefix: &str, logs: &Path) -> Result<Child, FaultsRunError> {
        let run = ["run", "--scenario", "paper-adaptive", "--mode", "realtime", "--duration", "30"];
        self.spawn(
            "servo-loop",
            &[&run[..], &["--trace-every", "1", "--out", out, "--prefix", prefix]].concat(),
            logs,
        )
    }
}

/// The `u` of trace.csv's last row: 0 V when the driver ended safely.
fn last_u(out: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(out.join("trace.csv")).ok()?;
    text.lines().last()?.split(',').nth(6)?.parse().ok()
}

fn logs_count(dir: &Path) -> usize {
    std::fs::read_dir(dir).map(|d| d.count()).unwrap_or(0)
}

fn read_report(out: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).ok()?).ok()
}

fn counter(r: &serde_json::Value, key: &str) -> u64 {
    r["counters"][key].as_u64().unwrap_or(0)
}

const LIMIT: Duration = Duration::from_secs(60);

/// One run of `row`; returns whether it kept the row's rule, adding its figures to `tally`.
///
/// One arm per row of the matrix: each row's script (start, fault, wait, judge) is short and
/// its own, and reads best beside the others.
fn run_once(
    ctx: &mut Ctx,
    row: Row,
    dir: &Path,
    prefix: &str,
    tally: &mut Tally,
) -> Result<bool, FaultsRunError> {
    let out = dir.join("out");
    let out_s = out.to_string_lossy().into_owned();
    let base = |mode: &'static str, duration: &'static str| {
        vec!["--scenario", "paper-adaptive", "--mode", mode, "--duration", duration, "--prefix", prefix]
    };
    fn monitor_args<'a>(args: &[&'a str], out: &'a str) -> Vec<&'a str> {
        [args, &["--out", out, "--trace-every", "100"]].concat()
    }
    let ok = match row {
        Row::KillController | Row::StopController => {
            let args = base("realtime", "2");
            let mut m = ctx.spawn("monitor", &monitor_args(&args, &out_s), dir)?;
            let mut c = ctx.spawn("controller", &args, dir)?;
            let mut p = ctx.spawn("plant-sim", &args, dir)?;
            std::thread::sleep(ctx.random_ms(300, 1200));
            if row == Row::KillController {
                c.signal(libc::SIGKILL);
            } else {
                c.signal(libc::SIGSTOP);
                std::thread::sleep(ctx.random_ms(20, 300));
                c.signal(libc::SIGCONT);
            }
            let (p_ok, m_ok) = (wait_ok(&mut p, LIMIT), wait_ok(&mut m, LIMIT));
            let c_ok = row == Row::KillController || wait_ok(&mut c, LIMIT);
            let r = read_report(&out);
            let safe = r.as_ref().is_some_and(|r| {
                tally.worst_time_to_safe =
                    tally.worst_time_to_safe.max(counter(r, "worst_time_to_safe_periods"));
                tally.stale_with_output += counter(r, "stale_states_with_output");
                tally.lost += counter(r, "lost_samples");
                let worst = counter(r, "worst_time_to_safe_periods");
                (1..=4).contains(&worst) && counter(r, "stale_states_with_output") == 0
            });
            p_ok && m_ok && c_ok && safe
        }
        Row::KillPlantRestart => {
            let args = base("realtime", "30");
            let mut m = ctx.spawn("monitor", &monitor_args(&args, &out_s), dir)?;
            let mut c = ctx.spawn("controller", &args, dir)?;
            let p = ctx.spawn("plant-sim", &args, dir)?;
            std::thread::sleep(ctx.random_ms(300, 1200));
            p.signal(libc::SIGKILL);
            drop(p);
            let mut p2 = ctx.spawn("plant-sim", &base("realtime", "0.5"), dir)?;
            let all = wait_ok(&mut p2, LIMIT) && wait_ok(&mut c, LIMIT) && wait_ok(&mut m, LIMIT);
            let r = read_report(&out);
            all && r.is_some_and(|r| {
                tally.lost += counter(&r, "lost_samples");
                counter(&r, "driver_restarts") == 1 && counter(&r, "stale_state_commands") >= 1
            })
        }
        Row::KillMonitorRestart => {
            let args = base("realtime", "2");
            let m = ctx.spawn("monitor", &monitor_args(&args, &out_s), dir)?;
            let mut c = ctx.spawn("controller", &args, dir)?;
            let mut p = ctx.spawn("plant-sim", &args, dir)?;
            std::thread::sleep(ctx.random_ms(300, 1000));
            m.signal(libc::SIGKILL);
            drop(m);
            let out2 = dir.join("out2");
            let mut m2 = ctx.spawn("monitor", &monitor_args(&args, &out2.to_string_lossy()), dir)?;
            let all = wait_ok(&mut p, LIMIT) && wait_ok(&mut c, LIMIT) && wait_ok(&mut m2, LIMIT);
            let r = read_report(&out2);
            all && r.is_some_and(|r| {
                tally.lost += counter(&r, "lost_samples");
                r["steps"].as_u64().unwrap_or(0) > 0 && counter(&r, "stale_states_with_output") == 0
            })
        }
        Row::SecondController | Row::SecondDriver | Row::SecondMonitor => {
            let args = base("realtime", "3");
            let mut m = ctx.spawn("monitor", &monitor_args(&args, &out_s), dir)?;
            let mut c = ctx.spawn("controller", &args, dir)?;
            let mut p = ctx.spawn("plant-sim", &args, dir)?;
            std::thread::sleep(ctx.random_ms(300, 1500));
            let out2 = dir.join("out2");
            let out2_s = out2.to_string_lossy().into_owned();
            let (name, intruder_args) = match row {
                Row::SecondController => ("controller", args.clone()),
                Row::SecondDriver => ("plant-sim", args.clone()),
                _ => ("monitor", monitor_args(&args, &out2_s)),
            };
            let mut second = ctx.spawn(name, &intruder_args, dir)?;
            let code = wait_code(&mut second, LIMIT);
            let all = wait_ok(&mut p, LIMIT) && wait_ok(&mut c, LIMIT) && wait_ok(&mut m, LIMIT);
            let r = read_report(&out);
            let undisturbed = r.is_some_and(|r| {
                tally.lost += counter(&r, "lost_samples");
                counter(&r, "driver_restarts") == 0 && counter(&r, "stale_states_with_output") == 0
            });
            let second_ok = match row {
                Row::SecondMonitor => {
                    code == Some(0)
                        && read_report(&out2).is_some_and(|r| r["steps"].as_u64().unwrap_or(0) > 0)
                }
                _ => code == Some(2),
            };
            all && undisturbed && second_ok
        }
        Row::KillLauncher => {
            let mut launcher = ctx.spawn_launcher(&out_s, prefix, dir)?;
            std::thread::sleep(ctx.random_ms(500, 2000));
            let Ok(pid) = i32::try_from(launcher.id()) else { return Ok(false) };
            let kids = crate::bench::machine::children_of(pid);
            launcher.signal(libc::SIGKILL);
            let killed = Instant::now();
            let _ = launcher.wait();
            let mut last_exit = None;
            while killed.elapsed() < LIMIT {
                let alive = kids.iter().any(|&(kid, _)| {
                    crate::bench::machine::proc_state(kid).is_some_and(|state| state != 'Z')
                });
                if !alive {
                    last_exit = Some(killed.elapsed());
                    break;
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            match last_exit {
                Some(t) => tally.worst_exit = tally.worst_exit.max(t),
                None => {
                    // Outlived their launcher: the rule is broken; do not leave them running.
                    for &(kid, _) in &kids {
                        // SAFETY: kill has no memory preconditions; a loop process of this run.
                        unsafe { libc::kill(kid, libc::SIGKILL) };
                    }
                }
            }
            let r = read_report(&out);
            let safe_end = last_u(&out) == Some(0.0);
            kids.len() == 3
                && last_exit.is_some()
                && safe_end
                && r.is_some_and(|r| {
                    tally.lost += counter(&r, "lost_samples");
                    r["steps"].as_u64().unwrap_or(0) > 0
                })
        }
        Row::BusKillDriver => {
            // Realtime at 1 ms with the SM watchdog at 3 periods; the emulator's record after
            // the kill: the period boundaries crossed with torque after the last frame.
            let scenario = bus::scenario_file(dir)?;
            let sim = crate::lab::realtime_sim(&scenario, &[]);
            let run = ["--scenario", scenario.as_str(), "--mode", "realtime", "--duration", "30"];
            let run = [&run[..], &["--prefix", prefix, "--out", &out_s]].concat();
            let mut lab = bus::spawn_lab(&ctx.bin, dir, &sim, &run, "")?;
            let Some(pid) = bus::wait_for_driver(dir, prefix) else {
                lab.signal(libc::SIGTERM);
                let _ = lab.wait_timeout(LIMIT);
                return Ok(false);
            };
            // The drive is enabled; the loop starts once the peers' handshake is done (a few
            // hundred ms): a kill 0.5–2 s on lands in the loop, the torque on (else it is
            // counted apart, as a kill with no torque to cut).
            std::thread::sleep(ctx.random_ms(500, 2000));
            // SAFETY: kill has no memory preconditions; the driver of this run.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            let _ = lab.wait_timeout(LIMIT);
            // The rule: the driver set the SM watchdog to at most 3 periods, it expired, and the
            // torque is off. How long the torque really stayed on after the last frame is the
            // figure: the watchdog's time plus the emulator's own timer on this host.
            let record = bus::drive_record(&crate::lab::lab_stderr(dir));
            let after = record.and_then(|r| r.torque_after_last_frame_periods(bus::BUS_DT_S));
            match after {
                Some(p) => {
                    tally.worst_torque_periods = tally.worst_torque_periods.max(p);
                    tally.torque_periods.push(p);
                }
                None => tally.no_torque += 1,
            }
            let set_ok = |r: &bus::DriveRecord| {
                r.watchdog_set_ns > 0 && r.watchdog_set_ns as f64 <= 3.0 * bus::BUS_DT_S * 1e9 + 1.0
            };
            record.is_some_and(|r| r.held_per_mille == 0 && set_ok(&r))
                && (after.is_none() || record.is_some_and(|r| r.watchdog_expiries >= 1))
        }
        Row::BusDriveFault => {
            // Lockstep (deterministic): a fault at step N, the controller answers 0 V with its
            // estimates frozen, the driver resets it and the loop goes on.
            let n = ctx.random_ms(2000, 8000).as_millis().to_string();
            let sim = ["--scenario", "paper-adaptive", "--mode", "lockstep", "--fault-at-step", &n];
            let run = ["--scenario", "paper-adaptive", "--mode", "lockstep", "--duration", "1"];
            let run = [&run[..], &["--prefix", prefix, "--out", &out_s]].concat();
            let mut lab = bus::spawn_lab(&ctx.bin, dir, &sim, &run, "")?;
            let ok = wait_ok(&mut lab, LIMIT);
            let r = read_report(&out);
            ok && r.is_some_and(|r| {
                let d = &r["drive_state"];
                let first = d["first"].as_array().cloned().unwrap_or_default();
                let at: u64 = n.parse().unwrap_or(0);
                let fault = first.iter().find(|t| t["to"] == "fault");
                let fault_ok = fault.is_some_and(|t| {
                    t["error_code"].as_u64() == Some(0x2310)
                        && t["step"].as_u64().is_some_and(|s| s.abs_diff(at) <= 2)
                });
                fault_ok
                    && first.last().is_some_and(|t| t["to"] == "enabled")
                    && counter(&r, "stale_states_with_output") == 0
            })
        }
        Row::BusWkcErrors => {
            let scenario = bus::scenario_file(dir)?;
            let sim = crate::lab::realtime_sim(&scenario, &["--short-wkc-every", "100"]);
            let run = ["--scenario", scenario.as_str(), "--mode", "realtime", "--duration", "3"];
            let run = [&run[..], &["--prefix", prefix, "--out", &out_s]].concat();
            let report = dir.join("bus.json");
            let extra = format!(" --bus-report {}", report.display());
            let mut lab = bus::spawn_lab(&ctx.bin, dir, &sim, &run, &extra)?;
            let ok = wait_ok(&mut lab, LIMIT);
            let record = bus::drive_record(&crate::lab::lab_stderr(dir));
            let seen: Option<serde_json::Value> =
                std::fs::read_to_string(&report).ok().and_then(|t| serde_json::from_str(&t).ok());
            let short = seen.as_ref().and_then(|b| b["short_working_counters"].as_u64()).unwrap_or(0);
            let timeouts = seen.as_ref().and_then(|b| b["timeouts"].as_u64()).unwrap_or(0);
            let injected = record.map_or(0, |r| r.short_wkc);
            tally.injected += injected;
            tally.rejected += short;
            tally.lost += seen.as_ref().and_then(|b| b["lost_periods"].as_u64()).unwrap_or(0);
            // Every short answer the emulator gave is a lost frame to the driver: counted as
            // short, or as a timeout when it came back late too; one may be the frame that
            // takes the drive out of OP at the end (not a cyclic one).
            ok && injected > 0
                && short <= injected
                && short + timeouts + 1 >= injected
                && read_report(&out).is_some()
        }
        Row::BusLinkSilent => {
            let scenario = bus::scenario_file(dir)?;
            let after = ctx.random_ms(6000, 10000).as_millis().to_string();
            let sim = crate::lab::realtime_sim(&scenario, &["--silent-after", &after]);
            let run = ["--scenario", scenario.as_str(), "--mode", "realtime", "--duration", "30"];
            let run = [&run[..], &["--prefix", prefix, "--out", &out_s]].concat();
            let mut lab = bus::spawn_lab(&ctx.bin, dir, &sim, &run, "")?;
            let code = wait_code(&mut lab, LIMIT);
            let stderr = crate::lab::lab_stderr(dir);
            let record = bus::drive_record(&stderr);
            // The watchdog cut the torque when it was on at the last frame; a silence that came
            // while the drive was in fault (this host stalled it just before) found none to
            // cut, and is counted apart.
            if record.is_some_and(|r| r.torque_after_last_frame_periods(bus::BUS_DT_S).is_none()) {
                tally.no_torque += 1;
            }
            code.is_some_and(|c| c != 0)
                && stderr.contains("the link is gone")
                && stderr.contains("driver exited with code 1")
                && record.is_some_and(|r| r.held_per_mille == 0 && r.watchdog_expiries >= 1)
                && read_report(&out).is_some()
        }
        Row::InjectNan => {
            let args = base("lockstep", "1");
            let mut m = ctx.spawn("monitor", &monitor_args(&args, &out_s), dir)?;
            let mut c = ctx.spawn("controller", &args, dir)?;
            let mut p = ctx.spawn(
                "plant-sim",
                &[&args[..], &["--inject", "nan", "--inject-every", "10"]].concat(),
                dir,
            )?;
            let all = wait_ok(&mut p, LIMIT) && wait_ok(&mut c, LIMIT) && wait_ok(&mut m, LIMIT);
            tally.injected += 1_000;
            let r = read_report(&out);
            all && r.is_some_and(|r| {
                let rejected = counter(&r, "rejected_samples");
                tally.rejected += rejected;
                rejected == 1_000 && counter(&r, "invalid_state_commands") == 1_000
            })
        }
    };
    Ok(ok)
}

impl common::exit::Fault for FaultsRunError {
    fn is_input(&self) -> bool {
        false
    }
}

/// Runs the matrix with the binaries of `bin_dir` and prints the table. Fails (exit 1) if any
/// run broke its row's rule.
pub fn run(args: &FaultsArgs, bin_dir: &Path) -> Result<(), FaultsRunError> {
    let bin = bin_dir.to_owned();
    for name in ["plant-sim", "controller", "monitor", "servo-loop"] {
        if !bin.join(name).is_file() {
            return Err(FaultsRunError::MissingBinary(name));
        }
    }
    let seed =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(1, |d| d.as_nanos() as u64)
            | 1;
    let mut ctx = Ctx { bin, rng: seed };
    let mut failed = 0;
    println!(
        "{:<32} {:>5} {:>7} {:>15} {:>16} {:>17} {:>8}",
        "fault", "runs", "failed", "worst to-safe", "stale with volts", "rejected/injected", "lost"
    );
    let rows: Vec<Row> = match (args.only.is_empty(), args.bus) {
        (false, _) => args.only.clone(),
        (true, false) => ROWS.to_vec(),
        (true, true) => ROWS.iter().chain(&BUS_ROWS).copied().collect(),
    };
    for row in rows {
        if BUS_ROWS.contains(&row) {
            if let Some(name) = crate::lab::missing_binary(&ctx.bin) {
                return Err(FaultsRunError::MissingBinary(name));
            }
            if let Err(why) = crate::lab::lab_possible() {
                println!("{:<32} skipped: {why}", row.name());
                continue;
            }
        }
        let mut tally = Tally::default();
        for i in 0..args.runs {
            let dir = args.out.join(format!("{row:?}-{i}"));
            std::fs::create_dir_all(&dir).map_err(|source| FaultsRunError::Io {
                what: format!("cannot create {}", dir.display()),
                source,
            })?;
            let prefix = format!("{}/{row:?}-{i}-{}", args.prefix, std::process::id());
            let ok = run_once(&mut ctx, row, &dir, &prefix, &mut tally)?;
            tally.runs += 1;
            if ok {
                let _ = std::fs::remove_dir_all(&dir);
            } else {
                tally.failed += 1;
            }
        }
        failed += tally.failed;
        let to_safe = match row {
            Row::KillController | Row::StopController => format!("{} periods", tally.worst_time_to_safe),
            Row::KillLauncher => format!("{:.0} ms to exit", tally.worst_exit.as_secs_f64() * 1e3),
            Row::BusKillDriver => format!("{:.2} periods", tally.worst_torque_periods),
            _ => "-".to_owned(),
        };
        let rejects = if tally.injected > 0 {
            format!("{}/{}", tally.rejected, tally.injected)
        } else {
            "-".to_owned()
        };
        println!(
            "{:<32} {:>5} {:>7} {:>15} {:>16} {:>17} {:>8}",
            row.name(),
            tally.runs,
            tally.failed,
            to_safe,
            tally.stale_with_output,
            rejects,
            tally.lost
        );
        if row == Row::BusLinkSilent {
            println!(
                "  {} of {} silences found the drive in fault, no torque to cut",
                tally.no_torque, tally.runs
            );
        }
        if row == Row::BusKillDriver && !tally.torque_periods.is_empty() {
            let mut t = tally.torque_periods.clone();
            t.sort_by(f64::total_cmp);
            let q = |p: f64| t[((t.len() - 1) as f64 * p).round() as usize];
            println!(
                "  torque on after the driver's last frame, {} kills: p50 {:.2}, p99 {:.2}, max {:.2} periods (the SM watchdog set to 3.00; the rest is the emulator's own timer on this host); {} kills found no torque to cut",
                t.len(),
                q(0.5),
                q(0.99),
                q(1.0),
                tally.no_torque
            );
        }
    }
    if failed > 0 {
        return Err(FaultsRunError::Failed(failed));
    }
    Ok(())
}
