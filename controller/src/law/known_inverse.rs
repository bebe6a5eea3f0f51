//! An analysis law for the ablations of `servo-loop study`: the PD baseline followed by the
//! exact inverse of the plant's deadzone. It reads the true break points from the scenario, which
//! only an offline run knows, so no controller process selects it (it is not in `Law`).

use super::{ControlLaw, Estimates, LawInput, LawOutput, Pd};
use common::config::Scenario;
use common::deadzone::precompensate;

/// PD with the exact deadzone inverse: `w = k_d·s`, `u = w + μ·d₊ + (1 − μ)·d₋` with the plant's
/// true break points — the best a precompensator can do, with no adaptation, no model term and
/// no robust term. An analysis law: only the offline study knows the truth it uses.
#[derive(Debug, Clone)]
pub struct KnownInverse {
    pd: Pd,
    d_plus_v: f64,
    d_minus_v: f64,
}

impl KnownInverse {
    /// The scenario's k_d, λ and true d₊, d₋.
    pub fn new(scenario: &Scenario) -> Self {
        let a = scenario.amplifier();
        Self { pd: Pd::new(scenario.controller()), d_plus_v: a.d_plus_v, d_minus_v: a.d_minus_v }
    }
}

impl ControlLaw for KnownInverse {
    #[inline]
    fn step(&mut self, input: &LawInput, adapt: bool) -> LawOutput {
        let out = self.pd.step(input, adapt);
        let (u_v, _) = precompensate(out.w_v, self.d_plus_v, self.d_minus_v);
        LawOutput { u_v, used: self.estimates(), ..out }
    }

    fn estimates(&self) -> Estimates {
        Estimates { j_hat: 0.0, b_hat: 0.0, d_plus_hat_v: self.d_plus_v, d_minus_hat_v: self.d_minus_v }
    }

    /// Nothing is estimated: nothing to start over.
    fn reset(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_known_inverse_cancels_the_deadzone_exactly() {
        let s = Scenario::builtin("paper-adaptive").unwrap();
        let mut law = KnownInverse::new(&s);
        let r = common::trajectory::Reference { theta_rad: 1.0, omega_rad_s: 0.0, alpha_rad_s2: 0.0 };
        let out = law.step(&LawInput { theta_rad: 0.0, omega_rad_s: 0.0, reference: r }, true);
        let torque = common::deadzone::dead_zone(out.u_v, 0.08, -0.2);
        assert!((torque - out.w_v).abs() < 1e-15, "T = w: {torque} vs {}", out.w_v);
    }
}
