//! A deliberately broken driver: the test fixture of `servo-loop conform` (tests/tests/conform.rs).
//! **Never use it against hardware.** It runs the `plant-sim` emulator in realtime with its own
//! loop (not `run_driver`, which cannot be broken; every rule it keeps comes from the same
//! `common::gate::CommandGate` as the kit's) and breaks one rule of
//! docs/driver-contract.md, chosen with `--fault`:
//!
//! | `--fault` | what it breaks | the `conform` check that must fail |
//! |---|---|---|
//! | `no-watchdog` | keeps the last command forever when commands stop | `watchdog` |
//! | `nan-passthrough` | applies NaN/Inf/out-of-range commands | `invalid commands` |
//! | `wrong-layout` | creates the state service with the next layout version | `layout` |
//! | `exit-early` | exits with code 3 after opening its services | `start` |
//! | `slow-clock` | runs its clock 5 % slower than `run.dt_s` | `period` |
//! | `ignore-sigterm` | does not stop on SIGTERM | `shutdown` |
//! | `no-end-of-run` | exits on SIGTERM without the END_OF_RUN state | `shutdown` |
//!
//! It takes the loop arguments of every driver (`--scenario`, `--axis`, `--prefix`,
//! `--duration`, `--start-timeout`; `--mode` must be realtime) and never waits for a monitor.

use clap::Parser;
use common::cli::{LoopArgs, Mode};
use common::driver::Driver;
use common::gate::{CommandGate, CommandVerdict, GateMode, PeriodStart};
use common::rt::{apply_rt, monotonic_ns, wait_until_ns, PeriodicClock, RtSettings, WaitStrategy};
use common::sample::{CommandSample, Flags, StateSample};
use common::service::{
    PeerCounts, PortIoError, ServoNode, SetupError, StatePublisher, CONTROLLER_BUFFER_SIZE,
    ENABLE_SAFE_OVERFLOW, HISTORY_SIZE, LAYOUT_VERSION_KEY, MAX_NODES, MAX_PUBLISHERS, MAX_SUBSCRIBERS,
    SUBSCRIBER_MAX_BORROWED_SAMPLES, SUBSCRIBER_MAX_BUFFER_SIZE,
};
use common::timeouts::{LAST_LOOK_DIVISOR, REALTIME_START_PERIODS};
use iceoryx2::port::{LoanError, SendError};
use iceoryx2::prelude::AttributeSpecifier;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeCreateError;
use plant_sim::EmulatedDriver;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Fault {
    NoWatchdog,
    NanPassthrough,
    WrongLayout,
    ExitEarly,
    SlowClock,
    IgnoreSigterm,
    NoEndOfRun,
}

#[derive(Parser, Debug)]
#[command(
    name = "broken_driver",
    about = "A driver that breaks one rule of the contract (conform's test fixture)"
)]
struct Args {
    #[command(flatten)]
    common: LoopArgs,
    /// The rule to break.
    #[arg(long, value_enum)]
    fault: Fault,
}

#[derive(Debug, thiserror::Error)]
enum BrokenError {
    #[error(transparent)]
    Setup(#[from] SetupError),
    #[error("cannot create the service with the wrong layout: {0}")]
    Create(#[from] PublishSubscribeCreateError),
    #[error("invalid attribute: {0}")]
    Attribute(String),
    #[error("cannot loan: {0}")]
    Loan(#[from] LoanError),
    #[error("cannot send: {0}")]
    Send(#[from] SendError),
    #[error(transparent)]
    Io(#[from] PortIoError),
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (scenario, names) = match args.common.resolve() {
        Ok(v) => v,
        Err(e) => {
            eprintln!("broken_driver: {e}");
            return ExitCode::from(2);
        }
    };
    if args.common.mode != Mode::Realtime {
        eprintln!("broken_driver: --mode must be realtime");
        return ExitCode::from(2);
    }
    common::stop::install();
    match run(&args, &scenario, &names) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("broken_driver: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(
    args: &Args,
    scenario: &common::config::Scenario,
    names: &common::service::ServiceNames,
) -> Result<ExitCode, BrokenError> {
    let node = ServoNode::create("broken-driver").map_err(SetupError::from)?;
    let start_deadline = Instant::now() + args.common.start_timeout();
    if args.fault == Fault::WrongLayout {
        let key = AttributeKey::try_from(LAYOUT_VERSION_KEY)
            .map_err(|e| BrokenError::Attribute(format!("{e:?}")))?;
        let other = (common::sample::LAYOUT_VERSION + 1).to_string();
        let value =
            AttributeValue::try_from(other.as_str()).map_err(|e| BrokenError::Attribute(format!("{e:?}")))?;
        let spec = AttributeSpecifier::new()
            .define(&key, &value)
            .map_err(|e| BrokenError::Attribute(format!("{e:?}")))?;
        let _service = node
            .node()
            .service_builder(names.state())
            .publish_subscribe::<StateSample>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(SUBSCRIBER_MAX_BUFFER_SIZE)
            .subscriber_max_borrowed_samples(SUBSCRIBER_MAX_BORROWED_SAMPLES)
            .history_size(HISTORY_SIZE)
            .enable_safe_overflow(ENABLE_SAFE_OVERFLOW)
            .max_nodes(MAX_NODES)
            .create_with_attributes(&spec)?;
        // Hold the service until stopped: a peer of this layout cannot open it.
        while !common::stop::requested() && Instant::now() < start_deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        return Ok(ExitCode::SUCCESS);
    }
    let services = node.open_services(names).map_err(SetupError::from)?;
    let commands = services.command_subscriber(CONTROLLER_BUFFER_SIZE).map_err(SetupError::from)?;
    if args.fault == Fault::ExitEarly {
        std::thread::sleep(Duration::from_millis(100));
        eprintln!("broken_driver: exiting early on purpose (--fault exit-early)");
        return Ok(ExitCode::from(3));
    }
    let need = PeerCounts {
        state_subscribers: 1,
        command_publishers: 1,
        command_subscribers: 1,
        ..PeerCounts::NONE
    };
    let states = services.connect_state_publisher(need, start_deadline).map_err(SetupError::from)?;
    // As plant-sim in realtime: the scenario's core, mlockall, SCHED_FIFO (whatever the OS grants).
    let rt = scenario.rt();
    let _ = apply_rt(&RtSettings::for_loop(rt, rt.plant_core, Mode::Realtime, true));
    let mut plant = EmulatedDriver::new(scenario);
    let dt_s = scenario.dt_s();
    // Every rule it does not break on purpose is the kit's, from the same gate.
    let watchdog_periods = scenario.loop_config().watchdog_periods;
    let mut gate = CommandGate::new(GateMode::Realtime { watchdog_periods }, scenario.limits().u_max_cmd_v);
    let period_ns = match args.fault {
        Fault::SlowClock => scenario.period_ns() * 105 / 100,
        _ => scenario.period_ns(),
    };
    let mut clock = PeriodicClock::new(monotonic_ns() + REALTIME_START_PERIODS * period_ns, period_ns);
    let strategy = WaitStrategy::Hybrid { spin_margin_ns: period_ns / 5 };
    let mut k = 0u64;
    while k < scenario.steps() {
        if common::stop::requested() && args.fault != Fault::IgnoreSigterm {
            break;
        }
        let tick = clock.wait(strategy);
        // As run_driver: the first state is seq 0, whatever start-up cost.
        if k > 0 {
            k += tick.overrun_periods;
        }
        let t = k as f64 * dt_s;
        let mut m = plant.read(k, t);
        let start = gate.start_period(k);
        let watchdog_on = args.fault != Fault::NoWatchdog;
        if start.trip && watchdog_on {
            plant.go_safe(0.0);
            m = plant.read(k, t);
        }
        let mut state = m.state(k, t);
        state.t_deadline_ns = tick.deadline_ns;
        state.t_wake_ns = tick.wake_ns;
        // Without the watchdog the state never says stale; an invalid command's flags stay.
        let said = if watchdog_on { start } else { PeriodStart { stale: false, trip: false } };
        state.flags |= gate.state_flags(said);
        if tick.overrun_periods > 0 {
            state.flags |= Flags::OVERRUN;
        }
        publish(&states, state)?;
        // Apply whatever arrives until shortly before the next deadline.
        let until = clock.next_deadline_ns().saturating_sub(period_ns / LAST_LOOK_DIVISOR);
        loop {
            while let Some(sample) = commands.receive()? {
                let c: CommandSample = *sample;
                let since_s = (monotonic_ns().saturating_sub(tick.wake_ns) as f64 * 1e-9).min(dt_s);
                match gate.on_command(&c, k) {
                    CommandVerdict::Apply { .. } => plant.apply(c.u_v, c.seq, since_s),
                    CommandVerdict::Invalid { .. } if args.fault == Fault::NanPassthrough => {
                        plant.apply(c.u_v, c.seq, since_s)
                    }
                    CommandVerdict::Invalid { .. } => plant.go_safe(since_s),
                    CommandVerdict::Stale => {}
                }
            }
            if monotonic_ns() >= until {
                break;
            }
            wait_until_ns((monotonic_ns() + 5_000).min(until), WaitStrategy::Spin);
        }
        k += 1;
    }
    if args.fault != Fault::NoEndOfRun {
        plant.go_safe(0.0);
        let t = k as f64 * dt_s;
        let m = plant.read(k, t);
        let mut end = m.state(k, t);
        end.flags |= Flags::END_OF_RUN | Flags::SAFE_OUTPUT;
        publish(&states, end)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn publish(states: &StatePublisher, mut state: StateSample) -> Result<(), BrokenError> {
    state.t_publish_ns = monotonic_ns();
    states.loan_uninit()?.write_payload(state).send()?;
    Ok(())
}
