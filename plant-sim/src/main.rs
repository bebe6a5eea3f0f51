//! `plant-sim`: the DC servo + deadzone amplifier emulator as a driver process, the clock
//! master of the loop. Exit codes: 0 ok, 2 invalid input, 1 failure at run time.

use clap::Parser;
use common::cli::LoopArgs;
use common::driver::{run_driver, DriverOptions, FaultKind, Injection};
use common::exit::{fail, InputError};
use plant_sim::EmulatedDriver;
use std::process::ExitCode;

/// Counts allocations, so a run can prove its loop makes none (`common::alloc_count`).
#[global_allocator]
static ALLOC: common::alloc_count::CountingAllocator = common::alloc_count::CountingAllocator;

#[derive(Parser, Debug)]
#[command(
    name = "plant-sim",
    version,
    about = "DC servo + deadzone amplifier emulator (the loop's clock master)"
)]
struct Args {
    #[command(flatten)]
    common: LoopArgs,
    /// Start without waiting for a monitor (nothing will be recorded unless one is running).
    #[arg(long)]
    no_monitor: bool,
    /// Fault injection (tests, demos): publish corrupted states — nan, inf, out-of-range or
    /// frozen-seq (realtime only). The plant itself is not affected.
    #[arg(long, value_enum)]
    inject: Option<FaultKind>,
    /// With --inject: corrupt one state in this many (≥ 2).
    #[arg(long, default_value_t = 10)]
    inject_every: u64,
    /// `--drive-disable`, `--drive-quick-stop`, `--drive-fault`: the emulated drive's state.
    #[command(flatten)]
    drive: plant_sim::drive::DriveArgs,
}

/// The name in every message of this process.
const PROCESS: &str = "plant-sim";

fn main() -> ExitCode {
    let args = Args::parse();
    let (scenario, names) = match args.common.resolve() {
        Ok(v) => v,
        Err(e) => return fail(PROCESS, &e),
    };
    let inject = args.inject.map(|kind| Injection { kind, every: args.inject_every });
    if let Some(i) = inject {
        if i.every < 2 {
            return fail(PROCESS, &InputError(format!("--inject-every = {} (must be >= 2)", i.every)));
        }
        if i.kind == FaultKind::FrozenSeq && args.common.mode != common::cli::Mode::Realtime {
            let why = "--inject frozen-seq needs --mode realtime (lockstep waits for an answer to every seq)";
            return fail(PROCESS, &InputError(why.into()));
        }
    }
    let schedule = match args.drive.schedule() {
        Ok(s) => s,
        Err(e) => return fail(PROCESS, &InputError(e.to_string())),
    };
    common::stop::install();
    let opts = DriverOptions {
        inject,
        ..DriverOptions::from_scenario("plant-sim", &scenario, names, &args.common, !args.no_monitor)
    };
    let mut driver = EmulatedDriver::with_drive(&scenario, schedule);
    let code = match run_driver(&mut driver, &opts) {
        Ok(summary) => {
            if let Some(line) = summary.fault_line(PROCESS) {
                eprintln!("{line}");
            }
            ExitCode::SUCCESS
        }
        Err(e) => fail(PROCESS, &e),
    };
    common::alloc_count::report_if_requested(PROCESS);
    code
}
