//! The non-symmetrical deadzone of the seed paper, eq. (1)–(4).
//!
//! `d_plus_v ≥ 0` and `d_minus_v ≤ 0` are the two break points in volts; the amplifier passes
//! nothing while `d₋ < u ≤ d₊`.

/// The deadzone `T = D_d(u)` of eq. (1): `u − d₊` above `d₊`, zero inside, `u − d₋` at or below `d₋`.
///
/// ```
/// use common::deadzone::dead_zone;
/// assert_eq!(dead_zone(0.5, 0.25, -0.125), 0.25);
/// assert_eq!(dead_zone(0.1, 0.25, -0.125), 0.0);
/// assert_eq!(dead_zone(-0.5, 0.25, -0.125), -0.375);
/// ```
#[inline]
pub fn dead_zone(u_v: f64, d_plus_v: f64, d_minus_v: f64) -> f64 {
    if u_v > d_plus_v {
        u_v - d_plus_v
    } else if u_v > d_minus_v {
        0.0
    } else {
        u_v - d_minus_v
    }
}

/// The non-symmetrical saturation `sat_d(u)` of eq. (3), so that `D_d(u) = u − sat_d(u)` (eq. 2).
#[inline]
pub fn sat_d(u_v: f64, d_plus_v: f64, d_minus_v: f64) -> f64 {
    if u_v > d_plus_v {
        d_plus_v
    } else if u_v > d_minus_v {
        u_v
    } else {
        d_minus_v
    }
}

/// The adaptive precompensator of eq. (4): `u = w + μ·d̂₊ + (1 − μ)·d̂₋`, with `μ = 1` for
/// `w ≥ 0` and `μ = 0` otherwise. Returns `(u, μ)`.
#[inline]
pub fn precompensate(w_v: f64, d_plus_hat_v: f64, d_minus_hat_v: f64) -> (f64, f64) {
    if w_v >= 0.0 {
        (w_v + d_plus_hat_v, 1.0)
    } else {
        (w_v + d_minus_hat_v, 0.0)
    }
}

/// A symmetric amplifier limit `±u_max` (V), `None` for an ideal amplifier.
#[inline]
pub fn saturate(u_v: f64, u_max_v: Option<f64>) -> f64 {
    match u_max_v {
        Some(max) => u_v.clamp(-max, max),
        None => u_v,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DP: f64 = 0.08;
    const DM: f64 = -0.2;

    #[test]
    fn deadzone_at_and_around_both_break_points() {
        assert_eq!(dead_zone(DP, DP, DM), 0.0, "u = d+ is inside (eq. 1: d- < u <= d+)");
        assert_eq!(dead_zone(DM, DP, DM), 0.0, "u = d- gives u - d- = 0");
        let above = f64::from_bits(DP.to_bits() + 1);
        assert!(dead_zone(above, DP, DM) > 0.0);
        assert_eq!(dead_zone(above, DP, DM), above - DP);
        let below = f64::from_bits(DM.to_bits() + 1); // more negative
        assert!(below < DM);
        assert!(dead_zone(below, DP, DM) < 0.0);
        assert_eq!(dead_zone(0.0, DP, DM), 0.0);
        assert_eq!(dead_zone(0.079, DP, DM), 0.0);
        assert_eq!(dead_zone(-0.199, DP, DM), 0.0);
        assert_eq!(dead_zone(1.0, DP, DM), 1.0 - DP);
        assert_eq!(dead_zone(-1.0, DP, DM), -1.0 - DM);
    }

    #[test]
    fn deadzone_is_u_minus_sat_d() {
        for i in -400..=400 {
            let u = f64::from(i) * 1e-3;
            assert_eq!(dead_zone(u, DP, DM), u - sat_d(u, DP, DM), "u = {u}");
        }
    }

    #[test]
    fn saturation_clamps_symmetrically() {
        assert_eq!(saturate(1.0, Some(0.8)), 0.8);
        assert_eq!(saturate(-1.0, Some(0.8)), -0.8);
        assert_eq!(saturate(0.8, Some(0.8)), 0.8);
        assert_eq!(saturate(0.3, Some(0.8)), 0.3);
        assert_eq!(saturate(5.0, None), 5.0);
    }

    #[test]
    fn exact_estimates_make_the_precompensated_deadzone_the_identity() {
        // Dyadic values: the sums are exact, so eq. (7) with d~ = 0 holds to the bit.
        let (dp, dm) = (0.125, -0.25);
        for w in [-1.0, -0.25, -0.0625, 0.0, 0.0625, 0.125, 1.5] {
            let (u, _) = precompensate(w, dp, dm);
            assert_eq!(dead_zone(u, dp, dm), w, "w = {w}");
        }
        // The paper's values: exact up to the rounding of one add and one subtract.
        for i in -1000..=1000 {
            let w = f64::from(i) * 1.37e-3;
            let (u, mu) = precompensate(w, DP, DM);
            assert_eq!(mu, if w >= 0.0 { 1.0 } else { 0.0 });
            let t = dead_zone(u, DP, DM);
            assert!((t - w).abs() <= 2.0 * f64::EPSILON * (w.abs() + DP - DM), "w = {w}, T = {t}");
        }
    }

    #[test]
    fn mu_is_one_at_zero() {
        assert_eq!(precompensate(0.0, DP, DM), (DP, 1.0));
        assert_eq!(precompensate(-1e-300, DP, DM).1, 0.0);
    }
}
