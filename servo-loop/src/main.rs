//! `servo-loop`: run the servo loop offline or across processes, reproduce the paper, list
//! scenarios. Dispatch only: parse ([`servo_loop::cli`]), call the library's function for the
//! subcommand, map its error to an exit code (0 ok, 2 invalid input, 1 failure at run time) by
//! [`common::exit::Fault`].
#![allow(
    unsafe_code,
    reason = "signal: SIGPIPE back to its default, so a closed pipe ends the launcher quietly"
)]

use clap::Parser as _;
use servo_loop::cli::{Cli, Command};
use servo_loop::{bench, check_rt, conform, faults, identify, launch, paper, replay, scenarios, sim, study};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

fn main() -> ExitCode {
    // As other Unix tools: `servo-loop paper --out DIR | head` ends quietly when the pipe
    // closes (Rust ignores SIGPIPE, and println! would then panic on the write).
    // SAFETY: signal() with SIG_DFL installs no handler; nothing else runs yet.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = Cli::parse();
    // This executable (bench runs it as its peers) and the folder of its sibling binaries.
    let exe = std::env::current_exe();
    let bin_dir =
        exe.as_deref().ok().and_then(Path::parent).map_or_else(|| PathBuf::from("."), PathBuf::from);
    match cli.command {
        Command::Sim(args) => exit(sim::main(&args)),
        Command::Paper(args) => exit(paper::main(&args)),
        Command::Run(args) => exit(launch::main(&args, &bin_dir)),
        Command::Study(args) => exit(study::main(&args)),
        Command::Conform(args) => exit(conform::main(&args, &bin_dir)),
        Command::Bench(args) => exit(bench::main(&args, &exe)),
        Command::RecordCost(args) => exit(bench::record_cost::main(&args, &bin_dir)),
        Command::CheckRt(args) => exit(check_rt::main(&args)),
        Command::BenchPeer { role } => exit(bench::peer::run(&role)),
        Command::Faults(args) => exit(faults::run(&args, &bin_dir)),
        Command::Replay(args) => exit(replay::main(&args)),
        Command::Whatif(args) => exit(replay::whatif::main(&args)),
        Command::Identify(args) => exit(identify::main(&args)),
        Command::Scenarios => {
            scenarios::list();
            ExitCode::SUCCESS
        }
        Command::Scenario(args) => exit(scenarios::print(&args)),
    }
}

/// 0, or the error's line on stderr and its exit code.
fn exit<E: common::exit::Fault>(result: Result<(), E>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => common::exit::fail("servo-loop", &e),
    }
}
