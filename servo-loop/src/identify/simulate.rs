//! The identified model run forward, pure: the recorded voltages through the deadzone, the
//! delay and eq. (8) with Coulomb friction (the emulator's own RK4, [`plant_sim::DcServo`]),
//! for the held-out validation and its NRMSE.

use super::fit::Plant;
use common::config::PlantConfig;
use common::deadzone::dead_zone;
use plant_sim::DcServo;

/// The model's response over periods `from..u.len()` to the recorded `u`, from (θ₀, θ̇₀):
/// θ and θ̇ at the start of every period.
pub fn open_loop(
    p: &Plant,
    u: &[f64],
    dt_s: f64,
    from: usize,
    theta0: f64,
    omega0: f64,
) -> (Vec<f64>, Vec<f64>) {
    let config = PlantConfig { j: p.j, b: p.b.max(0.0), coulomb_v: p.coulomb_v.max(0.0) };
    let mut servo = DcServo::new(&config, theta0, omega0);
    let n = u.len().saturating_sub(from);
    let (mut th, mut om) = (Vec::with_capacity(n), Vec::with_capacity(n));
    let m = p.delay_periods.floor();
    let f = p.delay_periods - m;
    for k in from..u.len() {
        th.push(servo.theta_rad());
        om.push(servo.omega_rad_s());
        let at = |i: i64| u[i.clamp(0, u.len() as i64 - 1) as usize];
        let i = k as i64 - m as i64;
        let old = dead_zone(at(i - 1), p.d_plus_v, p.d_minus_v);
        let new = dead_zone(at(i), p.d_plus_v, p.d_minus_v);
        if f > 0.0 {
            servo.step(old, 0.0, f * dt_s);
        }
        servo.step(new, 0.0, (1.0 - f) * dt_s);
    }
    (th, om)
}

/// rms(model − measured) / std(measured) over the periods where both are finite (a period
/// without a state is NaN): 0 is a perfect model, 1 no better than the mean.
pub fn nrmse(model: &[f64], measured: &[f64]) -> f64 {
    let pairs: Vec<(f64, f64)> = model
        .iter()
        .zip(measured)
        .map(|(a, b)| (*a, *b))
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .collect();
    if pairs.is_empty() {
        return f64::NAN;
    }
    let n = pairs.len() as f64;
    let mean = pairs.iter().map(|p| p.1).sum::<f64>() / n;
    let var = pairs.iter().map(|p| (p.1 - mean).powi(2)).sum::<f64>() / n;
    let err = pairs.iter().map(|p| (p.0 - p.1).powi(2)).sum::<f64>() / n;
    (err / var).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_model_of_the_emulator_reproduces_it() {
        let p = Plant {
            j: 7.876e-3,
            b: 8.666e-3,
            coulomb_v: 0.0,
            d_plus_v: 0.08,
            d_minus_v: -0.2,
            delay_periods: 0.0,
        };
        let u: Vec<f64> = (0..1000).map(|k| (k as f64 * 0.01).sin()).collect();
        let (th, _) = open_loop(&p, &u, 1e-4, 0, 0.0, 0.0);
        let mut e = plant_sim::Emulator::new(
            &common::config::Scenario::builtin("paper-adaptive").unwrap_or_else(|e| panic!("{e}")),
        );
        for (k, &x) in u.iter().enumerate() {
            assert_eq!(th[k], e.servo().theta_rad(), "k {k}");
            e.hold(x, k as u64, k as f64 * 1e-4, 1e-4);
        }
        assert_eq!(nrmse(&th, &th), 0.0);
    }
}
