//! The EtherCAT rows of `servo-loop faults` (`--bus`): `ecat-driver` against `ecat-drive-sim`
//! in a fresh `ecat-lab` each run (root: a network namespace and a veth pair). The verdicts rest
//! on what the emulated drive itself recorded (its summary line at the end of the lab: the
//! torque held, the period boundaries it crossed with torque after the last frame, the SM
//! watchdog's expiries) and on the run's report.json.

use super::{FaultsRunError, LIMIT};
use crate::child::{Child, Group};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The realtime rows' period: 1 ms, where the bus holds its frames on a loaded 2-core machine.
pub(super) const BUS_DT_S: f64 = 1e-3;

/// What the emulator's summary line says of its torque (`ecat-drive-sim: frames …`).
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub(super) struct DriveRecord {
    /// The torque held at the end (‰).
    pub held_per_mille: i64,
    /// Period boundaries crossed with torque since the last output write.
    pub periods_with_torque: u64,
    /// The last output write (the drive's clock, ns).
    pub last_write_ns: u64,
    /// Since when the torque is off (ns), `None` while it is on.
    pub off_since_ns: Option<u64>,
    /// SM watchdog expiries.
    pub watchdog_expiries: u64,
    /// The SM watchdog's time as the driver set it (ns; 0 = off).
    pub watchdog_set_ns: u64,
    /// Frames answered with a short working counter on purpose.
    pub short_wkc: u64,
}

impl DriveRecord {
    /// How long the torque stayed on after the driver's last frame, in periods of `dt_s`
    /// (`None` while it is on, or off since before the last frame: no torque to cut).
    pub(super) fn torque_after_last_frame_periods(&self, dt_s: f64) -> Option<f64> {
        let off = self.off_since_ns?;
        (off >= self.last_write_ns).then(|| (off - self.last_write_ns) as f64 * 1e-9 / dt_s)
    }
}

/// The number after `key` in `line`.
fn number_after(line: &str, key: &str) -> Option<i64> {
    let at = line.find(key)? + key.len();
    let rest = line[at..].trim_start();
    let end = rest.find(|c: char| c != '-' && !c.is_ascii_digit()).unwrap_or(rest.len());
    rest[..end].parse().ok()
}

/// The emulator's record from the lab's standard error.
pub(super) fn drive_record(stderr: &str) -> Option<DriveRecord> {
    let line = stderr.lines().find(|l| l.starts_with("ecat-drive-sim: frames"))?;
    let count = |key| number_after(line, key).and_then(|n| u64::try_from(n).ok());
    Some(DriveRecord {
        held_per_mille: number_after(line, "held_per_mille:")?,
        periods_with_torque: count("periods_with_torque_since_write:")?,
        last_write_ns: count("last_write_ns:")?,
        off_since_ns: count("off_since_ns: Some("),
        watchdog_expiries: count("watchdog expiries")?,
        watchdog_set_ns: count("(set to")?,
        short_wkc: count("short-wkc")?,
    })
}

/// Writes paper-pd at [`BUS_DT_S`] into `dir` (the law the bus rows close: the paper's adaptive
/// gains were chosen for 100 µs and diverge at 1 ms).
pub(super) fn scenario_file(dir: &Path) -> Result<String, FaultsRunError> {
    let io =
        |source| FaultsRunError::Io { what: format!("cannot write a scenario in {}", dir.display()), source };
    let scenario = common::config::Scenario::builtin("paper-pd")
        .ok()
        .and_then(|s| s.with_overrides(&[("run.dt_s", &BUS_DT_S.to_string())]).ok())
        .ok_or_else(|| io(std::io::Error::other("paper-pd at 1 ms")))?;
    let path = dir.join("bus-scenario.toml");
    std::fs::write(&path, scenario.file().to_toml()).map_err(io)?;
    Ok(path.to_string_lossy().into_owned())
}

/// The emulator's arguments of a realtime row: `scenario`, above the loop's priority (it is
/// the drive's hardware), then `extra` (its fault).
pub(super) fn realtime_sim<'a>(scenario: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    [&["--scenario", scenario, "--mode", "realtime", "--fifo-priority", "90"][..], extra].concat()
}

/// A lab running `servo-loop run --driver "ecat-driver …"` against the emulator with
/// `sim_args`; its standard error goes to `dir/lab.err`.
pub(super) fn spawn_lab(
    bin: &Path,
    dir: &Path,
    sim_args: &[&str],
    run_args: &[&str],
    driver_extra: &str,
) -> Result<Child, FaultsRunError> {
    let io = |source| FaultsRunError::Io { what: "cannot start ecat-lab".into(), source };
    let err = std::fs::File::create(dir.join("lab.err")).map_err(io)?;
    let mut cmd = Command::new(bin.join("ecat-lab"));
    for a in sim_args {
        cmd.args(["--sim-arg", a]);
    }
    let driver = format!("{} --iface {{iface}}{driver_extra}", bin.join("ecat-driver").display());
    cmd.arg("--").arg(bin.join("servo-loop")).args(["run", "--driver", &driver]).args(run_args);
    cmd.stdin(Stdio::null()).stdout(Stdio::null()).stderr(err);
    Child::spawn("ecat-lab", &mut cmd, Group::Inherit).map_err(io)
}

/// The pid of the process whose command line has `exe` as its program and `needle` among
/// its arguments (the run's unique prefix), if one runs.
pub(super) fn find_process(exe: &str, needle: &str) -> Option<i32> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Some(pid) = entry.file_name().to_str().and_then(|s| s.parse::<i32>().ok()) else { continue };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let mut args = cmdline.split(|&b| b == 0).map(String::from_utf8_lossy);
        let is_exe = args.next().is_some_and(|a| a.ends_with(&format!("/{exe}")) || a == exe);
        if is_exe && args.any(|a| a == needle) {
            return Some(pid);
        }
    }
    None
}

/// Waits until the driver of `prefix` has its drive in OP and enabled (its line in
/// `dir/lab.err`), at most [`LIMIT`]: its pid.
pub(super) fn wait_for_driver(dir: &Path, prefix: &str) -> Option<i32> {
    let from = Instant::now();
    while from.elapsed() < LIMIT {
        let up = lab_stderr(dir).lines().any(|l| l.starts_with("ecat-driver: ") && l.contains(": OP, "));
        if let Some(pid) = find_process("ecat-driver", prefix).filter(|_| up) {
            return Some(pid);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// The lab's standard error, once it has exited.
pub(super) fn lab_stderr(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("lab.err")).unwrap_or_default()
}

/// Whether this process may make a lab (root, and `ip` on PATH).
pub(super) fn lab_possible() -> Result<(), &'static str> {
    if !crate::preflight::is_root() {
        return Err("needs root (a network namespace and a veth pair)");
    }
    let ip = Command::new("ip").arg("-V").stdout(Stdio::null()).stderr(Stdio::null()).status();
    if !ip.is_ok_and(|s| s.success()) {
        return Err("needs `ip` (iproute2)");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_emulators_summary_is_read() {
        let line = "ecat-drive-sim: frames received 3107 answered 3107 dropped 0 short-wkc 12 silent 0 malformed 0; outputs 1641 mailboxes 38 sync0 847 watchdog expiries 4 (set to 3000000 ns); state Init code 0x001b; drive Fault, steps 0, TorqueRecord { writes: 1635, last_write_ns: 29812134, held_per_mille: -3, off_since_ns: None, periods_with_torque_since_write: 2, watchdog_expiries: 4 }";
        let r = drive_record(&format!("noise\n{line}\n")).unwrap();
        let want = DriveRecord {
            held_per_mille: -3,
            periods_with_torque: 2,
            last_write_ns: 29812134,
            off_since_ns: None,
            watchdog_expiries: 4,
            watchdog_set_ns: 3_000_000,
            short_wkc: 12,
        };
        assert_eq!(r, want);
        let off = line.replace("off_since_ns: None", "off_since_ns: Some(29815160)");
        let r = drive_record(&off).unwrap();
        assert_eq!(r.off_since_ns, Some(29815160));
        assert_eq!(r.torque_after_last_frame_periods(1e-3), Some((29815160.0 - 29812134.0) * 1e-9 / 1e-3));
        assert_eq!(drive_record("no summary"), None);
    }
}
