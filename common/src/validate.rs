//! What a valid sample is (**contract**): every process checks what it receives the same way,
//! and a rejected sample never reaches a law, a recorder or an amplifier.

use crate::config::LimitsConfig;
use crate::sample::{CommandSample, StateSample, LAYOUT_VERSION};

/// Why a state was not given to the law.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateFault {
    /// Another layout version.
    Layout,
    /// θ, θ̇ or t not finite.
    NonFinite,
    /// θ or θ̇ outside `[limits]`.
    OutOfRange,
    /// `seq` not above the last one answered.
    SeqNotIncreasing,
}

/// Checks a state against the contract and `[limits]`; `None` means the law may see it.
#[inline]
pub fn check_state(s: &StateSample, last_seq: Option<u64>, limits: &LimitsConfig) -> Option<StateFault> {
    // A position-only drive's `omega_rad_s` means nothing (the contract asks for 0.0): not
    // judged, and never used.
    let omega = s.measured_omega().unwrap_or(0.0);
    if s.layout_version != LAYOUT_VERSION {
        Some(StateFault::Layout)
    } else if !(s.theta_rad.is_finite() && omega.is_finite() && s.t_sim_s.is_finite()) {
        Some(StateFault::NonFinite)
    } else if s.theta_rad.abs() > limits.theta_max_rad || omega.abs() > limits.omega_max_rad_s {
        Some(StateFault::OutOfRange)
    } else if last_seq.is_some_and(|last| s.seq <= last) {
        Some(StateFault::SeqNotIncreasing)
    } else {
        None
    }
}

/// Whether a command may reach the amplifier: current layout, finite, |u| within the limit.
#[inline]
pub fn is_valid_command(c: &CommandSample, u_limit_v: f64) -> bool {
    c.layout_version == LAYOUT_VERSION && c.u_v.is_finite() && c.u_v.abs() <= u_limit_v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_fault_is_named() {
        let lim = LimitsConfig::default();
        let good = StateSample { seq: 5, ..StateSample::zeroed() };
        assert_eq!(check_state(&good, Some(4), &lim), None);
        assert_eq!(check_state(&good, Some(5), &lim), Some(StateFault::SeqNotIncreasing));
        let nan = StateSample { theta_rad: f64::NAN, ..good };
        assert_eq!(check_state(&nan, None, &lim), Some(StateFault::NonFinite));
        let inf = StateSample { omega_rad_s: f64::NEG_INFINITY, ..good };
        assert_eq!(check_state(&inf, None, &lim), Some(StateFault::NonFinite));
        let far = StateSample { theta_rad: 1e9, ..good };
        let position_only =
            StateSample { omega_rad_s: f64::NAN, flags: crate::sample::Flags::VELOCITY_NOT_MEASURED, ..good };
        assert_eq!(
            check_state(&position_only, None, &lim),
            None,
            "a position-only drive's speed is not judged"
        );
        assert_eq!(check_state(&far, None, &lim), Some(StateFault::OutOfRange));
        let old = StateSample { layout_version: LAYOUT_VERSION + 1, ..good };
        assert_eq!(check_state(&old, None, &lim), Some(StateFault::Layout));
    }

    #[test]
    fn commands_outside_the_limit_or_not_finite_never_pass() {
        let c = CommandSample { u_v: 1.0, ..CommandSample::zeroed() };
        assert!(is_valid_command(&c, 10.0));
        for u in [f64::NAN, f64::INFINITY, -f64::INFINITY, 10.5, -11.0] {
            assert!(!is_valid_command(&CommandSample { u_v: u, ..c }, 10.0), "{u}");
        }
    }
}
