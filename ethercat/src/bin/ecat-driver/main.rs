//! `ecat-driver`: the servo loop's driver on EtherCAT. An ethercrab MainDevice on `--iface`
//! that takes one CiA 402 drive to OP and "operation enabled" in cyclic synchronous torque
//! (CST), then speaks the driver contract (docs/driver-contract.md) through the driver kit:
//! each period's command becomes target torque, the drive's position, velocity, torque and
//! state become the state sample. `servo-loop run --driver "ecat-driver --iface IF"` and
//! `servo-loop conform --driver …` run it as any driver. Exit codes: 0 ok, 2 invalid input
//! (arguments, scenario, an interface that does not exist, a drive that is not the one
//! expected), 1 failure at run time (no raw socket, no drive answering, the link gone silent).
//!
//! Per period (docs/ethercat.md, "ecat-driver"):
//! - **realtime**: at its deadline the kit reads: one frame (LRW; with DC the drive latched
//!   its inputs at Sync0) carries the outputs held and brings the inputs; the command, when it
//!   comes, goes out at once in a second frame (the contract applies a command on arrival).
//! - **lockstep**: one frame per period, the command's: the emulator runs one period per
//!   output write, and the inputs that come back are the next period's.
//!
//! A frame lost or answered with a short working counter is a lost period (counted, the last
//! inputs repeated); with no frame answered for the SM watchdog's time the drive has cut its
//! torque (the state says the drive is disabled); after `--link-lost-ms` the driver goes safe
//! and exits 1.
//!
//! The parts: `configure.rs` (PRE-OP: identity, profile, mapping, SM watchdog), `group.rs`
//! (the group to OP and its cyclic frame), `bus.rs` (the kit's `Driver`), `stats.rs` (the
//! figures); this file is the command line and the order of it all.

mod bus;
mod configure;
mod group;
mod stats;

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use bus::{Bus, BusSettings, Handover};
use clap::{Parser, ValueEnum};
use common::cli::{LoopArgs, Mode};
use common::config::Scenario;
use common::driver::{run_driver, DriverOptions};
use common::exit::{fail, InputError};
use configure::{configure, run_err, StartError};
use ethercrab::std::ethercat_now;
use ethercrab::{MainDevice, MainDeviceConfig, PduStorage, Timeouts};

/// Counts allocations, so a run can prove its loop makes none (`common::alloc_count`).
#[global_allocator]
static ALLOC: common::alloc_count::CountingAllocator = common::alloc_count::CountingAllocator;

const PROCESS: &str = "ecat-driver";
const MAX_SUBDEVICES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);
const MAX_FRAMES: usize = 16;
const PDI_LEN: usize = 256;
static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();

/// Start-up's patience for a frame, an EEPROM read (a VM stalls for tens of ms at times).
const STARTUP_PDU_TIMEOUT: Duration = Duration::from_millis(200);
/// How long the walk to "operation enabled" may take.
const ENABLE_TIMEOUT: Duration = Duration::from_secs(5);
/// Between two attempts to take a drive that fell to SAFE-OP back to OP.
const RECOVERY_EVERY: Duration = Duration::from_millis(100);
/// The SM watchdog in lockstep (ms): the kit gives the controller 5 s per answer.
const LOCKSTEP_WATCHDOG_MS: f64 = 6000.0;
/// AL control: OP with the error acknowledged.
const AL_OP_ACK: u16 = 0x0008 | 0x0010;

/// What the driver does with a drive in fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FaultReset {
    /// Reset it at once (a rising edge of controlword bit 7) and walk back to enabled.
    Auto,
    /// Leave it in fault (0 V, the state says so) until the driver is restarted.
    Never,
}

#[derive(Parser, Debug)]
#[command(
    name = "ecat-driver",
    version,
    about = "servo-loop driver for a CiA 402 EtherCAT drive (ethercrab)"
)]
struct Args {
    #[command(flatten)]
    common: LoopArgs,
    /// The network interface of the EtherCAT segment (a dedicated NIC; needs CAP_NET_RAW).
    #[arg(long)]
    iface: String,
    /// Which SubDevice on the segment is the drive (0 = the first).
    #[arg(long, default_value_t = 0)]
    subdevice: usize,
    /// Accept any CiA 402 drive, whatever `[ethercat] expected_vendor_id/expected_product_code`
    /// say.
    #[arg(long)]
    any_drive: bool,
    /// What to do with a drive in fault.
    #[arg(long, value_enum, default_value_t = FaultReset::Auto)]
    fault_reset: FaultReset,
    /// Realtime without Distributed Clocks (no Sync0: the drive latches its inputs when the
    /// frame passes). Lockstep never uses DC.
    #[arg(long)]
    no_dc: bool,
    /// A cyclic frame not back within this is lost (µs); default: one period (realtime), 200 ms
    /// (lockstep, where a lost frame is sent again).
    #[arg(long, value_name = "US")]
    frame_timeout_us: Option<u64>,
    /// Lost frames in a row for this long: the link is gone, the driver goes safe and exits 1.
    #[arg(long, value_name = "MS", default_value_t = 100.0)]
    link_lost_ms: f64,
    /// Start without waiting for a monitor.
    #[arg(long)]
    no_monitor: bool,
    /// Write the bus figures (frames, losses, round trips, DC offset) to this JSON file.
    #[arg(long, value_name = "FILE")]
    bus_report: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (scenario, names) = match args.common.resolve() {
        Ok(v) => v,
        Err(e) => return fail(PROCESS, &e),
    };
    if !(args.link_lost_ms.is_finite() && args.link_lost_ms > 0.0) {
        return fail(
            PROCESS,
            &InputError(format!("--link-lost-ms = {} (must be finite and > 0)", args.link_lost_ms)),
        );
    }
    if args.frame_timeout_us == Some(0) {
        return fail(PROCESS, &InputError("--frame-timeout-us = 0 (must be > 0)".into()));
    }
    // A name that is no interface is the user's to fix: exit 2, before any bus work.
    if let Err(e) = ethercat::socket::require_interface(&args.iface) {
        return fail(PROCESS, &e);
    }
    common::stop::install();
    let opts = DriverOptions::from_scenario(PROCESS, &scenario, names, &args.common, !args.no_monitor);
    match smol::block_on(run(&args, &scenario, &opts)) {
        Ok(code) => code,
        Err(StartError::Input(why)) => fail(PROCESS, &InputError(why)),
        Err(StartError::Run(why)) => {
            eprintln!("{PROCESS}: {}: {why}", args.iface);
            ExitCode::from(1)
        }
    }
}

async fn run(args: &Args, scenario: &Scenario, opts: &DriverOptions) -> Result<ExitCode, StartError> {
    let realtime = args.common.mode == Mode::Realtime;
    let dc = realtime && !args.no_dc;
    let (tx, rx, pdu_loop) =
        PDU_STORAGE.try_split().map_err(|()| StartError::Run("PDU storage split twice".into()))?;
    let md = MainDevice::new(
        pdu_loop,
        Timeouts {
            pdu: STARTUP_PDU_TIMEOUT,
            eeprom: STARTUP_PDU_TIMEOUT,
            wait_loop_delay: Duration::from_millis(1),
            ..Timeouts::default()
        },
        MainDeviceConfig {
            dc_static_sync_iterations: if dc { 1000 } else { 0 },
            ..MainDeviceConfig::default()
        },
    );
    let socket = ethercat::socket::RawSocket::open(&args.iface).map_err(|e| match e.kind() {
        std::io::ErrorKind::PermissionDenied => {
            StartError::Run(format!("cannot open a raw socket: {e} (run as root or with CAP_NET_RAW)"))
        }
        _ => StartError::Run(format!("cannot open a raw socket: {e}")),
    })?;
    let wire: &'static ethercat::wire::Wire = Box::leak(Box::default());
    // The wire's thread, on the loop's core one priority above it: woken by the loop's read
    // or apply, it sends at once, even while the loop spins for its next deadline.
    let rt = common::rt::RtSettings {
        lock_memory: false,
        fifo_priority: opts.rt.fifo_priority.map(|p| (p + 1).min(99)),
        ..opts.rt
    };
    let iface = args.iface.clone();
    std::thread::Builder::new()
        .name("ecat-wire".into())
        .spawn(move || {
            if let Some(line) = common::rt::apply_rt(&rt).warning_line("ecat-driver wire") {
                eprintln!("{line}");
            }
            if let Err(e) = ethercat::wire::run(&socket, tx, rx, wire) {
                eprintln!("{PROCESS}: {iface}: the wire thread stopped: {e}");
            }
        })
        .map_err(|e| StartError::Run(format!("cannot start the wire thread: {e}")))?;
    let group = md.init_single_group::<MAX_SUBDEVICES, PDI_LEN>(ethercat_now).await.map_err(|e| {
        StartError::Run(format!(
            "no EtherCAT SubDevice answered ({e}): is the drive powered and cabled to this interface?"
        ))
    })?;
    let index = args.subdevice;
    if index >= group.len() {
        return Err(StartError::Input(format!(
            "--subdevice = {index}: the segment has {} SubDevice(s)",
            group.len()
        )));
    }
    let configured = {
        let sub = group.subdevice(&md, index).map_err(run_err("SubDevice"))?;
        configure(&sub, scenario, args).await?
    };
    let period = Duration::from_nanos(scenario.period_ns());
    let group = group::to_op(&md, group, index, dc, period).await?;
    let frame_timeout = match (args.frame_timeout_us, realtime) {
        (Some(us), _) => Duration::from_micros(us),
        (None, true) => period.max(Duration::from_micros(200)),
        (None, false) => STARTUP_PDU_TIMEOUT,
    };
    let settings = BusSettings {
        index,
        mode: args.common.mode,
        reset_faults: args.fault_reset == FaultReset::Auto,
        frame_timeout,
        link_lost: Duration::from_secs_f64(args.link_lost_ms / 1e3),
        max_torque: configured.max_torque,
        sm_watchdog: configured.watchdog,
    };
    let mut bus = Bus::new(&md, &group, scenario, settings).map_err(StartError::Run)?;
    let target = if realtime { "\"operation enabled\" in CST" } else { "\"switched on\"" };
    if let Err(why) = bus.walk(ENABLE_TIMEOUT, period / 4) {
        return Err(StartError::Run(format!(
            "the drive did not reach {target} within {ENABLE_TIMEOUT:?}: {why}"
        )));
    }
    eprintln!(
        "{PROCESS}: {}: OP, {target}{}",
        configured.described,
        if dc { ", DC Sync0 every period" } else { "" }
    );
    let stop_keeper = &AtomicBool::new(false);
    let (result, bus) = std::thread::scope(|s| {
        // Until the kit's first period: a keeper sends the frames (the peers' handshake takes
        // as long as they take to start), on the loop's core and priority.
        let rt = common::rt::RtSettings { lock_memory: false, ..opts.rt };
        let pause = if realtime { period / 2 } else { Duration::from_millis(1) };
        let keeper = s.spawn(move || {
            let _ = common::rt::apply_rt(&rt);
            let mut bus = bus;
            while !stop_keeper.load(Ordering::Acquire) {
                let _ = bus.exchange();
                std::thread::park_timeout(pause);
            }
            bus
        });
        let mut handover = Handover::new(keeper, stop_keeper);
        let result = run_driver(&mut handover, opts);
        (result, handover.into_bus())
    });
    // The end: torque 0 and "disable voltage", then the bus down to INIT at once (the SM
    // watchdog stops with OP), then what the bus did.
    let Some(bus) = bus else { return Ok(ExitCode::from(1)) };
    let (stats, fatal) = bus.disable();
    if let Err(e) = group.down(&md).await {
        eprintln!("{PROCESS}: {}: bringing the bus down to INIT: {e}", args.iface);
    }
    eprintln!("{}", stats.line());
    eprintln!(
        "{PROCESS}: wire: {} frames sent, {} answered, {} late answers dropped",
        wire.sent.load(Ordering::Relaxed),
        wire.answered.load(Ordering::Relaxed),
        wire.late.load(Ordering::Relaxed)
    );
    if let Some(path) = &args.bus_report {
        if let Err(e) = std::fs::write(path, stats.report(dc, frame_timeout) + "\n") {
            eprintln!("{PROCESS}: cannot write {}: {e}", path.display());
        }
    }
    let code = match (&result, fatal) {
        (_, Some(why)) => {
            eprintln!("{PROCESS}: {}: {why}", args.iface);
            ExitCode::from(1)
        }
        (Ok(_), None) => ExitCode::SUCCESS,
        (Err(e), None) => fail(PROCESS, e),
    };
    common::alloc_count::report_if_requested(PROCESS);
    Ok(code)
}
