//! The full loop, through `servo-loop run` (three processes over iceoryx2), read back from its
//! `report.json`, with the CPU each loop process burnt (utime + stime from `/proc`, over the
//! middle of the run).
#![allow(unsafe_code, reason = "kill: stops the children of a hung launcher")]

use super::machine::{children_of, proc_stat, ticks_per_s};
use super::proc::{tail, MeasureError};
use crate::child::{describe, Child, Group};
use monitor::record::RecordKind;
use monitor::report::Report;
use serde::Serialize;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The loop's processes.
pub const LOOP_PROCESSES: [&str; 3] = ["plant-sim", "controller", "monitor"];

/// CPU use of one loop process.
#[derive(Debug, Clone, Serialize)]
pub struct CpuUse {
    /// Its name.
    pub process: String,
    /// CPU time over wall time, % of one core.
    pub percent_of_core: f64,
}

/// One run of the loop.
#[derive(Debug, Clone)]
pub struct LoopRun {
    /// Its `report.json`.
    pub report: Report,
    /// CPU per process (realtime runs; empty when the window was too short to tell).
    pub cpu: Vec<CpuUse>,
    /// The window CPU was measured over (s).
    pub cpu_window_s: f64,
    /// Its output folder.
    pub out: PathBuf,
}

/// Runs `exe run --scenario FILE --mode MODE --out OUT --prefix PREFIX --record RECORD
/// [--duration S]`, its output in `OUT.log`, and reads back `OUT/report.json`.
pub fn run(
    exe: &Path,
    scenario_file: &Path,
    mode: &str,
    duration_s: Option<f64>,
    out: &Path,
    prefix: &str,
    record: RecordKind,
) -> Result<LoopRun, MeasureError> {
    let log_path = out.with_extension("log");
    let io = |path: &Path| {
        let path = path.to_owned();
        move |source| MeasureError::Io { path, source }
    };
    let log = File::create(&log_path).map_err(io(&log_path))?;
    let log2 = log.try_clone().map_err(io(&log_path))?;
    let mut cmd = Command::new(exe);
    cmd.args(["run", "--mode", mode, "--scenario"]).arg(scenario_file).arg("--out").arg(out).args([
        "--prefix",
        prefix,
        "--record",
        record.name(),
    ]);
    if let Some(d) = duration_s {
        cmd.args(["--duration", &d.to_string()]);
    }
    let what = format!("servo-loop run --mode {mode}");
    let start = Instant::now();
    cmd.stdin(Stdio::null()).stdout(log).stderr(log2);
    let mut child = Child::spawn(what.clone(), &mut cmd, Group::Inherit)
        .map_err(|source| MeasureError::Spawn { what: what.clone(), source })?;
    let length_s = duration_s.unwrap_or(0.0);
    let limit = Duration::from_secs_f64(120.0 + 3.0 * length_s);
    // (when, pid, name, cpu ticks) of the loop's processes, every 100 ms while it runs.
    let mut samples: Vec<(Instant, i32, String, u64)> = Vec::new();
    let mut next_sample = Instant::now();
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break status,
            Ok(None) => {}
            Err(source) => return Err(MeasureError::Spawn { what, source }),
        }
        if mode == "realtime" && Instant::now() >= next_sample {
            let now = Instant::now();
            samples.extend(loop_stats(&child).into_iter().map(|(pid, name, ticks)| (now, pid, name, ticks)));
            next_sample = now + Duration::from_millis(100);
        }
        if start.elapsed() > limit {
            stop_tree(&mut child);
            return Err(MeasureError::Timeout {
                what,
                expected: "end".into(),
                limit,
                stderr: tail(&log_path),
            });
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    if !status.success() {
        return Err(MeasureError::Failed { what, status: describe(status), stderr: tail(&log_path) });
    }
    let json = out.join("report.json");
    let report =
        Report::read_json(&json).map_err(|e| MeasureError::Report { path: json, message: e.to_string() })?;
    let (cpu, cpu_window_s) = cpu_use(&samples);
    Ok(LoopRun { report, cpu, cpu_window_s, out: out.to_owned() })
}

/// CPU per loop process over the plant's run (the clock master's lifetime, without its first
/// fifth — start-up, the handshake — and its last tenth), from periodic samples; `(vec![], 0)`
/// when the plant was seen too briefly to tell (at /proc's 10 ms resolution).
fn cpu_use(samples: &[(Instant, i32, String, u64)]) -> (Vec<CpuUse>, f64) {
    let plant: Vec<Instant> = samples.iter().filter(|s| s.2 == "plant-sim").map(|s| s.0).collect();
    let (Some(&born), Some(&last)) = (plant.first(), plant.last()) else { return (Vec::new(), 0.0) };
    let life = last.duration_since(born);
    let (from, to) = (born + life / 5, last - life / 10);
    if to.duration_since(from) < Duration::from_millis(300) {
        return (Vec::new(), 0.0);
    }
    let tps = ticks_per_s();
    let cpu = LOOP_PROCESSES
        .iter()
        .filter_map(|&name| {
            let mine: Vec<&(Instant, i32, String, u64)> = samples.iter().filter(|s| s.2 == name).collect();
            let a = mine.iter().find(|s| s.0 >= from)?;
            let b = mine.iter().rev().find(|s| s.0 <= to && s.1 == a.1)?;
            let wall = b.0.checked_duration_since(a.0)?.as_secs_f64();
            (wall > 0.2).then(|| CpuUse {
                process: name.to_owned(),
                percent_of_core: 100.0 * b.3.saturating_sub(a.3) as f64 / tps / wall,
            })
        })
        .collect();
    (cpu, to.duration_since(from).as_secs_f64())
}

/// `(pid, name, cpu ticks)` of the launcher's children now.
fn loop_stats(launcher: &Child) -> Vec<(i32, String, u64)> {
    let Ok(pid) = i32::try_from(launcher.id()) else { return Vec::new() };
    children_of(pid)
        .into_iter()
        .filter_map(|(p, _)| proc_stat(p).map(|(name, _, ticks)| (p, name, ticks)))
        .collect()
}

/// Stops a hung launcher and the loop processes it started (SIGINT, then SIGKILL by pid).
fn stop_tree(child: &mut Child) {
    let Ok(pid) = i32::try_from(child.id()) else { return };
    let kids = children_of(pid);
    child.signal(libc::SIGINT);
    let _ = child.wait_timeout(Duration::from_secs(5));
    // A launcher that ended stopped its children itself; one still hanging has not.
    if child.is_running() {
        for (kid, name) in kids {
            // Only if that pid is still the process our launcher started (not reused since).
            if proc_stat(kid).is_some_and(|(n, ppid, _)| n == name && ppid == pid) {
                // SAFETY: kill has no memory preconditions; a grandchild this bench started, its
                // parent still alive.
                unsafe { libc::kill(kid, libc::SIGKILL) };
            }
        }
    }
    child.kill();
}
