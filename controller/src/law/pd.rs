//! The PD baseline of the paper's Fig. 3: `u = w = k_d·s` with the adaptive law's own k_d and λ.

use super::{ControlLaw, Estimates, LawInput, LawOutput};
use common::config::ControllerConfig;

/// `u = k_d·(ė + λe)`: no precompensator, no robust term, no adaptation (docs/paper-notes.md #8).
#[derive(Debug, Clone)]
pub struct Pd {
    lambda_per_s: f64,
    k_d: f64,
}

impl Pd {
    /// From `[controller]` (only `lambda_per_s` and `k_d` are used).
    pub fn new(config: &ControllerConfig) -> Self {
        Self { lambda_per_s: config.lambda_per_s, k_d: config.k_d }
    }
}

impl ControlLaw for Pd {
    #[inline]
    fn step(&mut self, input: &LawInput, _adapt: bool) -> LawOutput {
        let e = input.reference.theta_rad - input.theta_rad;
        let e_dot = input.reference.omega_rad_s - input.omega_rad_s;
        let s = e_dot + self.lambda_per_s * e;
        let w = self.k_d * s;
        LawOutput {
            u_v: w,
            w_v: w,
            e_rad: e,
            s_rad_s: s,
            pd_v: w,
            model_v: 0.0,
            robust_v: 0.0,
            used: Estimates::default(),
        }
    }

    fn reset(&mut self) {}

    fn estimates(&self) -> Estimates {
        Estimates::default()
    }
}
