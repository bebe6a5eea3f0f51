//! The EtherCAT lab as `faults --bus` and `bench --bus` use it: `servo-loop run --driver
//! "ecat-driver …"` against `ecat-drive-sim` in a fresh `ecat-lab` (root: a network namespace
//! and a veth pair), the scenario written beside it.

use crate::child::{Child, Group};
use std::io;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The binaries a lab run needs beside servo-loop.
const BINARIES: [&str; 3] = ["ecat-lab", "ecat-driver", "ecat-drive-sim"];

/// The first of the lab's binaries missing from `bin`, if one is.
pub(crate) fn missing_binary(bin: &Path) -> Option<&'static str> {
    BINARIES.into_iter().find(|name| !bin.join(name).is_file())
}

/// Whether this process may make a lab (root, and `ip` on PATH), else why not.
pub(crate) fn lab_possible() -> Result<(), &'static str> {
    if !crate::preflight::is_root() {
        return Err("needs root (a network namespace and a veth pair)");
    }
    let ip = Command::new("ip").arg("-V").stdout(Stdio::null()).stderr(Stdio::null()).status();
    if !ip.is_ok_and(|s| s.success()) {
        return Err("needs `ip` (iproute2)");
    }
    Ok(())
}

/// paper-pd at `dt_s`, written to `dir/bus-scenario.toml` (the law a bus run closes: the
/// paper's adaptive gains were chosen for 100 µs).
pub(crate) fn paper_pd_at(dir: &Path, dt_s: f64) -> io::Result<PathBuf> {
    let scenario = common::config::Scenario::builtin("paper-pd")
        .ok()
        .and_then(|s| s.with_overrides(&[("run.dt_s", &dt_s.to_string())]).ok())
        .ok_or_else(|| io::Error::other(format!("paper-pd does not take run.dt_s = {dt_s}")))?;
    let path = dir.join("bus-scenario.toml");
    std::fs::write(&path, scenario.file().to_toml())?;
    Ok(path)
}

/// The emulator's arguments for a realtime run of `scenario`: above the loop's priority (it
/// is the drive's hardware), then `extra` (a fault to inject).
pub(crate) fn realtime_sim<'a>(scenario: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    [&["--scenario", scenario, "--mode", "realtime", "--fifo-priority", "90"][..], extra].concat()
}

/// A lab running `servo-loop run --driver "ecat-driver --iface {iface}{driver_extra}"
/// {run_args}` against the emulator with `sim_args`, the binaries from `bin`; its standard
/// error goes to `dir/lab.err` ([`lab_stderr`]).
pub(crate) fn spawn_run(
    bin: &Path,
    dir: &Path,
    sim_args: &[&str],
    run_args: &[&str],
    driver_extra: &str,
) -> io::Result<Child> {
    let err = std::fs::File::create(dir.join("lab.err"))?;
    let mut cmd = Command::new(bin.join("ecat-lab"));
    for a in sim_args {
        cmd.args(["--sim-arg", a]);
    }
    let driver = format!("{} --iface {{iface}}{driver_extra}", bin.join("ecat-driver").display());
    cmd.arg("--").arg(bin.join("servo-loop")).args(["run", "--driver", &driver]).args(run_args);
    cmd.stdin(Stdio::null()).stdout(Stdio::null()).stderr(err);
    Child::spawn("ecat-lab", &mut cmd, Group::Inherit)
}

/// The lab's standard error so far (`dir/lab.err`).
pub(crate) fn lab_stderr(dir: &Path) -> String {
    std::fs::read_to_string(dir.join("lab.err")).unwrap_or_default()
}
