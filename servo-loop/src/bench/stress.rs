//! The loads a bench runs beside the loop: `--stress` (CPU and memory on the other core for the
//! whole bench) and `--load cpu|io|mem|all` (one defined load at a time, the loop and cyclictest
//! under each) — `stress-ng` when it is installed, else the built-in load (`servo-loop
//! bench-peer load`: a thread per kind, pinned to that core, under normal scheduling).

use super::proc::{MeasureError, Proc};
use serde::Serialize;
use std::path::Path;
use std::time::Duration;

/// The buffer a memory load walks (MiB): far beyond any cache.
pub const LOAD_MIB: usize = 256;

/// One kind of load, as OSADL's latency plots name them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum LoadKind {
    /// A thread spinning on arithmetic (`stress-ng --cpu 1`).
    Cpu,
    /// Writes and syncs to a file (`stress-ng --hdd 1 --io 1`): the block layer's and the
    /// filesystem's interrupts, work queues and locks.
    Io,
    /// A walk over a buffer far beyond any cache (`stress-ng --vm 1`): memory bandwidth, TLB
    /// and cache misses for everyone else.
    Mem,
}

impl LoadKind {
    /// Every kind, in the order `--load all` runs them.
    pub const ALL: [Self; 3] = [Self::Cpu, Self::Io, Self::Mem];

    /// `cpu`, `io`, `mem`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Io => "io",
            Self::Mem => "mem",
        }
    }

    /// Its stress-ng options (`dir`: where the I/O load writes).
    fn stress_ng_args(self, dir: &Path) -> Vec<String> {
        let v = |a: &[&str]| a.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
        match self {
            Self::Cpu => v(&["--cpu", "1"]),
            Self::Io => {
                let mut a = v(&["--hdd", "1", "--hdd-bytes", "64M", "--io", "1", "--temp-path"]);
                a.push(dir.display().to_string());
                a
            }
            Self::Mem => v(&["--vm", "1", "--vm-bytes", &format!("{LOAD_MIB}M")]),
        }
    }
}

/// What loaded the machine.
#[derive(Debug, Clone, Serialize)]
pub struct StressInfo {
    /// `stress-ng` or `built-in`.
    pub tool: String,
    /// The core it was pinned to.
    pub core: Option<usize>,
    /// The command.
    pub command: String,
    /// Why that core.
    pub note: String,
}

/// A running load; stopped when dropped.
#[derive(Debug)]
pub struct Stress {
    proc: Proc,
    /// What it is.
    pub info: StressInfo,
}

impl Drop for Stress {
    fn drop(&mut self) {
        // stress-ng stops its workers on SIGINT; the built-in load dies with SIGKILL.
        self.proc.interrupt(Duration::from_secs(5));
    }
}

/// The core for the load: one the plant does not use, preferably one the controller does not
/// use either.
pub fn pick_core(
    allowed: &[usize],
    plant: Option<usize>,
    controller: Option<usize>,
) -> (Option<usize>, String) {
    if let Some(&c) = allowed.iter().find(|&&c| Some(c) != plant && Some(c) != controller) {
        return (Some(c), format!("core {c}: neither the plant's nor the controller's"));
    }
    if let Some(&c) = allowed.iter().find(|&&c| Some(c) != plant) {
        return (
            Some(c),
            format!("core {c}: the controller's (no core is free of the loop on this machine)"),
        );
    }
    (allowed.first().copied(), "the only core (shared with the whole loop)".to_owned())
}

/// Starts a load of `kinds` together (`--stress`: cpu and mem); its output and the I/O
/// load's file go to `log_dir`, its logs named `stress-ng` or `load` after `tag`.
pub fn start(
    exe: &Path,
    log_dir: &Path,
    core: Option<usize>,
    note: String,
    kinds: &[LoadKind],
    tag: &str,
) -> Result<Stress, MeasureError> {
    if let Some(program) = super::machine::find_in_path("stress-ng") {
        let mut args: Vec<String> = kinds.iter().flat_map(|k| k.stress_ng_args(log_dir)).collect();
        if let Some(c) = core {
            args.extend(["--taskset".to_owned(), c.to_string()]);
        }
        args.push("--quiet".into());
        let command = format!("stress-ng {}", args.join(" "));
        let proc = Proc::spawn("stress-ng", &program, &args, log_dir, &format!("stress-ng{tag}"))?;
        // It forks its workers and starts loading within milliseconds; nothing to wait for.
        std::thread::sleep(Duration::from_millis(500));
        let info = StressInfo { tool: "stress-ng".into(), core, command, note };
        return Ok(Stress { proc, info });
    }
    let mut args = vec!["bench-peer".to_owned(), "load".into(), "--mib".into(), LOAD_MIB.to_string()];
    args.extend(["--dir".to_owned(), log_dir.display().to_string()]);
    for k in kinds {
        args.extend(["--kind".to_owned(), k.name().to_owned()]);
    }
    if let Some(c) = core {
        args.extend(["--core".to_owned(), c.to_string()]);
    }
    let command = format!("servo-loop {}", args.join(" "));
    let mut proc = Proc::spawn("the built-in load", exe, &args, log_dir, &format!("load{tag}"))?;
    proc.expect("ready", Duration::from_secs(30))?;
    // The memory thread touches its buffer for the first time now: let it settle into its loop.
    std::thread::sleep(Duration::from_millis(500));
    Ok(Stress { proc, info: StressInfo { tool: "built-in".into(), core, command, note } })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_load_goes_where_the_loop_is_not() {
        assert_eq!(pick_core(&[0, 1, 2], Some(1), Some(0)).0, Some(2));
        assert_eq!(pick_core(&[0, 1], Some(1), Some(0)).0, Some(0));
        assert_eq!(pick_core(&[0, 1], None, None).0, Some(0));
        assert_eq!(pick_core(&[3], Some(3), None).0, Some(3));
    }
}
