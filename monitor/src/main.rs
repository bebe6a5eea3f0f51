//! `monitor`: the passive recorder process. Subscribes to states and commands, records
//! tracking, estimates and latency, and writes the report folder at the end of the run (or on
//! SIGINT/SIGTERM). Exit codes: 0 ok, 2 invalid input, 1 failure at run time.

use clap::Parser;
use common::cli::LoopArgs;
use common::exit::fail;
use monitor::process::{run, MonitorOptions};
use std::path::PathBuf;
use std::process::ExitCode;

/// Counts allocations, so a run can prove its loop makes none (`common::alloc_count`).
#[global_allocator]
static ALLOC: common::alloc_count::CountingAllocator = common::alloc_count::CountingAllocator;

#[derive(Parser, Debug)]
#[command(name = "monitor", version, about = "servo-loop monitor: records the loop and writes the report")]
struct Args {
    #[command(flatten)]
    common: LoopArgs,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Keep every N-th step in trace.csv (1 keeps all).
    #[arg(long, default_value_t = 10)]
    trace_every: u64,
    /// Print the summary on stdout at the end.
    #[arg(long)]
    summary: bool,
    /// A live view on the terminal, redrawn 4 times a second from what the monitor records:
    /// latency percentiles, tracking, estimates against the truth, fault counters. Its last
    /// page stays on the terminal.
    #[arg(long)]
    live: bool,
    /// `mcap`: write DIR/record.mcap, every state and command as they crossed the shared
    /// memory (docs/record-format.md); `none`: no record.
    #[arg(long, value_enum, default_value = "mcap")]
    record: monitor::record::RecordKind,
    #[command(flatten)]
    foxglove: monitor::foxglove::FoxgloveArgs,
}

/// The name in every message of this process.
const PROCESS: &str = "monitor";

fn main() -> ExitCode {
    let args = Args::parse();
    let (scenario, names) = match args.common.resolve() {
        Ok(v) => v,
        Err(e) => return fail(PROCESS, &e),
    };
    common::stop::install();
    let opts = MonitorOptions {
        names,
        mode: args.common.mode,
        out: args.out,
        trace_every: args.trace_every,
        start_timeout: args.common.start_timeout(),
        live: args.live,
        record: args.record,
        break_trace: args.common.break_trace.clone().zip(scenario.rt().break_us),
        foxglove: args.foxglove.options(),
    };
    let code = match run(&scenario, &opts) {
        Ok((_, report)) => {
            if args.summary {
                print!("{}", report.summary());
            }
            ExitCode::SUCCESS
        }
        Err(e) => fail(PROCESS, &e),
    };
    common::alloc_count::report_if_requested(PROCESS);
    code
}
