//! The EtherCAT rows of `servo-loop faults` (`--bus`): `ecat-driver` against `ecat-drive-sim`
//! in a fresh `ecat-lab` each run (root: a network namespace and a veth pair). The verdicts rest
//! on what the emulated drive itself recorded (its summary line at the end of the lab: the
//! torque held, the period boundaries it crossed with torque after the last frame, the SM
//! watchdog's expiries) and on the run's report.json.

use super::{FaultsRunError, LIMIT};
use crate::child::Child;
use crate::lab::lab_stderr;
use std::path::Path;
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

/// paper-pd at [`BUS_DT_S`], written into `dir` (`crate::lab::paper_pd_at`).
pub(super) fn scenario_file(dir: &Path) -> Result<String, FaultsRunError> {
    crate::lab::paper_pd_at(dir, BUS_DT_S).map(|path| path.to_string_lossy().into_owned()).map_err(|source| {
        FaultsRunError::Io { what: format!("cannot write a scenario in {}", dir.display()), source }
    })
}

/// `crate::lab::spawn_run`, its failure this matrix's.
pub(super) fn spawn_lab(
    bin: &Path,
    dir: &Path,
    sim_args: &[&str],
    run_args: &[&str],
    driver_extra: &str,
) -> Result<Child, FaultsRunError> {
    crate::lab::spawn_run(bin, dir, sim_args, run_args, driver_extra)
        .map_err(|source| FaultsRunError::Io { what: "cannot start ecat-lab".into(), source })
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
