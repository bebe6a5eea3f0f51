//! The smallest servo-loop driver: one `impl Driver` and a `main` that calls `run_driver`.
//!
//! The "hardware" here is a first-order motor model, `J·ω̇ = u − B·ω`, `θ̇ = ω`, with an ideal
//! amplifier (no deadzone, no saturation), stepped by forward Euler. Replace the three methods
//! with your amplifier's SDK calls and everything else stays: `run_driver` brings the clock,
//! the state publisher, command validation, the watchdog, the start-up handshake and the
//! end-of-run state (docs/driver-contract.md).
//!
//! ```sh
//! cargo build --release --workspace --examples
//! target/release/examples/minimal_driver --scenario paper-pd --mode realtime --no-monitor &
//! target/release/controller --scenario paper-pd --mode realtime
//! target/release/servo-loop conform --driver target/release/examples/minimal_driver
//! ```

use clap::Parser;
use common::cli::{LoopArgs, Mode};
use common::driver::{run_driver, Driver, DriverOptions, DriverRunError, Measurement};
use common::rt::RtSettings;
use common::service::ServiceOpenError;
use std::process::ExitCode;
use std::time::Duration;

/// A DC motor without a deadzone: inertia `j`, viscous friction `b` (the paper's units, V).
struct FirstOrderMotor {
    j: f64,
    b: f64,
    dt_s: f64,
    theta_rad: f64,
    omega_rad_s: f64,
    u_v: f64,
    cmd_seq: u64,
    last_read_seq: u64,
    since_read_s: f64,
}

impl FirstOrderMotor {
    fn advance(&mut self, h_s: f64) {
        let alpha = (self.u_v - self.b * self.omega_rad_s) / self.j;
        self.theta_rad += h_s * self.omega_rad_s;
        self.omega_rad_s += h_s * alpha;
    }
}

impl Driver for FirstOrderMotor {
    fn read(&mut self, seq: u64, _t_sim_s: f64) -> Measurement {
        // The rest of the previous period(s) with the voltage held since the last apply.
        let periods = seq.saturating_sub(self.last_read_seq) as f64;
        self.advance(periods * self.dt_s - self.since_read_s);
        (self.last_read_seq, self.since_read_s) = (seq, 0.0);
        Measurement {
            theta_rad: self.theta_rad,
            omega_rad_s: self.omega_rad_s,
            u_applied_v: self.u_v,
            torque_v: self.u_v,
            cmd_seq_applied: self.cmd_seq,
        }
    }

    fn apply(&mut self, u_v: f64, cmd_seq: u64, since_read_s: f64) {
        // The old voltage acted until now; the new one from now on.
        self.advance((since_read_s - self.since_read_s).max(0.0));
        self.since_read_s = since_read_s.max(self.since_read_s);
        (self.u_v, self.cmd_seq) = (u_v, cmd_seq);
    }
}

#[derive(Parser, Debug)]
#[command(name = "minimal_driver", about = "The smallest servo-loop driver: a first-order motor")]
struct Args {
    #[command(flatten)]
    common: LoopArgs,
    /// Start without waiting for a monitor.
    #[arg(long)]
    no_monitor: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (scenario, names) = match args.common.resolve() {
        Ok(v) => v,
        Err(e) => {
            eprintln!("minimal_driver: {e}");
            return ExitCode::from(2);
        }
    };
    common::stop::install();
    let mut motor = FirstOrderMotor {
        j: scenario.plant().j,
        b: scenario.plant().b,
        dt_s: scenario.dt_s(),
        theta_rad: 0.0,
        omega_rad_s: 0.0,
        u_v: 0.0,
        cmd_seq: common::sample::NONE,
        last_read_seq: 0,
        since_read_s: 0.0,
    };
    let (rt, realtime) = (scenario.rt(), args.common.mode == Mode::Realtime);
    let opts = DriverOptions {
        node_name: "minimal-driver".into(),
        mode: args.common.mode,
        names,
        steps: scenario.steps(),
        dt_s: scenario.dt_s(),
        watchdog_periods: scenario.loop_config().watchdog_periods,
        wait_for_monitor: !args.no_monitor,
        start_timeout: args.common.start_timeout(),
        lockstep_timeout: Duration::from_secs(5),
        // As plant-sim: the scenario's core and mlockall, SCHED_FIFO in realtime only (a
        // lockstep loop spins, and the kernel throttles a spinning FIFO thread).
        rt: RtSettings {
            core: rt.plant_core,
            fifo_priority: (realtime && rt.fifo_priority > 0).then_some(rt.fifo_priority),
            lock_memory: rt.lock_memory,
        },
        u_limit_v: scenario.limits().u_max_cmd_v,
        inject: None,
    };
    match run_driver(&mut motor, &opts) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("minimal_driver: {e}");
            // A peer with another sample layout is invalid input (2); the rest is run time (1).
            let layout = matches!(e, DriverRunError::Open(ServiceOpenError::LayoutVersionMismatch { .. }));
            ExitCode::from(if layout { 2 } else { 1 })
        }
    }
}
