//! The drive's units (`[ethercat]` and `[sensor]`), and the conversions both ways, with their
//! rounding stated so that a command's quantisation is a property of the scenario:
//!
//! - **torque** (0x6071 target, 0x6077 actual, 0x6072 max): INTEGER16 in ‰ of the rated torque
//!   0x6076, and the rated torque is `ethercat.rated_torque_v` volts of the plant's eq. (8)
//!   (the paper measures torque in volts at the amplifier input). One unit is the quantum
//!   `q = rated_torque_v / 1000` V. Volts → ‰: `round(u / q)` (half away from zero), saturated
//!   to ±32767; ‰ → volts: `t · q`. So `u` reaches the amplifier as `round(u/q)·q`, exactly
//!   what `[amplifier] command_quantum_v = q` does without a bus. 0x6076 itself is UNSIGNED32
//!   "mN·m": here 1 unit = 1 mV of the plant's torque, `round(1000 · rated_torque_v)`.
//! - **position** (0x6064): INTEGER32 encoder counts, `counts_per_rev` per revolution
//!   (0x608F:01 increments per 0x608F:02 = 1 revolution). With an encoder in `[sensor]` it is
//!   that encoder's count (exact, wrapping at ±2³¹ as a real drive's does); without one the drive
//!   counts `ethercat.counts_per_rev` and the count is `floor(θ / (2π/N))`, like an encoder.
//! - **velocity** (0x606C): INTEGER32 in counts/s divided by `ethercat.velocity_subdivision`
//!   (1 = counts/s, CiA 402's default "increments per second"); rad/s → units:
//!   `round(ω · N / 2π · subdivision)` saturated to the INTEGER32 range; units → rad/s:
//!   `v / subdivision · 2π / N`.

use common::config::Scenario;
use core::f64::consts::TAU;

/// The conversions of one drive. See the module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Units {
    /// The volts of 1000 ‰ (the rated torque).
    pub rated_torque_v: f64,
    /// Position counts per revolution (0x608F:01).
    pub counts_per_rev: u32,
    /// Velocity units per count/s.
    pub velocity_subdivision: u32,
}

impl Units {
    /// The units of `scenario`: `[ethercat]`, and the `[sensor]` encoder's counts when it has
    /// one.
    pub fn of(scenario: &Scenario) -> Self {
        let e = scenario.ethercat();
        let encoder = scenario.sensor().counts_per_rev;
        Self {
            rated_torque_v: e.rated_torque_v,
            counts_per_rev: if encoder > 0 { encoder } else { e.position_counts_per_rev },
            velocity_subdivision: e.velocity_subdivision,
        }
    }

    /// The torque quantum `rated_torque_v / 1000` (V per ‰).
    #[inline]
    pub fn torque_quantum_v(&self) -> f64 {
        self.rated_torque_v / 1000.0
    }

    /// Volts → ‰ of rated torque: nearest, half away from zero, saturated to ±32767.
    #[inline]
    pub fn torque_per_mille(&self, u_v: f64) -> i16 {
        let t = (u_v / self.torque_quantum_v()).round();
        if t.is_nan() {
            0
        } else {
            t.clamp(-f64::from(i16::MAX), f64::from(i16::MAX)) as i16
        }
    }

    /// ‰ of rated torque → volts.
    #[inline]
    pub fn torque_v(&self, per_mille: i16) -> f64 {
        f64::from(per_mille) * self.torque_quantum_v()
    }

    /// 0x6076 rated torque in its units (1 = 1 mV of the plant's torque).
    pub fn rated_torque(&self) -> u32 {
        (self.rated_torque_v * 1000.0).round().clamp(0.0, f64::from(u32::MAX)) as u32
    }

    /// One count (rad).
    #[inline]
    pub fn count_rad(&self) -> f64 {
        TAU / f64::from(self.counts_per_rev)
    }

    /// θ → counts (`floor`, as an incremental encoder counts edges passed), wrapped to 32 bits.
    #[inline]
    pub fn position_counts(&self, theta_rad: f64) -> i32 {
        let c = (theta_rad / self.count_rad()).floor();
        if c.is_nan() {
            0
        } else {
            wrap_i32(c as i64)
        }
    }

    /// Counts → θ (rad).
    #[inline]
    pub fn position_rad(&self, counts: i32) -> f64 {
        f64::from(counts) * self.count_rad()
    }

    /// ω (rad/s) → velocity units: nearest, half away from zero, saturated.
    #[inline]
    pub fn velocity_units(&self, omega_rad_s: f64) -> i32 {
        let v = (omega_rad_s / self.count_rad() * f64::from(self.velocity_subdivision)).round();
        if v.is_nan() {
            0
        } else {
            v.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
        }
    }

    /// Velocity units → ω (rad/s).
    #[inline]
    pub fn velocity_rad_s(&self, units: i32) -> f64 {
        f64::from(units) / f64::from(self.velocity_subdivision) * self.count_rad()
    }
}

/// The low 32 bits of a count, as a 32-bit position register wraps.
#[inline]
pub const fn wrap_i32(count: i64) -> i32 {
    count as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    const U: Units = Units { rated_torque_v: 1.0, counts_per_rev: 16384, velocity_subdivision: 1 };

    #[test]
    fn the_scenario_gives_the_units() {
        let u = Units::of(&Scenario::builtin("encoder-16k").unwrap());
        assert_eq!((u.rated_torque_v, u.counts_per_rev, u.velocity_subdivision), (1.0, 16384, 1));
        assert_eq!(Units::of(&Scenario::builtin("paper-adaptive").unwrap()).counts_per_rev, 1 << 20);
    }

    #[test]
    fn torque_rounds_to_the_nearest_quantum_and_saturates() {
        let table: &[(f64, i16)] = &[
            (0.0, 0),
            (0.0004, 0),
            (0.0005, 1),
            (-0.0005, -1),
            (0.0015, 2),
            (1.0, 1000),
            (-0.2, -200),
            (40.0, 32767),
            (-40.0, -32767),
            (f64::NAN, 0),
        ];
        for &(u, t) in table {
            assert_eq!(U.torque_per_mille(u), t, "{u} V");
        }
        assert_eq!(U.torque_v(-200), -0.2);
        assert_eq!(U.rated_torque(), 1000);
        let half = Units { rated_torque_v: 0.5, ..U };
        assert_eq!((half.torque_per_mille(0.25), half.torque_v(500)), (500, 0.25));
    }

    #[test]
    fn the_bus_quantises_as_the_amplifier_option_does() {
        // round(u/q)·q both ways: the drive's ‰ → V is the amplifier option's own product.
        let q = U.torque_quantum_v();
        for k in -3000..3000 {
            let u = f64::from(k) * 0.000_37 + 1e-9;
            assert_eq!(U.torque_v(U.torque_per_mille(u)), (u / q).round() * q, "{u}");
        }
    }

    #[test]
    fn position_floors_and_wraps_like_a_counter() {
        let c = U.count_rad();
        assert_eq!(U.position_counts(0.0), 0);
        assert_eq!(U.position_counts(0.5 * c), 0);
        assert_eq!(U.position_counts(-0.5 * c), -1);
        assert_eq!(U.position_counts(TAU), 16384);
        assert_eq!(U.position_rad(16384), TAU);
        assert_eq!(wrap_i32(i64::from(i32::MAX) + 1), i32::MIN);
    }

    #[test]
    fn velocity_in_counts_per_second_over_the_subdivision() {
        assert_eq!(U.velocity_units(TAU), 16384);
        assert_eq!(U.velocity_rad_s(16384), TAU);
        let fine = Units { velocity_subdivision: 100, ..U };
        assert_eq!(fine.velocity_units(TAU / 16384.0 * 1.234), 123);
        assert_eq!(fine.velocity_units(1e12), i32::MAX);
    }
}
