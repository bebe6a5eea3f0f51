//! What the controller process does after it had to reset a diverged law: keep adaptation
//! frozen until the error metric is back inside the range where the forward-Euler d̂ law is
//! stable, |s_Δ| < 2/(dt·Γ·k) (docs/paper-notes.md #1). Without that, a law reset while the plant
//! is far off diverges again at once; with it, the PD, model and robust terms (with the
//! initial estimates) bring the error back first, and learning resumes from there.
//!
//! Only the controller process uses it, and only after a reset: the paper's law is otherwise
//! stepped as written, and the offline runner never resets (a divergence is a result there).

use crate::Estimate;
use common::config::{ControllerConfig, LawKind};
use common::trajectory::Trajectory;

/// See the module docs.
#[derive(Debug, Clone, Copy)]
pub struct Recovery {
    lambda_per_s: f64,
    phi_rad_s: f64,
    /// 2/(dt·Γ·k), or `None` when the d̂ law cannot go unstable (PD, Γ·k = 0).
    limit_rad_s: Option<f64>,
    frozen: bool,
}

impl Recovery {
    /// For the law of `config`, stepped every `dt_s`.
    pub fn new(config: &ControllerConfig, dt_s: f64) -> Self {
        let gain = config.gamma_plus.max(config.gamma_minus) * config.sigma_k * dt_s;
        let limit_rad_s = (config.law == LawKind::Adaptive && gain > 0.0).then(|| 2.0 / gain);
        Self { lambda_per_s: config.lambda_per_s, phi_rad_s: config.phi_rad_s, limit_rad_s, frozen: false }
    }

    /// The law was reset: freeze adaptation until [`Self::adapt`] finds the error back in range.
    pub fn on_reset(&mut self) {
        self.frozen = true;
    }

    /// Whether the law may adapt at sim time `t_sim_s` on `seen`, the state as the law sees it
    /// (the observer's estimate: a position-only drive's raw θ̇ means nothing, a differenced
    /// one jumps by whole counts). No allocation, no syscall.
    #[inline]
    pub fn adapt(&mut self, trajectory: &Trajectory, t_sim_s: f64, seen: &Estimate) -> bool {
        if !self.frozen {
            return true;
        }
        let r = trajectory.at(t_sim_s);
        let s = (r.omega_rad_s - seen.omega_rad_s) + self.lambda_per_s * (r.theta_rad - seen.theta_rad);
        // |s_Δ| = |s − Φ·sat(s/Φ)| = max(|s| − Φ, 0); with a margin of 2, not at the edge.
        let s_delta = (s.abs() - self.phi_rad_s).max(0.0);
        if self.limit_rad_s.is_none_or(|limit| s_delta < 0.5 * limit) {
            self.frozen = false;
        }
        !self.frozen
    }

    /// Whether adaptation is frozen after a reset.
    pub fn is_frozen(&self) -> bool {
        self.frozen
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::Scenario;
    use common::sample::StateSample;

    /// [`Recovery::adapt`] on a state the law sees as it is.
    fn adapt_on(rec: &mut Recovery, trajectory: &Trajectory, s: &StateSample) -> bool {
        let seen = Estimate { theta_rad: s.theta_rad, omega_rad_s: s.omega_rad_s, disturbance_v: 0.0 };
        rec.adapt(trajectory, s.t_sim_s, &seen)
    }

    fn state_off_by(scenario: &Scenario, t: f64, off_rad: f64) -> StateSample {
        let r = scenario.reference().at(t);
        StateSample {
            t_sim_s: t,
            theta_rad: r.theta_rad - off_rad,
            omega_rad_s: r.omega_rad_s,
            ..StateSample::zeroed()
        }
    }

    #[test]
    fn frozen_after_a_reset_until_the_error_is_well_inside_the_euler_limit() {
        let scenario = Scenario::builtin("paper-adaptive").unwrap();
        let mut rec = Recovery::new(scenario.controller(), scenario.dt_s());
        // Γ = 10, k = 50, dt = 1e-4: the limit is 40 rad/s, resumed below 20.
        assert!(rec.limit_rad_s.is_some_and(|l| (l - 40.0).abs() < 1e-9), "{:?}", rec.limit_rad_s);
        let traj = scenario.reference();
        assert!(adapt_on(&mut rec, traj, &state_off_by(&scenario, 0.1, 6.0)), "no reset, no freeze");
        rec.on_reset();
        // λ = 10: 6 rad off is s = 60, 2.5 rad off is s = 25 (inside 40, not inside 20).
        assert!(!adapt_on(&mut rec, traj, &state_off_by(&scenario, 0.2, 6.0)));
        assert!(!adapt_on(&mut rec, traj, &state_off_by(&scenario, 0.3, 2.5)));
        assert!(rec.is_frozen());
        assert!(adapt_on(&mut rec, traj, &state_off_by(&scenario, 0.4, 1.0)), "s = 10: adapt again");
        assert!(
            adapt_on(&mut rec, traj, &state_off_by(&scenario, 0.5, 6.0)),
            "and stays so until the next reset"
        );
    }

    #[test]
    fn pd_has_no_limit_and_never_freezes() {
        let scenario = Scenario::builtin("paper-pd").unwrap();
        let mut rec = Recovery::new(scenario.controller(), scenario.dt_s());
        assert_eq!(rec.limit_rad_s, None);
        rec.on_reset();
        assert!(adapt_on(&mut rec, scenario.reference(), &state_off_by(&scenario, 0.1, 6.0)));
    }
}
