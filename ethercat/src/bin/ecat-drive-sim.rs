//! `ecat-drive-sim`: one EtherCAT SubDevice — a CiA 402 servo drive in front of plant-sim's
//! own plant and `[sensor]` model — on a raw socket bound to `--iface` (one end of the lab's
//! veth pair, or a NIC). Serves until SIGTERM/SIGINT, then prints what it served.
//! Exit codes: 0 ok, 2 invalid input, 1 failure at run time.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use common::config::Scenario;
use common::exit::{fail, InputError};
use ethercat::drive::{Drive, Timing, INJECTED_ERROR_CODE};
use ethercat::socket::{run_device, summary, DeviceOptions, Faults};
use ethercat::units::Units;

/// Counts allocations, so a run can prove its frame loop makes none (`common::alloc_count`).
#[global_allocator]
static ALLOC: common::alloc_count::CountingAllocator = common::alloc_count::CountingAllocator;

const PROCESS: &str = "ecat-drive-sim";

/// How the plant's time runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Mode {
    /// One period per process-data frame in OP: deterministic over the bus.
    Lockstep,
    /// The wall clock; a frame's outputs take effect as it arrives, Sync0 latches the inputs.
    Realtime,
}

#[derive(Parser, Debug)]
#[command(name = "ecat-drive-sim", version, about = "EtherCAT CiA 402 drive emulator on a raw socket")]
struct Args {
    /// The network interface to serve (needs CAP_NET_RAW).
    #[arg(long)]
    iface: String,
    /// A built-in scenario name or a TOML file: the plant, `[sensor]` and `[ethercat]` units.
    #[arg(long, default_value = "paper-adaptive")]
    scenario: String,
    /// lockstep or realtime.
    #[arg(long, value_enum, default_value_t = Mode::Realtime)]
    mode: Mode,
    /// Drop 1 frame in N (not processed, not answered).
    #[arg(long, value_name = "N")]
    drop_every: Option<u64>,
    /// Answer 1 frame in N with its working counters left as they arrived.
    #[arg(long, value_name = "N")]
    short_wkc_every: Option<u64>,
    /// After N frames the link goes silent.
    #[arg(long, value_name = "N")]
    silent_after: Option<u64>,
    /// A drive fault at the Nth output write in OP (the plant step in lockstep; fault reaction,
    /// then fault; 0x603F set).
    #[arg(long, value_name = "N")]
    fault_at_step: Option<u64>,
    /// The CiA 402 error code (0x603F) of --fault-at-step, hex (0x…) or decimal; default
    /// 0x2310, continuous over-current.
    #[arg(long, value_name = "CODE")]
    fault_code: Option<String>,
    /// Record every frame in and out to this pcapng file.
    #[arg(long, value_name = "FILE")]
    capture: Option<PathBuf>,
    /// Run the frame loop under SCHED_FIFO at this priority (it sleeps in ppoll between
    /// frames): a master's 2 ms frame timeout then survives a loaded machine.
    #[arg(long, value_name = "PRIORITY")]
    fifo_priority: Option<i32>,
    /// Configured station alias in the SII image (0 = none).
    #[arg(long, default_value_t = 0)]
    alias: u16,
}

fn parse_code(text: &str) -> Result<u16, InputError> {
    plant_sim::drive::parse_error_code(text).ok_or_else(|| {
        InputError(format!(
            "--fault-code = {text:?} (must be a nonzero 16-bit CiA 402 error code, e.g. 0x2310)"
        ))
    })
}

fn check_every(name: &str, v: Option<u64>, min: u64) -> Result<(), InputError> {
    match v {
        Some(n) if n < min => Err(InputError(format!("--{name} = {n} (must be >= {min})"))),
        _ => Ok(()),
    }
}

fn main() -> ExitCode {
    let args = Args::parse();
    let scenario = match Scenario::load(&args.scenario) {
        Ok(s) => s,
        Err(e) => return fail(PROCESS, &InputError(format!("--scenario: {e}"))),
    };
    let checks = check_every("drop-every", args.drop_every, 2)
        .and_then(|()| check_every("short-wkc-every", args.short_wkc_every, 2))
        .and_then(|()| check_every("silent-after", args.silent_after, 1))
        .and_then(|()| args.fault_code.as_deref().map(parse_code).transpose());
    let code = match checks {
        Ok(code) => code,
        Err(e) => return fail(PROCESS, &e),
    };
    if code.is_some() && args.fault_at_step.is_none() {
        return fail(PROCESS, &InputError("--fault-code needs --fault-at-step".into()));
    }
    let timing = match args.mode {
        Mode::Lockstep => Timing::Lockstep,
        Mode::Realtime => Timing::Realtime,
    };
    let mut drive = Drive::new(&scenario, Units::of(&scenario), timing);
    if let Some(step) = args.fault_at_step {
        drive.inject_fault(step, code.unwrap_or(INJECTED_ERROR_CODE));
    }
    if let Some(p) = args.fifo_priority {
        if !(1..=99).contains(&p) {
            return fail(PROCESS, &InputError(format!("--fifo-priority = {p} (must be 1..=99)")));
        }
        let settings = common::rt::RtSettings { core: None, fifo_priority: Some(p), lock_memory: false };
        if let Some(line) = common::rt::apply_rt(&settings).warning_line(PROCESS) {
            eprintln!("{line}");
        }
    }
    if let Err(e) = ethercat::socket::require_interface(&args.iface) {
        return fail(PROCESS, &e);
    }
    let opts = DeviceOptions {
        iface: args.iface.clone(),
        // Realtime: the plant runs on the wall clock, ticked each period with no frame arriving.
        // Lockstep: the plant moves with the frames; the ESC's own deadlines (Sync0, watchdog)
        // wake the loop anyway, so 10 ms is enough.
        tick_ns: if timing == Timing::Lockstep { 10_000_000 } else { scenario.period_ns() },
        faults: Faults {
            drop_every: args.drop_every,
            short_wkc_every: args.short_wkc_every,
            silent_after: args.silent_after,
        },
        capture: args.capture.clone(),
        alias: args.alias,
    };
    let code = match run_device(drive, &opts) {
        Ok((stats, esc)) => {
            let d = esc.app();
            eprintln!(
                "{PROCESS}: {}; drive {:?}, steps {}, {:?}",
                summary(&stats, &esc),
                d.state(),
                d.steps(),
                d.record()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("{PROCESS}: {}: {e}", args.iface);
            ExitCode::from(1)
        }
    };
    common::alloc_count::report_if_requested(PROCESS);
    code
}
