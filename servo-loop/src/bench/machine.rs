//! The machine a bench ran on, and the load from outside the bench while each part ran
//! (other processes, and the hypervisor's steal: on this VM the host takes the CPU for
//! milliseconds at times, which shows in every tail).
#![allow(unsafe_code, reason = "getrusage, sysconf, uname: what the machine is and did")]

use serde::Serialize;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// What the bench ran on.
#[derive(Debug, Clone, Serialize)]
pub struct Machine {
    /// `model name` of /proc/cpuinfo.
    pub cpu: String,
    /// Cores this process may use.
    pub nproc: usize,
    /// Whether the CPU reports a hypervisor.
    pub virtual_machine: bool,
    /// `uname -r`.
    pub kernel: String,
}

impl Machine {
    /// This machine.
    pub fn this() -> Self {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|t| {
                t.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split(':').nth(1))
                    .map(|s| s.trim().to_owned())
            })
            .unwrap_or_else(|| "unknown CPU".to_owned());
        Self {
            cpu,
            nproc: std::thread::available_parallelism().map_or(0, |n| n.get()),
            virtual_machine: crate::preflight::is_virtual_machine(),
            kernel: kernel_release(),
        }
    }
}

fn kernel_release() -> String {
    // SAFETY: utsname is plain data; all-zero is valid.
    let mut u: libc::utsname = unsafe { core::mem::zeroed() };
    // SAFETY: `u` is a valid, writable utsname.
    if unsafe { libc::uname(&mut u) } != 0 {
        return "unknown".into();
    }
    let bytes: Vec<u8> = u.release.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

/// Now as `YYYY-MM-DD hh:mm:ss UTC`.
pub fn utc_now() -> String {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    // Days to civil date (H. Hinnant's algorithm), proleptic Gregorian, UTC.
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    let s = secs % 86_400;
    format!("{year:04}-{month:02}-{day:02} {:02}:{:02}:{:02} UTC", s / 3600, s % 3600 / 60, s % 60)
}

/// What the whole machine and this bench's process tree had used at one moment.
#[derive(Debug, Clone, Copy)]
pub struct CpuSnap {
    at: Instant,
    /// user + nice + system + irq + softirq of all CPUs (/proc/stat), seconds.
    busy_s: f64,
    /// steal of all CPUs, seconds.
    steal_s: f64,
    /// This process and its reaped children (getrusage), seconds.
    ours_s: f64,
}

impl CpuSnap {
    /// Now.
    pub fn take() -> Self {
        // SAFETY: sysconf has no preconditions.
        let tck = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
        let fields: Vec<u64> = std::fs::read_to_string("/proc/stat")
            .ok()
            .and_then(|t| t.lines().next().map(str::to_owned))
            .map(|l| l.split_whitespace().skip(1).filter_map(|f| f.parse().ok()).collect())
            .unwrap_or_default();
        let f = |i: usize| fields.get(i).copied().unwrap_or(0) as f64 / tck;
        // cpu  user nice system idle iowait irq softirq steal ...
        let busy_s = f(0) + f(1) + f(2) + f(5) + f(6);
        let rusage = |who| {
            // SAFETY: rusage is plain data; all-zero is valid.
            let mut r: libc::rusage = unsafe { core::mem::zeroed() };
            // SAFETY: `r` is a valid, writable rusage.
            if unsafe { libc::getrusage(who, &mut r) } != 0 {
                return 0.0;
            }
            let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
            tv(r.ru_utime) + tv(r.ru_stime)
        };
        let ours_s = rusage(libc::RUSAGE_SELF) + rusage(libc::RUSAGE_CHILDREN);
        Self { at: Instant::now(), busy_s, steal_s: f(7), ours_s }
    }
}

/// Load from outside the bench between two snapshots, in % of one core.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Noise {
    /// Processes other than the bench and its children (a `--stress` load counts here until it
    /// is reaped: it is the bench's child).
    pub other_processes_pct: f64,
    /// Time the hypervisor ran something else on our virtual CPUs.
    pub steal_pct: f64,
}

impl Noise {
    /// Between `a` and `b`.
    pub fn between(a: &CpuSnap, b: &CpuSnap) -> Self {
        let wall = b.at.duration_since(a.at).as_secs_f64().max(1e-9);
        let others = (b.busy_s - a.busy_s) - (b.ours_s - a.ours_s);
        Self {
            other_processes_pct: (100.0 * others / wall).max(0.0),
            steal_pct: (100.0 * (b.steal_s - a.steal_s) / wall).max(0.0),
        }
    }
}

/// `(comm, ppid, utime + stime in clock ticks)` of `/proc/<pid>/stat`.
pub fn proc_stat(pid: i32) -> Option<(String, i32, u64)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let open = text.find('(')?;
    let close = text.rfind(')')?;
    let name = text.get(open + 1..close)?.to_owned();
    // Fields after the comm: state(3) ppid(4) … utime(14) stime(15).
    let rest: Vec<&str> = text.get(close + 1..)?.split_whitespace().collect();
    let ppid = rest.get(1)?.parse().ok()?;
    let utime: u64 = rest.get(11)?.parse().ok()?;
    let stime: u64 = rest.get(12)?.parse().ok()?;
    Some((name, ppid, utime + stime))
}

/// The state letter of `pid` (`R`, `S`, `Z`, …) from `/proc/PID/stat`, `None` once it is gone.
pub fn proc_state(pid: i32) -> Option<char> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    text.get(text.rfind(')')? + 1..)?.trim_start().chars().next()
}

/// The live children of `pid`, with their names.
pub fn children_of(pid: i32) -> Vec<(i32, String)> {
    let listed = std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .ok()
        .map(|text| text.split_whitespace().filter_map(|p| p.parse::<i32>().ok()).collect::<Vec<_>>());
    let pids = listed.unwrap_or_else(|| {
        // No CONFIG_PROC_CHILDREN: scan every process for its parent.
        std::fs::read_dir("/proc")
            .map(|dir| {
                dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<i32>().ok())
                    .filter(|&p| proc_stat(p).is_some_and(|(_, ppid, _)| ppid == pid))
                    .collect()
            })
            .unwrap_or_default()
    });
    pids.into_iter().filter_map(|p| proc_stat(p).map(|(name, _, _)| (p, name))).collect()
}

/// Clock ticks per second of `/proc/<pid>/stat`.
pub fn ticks_per_s() -> f64 {
    // SAFETY: sysconf has no preconditions.
    unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64
}

/// Whether `name` is an executable in `$PATH`.
pub fn find_in_path(name: &str) -> Option<std::path::PathBuf> {
    use std::os::unix::fs::PermissionsExt;
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .map(|dir| dir.join(name))
        .find(|p| std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0))
}
