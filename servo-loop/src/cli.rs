//! `servo-loop`'s command line: one subcommand each, its arguments the library's own (each
//! module's `…Args`); the binary dispatches them.

use crate::{bench, check_rt, conform, faults, identify, launch, paper, replay, scenarios, sim, study};
use clap::{Parser, Subcommand};

/// `servo-loop`'s arguments.
#[derive(Parser, Debug)]
#[command(
    name = "servo-loop",
    version,
    about = "A real-time DC servo loop with robust adaptive deadzone compensation",
    long_about = None
)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run one scenario offline, in one process.
    Sim(sim::SimArgs),
    /// Every paper scenario offline: fig3.png … fig7.png, encoder.png (the same through a real
    /// encoder), one folder per scenario, summary.md.
    Paper(paper::PaperArgs),
    /// Run the loop across three processes: plant-sim, controller, monitor over iceoryx2.
    Run(launch::RunArgs),
    /// Sweep scenario keys over a grid, or run the paper controller's ablations, offline and in
    /// parallel: DIR/study.csv, DIR/study.md and a plot.
    Study(study::StudyArgs),
    /// Check a driver process against the driver contract (docs/driver-contract.md): one
    /// PASS/FAIL line per check; exit 0 all pass, 1 one failed, 2 bad arguments.
    Conform(conform::ConformArgs),
    /// The loop's latencies beside this machine's best, in one run on the loop's cores and
    /// priority: a calibration loop (and cyclictest if installed), raw iceoryx2 and Unix-socket
    /// ping-pongs, the realtime loop; one table with the target ratios; DIR/bench.json.
    Bench(bench::BenchArgs),
    /// What record.mcap costs: one realtime loop with a recording and a plain monitor side by
    /// side (their CPU ratio), then four loops alternating them (the loop's misses and
    /// latencies with and without); DIR/record-cost.json, .txt. (Was `bench --record-cost`.)
    RecordCost(bench::record_cost::RecordCostArgs),
    /// Preflight: which real-time settings of a scenario take effect on this machine (cores,
    /// isolation, SCHED_FIFO, RT throttling, mlockall, timer slack, governor, cpu_dma_latency).
    CheckRt(check_rt::CheckRtArgs),
    /// One side of a `bench` measurement (started by `servo-loop bench`).
    #[command(hide = true)]
    BenchPeer {
        /// Which side.
        #[command(subcommand)]
        role: bench::peer::PeerRole,
    },
    /// The fault-injection matrix (kills, stops, restarts, NaN states) many times, with figures.
    Faults(faults::FaultsArgs),
    /// Replay DIR/record.mcap through the controller's own code and compare every command it
    /// computes with the recorded one, bit for bit: exit 0 all equal, 1 a difference (the
    /// first is named: step, field, both values), 2 no readable record.
    Replay(replay::ReplayArgs),
    /// What-if: the commands the controller of `--set KEY=VALUE` would have sent on the states
    /// of DIR/record.mcap (open loop), beside the recorded ones: whatif.csv and whatif.png.
    /// Compares nothing: exit 0, or 2 no readable record or a bad --set. (Was `replay --set`.)
    Whatif(replay::whatif::WhatIfArgs),
    /// Identify the drive from DIR/record.mcap: J, B, Coulomb friction, the deadzone d₊ d₋ and
    /// the loop delay, with 95 % intervals, validated on the held-out last 30 %; writes
    /// identified.toml (the paper's law for that drive), identify.json and identify.png.
    /// Exit 0, or 2 a record it cannot identify from (the parameter is named).
    Identify(identify::IdentifyArgs),
    /// List the built-in scenarios.
    Scenarios,
    /// Print a built-in scenario as TOML, to copy and edit.
    Scenario(scenarios::ScenarioArgs),
}
