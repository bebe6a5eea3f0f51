//! What conform will do: its arguments resolved against the driver command (`ConformArgs::resolve`
//! → `ConformPlan`). The command profile it drives (`Profile`) is contract test data, in
//! `crate::conform::judge::profile`.

use crate::conform::judge::profile::Profile;
use crate::conform::judge::realtime::Judge;
use crate::driver_command::{option_value, resolve_program, split_command, SplitError};
use common::cli::Mode;
use common::config::{Scenario, ScenarioLoadError};
use common::service::{ServiceNames, ServiceNamesCreateError, DEFAULT_AXIS, DEFAULT_PREFIX};
use std::path::Path;
use std::time::Duration;

/// The scenario conform assumes when neither it nor the driver command names one.
pub const DEFAULT_SCENARIO: &str = "paper-adaptive";

/// `servo-loop conform` arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ConformArgs {
    /// The driver command as one string, split like a shell would (quotes, backslashes; no
    /// variables, globs or pipes). A bare program name is looked up beside servo-loop first,
    /// then on PATH. Unless it has them already (or --raw is given), conform appends
    /// `--scenario`, `--mode`, `--axis`, `--prefix` and a `--duration` long enough.
    #[arg(long, value_name = "COMMAND", required_unless_present = "attach", conflicts_with = "attach")]
    pub driver: Option<String>,
    /// Check a driver that is already running on --prefix/--axis instead of starting one (the
    /// handshake and shutdown checks are skipped: conform does not stop what it did not start).
    #[arg(long)]
    pub attach: bool,
    /// The mode to check the driver in: realtime (on its clock) or lockstep (it waits for
    /// every answer); default: the driver command's `--mode`, else realtime.
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// The scenario the driver runs (dt, watchdog periods, limits, saturation); default: the
    /// driver command's `--scenario`, else paper-adaptive.
    #[arg(long)]
    pub scenario: Option<String>,
    /// The axis (default: the driver command's `--axis`, else x).
    #[arg(long)]
    pub axis: Option<String>,
    /// The service prefix (default: the driver command's `--prefix`, else servo).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Append nothing to the driver command (for a driver with another command line).
    #[arg(long)]
    pub raw: bool,
    /// How long the driver may take to create its services and publish its first state (s).
    #[arg(long, default_value_t = 20.0)]
    pub start_timeout: f64,
    /// How long the driver may take to exit after SIGTERM (s).
    #[arg(long, default_value_t = 5.0)]
    pub shutdown_timeout: f64,
    /// How far `u_applied_v` may be from what was commanded (V; at least 2 % of the command is
    /// allowed too, for an amplifier that reports a measured voltage).
    #[arg(long, default_value_t = 0.01)]
    pub tolerance_v: f64,
}

/// Invalid `conform` arguments (exit code 2).
#[derive(Debug, thiserror::Error)]
pub enum ConformArgsError {
    /// The driver command could not be split into words.
    #[error("--driver: {0}")]
    Split(#[from] SplitError),
    /// The scenario did not load.
    #[error("--scenario: {0}")]
    Scenario(#[from] ScenarioLoadError),
    /// `--axis`/`--prefix` are not usable in a service name.
    #[error("--axis/--prefix: {0}")]
    Names(#[from] ServiceNamesCreateError),
    /// conform and the driver command name different values for the same option.
    #[error("--{option} {ours:?} differs from the driver command's --{option} {theirs:?}")]
    Conflict {
        /// The option, without dashes.
        option: &'static str,
        /// conform's value.
        ours: String,
        /// The driver command's value.
        theirs: String,
    },
    /// The driver command's `--mode` is neither lockstep nor realtime.
    #[error("the driver command's --mode {0:?} is neither lockstep nor realtime")]
    Mode(String),
    /// `--attach` with lockstep: a running lockstep driver waits for the answer to a state
    /// conform has never seen.
    #[error("--attach cannot check a lockstep driver: it waits for the answer to a state conform never saw; let conform start it (--driver)")]
    LockstepAttach,
    /// A duration or tolerance is not a positive number.
    #[error("--{option} = {value} (must be finite and > 0)")]
    NotPositive {
        /// The option, without dashes.
        option: &'static str,
        /// Its value.
        value: f64,
    },
}

/// Takes `ours` or the command's value of `option`, or `default`; conflicting values are an error.
fn pick(
    option: &'static str,
    ours: Option<&String>,
    command: Option<&[String]>,
    default: &str,
) -> Result<(String, bool), ConformArgsError> {
    let theirs = command.and_then(|w| option_value(w, option));
    match (ours, theirs) {
        (Some(o), Some(t)) if *o != t => {
            Err(ConformArgsError::Conflict { option, ours: o.clone(), theirs: t })
        }
        (_, Some(t)) => Ok((t, true)),
        (Some(o), None) => Ok((o.clone(), false)),
        (None, None) => Ok((default.to_owned(), false)),
    }
}

/// What conform will do, validated.
#[derive(Debug, Clone)]
pub struct ConformPlan {
    /// The driver command with everything appended, or `None` to attach.
    pub command: Option<Vec<String>>,
    /// The services of the axis.
    pub names: ServiceNames,
    /// The mode the driver runs in.
    pub mode: Mode,
    /// The scenario the driver runs.
    pub scenario: Scenario,
    /// How long the driver may take to publish its first state.
    pub start_timeout: Duration,
    /// How long the driver may take to exit after SIGTERM.
    pub shutdown_timeout: Duration,
    /// The tolerance on `u_applied_v` (V).
    pub tolerance_v: f64,
    /// The profile of the run.
    pub profile: Profile,
}

impl ConformPlan {
    /// What the judge needs of the plan: the scenario, the profile, the tolerance.
    pub(crate) fn judge(&self) -> Judge<'_> {
        Judge { scenario: &self.scenario, profile: &self.profile, tolerance_v: self.tolerance_v }
    }
}

fn positive(option: &'static str, value: f64) -> Result<f64, ConformArgsError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ConformArgsError::NotPositive { option, value })
    }
}

impl ConformArgs {
    /// Validates the arguments; `bin_dir` is where a bare program name is looked for first.
    pub(crate) fn resolve(&self, bin_dir: &Path) -> Result<ConformPlan, ConformArgsError> {
        let start_timeout = positive("start-timeout", self.start_timeout)?;
        let shutdown_timeout = positive("shutdown-timeout", self.shutdown_timeout)?;
        let tolerance_v = positive("tolerance-v", self.tolerance_v)?;
        let words = match (&self.driver, self.attach) {
            (Some(line), false) => Some(split_command(line)?),
            _ => None,
        };
        let parsed = if self.raw { None } else { words.as_deref() };
        let (scenario_name, scenario_given) =
            pick("scenario", self.scenario.as_ref(), parsed, DEFAULT_SCENARIO)?;
        let (axis, axis_given) = pick("axis", self.axis.as_ref(), parsed, DEFAULT_AXIS)?;
        let (prefix, prefix_given) = pick("prefix", self.prefix.as_ref(), parsed, DEFAULT_PREFIX)?;
        let ours_mode = self.mode.map(|m| m.name().to_owned());
        let (mode_name, _) = pick("mode", ours_mode.as_ref(), parsed, Mode::Realtime.name())?;
        let mode = match mode_name.as_str() {
            "realtime" => Mode::Realtime,
            "lockstep" => Mode::Lockstep,
            _ => return Err(ConformArgsError::Mode(mode_name)),
        };
        if mode == Mode::Lockstep && words.is_none() {
            return Err(ConformArgsError::LockstepAttach);
        }
        let scenario = Scenario::load(&scenario_name)?;
        let names = ServiceNames::new(&prefix, &axis)?;
        let profile = Profile::new(mode, scenario.dt_s(), scenario.loop_config().watchdog_periods);
        let command = words.map(|mut words| {
            if let Some(found) = resolve_program(&words[0], bin_dir) {
                words[0] = found.to_string_lossy().into_owned();
            }
            if !self.raw {
                let has_mode = option_value(&words, "mode").is_some();
                let has_duration = option_value(&words, "duration").is_some();
                let mut add = |flag: &str, value: String| words.extend([flag.to_owned(), value]);
                if !scenario_given {
                    add("--scenario", scenario_name.clone());
                }
                if !has_mode {
                    add("--mode", mode.name().to_owned());
                }
                if !axis_given {
                    add("--axis", axis.clone());
                }
                if !prefix_given {
                    add("--prefix", prefix.clone());
                }
                if !has_duration {
                    // Twice the profile, plus start-up slack: the run must outlast the checks.
                    let needed_s = 2.0 * profile.total_periods() as f64 * scenario.dt_s() + 30.0;
                    add("--duration", format!("{needed_s:.0}"));
                }
            }
            words
        });
        Ok(ConformPlan {
            command,
            names,
            mode,
            scenario,
            start_timeout: Duration::from_secs_f64(start_timeout),
            shutdown_timeout: Duration::from_secs_f64(shutdown_timeout),
            tolerance_v,
            profile,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conform::judge::profile::PhaseKind;

    fn words(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| (*s).to_owned()).collect()
    }

    fn args(driver: Option<&str>) -> ConformArgs {
        ConformArgs {
            driver: driver.map(str::to_owned),
            attach: driver.is_none(),
            mode: None,
            scenario: None,
            axis: None,
            prefix: None,
            raw: false,
            start_timeout: 20.0,
            shutdown_timeout: 5.0,
            tolerance_v: 0.01,
        }
    }

    #[test]
    fn missing_loop_arguments_are_appended() {
        let plan = args(Some("drv --x 1")).resolve(Path::new("/nonexistent")).unwrap();
        let cmd = plan.command.unwrap();
        assert_eq!(&cmd[..3], &words(&["drv", "--x", "1"])[..]);
        for (flag, value) in
            [("scenario", "paper-adaptive"), ("mode", "realtime"), ("axis", "x"), ("prefix", "servo")]
        {
            assert_eq!(option_value(&cmd, flag).as_deref(), Some(value), "{flag}");
        }
        assert!(option_value(&cmd, "duration").is_some());
        assert_eq!(plan.names.state().as_str(), "servo/x/state");
    }

    #[test]
    fn the_driver_commands_own_values_are_used_and_checked() {
        let mut a = args(Some("drv --prefix=p1 --axis y --scenario paper-pd --duration 9"));
        let plan = a.resolve(Path::new("/")).unwrap();
        assert_eq!(plan.names.state().as_str(), "p1/y/state");
        assert_eq!(plan.scenario.name(), "paper-pd");
        let cmd = plan.command.unwrap();
        assert_eq!(cmd.iter().filter(|w| w.starts_with("--prefix")).count(), 1);
        assert_eq!(option_value(&cmd, "duration").as_deref(), Some("9"));
        a.prefix = Some("p2".into());
        assert!(matches!(
            a.resolve(Path::new("/")),
            Err(ConformArgsError::Conflict { option: "prefix", .. })
        ));
        let lockstep = args(Some("drv --mode lockstep")).resolve(Path::new("/")).unwrap();
        assert_eq!(lockstep.mode, Mode::Lockstep);
        assert_eq!(lockstep.profile.phase(PhaseKind::Pause).len, 0, "no pause in lockstep");
        let mut both = args(Some("drv --mode lockstep"));
        both.mode = Some(Mode::Realtime);
        assert!(matches!(
            both.resolve(Path::new("/")),
            Err(ConformArgsError::Conflict { option: "mode", .. })
        ));
        assert!(matches!(
            args(Some("drv --mode fast")).resolve(Path::new("/")),
            Err(ConformArgsError::Mode(_))
        ));
        let mut attach = args(None);
        attach.mode = Some(Mode::Lockstep);
        assert!(matches!(attach.resolve(Path::new("/")), Err(ConformArgsError::LockstepAttach)));
        let mut ours = args(Some("drv"));
        ours.mode = Some(Mode::Lockstep);
        let cmd = ours.resolve(Path::new("/")).unwrap().command.unwrap();
        assert_eq!(option_value(&cmd, "mode").as_deref(), Some("lockstep"));
        let mut raw = args(Some("drv --mode lockstep"));
        raw.raw = true;
        assert_eq!(
            raw.resolve(Path::new("/")).unwrap().command.unwrap(),
            words(&["drv", "--mode", "lockstep"])
        );
        let mut bad = args(Some("drv"));
        bad.tolerance_v = 0.0;
        assert!(matches!(
            bad.resolve(Path::new("/")),
            Err(ConformArgsError::NotPositive { option: "tolerance-v", .. })
        ));
        assert!(matches!(args(Some("drv 'x")).resolve(Path::new("/")), Err(ConformArgsError::Split(_))));
        assert!(args(None).resolve(Path::new("/")).unwrap().command.is_none());
    }
}
