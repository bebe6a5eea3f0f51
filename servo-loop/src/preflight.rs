//! The real-time preflight's probes: what this machine grants of the real-time settings a
//! scenario asks for — which take effect, which the OS refuses, and how to fix each refused one.
//! `servo-loop check-rt` prints them; they live here, with the settings they try ([`common::rt`]).
//!
//! Every setting that can be tried is tried for real, on a throwaway thread (core pinning,
//! SCHED_FIFO at the scenario's priority, timer slack) or undone at once (`mlockall`), so the
//! verdict is the kernel's answer, not a guess from permissions. Nothing stays changed.
//!
//! Verdicts: `OK` (takes effect as servo-loop needs), `WARN` (takes effect, or cannot be
//! checked, but costs latency: e.g. no isolated core, no cpufreq interface on a VM), `REFUSED`
//! (the OS refuses a setting the scenario asks for; the loop runs without it and each run's
//! `report.json` says so). The preflight itself always succeeds.
#![allow(unsafe_code, reason = "the real-time settings tried one by one (sched, mlockall, prctl, rlimits)")]

use common::config::{RtConfig, Scenario};
use common::rt::{allowed_cores, apply_rt, RtReport, RtSettings};
use core::fmt;

/// The verdict on one item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum Verdict {
    /// Takes effect as servo-loop needs it.
    Ok,
    /// Takes effect or cannot be checked, but costs latency.
    Warn,
    /// The OS refuses a setting the scenario asks for.
    Refused,
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(match self {
            Self::Ok => "OK",
            Self::Warn => "WARN",
            Self::Refused => "REFUSED",
        })
    }
}

/// One line of the preflight.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct CheckItem {
    /// What was checked: `cores`, `isolated cores`, `plant core`, `controller core`,
    /// `SCHED_FIFO`, `RT throttling`, `mlockall`, `timer slack`, `CPU governor`,
    /// `/dev/cpu_dma_latency`.
    pub item: &'static str,
    /// The verdict.
    pub verdict: Verdict,
    /// What was found.
    pub detail: String,
    /// How to fix it (refused and warned items).
    pub hint: Option<String>,
}

/// What to check: the scenario's real-time settings, optionally overridden.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CheckOptions {
    /// The scenario's name (for the heading).
    pub scenario: String,
    /// Its `[rt]`, as the processes would apply it.
    pub rt: RtConfig,
}

impl CheckOptions {
    /// The settings of `scenario`.
    pub fn of(scenario: &Scenario) -> Self {
        Self { scenario: scenario.name().to_owned(), rt: *scenario.rt() }
    }
}

fn item(item: &'static str, verdict: Verdict, detail: impl Into<String>, hint: Option<&str>) -> CheckItem {
    CheckItem { item, verdict, detail: detail.into(), hint: hint.map(str::to_owned) }
}

/// Runs every check, in the order printed.
pub fn check(opts: &CheckOptions) -> Vec<CheckItem> {
    let mut items = vec![cores(), isolated(opts)];
    items.push(core_item("plant core", "plant-sim", "rt.plant_core", opts.rt.plant_core));
    items.push(core_item("controller core", "controller", "rt.controller_core", opts.rt.controller_core));
    let (fifo, slack) = fifo_and_slack(opts.rt.fifo_priority);
    items.push(fifo);
    items.push(throttling());
    items.push(mlockall(opts.rt.lock_memory));
    items.push(slack);
    items.push(governor(opts));
    items.push(dma_latency());
    items
}

/// A kernel CPU list (`0-1,4`) as core numbers.
pub fn parse_cpu_list(text: &str) -> Vec<usize> {
    let mut cores = Vec::new();
    for part in text.trim().split(',').filter(|p| !p.is_empty()) {
        let mut ends = part.splitn(2, '-').map(|n| n.trim().parse::<usize>());
        match (ends.next(), ends.next()) {
            (Some(Ok(a)), None) => cores.push(a),
            (Some(Ok(a)), Some(Ok(b))) if a <= b && b - a < 100_000 => cores.extend(a..=b),
            _ => {}
        }
    }
    cores
}

/// `0-1,4` for people.
fn cpu_list(cores: &[usize]) -> String {
    let mut out: Vec<String> = Vec::new();
    let mut i = 0;
    while i < cores.len() {
        let start = cores[i];
        let mut end = start;
        while i + 1 < cores.len() && cores[i + 1] == end + 1 {
            i += 1;
            end = cores[i];
        }
        out.push(if start == end { start.to_string() } else { format!("{start}-{end}") });
        i += 1;
    }
    if out.is_empty() {
        "none".to_owned()
    } else {
        out.join(",")
    }
}

fn read_sys(path: &str) -> Option<String> {
    std::fs::read_to_string(path).ok().map(|s| s.trim().to_owned())
}

fn cores() -> CheckItem {
    let online = read_sys("/sys/devices/system/cpu/online").map(|s| parse_cpu_list(&s)).unwrap_or_default();
    let allowed = allowed_cores();
    let nproc = std::thread::available_parallelism().map_or(0, |n| n.get());
    let detail = format!(
        "{} online ({}), {} allowed to this process ({}), nproc {nproc}",
        online.len(),
        cpu_list(&online),
        allowed.len(),
        cpu_list(&allowed)
    );
    if allowed.len() < 2 {
        return item(
            "cores",
            Verdict::Warn,
            detail,
            Some("plant and controller share one core: give the loop two cores (taskset, cgroup cpuset, VM size)"),
        );
    }
    item("cores", Verdict::Ok, detail, None)
}

fn isolated(opts: &CheckOptions) -> CheckItem {
    let Some(text) = read_sys("/sys/devices/system/cpu/isolated") else {
        return item(
            "isolated cores",
            Verdict::Warn,
            "/sys/devices/system/cpu/isolated cannot be read",
            Some("boot with isolcpus=<plant core> nohz_full=<plant core> to keep other work off the loop's core"),
        );
    };
    let isolated = parse_cpu_list(&text);
    let loop_cores: Vec<usize> =
        [opts.rt.plant_core, opts.rt.controller_core].into_iter().flatten().collect();
    if isolated.is_empty() {
        return item(
            "isolated cores",
            Verdict::Warn,
            "none (/sys/devices/system/cpu/isolated is empty): the loop shares its cores with every other \
             process and with kernel work",
            Some(
                "boot with isolcpus=1 nohz_full=1 rcu_nocbs=1 (the plant's core) and keep other work off it; \
                 on a VM, ask for dedicated vCPUs",
            ),
        );
    }
    let shared: Vec<usize> = loop_cores.iter().copied().filter(|c| !isolated.contains(c)).collect();
    let detail = format!("isolated: {}", cpu_list(&isolated));
    if shared.is_empty() {
        item("isolated cores", Verdict::Ok, format!("{detail}; the loop's cores are among them"), None)
    } else {
        item(
            "isolated cores",
            Verdict::Warn,
            format!("{detail}; the loop's core(s) {} are not isolated", cpu_list(&shared)),
            Some("set rt.plant_core (and rt.controller_core) to isolated cores"),
        )
    }
}

/// Runs `f` on a thread of its own (its scheduling and affinity changes die with it).
fn on_throwaway_thread<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> Option<T> {
    std::thread::Builder::new().name("check-rt".into()).spawn(f).ok()?.join().ok()
}

fn core_item(what: &'static str, process: &str, key: &str, core: Option<usize>) -> CheckItem {
    let Some(core) = core else {
        return item(
            what,
            Verdict::Warn,
            format!("{process} is not pinned ({key} absent): the scheduler may move it mid-period"),
            Some(&format!("set {key} to one of the allowed cores")),
        );
    };
    let report =
        on_throwaway_thread(move || apply_rt(&RtSettings { core: Some(core), ..RtSettings::default() }));
    let Some(pinned) = report.as_ref().and_then(|r| r.items.iter().find(|i| i.name == "core")) else {
        return item(what, Verdict::Warn, format!("core {core}: could not be tried (no thread)"), None);
    };
    if pinned.applied {
        item(what, Verdict::Ok, format!("core {core}: {process} can be pinned there"), None)
    } else {
        item(
            what,
            Verdict::Refused,
            format!("core {core} for {process}: {}", pinned.reason),
            Some(&format!(
                "set {key} to one of {} (or remove it to leave {process} unpinned)",
                cpu_list(&allowed_cores())
            )),
        )
    }
}

fn rlimit(resource: libc::__rlimit_resource_t) -> Option<(u64, u64)> {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: `r` is a valid, writable rlimit.
    (unsafe { libc::getrlimit(resource, &mut r) } == 0).then_some((r.rlim_cur, r.rlim_max))
}

fn limit_text(v: u64) -> String {
    if v == libc::RLIM_INFINITY {
        "unlimited".to_owned()
    } else {
        v.to_string()
    }
}

/// Whether this process runs as root (uid 0).
pub(crate) fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// SCHED_FIFO at `priority`, and timer slack 1 ns, each tried on a throwaway thread (the
/// slack under normal scheduling: recent kernels report 0 for a real-time thread, whose timers
/// get no slack at all).
fn fifo_and_slack(priority: i32) -> (CheckItem, CheckItem) {
    let fifo = on_throwaway_thread(move || {
        let report = apply_rt(&RtSettings {
            fifo_priority: (priority > 0).then_some(priority),
            ..RtSettings::default()
        });
        // SAFETY: plain query of this thread's policy.
        let policy = unsafe { libc::sched_getscheduler(0) };
        let back = libc::sched_param { sched_priority: 0 };
        // SAFETY: `back` is a valid sched_param; pid 0 = this thread. Restores normal
        // scheduling (the thread ends right after anyway).
        unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &back) };
        (report, policy)
    });
    let slack = on_throwaway_thread(|| {
        let report = apply_rt(&RtSettings::default());
        // SAFETY: PR_GET_TIMERSLACK takes no pointer; it returns this thread's slack.
        let slack = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
        (report, slack)
    });
    let none = |what| item(what, Verdict::Warn, "could not be tried (no thread)", None);
    (
        fifo.map_or_else(|| none("SCHED_FIFO"), |(report, policy)| fifo_item(priority, &report, policy)),
        slack.map_or_else(|| none("timer slack"), |(report, slack)| slack_item(&report, slack)),
    )
}

fn fifo_item(priority: i32, report: &RtReport, policy: i32) -> CheckItem {
    let rtprio = rlimit(libc::RLIMIT_RTPRIO).map_or_else(|| "?".to_owned(), |(cur, _)| limit_text(cur));
    if priority == 0 {
        return item(
            "SCHED_FIFO",
            Verdict::Warn,
            "off in the scenario (rt.fifo_priority = 0): the loop competes with every normal thread",
            Some("set rt.fifo_priority (e.g. 80)"),
        );
    }
    match report.items.iter().find(|i| i.name == "sched_fifo") {
        Some(i) if i.applied && policy == libc::SCHED_FIFO => item(
            "SCHED_FIFO",
            Verdict::Ok,
            format!("priority {priority} granted (RLIMIT_RTPRIO {rtprio}{})", if is_root() { ", root" } else { "" }),
            None,
        ),
        Some(i) => item(
            "SCHED_FIFO",
            Verdict::Refused,
            format!("priority {priority}: {} (RLIMIT_RTPRIO {rtprio})", i.reason),
            Some(
                "run as root, or grant CAP_SYS_NICE (sudo setcap cap_sys_nice+ep target/release/plant-sim \
                 target/release/controller), or raise RLIMIT_RTPRIO (ulimit -r 99; /etc/security/limits.conf: \
                 <user> - rtprio 99); in a container: --cap-add SYS_NICE",
            ),
        ),
        None => item("SCHED_FIFO", Verdict::Warn, format!("priority {priority}: not tried"), None),
    }
}

fn slack_item(report: &RtReport, slack: i32) -> CheckItem {
    let set = report.items.iter().find(|i| i.name == "timer_slack");
    match set {
        Some(i) if i.applied && slack == 1 => item(
            "timer slack",
            Verdict::Ok,
            "1 ns (set with PR_SET_TIMERSLACK, read back with PR_GET_TIMERSLACK): sleeps are not coalesced",
            None,
        ),
        Some(i) if i.applied => item(
            "timer slack",
            Verdict::Warn,
            format!("set to 1 ns, but reads back {slack} ns: sleeps may wake up to that late"),
            Some("check for a seccomp or LSM policy rewriting prctl"),
        ),
        Some(i) => item(
            "timer slack",
            Verdict::Refused,
            format!("1 ns: {}", i.reason),
            Some("without it every sleep of a normal thread wakes up to 50 µs late; allow prctl(PR_SET_TIMERSLACK)"),
        ),
        None => item("timer slack", Verdict::Warn, "not tried", None),
    }
}

fn throttling() -> CheckItem {
    let runtime = read_sys("/proc/sys/kernel/sched_rt_runtime_us").and_then(|s| s.parse::<i64>().ok());
    let period = read_sys("/proc/sys/kernel/sched_rt_period_us").and_then(|s| s.parse::<i64>().ok());
    match (runtime, period) {
        (Some(-1), _) => item(
            "RT throttling",
            Verdict::Warn,
            "off (sched_rt_runtime_us = -1): a runaway SCHED_FIFO thread can hang its core for good",
            Some("echo 950000 > /proc/sys/kernel/sched_rt_runtime_us (the default) unless you need it off"),
        ),
        (Some(rt), Some(p)) if p > 0 => {
            let share = 100.0 * rt as f64 / p as f64;
            let detail = format!(
                "sched_rt_runtime_us {rt} of sched_rt_period_us {p} ({share:.0} %): a SCHED_FIFO thread that \
                 never sleeps is parked {} ms every {} ms; servo-loop's FIFO loops sleep part of every period",
                (p - rt) / 1000,
                p / 1000
            );
            if share < 50.0 {
                item(
                    "RT throttling",
                    Verdict::Warn,
                    detail,
                    Some("echo 950000 > /proc/sys/kernel/sched_rt_runtime_us"),
                )
            } else {
                item("RT throttling", Verdict::Ok, detail, None)
            }
        }
        _ => item(
            "RT throttling",
            Verdict::Warn,
            "/proc/sys/kernel/sched_rt_runtime_us or sched_rt_period_us cannot be read",
            None,
        ),
    }
}

fn mlockall(wanted: bool) -> CheckItem {
    let limit = rlimit(libc::RLIMIT_MEMLOCK);
    let limit_s = limit.map_or_else(
        || "?".to_owned(),
        |(cur, _)| if cur == libc::RLIM_INFINITY { limit_text(cur) } else { format!("{} KiB", cur / 1024) },
    );
    // SAFETY: mlockall takes flags only; munlockall undoes it at once (this process locks
    // nothing else).
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT) };
    let err = std::io::Error::last_os_error();
    if rc == 0 {
        // SAFETY: no arguments.
        unsafe { libc::munlockall() };
    }
    let hint_limit = "ulimit -l unlimited (or memlock in /etc/security/limits.conf), or grant CAP_IPC_LOCK";
    if rc != 0 {
        return item(
            "mlockall",
            Verdict::Refused,
            format!("MCL_CURRENT: {err} (RLIMIT_MEMLOCK {limit_s})"),
            Some(hint_limit),
        );
    }
    let unlimited = is_root() || limit.is_some_and(|(cur, _)| cur == libc::RLIM_INFINITY);
    match (wanted, unlimited) {
        (false, _) => item(
            "mlockall",
            Verdict::Warn,
            "permitted, but off in the scenario (rt.lock_memory = false): a page fault can cost a period",
            Some("set rt.lock_memory = true"),
        ),
        (true, true) => item(
            "mlockall",
            Verdict::Ok,
            format!(
                "MCL_CURRENT locked and unlocked again (RLIMIT_MEMLOCK {}{})",
                limit_s,
                if is_root() { ", root: no limit applies" } else { "" }
            ),
            None,
        ),
        (true, false) => item(
            "mlockall",
            Verdict::Warn,
            format!(
                "permitted now, but RLIMIT_MEMLOCK is {limit_s}: a loop process whose locked memory \
                 grows past it fails to allocate"
            ),
            Some(hint_limit),
        ),
    }
}

/// Whether the CPU says it runs under a hypervisor (the `hypervisor` flag).
pub fn is_virtual_machine() -> bool {
    std::fs::read_to_string("/proc/cpuinfo")
        .map(|t| t.lines().any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor")))
        .unwrap_or(false)
}

fn governor(opts: &CheckOptions) -> CheckItem {
    let mut found: Vec<(usize, String)> = Vec::new();
    for core in allowed_cores() {
        if let Some(g) = read_sys(&format!("/sys/devices/system/cpu/cpu{core}/cpufreq/scaling_governor")) {
            found.push((core, g));
        }
    }
    if found.is_empty() {
        let why = if is_virtual_machine() {
            "a virtual machine: the host sets the frequency"
        } else {
            "no cpufreq driver loaded, or a fixed-frequency CPU"
        };
        return item(
            "CPU governor",
            Verdict::Warn,
            format!("cannot be checked: no /sys/devices/system/cpu/cpu*/cpufreq ({why})"),
            Some("nothing to do here; on bare metal: cpupower frequency-set -g performance"),
        );
    }
    let loop_cores: Vec<usize> =
        [opts.rt.plant_core, opts.rt.controller_core].into_iter().flatten().collect();
    let slow: Vec<String> = found
        .iter()
        .filter(|(c, g)| g != "performance" && (loop_cores.is_empty() || loop_cores.contains(c)))
        .map(|(c, g)| format!("cpu{c} {g}"))
        .collect();
    let all: Vec<String> = found.iter().map(|(c, g)| format!("cpu{c} {g}")).collect();
    if slow.is_empty() {
        item("CPU governor", Verdict::Ok, all.join(", "), None)
    } else {
        item(
            "CPU governor",
            Verdict::Warn,
            format!("{}: the loop's cores may clock down between periods", slow.join(", ")),
            Some("cpupower frequency-set -g performance"),
        )
    }
}

fn dma_latency() -> CheckItem {
    const PATH: &str = "/dev/cpu_dma_latency";
    if std::fs::metadata(PATH).is_err() {
        return item(
            "/dev/cpu_dma_latency",
            Verdict::Warn,
            "absent: deep C-states cannot be held off from user space",
            Some("a kernel with CONFIG_CPU_IDLE / PM QoS; or limit C-states on the kernel command line"),
        );
    }
    // Opening registers a request at the default (no limit) until something is written; it is
    // closed right away, so nothing changes.
    match std::fs::OpenOptions::new().write(true).open(PATH) {
        Ok(_) => item(
            "/dev/cpu_dma_latency",
            Verdict::Ok,
            "exists, writable: a process that writes 0 and keeps it open holds the CPUs out of deep \
             C-states (servo-loop does not hold it; on a VM the host's idle states decide)",
            None,
        ),
        Err(e) => item(
            "/dev/cpu_dma_latency",
            Verdict::Warn,
            format!("exists, not writable: {e}"),
            Some("run as root, or a udev rule granting write access to the loop's user"),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse_and_print() {
        assert_eq!(parse_cpu_list("0-1\n"), [0, 1]);
        assert_eq!(parse_cpu_list("0,2-4,7"), [0, 2, 3, 4, 7]);
        assert!(parse_cpu_list("").is_empty());
        assert!(parse_cpu_list("x-y").is_empty());
        assert_eq!(cpu_list(&[0, 1, 2, 5, 7, 8]), "0-2,5,7-8");
        assert_eq!(cpu_list(&[]), "none");
    }

    #[test]
    fn every_item_is_reported_and_an_impossible_core_is_refused_by_name() {
        let rt = common::config::RtConfig {
            plant_core: Some(10_000),
            controller_core: Some(0),
            fifo_priority: 80,
            lock_memory: true,
            break_us: None,
        };
        let opts = CheckOptions { scenario: "t".into(), rt };
        let items = check(&opts);
        let names: Vec<&str> = items.iter().map(|i| i.item).collect();
        assert_eq!(
            names,
            [
                "cores",
                "isolated cores",
                "plant core",
                "controller core",
                "SCHED_FIFO",
                "RT throttling",
                "mlockall",
                "timer slack",
                "CPU governor",
                "/dev/cpu_dma_latency"
            ]
        );
        let plant = &items[2];
        assert_eq!(plant.verdict, Verdict::Refused);
        assert!(plant.detail.starts_with("core 10000 for plant-sim: not available"), "{}", plant.detail);
        assert!(plant.hint.as_deref().is_some_and(|h| h.contains("rt.plant_core")));
        // This process is left as it was.
        // SAFETY: plain query of this thread's policy.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
    }
}
