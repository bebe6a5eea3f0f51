//! `servo-loop`: run the servo loop offline or across processes, reproduce the paper, list
//! scenarios. Thin glue: parse, validate, call the library, print one error line on failure.
//! Exit codes: 0 ok, 2 invalid input, 1 failure at run time (after writing what was recorded).
#![allow(
    unsafe_code,
    reason = "signal: SIGPIPE back to its default, so a closed pipe ends the launcher quietly"
)]

use clap::{Parser, Subcommand};
use common::cli::Mode;
use common::config::overrides::parse_assignment;
use common::config::{Scenario, ScenarioFile, ScenarioOverrideError, BUILTIN_NAMES};
use servo_loop::launch::{launch, LaunchError, LaunchOptions};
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
        /// Set a scenario key, KEY=VALUE (repeatable, applied in order): a dotted key, a key
        /// name unique across sections, or one of study's aliases, e.g. controller.lambda_per_s=20.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Output folder (created if needed; other files in it are left alone).
        #[arg(long)]
        out: PathBuf,
        /// Keep every N-th step in trace.csv (1 keeps all).
        #[arg(long, default_value_t = 10)]
        trace_every: u64,
    },
    /// Every paper scenario offline: fig3.png … fig7.png, encoder.png (the same through a real
    /// encoder), one folder per scenario, summary.md.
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
        /// Set a scenario key, KEY=VALUE (repeatable, applied in order): a dotted key, a key
        /// name unique across sections, or one of study's aliases, e.g. controller.lambda_per_s=20.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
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
        /// The monitor's live view on this terminal: latency percentiles, tracking, estimates
        /// against the truth, fault counters, 4 times a second. plant-sim's and controller's
        /// output goes to DIR/logs/ and is printed after the run.
        #[arg(long)]
        live: bool,
        /// Run this driver command in place of plant-sim, e.g. "python3 python/servo_driver.py"
        /// (split like a shell would; a bare name is looked up beside servo-loop first). The
        /// launcher appends --scenario, --mode, --axis, --prefix and --duration
        /// (docs/driver-contract.md).
        #[arg(long, value_name = "COMMAND")]
        driver: Option<String>,
        /// `mcap`: DIR/record.mcap, every state and command at full rate, for Foxglove,
        /// PlotJuggler and `servo-loop replay`; `none`: no record.
        #[arg(long, value_enum, default_value = "mcap")]
        record: monitor::record::RecordKind,
    },
    /// Sweep scenario keys over a grid, or run the paper controller's ablations, offline and in
    /// parallel: DIR/study.csv, DIR/study.md and a plot.
    Study {
        /// The base scenario: a built-in name or a .toml file.
        #[arg(long)]
        scenario: String,
        /// KEY=VALUES, repeatable (the grid is their product): a dotted scenario key, a key name
        /// unique across sections, or an alias (lambda, k, k_star, phi, gamma, delay_us, seed,
        /// disturbance, d_plus, d_minus, u_max, coulomb, dt, duration, law); values as a list
        /// `5,10,20` or a range `5..50:5`.
        #[arg(long = "vary", value_name = "KEY=VALUES")]
        vary: Vec<String>,
        /// The built-in ablations of the paper's controller, each without and with the disturbance.
        #[arg(long)]
        ablation: bool,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// The figure to plot (a study.csv column).
        #[arg(long, default_value = "max_abs_e_late")]
        plot: String,
        /// The varied key on the plot's x axis (default: the first numeric one).
        #[arg(long)]
        plot_x: Option<String>,
        /// Draw each command's delay from the io_latency of this latency.hlog (sets delay.from_hlog).
        #[arg(long, value_name = "FILE")]
        delay_from: Option<PathBuf>,
        /// Worker threads (default: every core).
        #[arg(long)]
        threads: Option<usize>,
    },
    /// Check a driver process against the driver contract (docs/driver-contract.md): one
    /// PASS/FAIL line per check; exit 0 all pass, 1 one failed, 2 bad arguments.
    Conform(servo_loop::conform::ConformArgs),
    /// The loop's latencies beside this machine's best, in one run on the loop's cores and
    /// priority: a calibration loop (and cyclictest if installed), raw iceoryx2 and Unix-socket
    /// ping-pongs, the realtime loop; one table with the target ratios; DIR/bench.json.
    Bench(servo_loop::bench::BenchArgs),
    /// Preflight: which real-time settings of a scenario take effect on this machine (cores,
    /// isolation, SCHED_FIFO, RT throttling, mlockall, timer slack, governor, cpu_dma_latency).
    CheckRt(servo_loop::check_rt::CheckRtArgs),
    /// One side of a `bench` measurement (started by `servo-loop bench`).
    #[command(hide = true)]
    BenchPeer {
        #[command(subcommand)]
        role: servo_loop::bench::peer::PeerRole,
    },
    /// The fault-injection matrix (kills, stops, restarts, NaN states) many times, with figures.
    Faults(servo_loop::faults::FaultsArgs),
    /// Replay DIR/record.mcap through the controller's own code and compare every command it
    /// computes with the recorded one, bit for bit: exit 0 all equal, 1 a difference (the
    /// first is named: step, field, both values), 2 no readable record.
    Replay {
        /// A run's output folder (or the record.mcap itself).
        dir: PathBuf,
        /// What-if: set a scenario key, KEY=VALUE (repeatable, as `sim --set`), and compute the
        /// commands that controller would have sent on the recorded states (open loop), beside
        /// the recorded ones: whatif.csv and whatif.png. Compares nothing; exit 0.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Where the what-if files go (default: DIR).
        #[arg(long)]
        out: Option<PathBuf>,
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

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Input(msg) | Self::Runtime(msg) => f.write_str(msg),
        }
    }
}

impl common::exit::Fault for Failure {
    fn is_input(&self) -> bool {
        matches!(self, Self::Input(_))
    }
}

fn main() -> ExitCode {
    // As other Unix tools: `servo-loop paper --out DIR | head` ends quietly when the pipe
    // closes (Rust ignores SIGPIPE, and println! would then panic on the write).
    // SAFETY: signal() with SIG_DFL installs no handler; nothing else runs yet.
    unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => common::exit::fail("servo-loop", &e),
    }
}

fn load(name: &str) -> Result<Scenario, Failure> {
    Scenario::load(name).map_err(|e| Failure::Input(e.to_string()))
}

/// `scenario` with each `--set KEY=VALUE` applied, in order, and validated again.
fn with_set(scenario: Scenario, set: &[String]) -> Result<Scenario, Failure> {
    let input = |e: ScenarioOverrideError| Failure::Input(format!("--set: {e}"));
    let pairs = set.iter().map(|s| parse_assignment(s)).collect::<Result<Vec<_>, _>>().map_err(input)?;
    scenario.with_overrides(&pairs).map_err(input)
}

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Sim { scenario, set, out, trace_every } => {
            let scenario = with_set(load(&scenario)?, &set)?;
            let (recorder, report) = servo_loop::sim::try_simulate(&scenario, trace_every)
                .map_err(|e| Failure::Input(e.to_string()))?;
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
                "wrote {0}/fig3.png … fig7.png, {0}/encoder.png, {0}/summary.md and one folder per scenario",
                out.display()
            );
        }
        Command::Run {
            scenario,
            set,
            mode,
            out,
            duration,
            axis,
            prefix,
            trace_every,
            live,
            driver,
            record,
        } => {
            let mut scenario = with_set(load(&scenario)?, &set)?;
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
            let opts = LaunchOptions {
                scenario,
                mode,
                out: out.clone(),
                axis,
                prefix,
                trace_every,
                bin_dir,
                live,
                driver,
                record,
            };
            launch(&opts).map_err(|e| match e {
                LaunchError::NotATerminal | LaunchError::DriverCommand(_) => Failure::Input(e.to_string()),
                e => Failure::Runtime(e.to_string()),
            })?;
            println!("  wrote {}", out.display());
        }
        Command::Study { scenario, vary, ablation, out, plot, plot_x, delay_from, threads } => {
            use servo_loop::study::{run_study, StudyError, StudyOptions};
            let base = load(&scenario)?;
            let opts = StudyOptions { vary, ablation, plot, plot_x, delay_from, threads, progress: true };
            let outcome = run_study(&base, &opts, &out).map_err(|e| match e {
                StudyError::Input(e) => Failure::Input(e.to_string()),
                StudyError::Write(e) => Failure::Runtime(e.to_string()),
            })?;
            print!("{}", outcome.summary());
        }
        Command::Conform(args) => {
            let bin_dir = std::env::current_exe()
                .ok()
                .and_then(|p| p.parent().map(PathBuf::from))
                .unwrap_or_else(|| PathBuf::from("."));
            servo_loop::conform::main(&args, &bin_dir).map_err(|e| match e {
                servo_loop::conform::ConformError::Args(e) => Failure::Input(e.to_string()),
                e => Failure::Runtime(e.to_string()),
            })?;
        }
        Command::Bench(args) => {
            let exe = std::env::current_exe()
                .map_err(|e| Failure::Runtime(format!("cannot find this executable: {e}")))?;
            if args.record_cost {
                use servo_loop::bench::record_cost;
                let scenario = load(&args.scenario)?;
                let duration = args.duration.unwrap_or(if args.quick { 3.0 } else { 10.0 });
                if !(duration.is_finite() && duration > 0.0) {
                    return Err(Failure::Input(format!("--duration = {duration} (must be finite and > 0)")));
                }
                let bin_dir = exe.parent().map(PathBuf::from).unwrap_or_default();
                let cost = record_cost::measure(&bin_dir, &scenario, duration, &args.out)
                    .map_err(|e| Failure::Runtime(e.to_string()))?;
                print!("{}", record_cost::table(&cost));
                println!("wrote {0}/record-cost.json, {0}/record-cost.txt", args.out.display());
                return Ok(());
            }
            let report = servo_loop::bench::main(&args, exe).map_err(|e| match e.is_input() {
                true => Failure::Input(e.to_string()),
                false => Failure::Runtime(e.to_string()),
            })?;
            print!("{}", servo_loop::bench::table(&report));
            println!("wrote {0}/bench.json, {0}/bench.txt", args.out.display());
            if report.failures > 0 {
                return Err(Failure::Runtime(format!("{} part(s) of the bench failed", report.failures)));
            }
        }
        Command::CheckRt(args) => {
            print!("{}", servo_loop::check_rt::main(&args).map_err(|e| Failure::Input(e.to_string()))?);
        }
        Command::BenchPeer { role } => {
            servo_loop::bench::peer::run(&role).map_err(|e| Failure::Runtime(e.to_string()))?;
        }
        Command::Faults(args) => {
            servo_loop::faults::run(&args).map_err(|e| Failure::Runtime(e.to_string()))?;
        }
        Command::Replay { dir, set, out } => {
            use servo_loop::replay;
            let failure = |e: replay::ReplayError| match e.is_input() {
                true => Failure::Input(e.to_string()),
                false => Failure::Runtime(e.to_string()),
            };
            let input = |e: ScenarioOverrideError| Failure::Input(format!("--set: {e}"));
            let pairs =
                set.iter().map(|s| parse_assignment(s)).collect::<Result<Vec<_>, _>>().map_err(input)?;
            let (path, record, scenario) = replay::load(&dir, &pairs).map_err(failure)?;
            if !pairs.is_empty() {
                let w = replay::whatif::what_if(&record, &scenario);
                let folder = out.unwrap_or_else(|| path.parent().map(PathBuf::from).unwrap_or_default());
                let title = format!("{} what-if {}", scenario.name(), set.join(" "));
                let (csv, png) = replay::whatif::write(&folder, &w, &title).map_err(failure)?;
                print!("{}", replay::whatif::text(&w, &set, &csv, &png));
                return Ok(());
            }
            let outcome = replay::replay(&record, &scenario);
            print!("{}", outcome.text(&path, &scenario, record.info("mode").unwrap_or("?")));
            if !outcome.passed() {
                return Err(Failure::Runtime(format!(
                    "replay: {} of {} recorded commands not reproduced",
                    outcome.differing, outcome.commands
                )));
            }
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
