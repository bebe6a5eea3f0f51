//! The DC servo of eq. (8), integrated by classic fourth-order Runge-Kutta.

use common::config::PlantConfig;

/// `J·θ̈ + B·θ̇ + T_d + T_c·sign(θ̇) = T`, state (θ, θ̇).
#[derive(Debug, Clone)]
pub struct DcServo {
    j: f64,
    b: f64,
    coulomb_v: f64,
    theta_rad: f64,
    omega_rad_s: f64,
}

impl DcServo {
    /// From `[plant]`, at θ(0), θ̇(0).
    pub fn new(config: &PlantConfig, theta0_rad: f64, omega0_rad_s: f64) -> Self {
        Self {
            j: config.j,
            b: config.b,
            coulomb_v: config.coulomb_v,
            theta_rad: theta0_rad,
            omega_rad_s: omega0_rad_s,
        }
    }

    /// θ (rad).
    pub fn theta_rad(&self) -> f64 {
        self.theta_rad
    }

    /// θ̇ (rad/s).
    pub fn omega_rad_s(&self) -> f64 {
        self.omega_rad_s
    }

    #[inline]
    fn alpha(&self, omega: f64, torque_v: f64, t_d_v: f64) -> f64 {
        // signum(0.0) is 1 in Rust; Coulomb friction at rest is zero here.
        let coulomb = if omega > 0.0 {
            self.coulomb_v
        } else if omega < 0.0 {
            -self.coulomb_v
        } else {
            0.0
        };
        (torque_v - t_d_v - coulomb - self.b * omega) / self.j
    }

    /// One RK4 step of `h_s` with the motor torque T and disturbance T_d held.
    #[inline]
    pub fn step(&mut self, torque_v: f64, t_d_v: f64, h_s: f64) {
        let (th, om) = (self.theta_rad, self.omega_rad_s);
        let k1 = (om, self.alpha(om, torque_v, t_d_v));
        let o2 = om + 0.5 * h_s * k1.1;
        let k2 = (o2, self.alpha(o2, torque_v, t_d_v));
        let o3 = om + 0.5 * h_s * k2.1;
        let k3 = (o3, self.alpha(o3, torque_v, t_d_v));
        let o4 = om + h_s * k3.1;
        let k4 = (o4, self.alpha(o4, torque_v, t_d_v));
        self.theta_rad = th + h_s / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0);
        self.omega_rad_s = om + h_s / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_rk4_step_matches_the_closed_form_for_constant_torque() {
        let cfg = PlantConfig::default();
        let (j, b) = (cfg.j, cfg.b);
        for &(theta0, omega0, torque, h) in
            &[(0.0, 0.0, 0.5, 1e-4), (1.0, -2.0, 0.3, 1e-4), (0.2, 3.0, -0.7, 1e-3), (0.0, 0.0, 1.0, 5e-4)]
        {
            let mut servo = DcServo::new(&cfg, theta0, omega0);
            servo.step(torque, 0.0, h);
            let w_inf = torque / b;
            let decay = (-b * h / j).exp();
            let omega = w_inf + (omega0 - w_inf) * decay;
            let theta = theta0 + w_inf * h + (omega0 - w_inf) * (j / b) * (1.0 - decay);
            assert!((servo.omega_rad_s() - omega).abs() < 1e-12, "ω: {} vs {omega}", servo.omega_rad_s());
            assert!((servo.theta_rad() - theta).abs() < 1e-12, "θ: {} vs {theta}", servo.theta_rad());
        }
    }

    #[test]
    fn disturbance_acts_against_the_torque() {
        let cfg = PlantConfig::default();
        let mut a = DcServo::new(&cfg, 0.0, 0.0);
        a.step(0.4, 0.4, 1e-3);
        assert_eq!((a.theta_rad(), a.omega_rad_s()), (0.0, 0.0));
    }

    #[test]
    fn coulomb_friction_opposes_motion() {
        let cfg = PlantConfig { coulomb_v: 0.05, ..PlantConfig::default() };
        let mut s = DcServo::new(&cfg, 0.0, 1.0);
        let free = {
            let mut f = DcServo::new(&PlantConfig::default(), 0.0, 1.0);
            f.step(0.0, 0.0, 1e-3);
            f.omega_rad_s()
        };
        s.step(0.0, 0.0, 1e-3);
        assert!(s.omega_rad_s() < free);
    }
}
