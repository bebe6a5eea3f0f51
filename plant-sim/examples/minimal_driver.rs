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
use common::cli::LoopArgs;
use common::driver::{run_driver, Driver, DriverOptions, Measurement};
use common::sample::DriveState;
use std::process::ExitCode;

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
            // A drive that measures position only says `None` (the controller estimates θ̇).
            omega_rad_s: Some(self.omega_rad_s),
            // A drive with an incremental encoder gives its raw count here.
            encoder: None,
            // Only an emulator knows the exact state; a real drive gives `None`.
            true_state: None,
            u_applied_v: self.u_v,
            torque_v: self.u_v,
            cmd_seq_applied: self.cmd_seq,
            // A drive without a state machine (or one kept in "operation enabled") says so.
            drive: DriveState::Enabled,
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
        Err(e) => return common::exit::fail("minimal_driver", &e),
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
    let opts = DriverOptions {
        ..DriverOptions::from_scenario("minimal-driver", &scenario, names, &args.common, !args.no_monitor)
    };
    match run_driver(&mut motor, &opts) {
        Ok(_) => ExitCode::SUCCESS,
        // A peer with another sample layout is invalid input (2); the rest is run time (1).
        Err(e) => common::exit::fail("minimal_driver", &e),
    }
}
