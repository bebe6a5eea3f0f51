//! The robust adaptive deadzone compensator of the seed paper, eq. (13)–(21).
//!
//! `w = k_d·s + Ĵ(θ̈d + λė) + B̂·θ̇ + k*·sat(s/Φ)` (eq. 20), precompensated by the adaptive
//! deadzone inverse `u = w + μ·d̂₊ + (1 − μ)·d̂₋` (eq. 4). The estimates follow eq. (21): Ĵ and
//! B̂ by gradient laws with projection onto their known intervals, d̂ with a σ-modification
//! (`−k·Γ·d̂·|s_Δ|`, "leakage" that keeps d̂ bounded), all driven by the boundary-layer error
//! `s_Δ = s − Φ·sat(s/Φ)`, which is zero inside the layer so the estimates freeze there.

use super::{ControlLaw, Estimates, LawInput, LawOutput};
use common::config::{ControllerConfig, InitialProjection};
use common::deadzone::precompensate;

/// The paper's controller; its state is the four estimates.
#[derive(Debug, Clone)]
pub struct RobustAdaptive {
    lambda_per_s: f64,
    k_d: f64,
    k_star_v: f64,
    phi_rad_s: f64,
    k_j: f64,
    k_b: f64,
    gamma_plus: f64,
    gamma_minus: f64,
    sigma_k: f64,
    j_range: (f64, f64),
    b_range: (f64, f64),
    dt_s: f64,
    est: Estimates,
    initial: Estimates,
}

/// One forward-Euler step of a projected estimate (docs/paper-notes.md #6): the rate is zeroed at (or
/// beyond) a bound when it points outward; after the step the estimate is clamped on the side it
/// moved toward. Starting inside the interval, it never leaves it; starting outside (`onesided`),
/// it never moves further out and never overshoots the far bound.
///
/// ```
/// use controller::law::project_step;
/// assert_eq!(project_step(1.0, 5.0, 0.1, (0.0, 1.0)), 1.0); // at the bound, pointing out
/// assert_eq!(project_step(0.9, 5.0, 0.1, (0.0, 1.0)), 1.0); // would overshoot: clamped
/// assert_eq!(project_step(1.0, -2.0, 0.1, (0.0, 1.0)), 0.8); // pointing in: free
/// ```
#[inline]
pub fn project_step(value: f64, rate: f64, dt_s: f64, (lo, hi): (f64, f64)) -> f64 {
    let rate = if (value >= hi && rate > 0.0) || (value <= lo && rate < 0.0) { 0.0 } else { rate };
    let next = value + dt_s * rate;
    if rate > 0.0 {
        next.min(hi)
    } else if rate < 0.0 {
        next.max(lo)
    } else {
        value
    }
}

/// The σ-modification decays an unused d̂ geometrically toward zero, into subnormal numbers
/// (below 2.2e-308 V: physically zero), where x86 arithmetic is ~100× slower — a real-time
/// hazard measured as a 1.6× slower offline loop. Flush them to zero, deterministically.
#[inline]
fn flush_subnormal(x: f64) -> f64 {
    if x.is_subnormal() {
        0.0
    } else {
        x
    }
}

impl RobustAdaptive {
    /// From `[controller]`, stepping every `dt_s`.
    pub fn new(c: &ControllerConfig, dt_s: f64) -> Self {
        let (j_hat, b_hat) = match c.initial_projection {
            InitialProjection::Clamp => (c.j_hat0.clamp(c.j_min, c.j_max), c.b_hat0.clamp(c.b_min, c.b_max)),
            InitialProjection::Onesided => (c.j_hat0, c.b_hat0),
        };
        let initial =
            Estimates { j_hat, b_hat, d_plus_hat_v: c.d_plus_hat0_v, d_minus_hat_v: c.d_minus_hat0_v };
        Self {
            lambda_per_s: c.lambda_per_s,
            k_d: c.k_d,
            k_star_v: c.k_star_v,
            phi_rad_s: c.phi_rad_s,
            k_j: c.k_j,
            k_b: c.k_b,
            gamma_plus: c.gamma_plus,
            gamma_minus: c.gamma_minus,
            sigma_k: c.sigma_k,
            j_range: (c.j_min, c.j_max),
            b_range: (c.b_min, c.b_max),
            dt_s,
            est: initial,
            initial,
        }
    }
}

impl ControlLaw for RobustAdaptive {
    #[inline]
    fn step(&mut self, input: &LawInput, adapt: bool) -> LawOutput {
        let r = &input.reference;
        let used = self.est;
        // Eq. (12)-(13): tracking error and error metric.
        let e = r.theta_rad - input.theta_rad;
        let e_dot = r.omega_rad_s - input.omega_rad_s;
        let s = e_dot + self.lambda_per_s * e;
        // Eq. (15): boundary layer.
        let sat_s = (s / self.phi_rad_s).clamp(-1.0, 1.0);
        let s_delta = s - self.phi_rad_s * sat_s;
        // Eq. (20): the regressor θ̈d + λė multiplies Ĵ.
        let regressor = r.alpha_rad_s2 + self.lambda_per_s * e_dot;
        let pd = self.k_d * s;
        let model = used.j_hat * regressor + used.b_hat * input.omega_rad_s;
        let robust = self.k_star_v * sat_s;
        let w = pd + model + robust;
        // Eq. (4): the adaptive deadzone precompensator.
        let (u, mu) = precompensate(w, used.d_plus_hat_v, used.d_minus_hat_v);

        if adapt {
            // Eq. (21), forward Euler; the new estimates are first used at the next step.
            let j_rate = self.k_j * regressor * s_delta;
            let b_rate = self.k_b * input.omega_rad_s * s_delta;
            let abs_sd = s_delta.abs();
            let dp_rate = self.gamma_plus * (mu * s_delta - self.sigma_k * used.d_plus_hat_v * abs_sd);
            let dm_rate =
                self.gamma_minus * ((1.0 - mu) * s_delta - self.sigma_k * used.d_minus_hat_v * abs_sd);
            self.est = Estimates {
                j_hat: project_step(used.j_hat, j_rate, self.dt_s, self.j_range),
                b_hat: project_step(used.b_hat, b_rate, self.dt_s, self.b_range),
                d_plus_hat_v: flush_subnormal(used.d_plus_hat_v + self.dt_s * dp_rate),
                d_minus_hat_v: flush_subnormal(used.d_minus_hat_v + self.dt_s * dm_rate),
            };
        }

        LawOutput { u_v: u, w_v: w, e_rad: e, s_rad_s: s, pd_v: pd, model_v: model, robust_v: robust, used }
    }

    fn estimates(&self) -> Estimates {
        self.est
    }

    fn reset(&mut self) {
        self.est = self.initial;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::trajectory::Reference;

    fn paper() -> ControllerConfig {
        ControllerConfig::default()
    }

    #[test]
    fn one_step_against_hand_computed_numbers() {
        // λ = 10, k_d = 0.1, k* = 0.5, Φ = 0.002, k_J = 0.001, k_B = 0.1, Γ = 10, k = 50,
        // Ĵ(0) = B̂(0) = 0 clamped to 5e-3, d̂(0) = 0, dt = 1e-4.
        let mut law = RobustAdaptive::new(&paper(), 1e-4);
        let input = LawInput {
            theta_rad: 0.5,
            omega_rad_s: 1.0,
            reference: Reference { theta_rad: 0.6, omega_rad_s: 1.5, alpha_rad_s2: -2.0 },
        };
        let out = law.step(&input, true);
        // e = 0.1, ė = 0.5, s = 0.5 + 10·0.1 = 1.5 (outside Φ: sat = 1, s_Δ = 1.498)
        assert!((out.e_rad - 0.1).abs() < 1e-15);
        assert!((out.s_rad_s - 1.5).abs() < 1e-14);
        // w = 0.1·1.5 + 5e-3·(−2 + 10·0.5) + 5e-3·1.0 + 0.5·1 = 0.15 + 0.015 + 0.005 + 0.5 = 0.67
        assert!((out.pd_v - 0.15).abs() < 1e-15);
        assert!((out.model_v - 0.02).abs() < 1e-15);
        assert_eq!(out.robust_v, 0.5);
        assert!((out.w_v - 0.67).abs() < 1e-14);
        // μ = 1, d̂₊ = 0 → u = w
        assert_eq!(out.u_v, out.w_v);
        assert_eq!(out.used.j_hat, 5e-3);
        let est = law.estimates();
        let s_delta = 1.5 - 0.002;
        // Ĵ rate = 0.001·3·1.498, B̂ rate = 0.1·1·1.498 (both inside the interval)
        assert!((est.j_hat - (5e-3 + 1e-4 * 0.001 * 3.0 * s_delta)).abs() < 1e-16);
        assert!((est.b_hat - (5e-3 + 1e-4 * 0.1 * s_delta)).abs() < 1e-16);
        // d̂₊ rate = 10·(1·1.498 − 50·0·1.498); d̂₋ rate = 10·(0 − 0) = 0
        assert!((est.d_plus_hat_v - 1e-4 * 10.0 * s_delta).abs() < 1e-15);
        assert_eq!(est.d_minus_hat_v, 0.0);
    }

    #[test]
    fn inside_the_boundary_layer_nothing_adapts_and_w_is_continuous() {
        let mut law = RobustAdaptive::new(&paper(), 1e-4);
        let before = law.estimates();
        let r = Reference { theta_rad: 1.0, omega_rad_s: 0.0, alpha_rad_s2: 0.0 };
        // s = 0 − 0 + 10·1e-4 = 1e-3 < Φ
        let out = law.step(&LawInput { theta_rad: 1.0 - 1e-4, omega_rad_s: 0.0, reference: r }, true);
        assert_eq!(law.estimates(), before);
        assert!((out.robust_v - 0.5 * 0.5).abs() < 1e-12, "k*·s/Φ = 0.5·0.5");
    }

    #[test]
    fn frozen_step_leaves_the_estimates() {
        let mut law = RobustAdaptive::new(&paper(), 1e-4);
        let before = law.estimates();
        let r = Reference { theta_rad: 2.0, omega_rad_s: 3.5, alpha_rad_s2: 0.0 };
        law.step(&LawInput { theta_rad: 0.0, omega_rad_s: 0.0, reference: r }, false);
        assert_eq!(law.estimates(), before);
    }

    #[test]
    fn negative_w_uses_d_minus() {
        let mut c = paper();
        c.d_plus_hat0_v = 0.08;
        c.d_minus_hat0_v = -0.2;
        let mut law = RobustAdaptive::new(&c, 1e-4);
        let r = Reference { theta_rad: 0.0, omega_rad_s: 0.0, alpha_rad_s2: 0.0 };
        let out = law.step(&LawInput { theta_rad: 1.0, omega_rad_s: 0.0, reference: r }, false);
        assert!(out.w_v < 0.0);
        assert_eq!(out.u_v, out.w_v - 0.2);
    }

    #[test]
    fn projection_never_leaves_its_interval_under_adversarial_rates() {
        let range = (5e-3, 1.1e-2);
        let mut x = 5e-3;
        let mut seed = 0x9E37_79B9_7F4A_7C15_u64;
        for _ in 0..200_000 {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            // Rates up to ±1e6 per second: one step may jump far past either bound.
            let rate = ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 2e6;
            x = project_step(x, rate, 1e-4, range);
            assert!((range.0..=range.1).contains(&x), "left the interval: {x}");
        }
        for rate in [f64::MAX, -f64::MAX, 1e300, -1e300] {
            let y = project_step(8e-3, rate, 1e-4, range);
            assert!((range.0..=range.1).contains(&y), "{rate} → {y}");
        }
    }

    #[test]
    fn onesided_start_moves_only_inward() {
        let range = (5e-3, 1.1e-2);
        assert_eq!(project_step(0.0, -1.0, 1e-4, range), 0.0, "outward from below: blocked");
        assert_eq!(project_step(0.0, 1.0, 1e-4, range), 1e-4, "inward: free, not clamped up");
        assert_eq!(project_step(0.0, 1e9, 1e-4, range), 1.1e-2, "no overshoot past the far bound");
        let mut c = paper();
        c.initial_projection = InitialProjection::Onesided;
        assert_eq!(RobustAdaptive::new(&c, 1e-4).estimates().j_hat, 0.0);
        c.initial_projection = InitialProjection::Clamp;
        assert_eq!(RobustAdaptive::new(&c, 1e-4).estimates().j_hat, 5e-3);
    }

    #[test]
    fn beyond_the_euler_limit_the_d_law_diverges_and_reset_starts_over() {
        // |s_Δ| held at ~60 rad/s > 2/(dt·Γ·k) = 40: the forward-Euler d̂ law is unstable
        // (docs/paper-notes.md #1); it grows by |1 − dt·Γ·k·|s_Δ|| ≈ 2 per step until not finite.
        let mut law = RobustAdaptive::new(&paper(), 1e-4);
        let initial = law.estimates();
        let input = LawInput {
            theta_rad: 0.0,
            omega_rad_s: 0.0,
            reference: Reference { theta_rad: 6.0, omega_rad_s: 0.0, alpha_rad_s2: 0.0 },
        };
        let steps = (1..=5_000).find(|_| {
            let out = law.step(&input, true);
            crate::diverged(out.u_v, &law.estimates())
        });
        let steps = steps.expect("the d̂ law diverges beyond the Euler limit");
        assert!(steps > 10, "not at once: {steps}");
        law.reset();
        assert_eq!(law.estimates(), initial);
        let out = law.step(&input, true);
        assert!(!crate::diverged(out.u_v, &law.estimates()), "one step after a reset is finite again");
        // Within the limit (|s_Δ| ≈ 20) the same law stays finite.
        let mut calm = RobustAdaptive::new(&paper(), 1e-4);
        let input = LawInput { reference: Reference { theta_rad: 2.0, ..input.reference }, ..input };
        assert!((0..5_000).all(|_| {
            let out = calm.step(&input, true);
            !crate::diverged(out.u_v, &calm.estimates())
        }));
    }
}
