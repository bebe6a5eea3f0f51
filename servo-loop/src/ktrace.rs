//! `run --break-us N`: arms a private ftrace instance for the run (docs/jitter.md). The driver
//! stops it on the first breach ([`common::ktrace`]); the monitor reads and explains it at the
//! end ([`monitor::ktrace`]); this removes it afterwards. An instance of its own, so a tracer
//! someone else runs is neither read nor disturbed.
#![allow(unsafe_code, reason = "geteuid, and mount(2) of tracefs where it is not mounted")]

use std::path::{Path, PathBuf};

/// Where tracefs is mounted (or mounted by us, as root, when it is not).
const TRACEFS: [&str; 2] = ["/sys/kernel/tracing", "/sys/kernel/debug/tracing"];

/// The events of the capture: who ran (sched), what interrupted (irq, softirq), which timers
/// fired (the loop's own wake-up among them). One missing on this kernel is left out.
pub const EVENTS: [&str; 9] = [
    "sched:sched_switch",
    "sched:sched_wakeup",
    "sched:sched_waking",
    "irq:irq_handler_entry",
    "irq:irq_handler_exit",
    "irq:softirq_entry",
    "irq:softirq_exit",
    "timer:hrtimer_expire_entry",
    "timer:hrtimer_expire_exit",
];

/// Ring size per loop core (KiB): at 10 kHz the events above fill about 5 MB a second per
/// core, so this holds the last second or so before the breach.
const BUFFER_KB: u32 = 4096;

/// An armed instance; disarmed and removed when dropped.
#[derive(Debug)]
pub struct ArmedTrace {
    dir: PathBuf,
    /// The events enabled (those this kernel has).
    pub events: Vec<&'static str>,
}

impl ArmedTrace {
    /// The instance's folder, for `--break-trace`.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Saves the ring as `out/trace.dat` through `trace-cmd extract` (KernelShark and
    /// `trace-cmd report` read it), when trace-cmd is installed: `Ok(None)` when it is not.
    /// Called after the monitor has read the ring as text (reading `trace` leaves it whole).
    pub fn save_dat(&self, out: &Path) -> Result<Option<PathBuf>, String> {
        let Some(program) = crate::bench::machine::find_in_path("trace-cmd") else { return Ok(None) };
        let instance = self.dir.file_name().and_then(|n| n.to_str()).ok_or("an instance without a name")?;
        let path = out.join("trace.dat");
        let log = out.join("logs").join("trace-cmd.log");
        let _ = std::fs::create_dir_all(out.join("logs"));
        let file = std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?;
        let file2 = file.try_clone().map_err(|e| format!("{}: {e}", log.display()))?;
        let mut cmd = std::process::Command::new(program);
        cmd.args(["extract", "-B", instance, "-o"]).arg(&path);
        // trace-cmd writes temporary per-CPU files in its working directory.
        cmd.current_dir(out).stdin(std::process::Stdio::null()).stdout(file).stderr(file2);
        let what = format!("trace-cmd extract -B {instance}");
        let mut child = crate::child::Child::spawn(what.clone(), &mut cmd, crate::child::Group::Inherit)
            .map_err(|e| format!("{what}: {e}"))?;
        match child.wait_timeout(std::time::Duration::from_secs(60)) {
            Ok(Some(status)) if status.success() && path.is_file() => Ok(Some(path)),
            Ok(Some(status)) => {
                Err(format!("{what}: {} (see {})", crate::child::describe(status), log.display()))
            }
            Ok(None) => {
                child.kill();
                Err(format!("{what}: no end within 60 s (see {})", log.display()))
            }
            Err(e) => Err(format!("{what}: {e}")),
        }
    }
}

impl Drop for ArmedTrace {
    fn drop(&mut self) {
        let _ = std::fs::write(self.dir.join("tracing_on"), "0");
        // Removing an instance fails while any event is enabled on it.
        let _ = std::fs::write(self.dir.join("set_event"), "");
        let _ = std::fs::remove_dir(&self.dir);
    }
}

/// Arms an instance `servo-loop-{tag}` tracing `cores` (all when empty) with the monotonic
/// clock (the loop's own), or says in one line why it cannot.
pub fn arm(tag: &str, cores: &[usize]) -> Result<ArmedTrace, String> {
    // SAFETY: geteuid has no preconditions and cannot fail.
    if unsafe { libc::geteuid() } != 0 {
        return Err("not root: tracefs needs root".into());
    }
    let root = tracefs().ok_or("no tracefs (mount -t tracefs nodev /sys/kernel/tracing failed)")?;
    remove_stale(&root);
    let dir = root.join("instances").join(format!("servo-loop-{tag}"));
    std::fs::create_dir(&dir).map_err(|e| format!("cannot create the instance {}: {e}", dir.display()))?;
    let mut armed = ArmedTrace { dir, events: Vec::new() };
    let set = |file: &str, value: &str| {
        std::fs::write(armed.dir.join(file), value).map_err(|e| format!("{file} = {value}: {e}"))
    };
    set("tracing_on", "0")?;
    set("trace_clock", "mono")?;
    if cores.is_empty() {
        set("buffer_size_kb", &BUFFER_KB.to_string())?;
    } else {
        set("tracing_cpumask", &cpumask(cores))?;
        // The ring only where the loop runs: a 4 MiB buffer on each of 64 cores is 256 MiB.
        for c in cores {
            set(&format!("per_cpu/cpu{c}/buffer_size_kb"), &BUFFER_KB.to_string())?;
        }
    }
    for event in EVENTS {
        let (system, name) = event.split_once(':').unwrap_or(("", event));
        if armed.dir.join("events").join(system).join(name).is_dir() {
            // Appended: set_event opened for writing without truncation adds one event.
            use std::io::Write as _;
            let added = std::fs::OpenOptions::new()
                .append(true)
                .open(armed.dir.join("set_event"))
                .and_then(|mut f| f.write_all(event.as_bytes()));
            if added.is_ok() {
                armed.events.push(event);
            }
        }
    }
    if !armed.events.contains(&"sched:sched_switch") {
        return Err("this kernel's tracefs has no sched_switch event".into());
    }
    std::fs::write(armed.dir.join("trace"), "").map_err(|e| format!("cannot clear the ring: {e}"))?;
    set("tracing_on", "1")?;
    Ok(armed)
}

/// The mounted tracefs, mounting it at the first place that has the mount point if none is.
fn tracefs() -> Option<PathBuf> {
    let mounted = |p: &Path| p.join("instances").is_dir() && p.join("trace").exists();
    if let Some(p) = TRACEFS.iter().map(Path::new).find(|p| mounted(p)) {
        return Some(p.to_owned());
    }
    let at = Path::new(TRACEFS[0]);
    if !at.is_dir() {
        return None;
    }
    let cstr = |s: &str| std::ffi::CString::new(s).ok();
    let (source, target, fstype) = (cstr("nodev")?, cstr(TRACEFS[0])?, cstr("tracefs")?);
    // SAFETY: three valid NUL-terminated strings that outlive the call; no data argument.
    let rc = unsafe { libc::mount(source.as_ptr(), target.as_ptr(), fstype.as_ptr(), 0, std::ptr::null()) };
    (rc == 0 && mounted(at)).then(|| at.to_owned())
}

/// Removes instances of runs that died without removing theirs (`servo-loop-{pid}-…`, the pid
/// gone).
fn remove_stale(root: &Path) {
    let Ok(entries) = std::fs::read_dir(root.join("instances")) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = name.strip_prefix("servo-loop-").and_then(|r| r.split('-').next()) else { continue };
        if pid.parse::<u32>().is_ok_and(|pid| !Path::new("/proc").join(pid.to_string()).exists()) {
            let _ = std::fs::write(entry.path().join("set_event"), "");
            let _ = std::fs::remove_dir(entry.path());
        }
    }
}

/// `tracing_cpumask`'s hex for `cores`.
fn cpumask(cores: &[usize]) -> String {
    let mut words = vec![0u32; cores.iter().max().map_or(1, |m| m / 32 + 1)];
    for &c in cores {
        words[c / 32] |= 1 << (c % 32);
    }
    // Most significant word first, comma separated, as the kernel prints it.
    words.iter().rev().map(|w| format!("{w:08x}")).collect::<Vec<_>>().join(",")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cpumask_is_the_kernels_hex() {
        assert_eq!(cpumask(&[0]), "00000001");
        assert_eq!(cpumask(&[1, 0]), "00000003");
        assert_eq!(cpumask(&[33]), "00000002,00000000");
    }
}
