//! `servo-loop`: run the servo loop offline or across processes, reproduce the paper, list
//! scenarios. Thin glue: parse, validate, call the library, print one error line on failure.
//! Exit codes: 0 ok, 2 invalid input, 1 failure at run time (after writing what was recorded).

use clap::{Parser, Subcommand};
use common::cli::Mode;
use common::config::{Scenario, ScenarioFile, BUILTIN_NAMES};
use servo_loop::launch::{launch, LaunchOptions};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "servo-loop",
    version,
    about = "A real-time DC servo loop with robust adaptive deadzone compensation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one scenario offline, in one process.
    Sim {
        /// A built-in scenario name or a .toml file.
        #[arg(long)]
        scenario: String,
        /// Output folder (created if needed; other files in it are left alone).
        #[arg(long)]
        out: PathBuf,
        /// Keep every N-th step in trace.csv (1 keeps all).
        #[arg(long, default_value_t = 10)]
        trace_every: u64,
    },
    /// Every paper scenario offline: fig3.png … fig7.png, one folder per scenario, summary.md.
    Paper {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Keep every N-th step in trace.csv.
        #[arg(long, default_value_t = 10)]
        trace_every: u64,
    },
    /// Run the loop across three processes: plant-sim, controller, monitor over iceoryx2.
    Run {
        /// A built-in scenario name or a .toml file.
        #[arg(long)]
        scenario: String,
        /// lockstep (deterministic, as fast as IPC allows) or realtime (on the wall clock).
        #[arg(long, value_enum, default_value = "lockstep")]
        mode: Mode,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Run length in seconds (default: the scenario's).
        #[arg(long)]
        duration: Option<f64>,
        /// The axis (service namespace).
        #[arg(long, default_value = common::service::DEFAULT_AXIS)]
        axis: String,
        /// The service prefix.
        #[arg(long, default_value = common::service::DEFAULT_PREFIX)]
        prefix: String,
        /// Keep every N-th step in trace.csv.
        #[arg(long, default_value_t = 10)]
        trace_every: u64,
    },
    /// List the built-in scenarios.
    Scenarios,
    /// Print a built-in scenario as TOML, to copy and edit.
    Scenario {
        /// The name.
        name: String,
    },
}

/// A failure, with the exit code it maps to.
enum Failure {
    Input(String),
    Runtime(String),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(msg)) => {
            eprintln!("servo-loop: {msg}");
            ExitCode::from(2)
        }
        Err(Failure::Runtime(msg)) => {
            eprintln!("servo-loop: {msg}");
            ExitCode::from(1)
        }
    }
}

fn load(name: &str) -> Result<Scenario, Failure> {
    Scenario::load(name).map_err(|e| Failure::Input(e.to_string()))
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Sim { scenario, out, trace_every } => {
            let scenario = load(&scenario)?;
            let (recorder, report) = servo_loop::sim::simulate(&scenario, trace_every);
            monitor::output::write_run(&out, &recorder, &report)
                .map_err(|e| Failure::Runtime(e.to_string()))?;
            print!("{}", report.summary());
            println!("  wrote {}", out.display());
        }
        Command::Paper { out, trace_every } => {
            let runs = servo_loop::paper::reproduce(&out, trace_every)
                .map_err(|e| Failure::Runtime(e.to_string()))?;
            for r in &runs {
                print!("{}", r.report.summary());
            }
            println!(
                "wrote {0}/fig3.png … fig7.png, {0}/summary.md and one folder per scenario",
                out.display()
            );
        }
        Command::Run { scenario, mode, out, duration, axis, prefix, trace_every } => {
            let mut scenario = load(&scenario)?;
            if let Some(d) = duration {
                scenario =
                    scenario.with_duration(d).map_err(|e| Failure::Input(format!("--duration: {e}")))?;
            }
            common::service::ServiceNames::new(&prefix, &axis)
                .map_err(|e| Failure::Input(format!("--axis/--prefix: {e}")))?;
            let bin_dir = std::env::current_exe()
                .ok()
                .and_then(|p| p.parent().map(PathBuf::from))
                .unwrap_or_else(|| PathBuf::from("."));
            common::stop::install();
            let opts = LaunchOptions { scenario, mode, out: out.clone(), axis, prefix, trace_every, bin_dir };
            launch(&opts).map_err(|e| Failure::Runtime(e.to_string()))?;
            println!("  wrote {}", out.display());
        }
        Command::Scenarios => {
            for name in BUILTIN_NAMES {
                let file = ScenarioFile::builtin(name).expect("built-in names resolve");
                println!("{name:<24} {}", file.description);
            }
        }
        Command::Scenario { name } => {
            let scenario = load(&name)?;
            print!("{}", scenario.file().to_toml());
        }
    }
    Ok(())
}
