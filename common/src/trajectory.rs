//! The reference trajectory `θd(t) = offset + a₁·sin(ω₁t) + a₂·sin(ω₂t)` with analytic
//! derivatives. The paper's is `2 + sin t + 0.5·sin 5t`.
//!
//! Two optional terms make it an identification excitation (docs/identify.md): a triangle wave
//! (slow ramps at ±`ramp_rad_s`, so the command crosses the deadzone both ways at a steady
//! speed) and a repeating linear chirp (accelerations over a band of frequencies). Both are
//! zero by default, and then θd is the two sines, bit for bit.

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
    /// Triangle wave: the speed of its ramps (rad/s), 0 = none. It starts at 0 rising, so its
    /// amplitude is `ramp_rad_s·ramp_period_s/4`.
    pub ramp_rad_s: f64,
    /// Triangle wave: its period (s).
    pub ramp_period_s: f64,
    /// Chirp: amplitude (rad), 0 = none: `a·sin(2π(f₀τ + (f₁−f₀)τ²/(2T)))`, τ = t mod T.
    pub chirp_a_rad: f64,
    /// Chirp: start frequency f₀ (Hz).
    pub chirp_f0_hz: f64,
    /// Chirp: end frequency f₁ (Hz).
    pub chirp_f1_hz: f64,
    /// Chirp: the sweep's length T (s); it repeats.
    pub chirp_period_s: f64,
}

impl Default for Trajectory {
    /// The paper's `θd = 2 + sin t + 0.5 sin 5t`.
    fn default() -> Self {
        Self {
            offset_rad: 2.0,
            a1_rad: 1.0,
            w1_rad_s: 1.0,
            a2_rad: 0.5,
            w2_rad_s: 5.0,
            ramp_rad_s: 0.0,
            ramp_period_s: 4.0,
            chirp_a_rad: 0.0,
            chirp_f0_hz: 0.5,
            chirp_f1_hz: 5.0,
            chirp_period_s: 5.0,
        }
    }
}

/// The triangle wave of speed `v`, period `p` at `t`: (θ, θ̇); θ̈ is zero between corners.
#[inline]
fn triangle(v: f64, p: f64, t: f64) -> (f64, f64) {
    let tau = t.rem_euclid(p);
    let a = v * p / 4.0;
    if tau < p / 4.0 {
        (v * tau, v)
    } else if tau < 0.75 * p {
        (a - v * (tau - p / 4.0), -v)
    } else {
        (-a + v * (tau - 0.75 * p), v)
    }
}

/// The chirp of amplitude `a` from `f0` to `f1` Hz over `p` s at `t`: (θ, θ̇, θ̈).
#[inline]
fn chirp(a: f64, f0: f64, f1: f64, p: f64, t: f64) -> (f64, f64, f64) {
    use core::f64::consts::TAU;
    let tau = t.rem_euclid(p);
    let rate = (f1 - f0) / p;
    let phase = TAU * (f0 * tau + 0.5 * rate * tau * tau);
    let dphase = TAU * (f0 + rate * tau);
    let (s, c) = phase.sin_cos();
    (a * s, a * c * dphase, -a * s * dphase * dphase + a * c * TAU * rate)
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
        let mut r = Reference {
            theta_rad: self.offset_rad + self.a1_rad * s1 + self.a2_rad * s2,
            omega_rad_s: self.a1_rad * self.w1_rad_s * c1 + self.a2_rad * self.w2_rad_s * c2,
            alpha_rad_s2: -self.a1_rad * self.w1_rad_s * self.w1_rad_s * s1
                - self.a2_rad * self.w2_rad_s * self.w2_rad_s * s2,
        };
        // Only when set: the paper's θd stays the two sines to the bit.
        if self.ramp_rad_s != 0.0 {
            let (th, om) = triangle(self.ramp_rad_s, self.ramp_period_s, t_s);
            r.theta_rad += th;
            r.omega_rad_s += om;
        }
        if self.chirp_a_rad != 0.0 {
            let (th, om, al) =
                chirp(self.chirp_a_rad, self.chirp_f0_hz, self.chirp_f1_hz, self.chirp_period_s, t_s);
            r.theta_rad += th;
            r.omega_rad_s += om;
            r.alpha_rad_s2 += al;
        }
        r
    }

    /// The largest |θd − offset| the trajectory reaches (rad): the sum of its amplitudes.
    pub fn amplitude_rad(&self) -> f64 {
        self.a1_rad.abs()
            + self.a2_rad.abs()
            + (self.ramp_rad_s * self.ramp_period_s / 4.0).abs()
            + self.chirp_a_rad.abs()
    }

    /// θd alone at `t_s`, equal bit for bit to `at(t_s).theta_rad` (std's `sin_cos` is
    /// `(sin, cos)`), for who needs no derivative: it skips the two cosines.
    #[inline]
    pub fn theta_at(&self, t_s: f64) -> f64 {
        let mut theta = self.offset_rad
            + self.a1_rad * (self.w1_rad_s * t_s).sin()
            + self.a2_rad * (self.w2_rad_s * t_s).sin();
        if self.ramp_rad_s != 0.0 {
            theta += triangle(self.ramp_rad_s, self.ramp_period_s, t_s).0;
        }
        if self.chirp_a_rad != 0.0 {
            theta += chirp(self.chirp_a_rad, self.chirp_f0_hz, self.chirp_f1_hz, self.chirp_period_s, t_s).0;
        }
        theta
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
    fn excitation_terms_derivatives_match_finite_differences() {
        let tr = Trajectory {
            ramp_rad_s: 1.5,
            ramp_period_s: 4.0,
            chirp_a_rad: 0.1,
            chirp_f0_hz: 0.5,
            chirp_f1_hz: 6.0,
            chirp_period_s: 5.0,
            ..Trajectory::default()
        };
        let h = 1e-6;
        for i in 0..200 {
            // Away from the triangle's corners (multiples of 1 s here), where θ̇d jumps.
            let t = f64::from(i) * 0.0937 + 0.013;
            if (t - t.round()).abs() < 1e-3 {
                continue;
            }
            let (a, b, m) = (tr.at(t - h), tr.at(t + h), tr.at(t));
            assert_eq!(tr.theta_at(t).to_bits(), m.theta_rad.to_bits(), "t = {t}");
            assert!(((b.theta_rad - a.theta_rad) / (2.0 * h) - m.omega_rad_s).abs() < 1e-5, "t = {t}");
            assert!(((b.omega_rad_s - a.omega_rad_s) / (2.0 * h) - m.alpha_rad_s2).abs() < 1e-3, "t = {t}");
        }
        let peak =
            (0..100_000).map(|i| tr.theta_at(f64::from(i) * 1e-4) - 2.0).fold(0.0f64, |m, x| m.max(x.abs()));
        assert!(
            peak <= tr.amplitude_rad() + 1e-12 && peak > 1.5,
            "peak {peak}, bound {}",
            tr.amplitude_rad()
        );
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
