//! `controller`: the control law as a process — waits for each state, steps the law, publishes
//! the command. Exit codes: 0 ok, 2 invalid input, 1 failure at run time.

use clap::Parser;
use common::cli::{LoopArgs, Mode};
use common::exit::fail;
use common::rt::RtSettings;
use controller::process::{run, ControllerOptions};
use std::process::ExitCode;

/// Counts allocations, so a run can prove its loop makes none (`common::alloc_count`).
#[global_allocator]
static ALLOC: common::alloc_count::CountingAllocator = common::alloc_count::CountingAllocator;

#[derive(Parser, Debug)]
#[command(
    name = "controller",
    version,
    about = "servo-loop controller: PD or the robust adaptive deadzone compensator"
)]
struct Args {
    #[command(flatten)]
    common: LoopArgs,
}

/// The name in every message of this process.
const PROCESS: &str = "controller";

fn main() -> ExitCode {
    let args = Args::parse();
    let (scenario, names) = match args.common.resolve() {
        Ok(v) => v,
        Err(e) => return fail(PROCESS, &e),
    };
    common::stop::install();
    let rt = scenario.rt();
    let lc = scenario.loop_config();
    // Lockstep and `spin` never sleep (docs/design.md, "RT throttling").
    let sleeps = args.common.mode == Mode::Realtime && lc.wait != common::config::WaitKind::Spin;
    let opts = ControllerOptions {
        names,
        mode: args.common.mode,
        wait: lc.wait,
        spin_margin_ns: (lc.spin_margin_us * 1e3).round() as u64,
        start_timeout: args.common.start_timeout(),
        rt: RtSettings::for_loop(rt, rt.controller_core, args.common.mode, sleeps),
    };
    let code = match run(&scenario, &opts) {
        Ok(summary) => {
            if summary.counters.law_resets > 0 {
                eprintln!("controller: law resets: {} (the law diverged)", summary.counters.law_resets);
            }
            ExitCode::SUCCESS
        }
        Err(e) => fail(PROCESS, &e),
    };
    common::alloc_count::report_if_requested(PROCESS);
    code
}
