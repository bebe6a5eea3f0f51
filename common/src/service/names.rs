//! The service names of one axis (**contract**): `{prefix}/{axis}/…`, both parts checked once,
//! at start-up.

use iceoryx2::prelude::ServiceName;
use iceoryx2::service::service_name::ServiceNameError;

/// Default first level of every service name; tests use their own, unique prefix.
pub const DEFAULT_PREFIX: &str = "servo";
/// Default axis: one servo loop per axis, several loops (an X-Y table) side by side.
pub const DEFAULT_AXIS: &str = "x";

/// Failure to build [`ServiceNames`] from a prefix and an axis.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ServiceNamesCreateError {
    /// The prefix or the axis is empty.
    #[error("{field} must not be empty")]
    Empty {
        /// `"prefix"` or `"axis"`.
        field: &'static str,
    },
    /// The prefix or the axis contains whitespace or a control character.
    #[error("{field} {value:?} must not contain spaces or control characters")]
    Whitespace {
        /// `"prefix"` or `"axis"`.
        field: &'static str,
        /// The rejected value.
        value: String,
    },
    /// The axis contains `/`: it is one level of the service name.
    #[error("axis {value:?} must not contain '/': it is one level of the service name")]
    AxisHasSlash {
        /// The rejected axis.
        value: String,
    },
    /// The prefix starts or ends with `/` or contains `//` (an empty level).
    #[error("prefix {value:?} must not start or end with '/' nor contain an empty level \"//\"")]
    PrefixHasEmptyLevel {
        /// The rejected prefix.
        value: String,
    },
    /// iceoryx2 rejected the composed name (longer than 255 bytes, or starting with `iox2://`).
    #[error("service name {name:?} is not valid for iceoryx2 (at most 255 bytes, not \"iox2://...\")")]
    Invalid {
        /// The composed service name.
        name: String,
        /// iceoryx2's reason.
        #[source]
        source: ServiceNameError,
    },
}

/// The five iceoryx2 service names of one axis (**contract**).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    prefix: String,
    axis: String,
    state: ServiceName,
    command: ServiceName,
    state_event: ServiceName,
    command_event: ServiceName,
    progress: ServiceName,
    status: ServiceName,
}

impl ServiceNames {
    /// Names `{prefix}/{axis}/state`, `…/command`, `…/state_event`, `…/command_event`.
    ///
    /// Both parts are checked here, once, so a typo in `--axis` is one clear error at start-up
    /// instead of a service nobody else opens.
    pub fn new(prefix: &str, axis: &str) -> Result<Self, ServiceNamesCreateError> {
        check_part("prefix", prefix)?;
        check_part("axis", axis)?;
        if axis.contains('/') {
            return Err(ServiceNamesCreateError::AxisHasSlash { value: axis.to_owned() });
        }
        if prefix.starts_with('/') || prefix.ends_with('/') || prefix.contains("//") {
            return Err(ServiceNamesCreateError::PrefixHasEmptyLevel { value: prefix.to_owned() });
        }
        let name = |leaf: &str| {
            let name = format!("{prefix}/{axis}/{leaf}");
            ServiceName::new(&name).map_err(|source| ServiceNamesCreateError::Invalid { name, source })
        };
        Ok(Self {
            prefix: prefix.to_owned(),
            axis: axis.to_owned(),
            state: name("state")?,
            command: name("command")?,
            state_event: name("state_event")?,
            command_event: name("command_event")?,
            progress: name("monitor_progress")?,
            status: name("status")?,
        })
    }

    /// The names of `axis` under [`DEFAULT_PREFIX`].
    pub fn for_axis(axis: &str) -> Result<Self, ServiceNamesCreateError> {
        Self::new(DEFAULT_PREFIX, axis)
    }

    /// The prefix, e.g. `servo`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The axis, e.g. `x`.
    pub fn axis(&self) -> &str {
        &self.axis
    }

    /// `{prefix}/{axis}/state`: [`StateSample`]s, plant → controller, monitor.
    ///
    /// [`StateSample`]: crate::sample::StateSample
    pub fn state(&self) -> &ServiceName {
        &self.state
    }

    /// `{prefix}/{axis}/command`: [`CommandSample`]s, controller → plant, monitor.
    ///
    /// [`CommandSample`]: crate::sample::CommandSample
    pub fn command(&self) -> &ServiceName {
        &self.command
    }

    /// `{prefix}/{axis}/state_event`: the plant notifies after sending a state.
    pub fn state_event(&self) -> &ServiceName {
        &self.state_event
    }

    /// `{prefix}/{axis}/command_event`: the controller notifies after sending a command.
    pub fn command_event(&self) -> &ServiceName {
        &self.command_event
    }
}

impl ServiceNames {
    /// `{prefix}/{axis}/monitor_progress`: [`MonitorProgress`], monitor → plant. Lockstep only
    /// reads it, to keep a deterministic run from outrunning the monitor's buffer.
    ///
    /// [`MonitorProgress`]: crate::sample::MonitorProgress
    pub fn progress(&self) -> &ServiceName {
        &self.progress
    }

    /// `{prefix}/{axis}/status`: [`StatusSample`]s, driver and controller → monitor: their
    /// real-time settings at start-up and their counters at the end, for `report.json`.
    ///
    /// [`StatusSample`]: crate::sample::StatusSample
    pub fn status(&self) -> &ServiceName {
        &self.status
    }
}

impl Default for ServiceNames {
    /// `servo/x/…`.
    #[allow(clippy::expect_used, reason = "the default names pass every check (a unit test)")]
    fn default() -> Self {
        // Both constants pass every check above (a unit test proves it): cannot fail.
        Self::new(DEFAULT_PREFIX, DEFAULT_AXIS).expect("default service names are valid")
    }
}

fn check_part(field: &'static str, value: &str) -> Result<(), ServiceNamesCreateError> {
    if value.is_empty() {
        return Err(ServiceNamesCreateError::Empty { field });
    }
    if value.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(ServiceNamesCreateError::Whitespace { field, value: value.to_owned() });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_contract() {
        let names = ServiceNames::new("servo", "y").unwrap();
        assert_eq!(names.state().as_str(), "servo/y/state");
        assert_eq!(names.command().as_str(), "servo/y/command");
        assert_eq!(names.state_event().as_str(), "servo/y/state_event");
        assert_eq!(names.command_event().as_str(), "servo/y/command_event");
        assert_eq!((names.prefix(), names.axis()), ("servo", "y"));
        let default = ServiceNames::default();
        assert_eq!(default.state().as_str(), "servo/x/state");
        assert_eq!(ServiceNames::for_axis("x").unwrap(), default);
        assert!(ServiceNames::new("test/run-7", "x").is_ok());
    }

    #[test]
    fn invalid_names_are_refused_with_the_field_named() {
        let err = ServiceNames::new("", "x").unwrap_err();
        assert_eq!(err, ServiceNamesCreateError::Empty { field: "prefix" });
        assert_eq!(err.to_string(), "prefix must not be empty");
        let err = ServiceNames::new("servo", "").unwrap_err();
        assert_eq!(err, ServiceNamesCreateError::Empty { field: "axis" });
        let err = ServiceNames::new("servo", "x y").unwrap_err();
        assert_eq!(err.to_string(), "axis \"x y\" must not contain spaces or control characters");
        assert!(matches!(
            ServiceNames::new("my servo", "x"),
            Err(ServiceNamesCreateError::Whitespace { field: "prefix", .. })
        ));
        assert!(matches!(
            ServiceNames::new("servo", "a\tb"),
            Err(ServiceNamesCreateError::Whitespace { .. })
        ));
        assert!(matches!(
            ServiceNames::new("servo", "x/y"),
            Err(ServiceNamesCreateError::AxisHasSlash { .. })
        ));
        for prefix in ["/servo", "servo/", "a//b"] {
            assert!(matches!(
                ServiceNames::new(prefix, "x"),
                Err(ServiceNamesCreateError::PrefixHasEmptyLevel { .. })
            ));
        }
        let long = "p".repeat(300);
        let err = ServiceNames::new(&long, "x").unwrap_err();
        assert!(matches!(err, ServiceNamesCreateError::Invalid { .. }));
        assert!(std::error::Error::source(&err).is_some());
    }
}
