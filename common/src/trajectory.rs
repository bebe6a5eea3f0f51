//! The reference trajectory `θd(t) = offset + a₁·sin(ω₁t) + a₂·sin(ω₂t)` with analytic
//! derivatives. The paper's is `2 + sin t + 0.5·sin 5t`.

use serde::{Deserialize, Serialize};

/// θd and its first two derivatives at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// θd (rad).
    pub theta_rad: f64,
    /// θ̇d (rad/s).
    pub omega_rad_s: f64,
    /// θ̈d (rad/s²).
    pub alpha_rad_s2: f64,
}

/// The sum-of-two-sines reference (scenario section `[reference]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Trajectory {
    /// Constant offset (rad).
    pub offset_rad: f64,
    /// Amplitude of the first sine (rad).
    pub a1_rad: f64,
    /// Angular frequency of the first sine (rad/s).
    pub w1_rad_s: f64,
    /// Amplitude of the second sine (rad).
    pub a2_rad: f64,
    /// Angular frequency of the second sine (rad/s).
    pub w2_rad_s: f64,
}

impl Default for Trajectory {
    /// The paper's `θd = 2 + sin t + 0.5 sin 5t`.
    fn default() -> Self {
        Self { offset_rad: 2.0, a1_rad: 1.0, w1_rad_s: 1.0, a2_rad: 0.5, w2_rad_s: 5.0 }
    }
}

impl Trajectory {
    /// θd, θ̇d, θ̈d at `t_s`, evaluated analytically (never integrated, so no drift).
    ///
    /// ```
    /// use common::trajectory::Trajectory;
    /// let r = Trajectory::default().at(0.0);
    /// assert_eq!((r.theta_rad, r.omega_rad_s, r.alpha_rad_s2), (2.0, 3.5, 0.0));
    /// ```
    #[inline]
    pub fn at(&self, t_s: f64) -> Reference {
        let (s1, c1) = (self.w1_rad_s * t_s).sin_cos();
        let (s2, c2) = (self.w2_rad_s * t_s).sin_cos();
        Reference {
            theta_rad: self.offset_rad + self.a1_rad * s1 + self.a2_rad * s2,
            omega_rad_s: self.a1_rad * self.w1_rad_s * c1 + self.a2_rad * self.w2_rad_s * c2,
            alpha_rad_s2: -self.a1_rad * self.w1_rad_s * self.w1_rad_s * s1
                - self.a2_rad * self.w2_rad_s * self.w2_rad_s * s2,
        }
    }

    /// θd alone at `t_s`, equal bit for bit to `at(t_s).theta_rad` (std's `sin_cos` is
    /// `(sin, cos)`), for who needs no derivative: it skips the two cosines.
    #[inline]
    pub fn theta_at(&self, t_s: f64) -> f64 {
        self.offset_rad
            + self.a1_rad * (self.w1_rad_s * t_s).sin()
            + self.a2_rad * (self.w2_rad_s * t_s).sin()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn theta_at_is_at_theta_bit_for_bit() {
        let tr = Trajectory::default();
        for i in 0..100_000 {
            let t = f64::from(i) * 1e-4;
            assert_eq!(tr.theta_at(t).to_bits(), tr.at(t).theta_rad.to_bits(), "t = {t}");
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let tr = Trajectory::default();
        let h = 1e-6;
        for i in 0..50 {
            let t = f64::from(i) * 0.37;
            let (a, b, m) = (tr.at(t - h), tr.at(t + h), tr.at(t));
            assert!(((b.theta_rad - a.theta_rad) / (2.0 * h) - m.omega_rad_s).abs() < 1e-6);
            assert!(((b.omega_rad_s - a.omega_rad_s) / (2.0 * h) - m.alpha_rad_s2).abs() < 1e-5);
        }
    }
}
