//! Real-time helpers (Linux): the monotonic clock, absolute-deadline waits, a periodic clock that
//! survives overruns, and the process settings a loop asks the OS for (core, SCHED_FIFO,
//! mlockall, timer slack), each reported as applied or refused rather than assumed, and the
//! cores this process may run on ([`allowed_cores`]).
//!
//! Platform facts these are built around (measured on the 2-core VM, see `docs/design.md`):
//! - without SCHED_FIFO every sleep wakes ≈ 50 µs late unless the timer slack is 1 ns, hence
//!   [`apply_rt`] always sets it;
//! - a SCHED_FIFO thread that spins 100 % is throttled by the kernel (parked ≈ 50 ms per second):
//!   under FIFO use [`WaitStrategy::Hybrid`] or [`WaitStrategy::Sleep`], spin only under normal
//!   scheduling;
//! - iceoryx2 WaitSet timeouts round up to 1 ms: the loop clock is `clock_nanosleep` on
//!   `CLOCK_MONOTONIC` with `TIMER_ABSTIME`, an absolute deadline that cannot drift;
//! - the hypervisor steals the CPU for 1–50 ms now and then: [`PeriodicClock`] counts the
//!   periods it missed and stays on its grid instead of bursting to catch up.
//!
//! All timestamps are `CLOCK_MONOTONIC` nanoseconds, comparable across processes.
#![allow(
    unsafe_code,
    reason = "libc calls for core pinning, the affinity set, SCHED_FIFO, mlockall, timer slack, clock_nanosleep"
)]

use core::fmt;

const NS_PER_S: u64 = 1_000_000_000;

/// Now, in `CLOCK_MONOTONIC` nanoseconds (vDSO: no system call, no allocation).
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux, so
    // the call cannot fail and its return value carries no information.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    // CLOCK_MONOTONIC is never negative.
    ts.tv_sec as u64 * NS_PER_S + ts.tv_nsec as u64
}

/// CPU time this process has used so far, every thread's (ended ones too), in nanoseconds
/// (`CLOCK_PROCESS_CPUTIME_ID`): what a process reports of its own cost.
pub fn process_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; the clock exists on every Linux since 2.6.
    unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    ts.tv_sec.max(0) as u64 * NS_PER_S + ts.tv_nsec.max(0) as u64
}

/// Sleeps until `CLOCK_MONOTONIC` reaches `deadline_ns` (returns at once if it has).
///
/// `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`: an absolute deadline, so the time spent
/// before the call, or in a signal handler (EINTR, retried here), does not shift the wake-up.
/// Never returns before the deadline.
#[inline]
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / NS_PER_S) as libc::time_t,
        tv_nsec: (deadline_ns % NS_PER_S) as libc::c_long,
    };
    loop {
        // SAFETY: `ts` is a valid timespec with 0 <= tv_nsec < 1e9; the remainder pointer may be
        // null with TIMER_ABSTIME.
        let rc = unsafe {
            libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &ts, core::ptr::null_mut())
        };
        // clock_nanosleep returns the error number itself (it does not set errno). Only EINTR is
        // possible with these arguments; retry it with the same absolute deadline.
        if rc != libc::EINTR {
            return;
        }
    }
}

/// How a loop waits for its next deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitStrategy {
    /// Busy-poll the clock: the lowest wake latency, a whole core burnt. Under SCHED_FIFO the
    /// kernel throttles a thread that never sleeps; use it under normal scheduling only.
    Spin,
    /// Sleep until `spin_margin_ns` before the deadline, then busy-poll: sleep wake-up latency is
    /// absorbed by the margin, and the thread sleeps part of every period (safe under FIFO).
    Hybrid {
        /// How long before the deadline the sleep ends (ns).
        spin_margin_ns: u64,
    },
    /// `clock_nanosleep` to the deadline: no CPU burnt, wakes tens of µs late.
    Sleep,
}

impl WaitStrategy {
    /// Spin margin of the default hybrid strategy, about the p90 of how late an absolute
    /// `clock_nanosleep` with 1 ns timer slack wakes on the 2-core VM (measured: p50 ≈ 20–35 µs,
    /// p90 ≈ 25–50 µs, p99 ≈ 60–140 µs; later when the VM is idle than when it is busy). So about
    /// nine hybrid waits in ten end on time and the rest wake late, which the loop counts; a
    /// larger margin buys little and tends to [`WaitStrategy::Spin`].
    pub const DEFAULT_SPIN_MARGIN_NS: u64 = 50_000;
}

impl Default for WaitStrategy {
    /// [`WaitStrategy::Hybrid`] with [`WaitStrategy::DEFAULT_SPIN_MARGIN_NS`].
    fn default() -> Self {
        Self::Hybrid { spin_margin_ns: Self::DEFAULT_SPIN_MARGIN_NS }
    }
}

/// Waits until `deadline_ns` with `strategy`; returns the clock reading at wake-up (≥ deadline).
///
/// No allocation, no system call but the clock's (vDSO reads, `clock_nanosleep`).
#[inline]
pub fn wait_until_ns(deadline_ns: u64, strategy: WaitStrategy) -> u64 {
    match strategy {
        WaitStrategy::Sleep => {
            sleep_until_ns(deadline_ns);
            monotonic_ns()
        }
        WaitStrategy::Spin => spin_until_ns(deadline_ns),
        WaitStrategy::Hybrid { spin_margin_ns } => {
            let sleep_until = deadline_ns.saturating_sub(spin_margin_ns);
            if monotonic_ns() < sleep_until {
                sleep_until_ns(sleep_until);
            }
            spin_until_ns(deadline_ns)
        }
    }
}

#[inline]
fn spin_until_ns(deadline_ns: u64) -> u64 {
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return now;
        }
        core::hint::spin_loop();
    }
}

/// Idle polls of a lockstep wait between two yields (about a µs of spinning).
pub const LOCKSTEP_YIELD_EVERY: u32 = 32;

/// One idle poll of a lockstep wait (`polls` counts them): a spin hint, and every
/// [`LOCKSTEP_YIELD_EVERY`]th poll the CPU given away (`sched_yield`). Lockstep runs unpinned
/// under normal scheduling, so its peer may wait on this very core: without the yield each
/// handoff costs the peer a scheduler time slice (ms), and a run beside a CPU load took seconds
/// instead of a fifth of one. With the core to itself the yield returns at once. Never in
/// realtime, where a spinning loop thread owns its core.
#[inline]
pub fn lockstep_idle(polls: u32) {
    if polls.is_multiple_of(LOCKSTEP_YIELD_EVERY) {
        std::thread::yield_now();
    } else {
        core::hint::spin_loop();
    }
}

/// One period of a [`PeriodicClock`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// The absolute deadline this wait was for (`start + k·period`).
    pub deadline_ns: u64,
    /// When the wait returned (≥ `deadline_ns`).
    pub wake_ns: u64,
    /// Deadlines after `deadline_ns` that had already passed at wake-up and were skipped.
    pub overrun_periods: u64,
}

impl Tick {
    /// Wake-up latency: `wake_ns − deadline_ns` (cyclictest's "latency").
    pub fn late_ns(&self) -> u64 {
        self.wake_ns - self.deadline_ns
    }

    /// Whether periods were skipped before this one.
    pub fn is_overrun(&self) -> bool {
        self.overrun_periods > 0
    }
}

/// A clock with deadlines on a fixed grid `start + k·period`, as a drive's sync interrupt.
///
/// After an overrun (the wake-up came after the *next* deadline) the missed periods are skipped
/// and counted, not made up in a burst, and the grid is kept: every deadline stays
/// `start + k·period`, so the loop's phase never drifts.
#[derive(Debug, Clone)]
pub struct PeriodicClock {
    start_ns: u64,
    period_ns: u64,
    next_deadline_ns: u64,
}

impl PeriodicClock {
    /// A clock whose first deadline is `start_ns`, then every `period_ns`.
    ///
    /// # Panics
    /// If `period_ns` is 0 (a configuration validated at start-up never asks for it).
    pub fn new(start_ns: u64, period_ns: u64) -> Self {
        assert!(period_ns > 0, "PeriodicClock period must be positive");
        Self { start_ns, period_ns, next_deadline_ns: start_ns }
    }

    /// The period (ns).
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The grid origin: the first deadline (ns).
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// The deadline the next [`Self::wait`] waits for (ns).
    pub fn next_deadline_ns(&self) -> u64 {
        self.next_deadline_ns
    }

    /// Waits for the next deadline with `strategy` and advances to the one after it, skipping
    /// (and counting in [`Tick::overrun_periods`]) any that passed before the wake-up.
    #[inline]
    pub fn wait(&mut self, strategy: WaitStrategy) -> Tick {
        let deadline_ns = self.next_deadline_ns;
        let wake_ns = wait_until_ns(deadline_ns, strategy);
        let (overrun_periods, next) = advance(deadline_ns, self.period_ns, wake_ns);
        self.next_deadline_ns = next;
        Tick { deadline_ns, wake_ns, overrun_periods }
    }
}

/// After serving `deadline` at `wake`: how many later grid deadlines already passed (strictly
/// before `wake`), and the first grid deadline not passed.
#[inline]
fn advance(deadline_ns: u64, period_ns: u64, wake_ns: u64) -> (u64, u64) {
    let late = wake_ns.saturating_sub(deadline_ns);
    // Deadlines deadline + j·period with j ≥ 1 and deadline + j·period < wake.
    let skipped = if late == 0 { 0 } else { (late - 1) / period_ns };
    (skipped, deadline_ns + (skipped + 1) * period_ns)
}

/// What a process asks of the OS for its loop thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtSettings {
    /// Pin the calling thread to this core (threads it spawns later inherit it).
    pub core: Option<usize>,
    /// Run the calling thread under SCHED_FIFO at this priority (1..=99).
    pub fifo_priority: Option<i32>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`: no page fault in the loop (whole process).
    pub lock_memory: bool,
}

impl RtSettings {
    /// A loop process's settings from the scenario's `[rt]`, in `mode`:
    /// - realtime: its `core`, mlockall, and SCHED_FIFO only where the loop `sleeps` part of
    ///   every period. A FIFO thread that never sleeps is throttled by the kernel (RT throttling:
    ///   50 ms lost in each second) and starves its core, so the `spin` wait runs under normal
    ///   scheduling.
    /// - lockstep: mlockall only — no FIFO (the loop spins) and no pinning. A lockstep run has no
    ///   deadline to gain from a core of its own, and a process pinned to a core that a real-time
    ///   thread holds cannot leave it: beside a realtime run whose FIFO controller spun on core 0,
    ///   the lockstep controller pinned there got the CPU for one step in up to 1 s, and the
    ///   driver declared it gone after 5 s (issue 22's "lockstep stall"). Unpinned, it moves.
    pub const fn for_loop(
        rt: &crate::config::RtConfig,
        core: Option<usize>,
        mode: crate::cli::Mode,
        sleeps: bool,
    ) -> Self {
        let realtime = matches!(mode, crate::cli::Mode::Realtime);
        Self {
            core: if realtime { core } else { None },
            fifo_priority: if realtime && sleeps && rt.fifo_priority > 0 {
                Some(rt.fifo_priority)
            } else {
                None
            },
            lock_memory: rt.lock_memory,
        }
    }
}

/// One setting [`apply_rt`] tried.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RtItem {
    /// Which setting: `"timer_slack"`, `"core"`, `"mlockall"`, `"sched_fifo"`.
    pub name: &'static str,
    /// What was asked, for people: `"core 7"`, `"SCHED_FIFO 80"`, `"timer slack 1 ns"`.
    pub requested: String,
    /// Whether the OS applied it.
    pub applied: bool,
    /// Why not, when refused: the errno name (`"EPERM"`) or the rule broken
    /// (`"not available: 2 cores"`); empty when applied.
    pub reason: String,
}

/// What [`apply_rt`] got from the OS, setting by setting, for the log and the JSON report.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RtReport {
    /// Every setting tried, in the order tried.
    pub items: Vec<RtItem>,
}

impl RtReport {
    /// Whether every setting tried was applied.
    pub fn is_fully_applied(&self) -> bool {
        self.items.iter().all(|item| item.applied)
    }

    /// The settings the OS refused.
    pub fn refused(&self) -> impl Iterator<Item = &RtItem> {
        self.items.iter().filter(|item| !item.applied)
    }

    /// One line naming what was refused, or `None` if nothing was, e.g.
    /// `controller: real-time settings refused: SCHED_FIFO 80 (EPERM), core 7 (not available: 2 cores)`.
    ///
    /// The loop still runs without them (timing is measured and reported either way), so this is
    /// a warning, printed once at start-up.
    pub fn warning_line(&self, process_name: &str) -> Option<String> {
        let refused: Vec<String> =
            self.refused().map(|item| format!("{} ({})", item.requested, item.reason)).collect();
        if refused.is_empty() {
            return None;
        }
        Some(format!("{process_name}: real-time settings refused: {}", refused.join(", ")))
    }
}

impl fmt::Display for RtReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, item) in self.items.iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            match item.applied {
                true => write!(f, "{}: applied", item.requested)?,
                false => write!(f, "{}: refused ({})", item.requested, item.reason)?,
            }
        }
        Ok(())
    }
}

/// Applies `settings` to the calling thread (mlockall: to the process) where the OS permits,
/// and reports each one. Timer slack 1 ns is always tried. Call once, at start-up, on the loop
/// thread, before building ports, so memory locked and inherited affinity cover them.
///
/// Order: timer slack, core, mlockall, SCHED_FIFO last, so a thread that gets FIFO has already
/// been moved to its core.
pub fn apply_rt(settings: &RtSettings) -> RtReport {
    let mut items = Vec::with_capacity(4);
    items.push(set_timer_slack());
    if let Some(core) = settings.core {
        items.push(pin_to_core(core));
    }
    if settings.lock_memory {
        items.push(lock_memory());
    }
    if let Some(priority) = settings.fifo_priority {
        items.push(set_fifo(priority));
    }
    RtReport { items }
}

fn item(name: &'static str, requested: String, result: Result<(), String>) -> RtItem {
    match result {
        Ok(()) => RtItem { name, requested, applied: true, reason: String::new() },
        Err(reason) => RtItem { name, requested, applied: false, reason },
    }
}

/// PR_SET_TIMERSLACK 1 ns: the kernel otherwise delays (coalesces) a normal thread's timer
/// wake-ups by up to 50 µs. (0 would mean "reset to the default", hence 1.)
fn set_timer_slack() -> RtItem {
    // SAFETY: PR_SET_TIMERSLACK takes an unsigned long by value; the unused arguments are 0.
    let rc = unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    item("timer_slack", "timer slack 1 ns".to_owned(), if rc == 0 { Ok(()) } else { Err(last_errno()) })
}

/// Cores this process may run on (its affinity set), sorted.
pub fn allowed_cores() -> Vec<usize> {
    // SAFETY: cpu_set_t is plain data; all-zero is the empty set.
    let mut set: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    // SAFETY: `set` is a valid, writable cpu_set_t of the size given; pid 0 = this thread.
    if unsafe { libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut set) } != 0 {
        return Vec::new();
    }
    let max = 8 * core::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: every index is below the set's size.
    (0..max).filter(|&c| unsafe { libc::CPU_ISSET(c, &set) }).collect()
}

fn pin_to_core(core: usize) -> RtItem {
    item("core", format!("core {core}"), try_pin_to_core(core))
}

fn try_pin_to_core(core: usize) -> Result<(), String> {
    // SAFETY: cpu_set_t is plain data; all-zero is the empty set.
    let mut allowed: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    // SAFETY: `allowed` is a valid, writable cpu_set_t of the size given; pid 0 = this thread.
    let rc = unsafe { libc::sched_getaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &mut allowed) };
    if rc != 0 {
        return Err(last_errno());
    }
    // SAFETY: `allowed` was filled by sched_getaffinity.
    let available = unsafe { libc::CPU_COUNT(&allowed) };
    // CPU_ISSET indexes past the set's end (a panic) for core >= CPU_SETSIZE: check it first.
    let max_cores = 8 * core::mem::size_of::<libc::cpu_set_t>();
    // SAFETY: core < max_cores, within the set.
    if core >= max_cores || !unsafe { libc::CPU_ISSET(core, &allowed) } {
        return Err(format!("not available: {available} cores"));
    }
    // SAFETY: as above.
    let mut wanted: libc::cpu_set_t = unsafe { core::mem::zeroed() };
    // SAFETY: core < max_cores.
    unsafe { libc::CPU_SET(core, &mut wanted) };
    // SAFETY: `wanted` is a valid cpu_set_t of the size given; pid 0 = this thread.
    let rc = unsafe { libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &wanted) };
    if rc != 0 {
        return Err(last_errno());
    }
    Ok(())
}

fn lock_memory() -> RtItem {
    // SAFETY: mlockall takes flags only.
    let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
    item("mlockall", "mlockall".to_owned(), if rc == 0 { Ok(()) } else { Err(last_errno()) })
}

fn set_fifo(priority: i32) -> RtItem {
    item("sched_fifo", format!("SCHED_FIFO {priority}"), try_set_fifo(priority))
}

fn try_set_fifo(priority: i32) -> Result<(), String> {
    // SAFETY: plain queries of the policy's static range.
    let (min, max) = unsafe {
        (libc::sched_get_priority_min(libc::SCHED_FIFO), libc::sched_get_priority_max(libc::SCHED_FIFO))
    };
    if priority < min || priority > max {
        return Err(format!("out of range {min}..={max}"));
    }
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: `param` is a valid sched_param; pid 0 = the calling thread on Linux.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc != 0 {
        return Err(last_errno());
    }
    Ok(())
}

/// The errno of the last failed call, by name (what `man` pages and users search for).
fn last_errno() -> String {
    let err = std::io::Error::last_os_error();
    let name = match err.raw_os_error() {
        Some(libc::EPERM) => "EPERM",
        Some(libc::EINVAL) => "EINVAL",
        Some(libc::ENOMEM) => "ENOMEM",
        Some(libc::EAGAIN) => "EAGAIN",
        Some(libc::ESRCH) => "ESRCH",
        Some(libc::EFAULT) => "EFAULT",
        Some(libc::EACCES) => "EACCES",
        Some(libc::ENOSYS) => "ENOSYS",
        _ => return err.to_string(),
    };
    name.to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    const STRATEGIES: [WaitStrategy; 3] =
        [WaitStrategy::Spin, WaitStrategy::Hybrid { spin_margin_ns: 20_000 }, WaitStrategy::Sleep];

    #[test]
    fn monotonic_clock_never_goes_back() {
        let mut last = monotonic_ns();
        for _ in 0..10_000 {
            let now = monotonic_ns();
            assert!(now >= last);
            last = now;
        }
    }

    #[test]
    fn sleep_until_never_returns_before_its_deadline() {
        for _ in 0..200 {
            let deadline = monotonic_ns() + 30_000;
            sleep_until_ns(deadline);
            assert!(monotonic_ns() >= deadline);
        }
        // A deadline in the past returns at once (no assertion on how fast: a noisy machine).
        sleep_until_ns(0);
        sleep_until_ns(monotonic_ns() - 1);
    }

    #[test]
    fn every_strategy_wakes_at_or_after_the_deadline() {
        for strategy in STRATEGIES {
            for _ in 0..100 {
                let deadline = monotonic_ns() + 40_000;
                let wake = wait_until_ns(deadline, strategy);
                assert!(wake >= deadline, "{strategy:?}");
                assert!(monotonic_ns() >= wake);
            }
            assert!(wait_until_ns(0, strategy) > 0);
        }
        // A margin larger than the time left spins only.
        let deadline = monotonic_ns() + 10_000;
        assert!(wait_until_ns(deadline, WaitStrategy::Hybrid { spin_margin_ns: u64::MAX }) >= deadline);
    }

    #[test]
    fn advance_skips_only_deadlines_strictly_passed() {
        // deadline 1000, period 100: the next deadline is 1100.
        assert_eq!(advance(1000, 100, 1000), (0, 1100));
        assert_eq!(advance(1000, 100, 1099), (0, 1100));
        assert_eq!(advance(1000, 100, 1100), (0, 1100)); // 1100 is now, not missed
        assert_eq!(advance(1000, 100, 1101), (1, 1200));
        assert_eq!(advance(1000, 100, 1350), (3, 1400));
        assert_eq!(advance(1000, 100, 999), (0, 1100)); // cannot happen; treated as on time
    }

    #[test]
    fn clock_deadlines_stay_on_the_grid() {
        let period = 200_000;
        let start = monotonic_ns() + period;
        let mut clock = PeriodicClock::new(start, period);
        let mut last: Option<Tick> = None;
        for _ in 0..20 {
            let tick = clock.wait(WaitStrategy::Sleep);
            assert!(tick.wake_ns >= tick.deadline_ns);
            assert_eq!((tick.deadline_ns - start) % period, 0);
            if let Some(last) = last {
                // The periods the previous wake-up found already passed are skipped.
                assert_eq!(tick.deadline_ns, last.deadline_ns + (last.overrun_periods + 1) * period);
            }
            assert!(clock.next_deadline_ns() >= tick.wake_ns);
            last = Some(tick);
        }
    }

    #[test]
    fn an_injected_overrun_is_counted_and_the_grid_kept() {
        let period = 1_000_000;
        // Start 5.5 periods in the past: deadlines start+1..start+5 have passed.
        let start = monotonic_ns() - 5 * period - period / 2;
        let mut clock = PeriodicClock::new(start, period);
        let tick = clock.wait(WaitStrategy::Hybrid { spin_margin_ns: 50_000 });
        assert_eq!(tick.deadline_ns, start);
        assert!(tick.overrun_periods >= 5, "{tick:?}");
        assert!(tick.is_overrun());
        assert_eq!(clock.next_deadline_ns(), start + (tick.overrun_periods + 1) * period);
        assert!(clock.next_deadline_ns() > tick.wake_ns);

        // On time again, then a stall of 3.5 periods inside the loop body.
        let on_time = clock.wait(WaitStrategy::Sleep);
        assert_eq!((on_time.deadline_ns - start) % period, 0);
        let due = clock.next_deadline_ns();
        std::thread::sleep(std::time::Duration::from_nanos(3 * period + period / 2));
        let late = clock.wait(WaitStrategy::Spin);
        assert_eq!(late.deadline_ns, due);
        assert!(late.overrun_periods >= 2, "{late:?}");
        assert!(late.late_ns() > 2 * period);
        assert_eq!(clock.next_deadline_ns(), due + (late.overrun_periods + 1) * period);
        assert_eq!((clock.next_deadline_ns() - start) % period, 0);
        assert!(clock.next_deadline_ns() > late.wake_ns);
    }

    #[test]
    #[should_panic(expected = "period must be positive")]
    fn a_zero_period_is_a_bug() {
        let _ = PeriodicClock::new(0, 0);
    }

    #[test]
    fn timer_slack_is_always_set_to_one_ns() {
        let report = apply_rt(&RtSettings::default());
        assert_eq!(report.items.len(), 1);
        assert_eq!(report.items[0].name, "timer_slack");
        assert!(report.is_fully_applied(), "{report}");
        assert_eq!(report.warning_line("test"), None);
        // SAFETY: PR_GET_TIMERSLACK takes no pointer; it returns the slack of this thread.
        let slack = unsafe { libc::prctl(libc::PR_GET_TIMERSLACK, 0, 0, 0, 0) };
        assert_eq!(slack, 1);
    }

    #[test]
    fn an_impossible_core_is_refused_with_a_reason() {
        let report = apply_rt(&RtSettings { core: Some(10_000), ..RtSettings::default() });
        let core = report.items.iter().find(|item| item.name == "core").unwrap();
        assert!(!core.applied);
        assert_eq!(core.requested, "core 10000");
        assert!(core.reason.starts_with("not available: "), "{}", core.reason);
        let line = report.warning_line("controller").unwrap();
        assert!(
            line.starts_with("controller: real-time settings refused: core 10000 (not available: "),
            "{line}"
        );
    }

    #[test]
    fn an_allowed_core_is_applied() {
        // The first core this thread may run on (in a thread of its own: affinity is inherited).
        std::thread::spawn(|| {
            let cores = core_affinity::get_core_ids().unwrap_or_default();
            let Some(first) = cores.first() else { return };
            let report = apply_rt(&RtSettings { core: Some(first.id), ..RtSettings::default() });
            assert!(report.is_fully_applied(), "{report}");
        })
        .join()
        .unwrap();
    }

    #[test]
    fn a_fifo_priority_out_of_range_is_refused_before_asking() {
        let report = apply_rt(&RtSettings { fifo_priority: Some(1000), ..RtSettings::default() });
        let fifo = report.items.iter().find(|item| item.name == "sched_fifo").unwrap();
        assert!(!fifo.applied);
        assert_eq!(fifo.reason, "out of range 1..=99");
        // SAFETY: plain query of this thread's policy.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, libc::SCHED_OTHER);
    }

    #[test]
    fn the_warning_line_names_every_refusal() {
        let report = RtReport {
            items: vec![
                item("timer_slack", "timer slack 1 ns".into(), Ok(())),
                item("sched_fifo", "SCHED_FIFO 80".into(), Err("EPERM".into())),
                item("core", "core 7".into(), Err("not available: 2 cores".into())),
            ],
        };
        assert_eq!(
            report.warning_line("controller").unwrap(),
            "controller: real-time settings refused: SCHED_FIFO 80 (EPERM), core 7 (not available: 2 cores)"
        );
        assert_eq!(report.refused().count(), 2);
        assert!(report.to_string().starts_with("timer slack 1 ns: applied, SCHED_FIFO 80: refused (EPERM)"));
    }
}
