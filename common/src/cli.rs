//! The command-line arguments every loop process takes (**contract**: `plant-sim`, `controller`,
//! `monitor` and any real driver built on [`crate::driver`] accept them the same way).

use crate::config::{Scenario, ScenarioLoadError};
use crate::service::{ServiceNames, ServiceNamesCreateError, DEFAULT_AXIS, DEFAULT_PREFIX};

/// How the loop runs across processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// The plant advances one period only after the command answering the last state arrives:
    /// deterministic, as fast as IPC allows, bit-identical to the offline `sim`.
    Lockstep,
    /// Free-running on the wall clock at the scenario's period, as against hardware.
    Realtime,
}

impl Mode {
    /// `lockstep` or `realtime`, as in `report.json`.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Lockstep => "lockstep",
            Self::Realtime => "realtime",
        }
    }
}

/// Arguments shared by the three processes.
#[derive(Debug, Clone, clap::Args)]
pub struct LoopArgs {
    /// A built-in scenario name or a .toml file.
    #[arg(long)]
    pub scenario: String,
    /// lockstep or realtime.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub mode: Mode,
    /// The axis: the service namespace `{prefix}/{axis}/…`, so several loops run side by side.
    #[arg(long, default_value = DEFAULT_AXIS)]
    pub axis: String,
    /// The service prefix (tests use a unique one each).
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Run length in seconds, overriding the scenario's `run.duration_s`.
    #[arg(long)]
    pub duration: Option<f64>,
    /// How long to wait for the peers at start-up (s).
    #[arg(long, default_value_t = crate::timeouts::DEFAULT_START_TIMEOUT_S)]
    pub start_timeout: f64,
    /// The ftrace instance `servo-loop run` armed for `[rt] break_us` (realtime): the driver
    /// stops it on the first breach, the monitor reads it at the end (crate::ktrace).
    #[arg(long, value_name = "DIR")]
    pub break_trace: Option<std::path::PathBuf>,
}

/// Invalid loop arguments.
#[derive(Debug, thiserror::Error)]
pub enum LoopArgsError {
    /// The scenario did not load.
    #[error(transparent)]
    Scenario(#[from] ScenarioLoadError),
    /// `--duration` broke the scenario's rules.
    #[error("--duration: {0}")]
    Duration(#[from] crate::config::InvalidField),
    /// `--axis` or `--prefix` is not a usable service name part.
    #[error("--axis/--prefix: {0}")]
    Names(#[from] ServiceNamesCreateError),
    /// `--start-timeout` is not a positive number of seconds.
    #[error("--start-timeout = {0} (must be finite and > 0)")]
    StartTimeout(f64),
}

impl LoopArgs {
    /// The scenario (with `--duration` applied) and the service names, validated.
    pub fn resolve(&self) -> Result<(Scenario, ServiceNames), LoopArgsError> {
        let mut scenario = Scenario::load(&self.scenario)?;
        if let Some(d) = self.duration {
            scenario = scenario.with_duration(d)?;
        }
        if !(self.start_timeout.is_finite() && self.start_timeout > 0.0) {
            return Err(LoopArgsError::StartTimeout(self.start_timeout));
        }
        Ok((scenario, ServiceNames::new(&self.prefix, &self.axis)?))
    }

    /// `--start-timeout` as a duration.
    pub fn start_timeout(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(self.start_timeout)
    }
}

impl crate::exit::Fault for LoopArgsError {
    /// Every argument or scenario error is the user's to fix.
    fn is_input(&self) -> bool {
        true
    }
}
