//! The processes a bench measurement runs in, each started by the bench as
//! `servo-loop bench-peer ROLE …` (a hidden subcommand): the calibration loop, the two sides of a
//! ping-pong, the offline loop (`super::offline`), and the built-in CPU + memory load of
//! `--stress`.
//!
//! Each measuring process applies the real-time settings it is given exactly as the loop's
//! processes do (`common::rt::apply_rt`: timer slack 1 ns, core, mlockall, SCHED_FIFO), in a
//! process of its own, so that a measurement and the loop pay the same costs. It prints
//! `ready <settings as JSON>` once its ports exist, and a measuring one prints
//! `result <PeerResult as JSON>` at the end; errors go to stderr with exit code 1.
#![allow(unsafe_code, reason = "getppid: a bench peer ends when its parent does")]

use super::pingpong;
use super::stats::{histogram, record, Dist};
use super::stress::LoadKind;
use common::rt::{apply_rt, monotonic_ns, PeriodicClock, RtReport, RtSettings, WaitStrategy};
use monitor::report::RtItem;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The real-time settings of a peer, as flags.
#[derive(Debug, Clone, PartialEq, Eq, Default, clap::Args)]
pub struct RtArgs {
    /// Pin to this core.
    #[arg(long)]
    pub core: Option<usize>,
    /// SCHED_FIFO priority (0 = normal scheduling).
    #[arg(long, default_value_t = 0)]
    pub priority: i32,
    /// mlockall(MCL_CURRENT | MCL_FUTURE).
    #[arg(long)]
    pub lock_memory: bool,
}

impl RtArgs {
    /// The command-line form of `settings`.
    pub const fn of(settings: &RtSettings) -> Self {
        Self {
            core: settings.core,
            priority: match settings.fifo_priority {
                Some(p) => p,
                None => 0,
            },
            lock_memory: settings.lock_memory,
        }
    }

    /// As `common::rt` takes them.
    pub(crate) fn settings(&self) -> RtSettings {
        RtSettings {
            core: self.core,
            fifo_priority: (self.priority > 0).then_some(self.priority),
            lock_memory: self.lock_memory,
        }
    }

    /// As flags again, for the command line of a peer.
    pub(crate) fn to_args(&self) -> Vec<String> {
        let mut args = Vec::new();
        if let Some(core) = self.core {
            args.extend(["--core".to_owned(), core.to_string()]);
        }
        args.extend(["--priority".to_owned(), self.priority.to_string()]);
        if self.lock_memory {
            args.push("--lock-memory".to_owned());
        }
        args
    }
}

/// How the two sides of a ping-pong talk and wait.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// iceoryx2 pub/sub, both sides busy-polling (as the loop's plant polls for commands).
    IoxBusy,
    /// iceoryx2 pub/sub, each sample followed by an iceoryx2 event the other side sleeps on.
    IoxEvent,
    /// A Unix domain stream socket, non-blocking, both sides busy-polling.
    UdsBusy,
    /// A Unix domain stream socket, blocking reads (the kernel wakes the reader).
    UdsBlocking,
}

impl Transport {
    /// Every transport, in table order.
    pub(crate) const ALL: [Self; 4] = [Self::IoxBusy, Self::IoxEvent, Self::UdsBusy, Self::UdsBlocking];

    /// Whether both sides sleep between samples: only then may they run under SCHED_FIFO (a
    /// FIFO thread that spins 100 % is throttled by the kernel: docs/design.md, "RT throttling").
    pub(crate) const fn sleeps(self) -> bool {
        matches!(self, Self::IoxEvent | Self::UdsBlocking)
    }

    /// The flag value.
    pub(crate) const fn flag(self) -> &'static str {
        match self {
            Self::IoxBusy => "iox-busy",
            Self::IoxEvent => "iox-event",
            Self::UdsBusy => "uds-busy",
            Self::UdsBlocking => "uds-blocking",
        }
    }
}

/// How the calibration loop waits for its deadlines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum CalibrationWait {
    /// The plant's wait: sleep until a fifth of a period before the deadline, then spin.
    Hybrid,
    /// `clock_nanosleep` to the deadline only (cyclictest's method).
    Sleep,
}

/// A peer's role.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum PeerRole {
    /// The calibration loop: the plant's absolute-deadline clock doing no work.
    Calibrate {
        /// Real-time settings.
        #[command(flatten)]
        rt: RtArgs,
        /// The period (ns).
        #[arg(long)]
        period_ns: u64,
        /// How long to run (s).
        #[arg(long)]
        duration_s: f64,
        /// How to wait.
        #[arg(long, value_enum)]
        wait: CalibrationWait,
    },
    /// The answering side of a ping-pong (the controller's place).
    Echo {
        /// Real-time settings.
        #[command(flatten)]
        rt: RtArgs,
        /// The transport.
        #[arg(long, value_enum)]
        transport: Transport,
        /// The iceoryx2 service prefix, or the socket path.
        #[arg(long)]
        endpoint: String,
    },
    /// The measuring side of a ping-pong (the plant's place).
    Ping {
        /// Real-time settings.
        #[command(flatten)]
        rt: RtArgs,
        /// The transport.
        #[arg(long, value_enum)]
        transport: Transport,
        /// The iceoryx2 service prefix, or the socket path.
        #[arg(long)]
        endpoint: String,
        /// Round trips measured.
        #[arg(long)]
        round_trips: u64,
        /// Round trips before those, not measured.
        #[arg(long)]
        warmup: u64,
    },
    /// The law's step and the offline closed loop against the trajectory alone
    /// (`super::offline`).
    Offline {
        /// Real-time settings.
        #[command(flatten)]
        rt: RtArgs,
        /// The scenario (a built-in name or a file).
        #[arg(long)]
        scenario: String,
        /// Runs of each whole loop (the median is kept).
        #[arg(long, default_value_t = 5)]
        repeats: usize,
    },
    /// A load on one core (a thread per `--kind`), until the bench ends it (or is gone).
    Load {
        /// The core.
        #[arg(long)]
        core: Option<usize>,
        /// The buffer the memory load walks (MiB).
        #[arg(long)]
        mib: usize,
        /// What to load; repeat for several (default: cpu and mem, `--stress`'s).
        #[arg(long = "kind", value_enum)]
        kinds: Vec<LoadKind>,
        /// Where the I/O load writes its file.
        #[arg(long, default_value = ".")]
        dir: std::path::PathBuf,
    },
    /// A real-time hog: a thread named `servo-hog` under SCHED_FIFO on one core that spins for
    /// `spin-ms` every `every-ms`, until the parent is gone (the kernel-trace test's culprit).
    Hog {
        /// The core.
        #[arg(long)]
        core: usize,
        /// Its SCHED_FIFO priority (above the loop's, to take the core from it).
        #[arg(long, default_value_t = 90)]
        priority: i32,
        /// How long each spin lasts (ms).
        #[arg(long, default_value_t = 3.0)]
        spin_ms: f64,
        /// How often a spin starts (ms).
        #[arg(long, default_value_t = 200.0)]
        every_ms: f64,
    },
}

/// What a measuring peer prints at the end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct PeerResult {
    /// The real-time settings and what the OS did with them.
    pub rt: Vec<RtItem>,
    /// The measured distribution (ns): wake-up latency or round trip.
    pub dist: Option<Dist>,
    /// Round trips not answered in time.
    pub lost: u64,
    /// Answers to an earlier round trip, skipped.
    pub stale: u64,
    /// Calibration: periods skipped because a wake-up came after the next deadline.
    pub overrun_periods: u64,
}

/// Why a peer failed.
#[derive(Debug, thiserror::Error)]
pub enum PeerError {
    /// The iceoryx2 side failed.
    #[error(transparent)]
    Iox(#[from] pingpong::IoxError),
    /// A socket or the standard output failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The ping-pong lost too many round trips, or its peer went away.
    #[error("{0}")]
    Protocol(String),
    /// Invalid arguments.
    #[error("{0}")]
    Args(String),
}

impl common::exit::Fault for PeerError {
    /// A peer is started by `servo-loop bench`, never by hand: any failure is the run's.
    fn is_input(&self) -> bool {
        false
    }
}

/// The settings `report` tried, as the report's items of `process`.
pub(crate) fn rt_items(process: &str, report: &RtReport) -> Vec<RtItem> {
    report
        .items
        .iter()
        .map(|i| RtItem {
            process: process.to_owned(),
            setting: i.name.to_owned(),
            applied: i.applied,
            detail: common::status::detail(i),
        })
        .collect()
}

/// Prints `ready …`: the peer's ports exist.
pub(crate) fn announce_ready(rt: &[RtItem]) -> Result<(), PeerError> {
    let json = serde_json::to_string(rt).map_err(|e| PeerError::Protocol(e.to_string()))?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "ready {json}")
        .and_then(|()| out.flush())
        .map_err(|source| PeerError::Io { what: "stdout", source })
}

fn print_result(result: &PeerResult) -> Result<(), PeerError> {
    let json = serde_json::to_string(result).map_err(|e| PeerError::Protocol(e.to_string()))?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "result {json}")
        .and_then(|()| out.flush())
        .map_err(|source| PeerError::Io { what: "stdout", source })
}

/// Whether the process that started this one is gone (this one was re-parented).
pub(crate) struct Parent(libc::pid_t);

impl Parent {
    pub(crate) fn now() -> Self {
        // SAFETY: getppid has no preconditions.
        Self(unsafe { libc::getppid() })
    }

    pub(crate) fn is_gone(&self) -> bool {
        // SAFETY: as above.
        unsafe { libc::getppid() != self.0 }
    }
}

/// Runs a peer role to its end.
pub fn run(role: &PeerRole) -> Result<(), PeerError> {
    common::service::quiet_iceoryx2_logging();
    match role {
        PeerRole::Calibrate { rt, period_ns, duration_s, wait } => {
            let result = calibrate(rt, *period_ns, *duration_s, *wait)?;
            print_result(&result)
        }
        PeerRole::Echo { rt, transport, endpoint } => pingpong::echo(rt, *transport, endpoint),
        PeerRole::Ping { rt, transport, endpoint, round_trips, warmup } => {
            let result = pingpong::ping(rt, *transport, endpoint, *round_trips, *warmup)?;
            print_result(&result)
        }
        PeerRole::Offline { rt, scenario, repeats } => super::offline::peer(rt, scenario, *repeats),
        PeerRole::Load { core, mib, kinds, dir } => load(*core, *mib, kinds, dir),
        PeerRole::Hog { core, priority, spin_ms, every_ms } => hog(*core, *priority, *spin_ms, *every_ms),
    }
}

/// [`PeerRole::Hog`]: the spinning thread has a name of its own, so that a trace names it.
fn hog(core: usize, priority: i32, spin_ms: f64, every_ms: f64) -> Result<(), PeerError> {
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel();
    let thread = {
        let stop = Arc::clone(&stop);
        let spin_ns = (spin_ms * 1e6) as u64;
        let every_ns = (every_ms * 1e6).max(1.0) as u64;
        std::thread::Builder::new().name("servo-hog".into()).spawn(move || {
            let settings = RtSettings { core: Some(core), fifo_priority: Some(priority), lock_memory: false };
            let _ = tx.send(apply_rt(&settings));
            let mut clock = PeriodicClock::new(monotonic_ns() + every_ns, every_ns);
            while !stop.load(Ordering::Relaxed) {
                let tick = clock.wait(WaitStrategy::Sleep);
                while monotonic_ns() < tick.wake_ns + spin_ns {
                    std::hint::spin_loop();
                }
            }
        })
    }
    .map_err(|source| PeerError::Io { what: "hog thread", source })?;
    let report = rx.recv().unwrap_or_default();
    announce_ready(&rt_items("hog", &report))?;
    let parent = Parent::now();
    while !parent.is_gone() {
        std::thread::sleep(Duration::from_millis(50));
    }
    stop.store(true, Ordering::Relaxed);
    let _ = thread.join();
    Ok(())
}

/// The calibration loop: the plant's clock (`PeriodicClock`, absolute deadlines on a fixed
/// grid) with the plant's wait (hybrid, a fifth of a period of spin) or a plain sleep, doing
/// no work; records how late each wake-up is.
fn calibrate(
    rt: &RtArgs,
    period_ns: u64,
    duration_s: f64,
    wait: CalibrationWait,
) -> Result<PeerResult, PeerError> {
    if period_ns == 0 || !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(PeerError::Args(format!(
            "period {period_ns} ns, duration {duration_s} s: both must be > 0"
        )));
    }
    let report = apply_rt(&rt.settings());
    let items = rt_items("calibration", &report);
    let strategy = match wait {
        // The plant's: common::driver's realtime loop waits with period / 5 of spin.
        CalibrationWait::Hybrid => WaitStrategy::Hybrid { spin_margin_ns: period_ns / 5 },
        CalibrationWait::Sleep => WaitStrategy::Sleep,
    };
    let mut h = histogram();
    announce_ready(&items)?;
    let start = monotonic_ns() + 10 * period_ns;
    let end = start + (duration_s * 1e9) as u64;
    let mut clock = PeriodicClock::new(start, period_ns);
    let (mut max, mut overruns) = (0u64, 0u64);
    while clock.next_deadline_ns() < end {
        let tick = clock.wait(strategy);
        let late = tick.late_ns();
        record(&mut h, late);
        max = max.max(late);
        overruns += tick.overrun_periods;
    }
    Ok(PeerResult { rt: items, dist: Dist::of(&h, Some(max)), lost: 0, stale: 0, overrun_periods: overruns })
}

/// The built-in load: a thread per kind — spinning on arithmetic, walking a large buffer (a
/// write per cache line), writing and syncing a file — all on `core`, under normal
/// scheduling, until the bench is gone or kills this process.
fn load(core: Option<usize>, mib: usize, kinds: &[LoadKind], dir: &Path) -> Result<(), PeerError> {
    let report = apply_rt(&RtSettings { core, ..RtSettings::default() });
    let stop = Arc::new(AtomicBool::new(false));
    let kinds = if kinds.is_empty() { &[LoadKind::Cpu, LoadKind::Mem][..] } else { kinds };
    let mut threads = Vec::new();
    for &kind in kinds {
        let stop = Arc::clone(&stop);
        let name = format!("load-{}", kind.name());
        let work: Box<dyn FnOnce() + Send> = match kind {
            LoadKind::Cpu => Box::new(move || {
                let mut x = 1u64;
                while !stop.load(Ordering::Relaxed) {
                    for _ in 0..100_000 {
                        x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
                    }
                }
            }),
            LoadKind::Mem => {
                let len = mib.max(1) << 20;
                Box::new(move || {
                    let mut buf = vec![0u8; len];
                    while !stop.load(Ordering::Relaxed) {
                        for i in (0..len).step_by(64) {
                            buf[i] = buf[i].wrapping_add(1);
                        }
                        std::hint::black_box(&buf);
                    }
                })
            }
            LoadKind::Io => {
                let path = dir.join(format!("servo-load-{}.tmp", std::process::id()));
                Box::new(move || io_load(&path, &stop))
            }
        };
        let thread = std::thread::Builder::new()
            .name(name)
            .spawn(work)
            .map_err(|source| PeerError::Io { what: "load thread", source })?;
        threads.push(thread);
    }
    announce_ready(&rt_items("load", &report))?;
    let parent = Parent::now();
    while !parent.is_gone() {
        std::thread::sleep(Duration::from_millis(100));
    }
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
    Ok(())
}

/// The I/O load: 1 MiB writes with an `fdatasync` after each, the file truncated every 64 MiB
/// (as `stress-ng --hdd` and `--io` do, without stress-ng), to a file unlinked once open. A
/// write that fails ends the load quietly: the bench's table shows what it did.
fn io_load(path: &Path, stop: &AtomicBool) {
    use std::io::Seek;
    let Ok(mut file) = std::fs::File::create(path) else { return };
    // Unlinked at once: the load ends by SIGKILL, and an open file needs no name.
    let _ = std::fs::remove_file(path);
    let block = vec![0x5Au8; 1 << 20];
    let mut written = 0usize;
    while !stop.load(Ordering::Relaxed) {
        if file.write_all(&block).and_then(|()| file.sync_data()).is_err() {
            break;
        }
        written += block.len();
        if written >= 64 << 20 {
            if file.set_len(0).and_then(|()| file.rewind()).is_err() {
                break;
            }
            written = 0;
        }
    }
}
