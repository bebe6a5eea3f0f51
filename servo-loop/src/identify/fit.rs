//! The fit, pure: eq. (8) with Coulomb friction and the deadzone of eq. (1), weighted over
//! windows of the record by a modulating function φ that vanishes with its slope at both ends,
//! so that integrating by parts moves every derivative off the measured angle onto φ:
//!
//! ```text
//! J·∫φ''·θ dt − B·∫φ'·θ dt + T_c·∫φ·sgn θ̂̇ dt = ∫φ·D_d(u(t − τ)) dt
//! ```
//!
//! `θ` is the measured angle (encoder counts: no velocity or acceleration is differentiated out
//! of them), `θ̂̇` a smoothed velocity used only for the sign of the friction and to leave out
//! windows where the axis stood still, `u` the commanded voltage held over each period, and
//! `D_d(u) = u − d₊` above d₊, `u − d₋` at or below d₋, zero between. Given which side of the
//! deadzone each period is on, every window's equation is linear in J, B, T_c, d₊, d₋ (the
//! sides' φ-weights are d₊'s and d₋'s regressors): one linear least squares. Which side each
//! period is on depends on d₊, d₋ themselves, so the sides are assigned from the current
//! estimate and the least squares solved again — a Gauss–Newton step on the piecewise-linear
//! model — until the assignment no longer lowers the residual. The loop delay τ (fractional
//! periods: over period k the voltage is `u[k−m−1]` for the first f of it and `u[k−m]` after,
//! τ = m + f) enters nonlinearly and is found by a profile search of the residual over τ. The
//! covariance of all six is the sandwich at the optimum (HC3, disjoint windows), and the 95 %
//! intervals use Student's t.

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use std::ops::Range;

/// The names of the fitted parameters, in [`Plant::as_array`] order.
pub const NAMES: [&str; 6] = ["j", "b", "coulomb_v", "d_plus_v", "d_minus_v", "delay_periods"];

/// The identified plant: eq. (8), the deadzone of eq. (1) (slope 1) and the loop delay.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Plant {
    /// Inertia J (V·s²/rad).
    pub j: f64,
    /// Viscous friction B (V·s/rad).
    pub b: f64,
    /// Coulomb friction T_c (V).
    pub coulomb_v: f64,
    /// The deadzone's upper break point d₊ (V).
    pub d_plus_v: f64,
    /// The deadzone's lower break point d₋ (V).
    pub d_minus_v: f64,
    /// Sensor-to-actuator delay τ, in periods.
    pub delay_periods: f64,
}

impl Plant {
    /// The six in [`NAMES`] order.
    pub fn as_array(&self) -> [f64; 6] {
        [self.j, self.b, self.coulomb_v, self.d_plus_v, self.d_minus_v, self.delay_periods]
    }

    fn from_array(p: [f64; 6]) -> Self {
        Self { j: p[0], b: p[1], coulomb_v: p[2], d_plus_v: p[3], d_minus_v: p[4], delay_periods: p[5] }
    }
}

/// How the fit cuts and searches the record.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Settings {
    /// Half-width of the velocity smoother (periods): ω̂ is the least-squares slope of θ over
    /// `2·half + 1` periods.
    pub smooth_half: usize,
    /// Periods per window.
    pub window: usize,
    /// The delay searched, in periods: from −1 (a non-causal delay, so that a true zero lies
    /// inside the search and its interval is two-sided) to this.
    pub max_delay_periods: f64,
}

impl Settings {
    /// The defaults for period `dt_s`: ω̂ over ±5 ms, windows of 100 ms, delays up to 2 ms.
    /// (Windows of 50 ms: B's error up to 3.2 % in the 50 seeded runs; 100 ms: 1.1 %.)
    pub fn for_period(dt_s: f64) -> Self {
        let periods = |s: f64| ((s / dt_s).round() as usize).max(1);
        Self { smooth_half: periods(5e-3), window: periods(100e-3).max(8), max_delay_periods: 2e-3 / dt_s }
    }
}

/// Why the parameters cannot be identified from these samples.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    /// Too few usable windows.
    #[error("too few usable windows to fit ({usable} of {total}; at least {needed}): the record is too short or the axis hardly moved (stuck windows are left out)")]
    TooFewWindows {
        /// Usable windows.
        usable: usize,
        /// Windows in the fit part.
        total: usize,
        /// The least.
        needed: usize,
    },
    /// One parameter has no excitation.
    #[error("cannot identify {param}: {why}")]
    NotIdentifiable {
        /// The parameter's name ([`NAMES`]).
        param: &'static str,
        /// Why, in terms of the record.
        why: String,
    },
}

/// What the fit found, with its uncertainty.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Fit {
    /// The estimate.
    pub plant: Plant,
    /// Standard errors, [`NAMES`] order.
    pub std: [f64; 6],
    /// 95 % intervals (low, high), [`NAMES`] order.
    pub ci95: [[f64; 2]; 6],
    /// Windows fitted.
    pub windows: usize,
    /// Windows left out: the axis stood still in them (Coulomb friction at rest is not T_c).
    pub windows_stuck: usize,
    /// Windows left out: a period in them has no state (a realtime overrun).
    pub windows_gap: usize,
    /// RMS of the window residuals (V·s).
    pub residual_rms: f64,
    /// The smoothed velocity's noise σ, estimated from the counts (rad/s).
    pub omega_noise_rad_s: f64,
    /// Gauss–Newton reassignments at the final delay.
    pub iterations: usize,
    /// The first period of every window fitted (each `Settings::window` long), for a check
    /// that refits the same windows (python/identify_check.py).
    pub window_starts: Vec<usize>,
}

/// The velocity smoother: at each period the least-squares slope of θ over a centred window
/// of `2·half + 1` periods (shrunk at the ends), i.e. `Σ j·θ[k+j] / (dt·Σ j²)`. The slope of a
/// centred quadratic fit is the same number (j and j² are orthogonal on a symmetric window).
pub fn smooth_velocity(theta: &[f64], dt_s: f64, half: usize) -> Vec<f64> {
    let n = theta.len();
    (0..n)
        .map(|k| {
            let h = half.min(k).min(n.saturating_sub(1) - k.min(n.saturating_sub(1)));
            if h == 0 {
                return 0.0;
            }
            let mut num = 0.0;
            for j in 1..=h {
                num += j as f64 * (theta[k + j] - theta[k - j]);
            }
            let den: f64 = (1..=h).map(|j| 2.0 * (j * j) as f64).sum();
            num / (den * dt_s)
        })
        .collect()
}

/// The σ of the smoother's output from white position noise of σ `theta_sigma`.
fn smoother_sigma(theta_sigma: f64, dt_s: f64, half: usize) -> f64 {
    let den: f64 = (1..=half).map(|j| 2.0 * (j * j) as f64).sum();
    theta_sigma / (dt_s * den.sqrt())
}

/// The position noise σ (rad): the RMS of θ about its centred moving mean (the curvature's share
/// is negligible over a few ms), corrected for the mean's own share.
pub fn position_noise(theta: &[f64], half: usize) -> f64 {
    let n = theta.len();
    let m = 2 * half + 1;
    let (mut sq, mut count) = (0.0, 0usize);
    // Every 8th period is plenty for one σ; windows with a missing period (NaN) are skipped.
    for k in (half..n.saturating_sub(half)).step_by(8) {
        let mean = theta[k - half..=k + half].iter().sum::<f64>() / m as f64;
        let d = theta[k] - mean;
        if d.is_finite() {
            sq += d * d;
            count += 1;
        }
    }
    if count == 0 {
        return 0.0;
    }
    (sq / count as f64 * m as f64 / (m as f64 - 1.0)).sqrt()
}

/// The voltage acting over period `k` with a delay of `tau` periods: `(weight, u)` twice, or
/// `None` where the record has no such command.
#[inline]
fn pieces(u: &[f64], k: usize, tau: f64) -> Option<[(f64, f64); 2]> {
    let m = tau.floor();
    let f = tau - m;
    let i = k as i64 - m as i64; // u[k − m]: the newer one, from f on
    if i < 1 || i as usize >= u.len() {
        return None;
    }
    let i = i as usize;
    Some([(f, u[i - 1]), (1.0 - f, u[i])])
}

/// One window's parts that do not depend on d₊, d₋, τ: the modulated regressors of J, B, T_c.
#[derive(Debug, Clone, Copy)]
struct Window {
    start: usize,
    end: usize,
    /// ∫φ''·θ dt: J's regressor (= ∫φ·θ̈ dt, twice by parts).
    j: f64,
    /// −∫φ'·θ dt: B's (= ∫φ·θ̇ dt).
    b: f64,
    /// ∫φ·sgn θ̂̇ dt: T_c's.
    c: f64,
}

/// The modulating function of a window of `len` s: φ(t) = sin²(πt/len), zero with its slope at
/// both ends, so both integrations by parts leave no boundary term.
#[inline]
fn phi(t: f64, len: f64) -> (f64, f64, f64) {
    use core::f64::consts::PI;
    let w = 2.0 * PI / len;
    let (s, c) = (w * t).sin_cos();
    (0.5 * (1.0 - c), 0.5 * w * s, 0.5 * w * w * c)
}

/// ∫₀ᵗ φ: the exact weight of a voltage held over part of a period.
#[inline]
fn phi_integral(t: f64, len: f64) -> f64 {
    let w = 2.0 * core::f64::consts::PI / len;
    0.5 * t - 0.5 * (w * t).sin() / w
}

/// The fixed parts of every window of `range`, and how many were left out as stuck and for a
/// missing period.
fn windows(
    theta: &[f64],
    omega_hat: &[f64],
    dt_s: f64,
    range: Range<usize>,
    s: &Settings,
    eps: f64,
) -> (Vec<Window>, usize, usize) {
    let mut out = Vec::new();
    let (mut stuck, mut gaps) = (0, 0);
    let mut a = range.start;
    // A run of |ω̂| < ε longer than the smoother's span is standing still, not a crossing.
    let longest_slow = 2 * s.smooth_half + 1;
    let len = s.window as f64 * dt_s;
    while a + s.window <= range.end {
        let b = a + s.window;
        let mut run = 0usize;
        let mut worst = 0usize;
        let (mut j, mut bb, mut c) = (0.0, 0.0, 0.0);
        for k in a..=b {
            let t = (k - a) as f64 * dt_s;
            let (_, d1, d2) = phi(t, len);
            // Trapezoid over the closed window: the end values of φ', φ'' are not zero.
            let wt = if k == a || k == b { 0.5 } else { 1.0 };
            j += wt * d2 * theta[k] * dt_s;
            bb -= wt * d1 * theta[k] * dt_s;
            if k < b {
                if omega_hat[k].abs() < eps {
                    run += 1;
                    worst = worst.max(run);
                } else {
                    run = 0;
                }
                let mid = 0.5 * (omega_hat[k] + omega_hat[k + 1]);
                // NaN next to a missing period: the window is left out below.
                let sgn = if mid.is_nan() {
                    f64::NAN
                } else if mid > 0.0 {
                    1.0
                } else if mid < 0.0 {
                    -1.0
                } else {
                    0.0
                };
                c += sgn * (phi_integral(t + dt_s, len) - phi_integral(t, len));
            }
        }
        if !(j.is_finite() && bb.is_finite() && c.is_finite()) {
            gaps += 1;
        } else if worst > longest_slow {
            stuck += 1;
        } else {
            out.push(Window { start: a, end: b, j, b: bb, c });
        }
        // Disjoint windows (the next starts after this one's last period): their residuals are
        // independent, so the plain sandwich is the covariance. (Half-overlapping ones use the
        // data evenly but their neighbour terms made the sandwich indefinite: tried, dropped.)
        a = b + 1;
    }
    (out, stuck, gaps)
}

/// The Jacobian rows (∂r/∂ of the six) and the residuals of every window at `p`.
fn rows(w: &[Window], u: &[f64], dt_s: f64, p: &Plant) -> (Vec<[f64; 6]>, Vec<f64>) {
    let dz = |x: f64| common::deadzone::dead_zone(x, p.d_plus_v, p.d_minus_v);
    let mut g = Vec::with_capacity(w.len());
    let mut r = Vec::with_capacity(w.len());
    let f = p.delay_periods - p.delay_periods.floor();
    // Every window has the same length: the weights of the two pieces of each period, and φ
    // at the boundary between them, are tabled once per call (not a sine per period).
    let periods = w.first().map_or(0, |x| x.end - x.start);
    let len = periods as f64 * dt_s;
    let table: Vec<(f64, f64, f64)> = (0..periods)
        .map(|k| {
            let t = k as f64 * dt_s;
            let (i0, i1, i2) =
                (phi_integral(t, len), phi_integral(t + f * dt_s, len), phi_integral(t + dt_s, len));
            (i1 - i0, i2 - i1, phi(t + f * dt_s, len).0 * dt_s)
        })
        .collect();
    for win in w {
        let (mut n_plus, mut n_minus, mut y, mut dy_dtau) = (0.0, 0.0, 0.0, 0.0);
        for k in win.start..win.end {
            let Some([(_, u_old), (_, u_new)]) = pieces(u, k, p.delay_periods) else { continue };
            let (w_old, w_new, at_split) = table[k - win.start];
            // D_d(u) = u − d₊ or u − d₋ outside the deadzone: y is the u part, the weights
            // d₊'s and d₋'s regressors.
            for (wt, x) in [(w_old, u_old), (w_new, u_new)] {
                if x > p.d_plus_v {
                    n_plus += wt;
                    y += wt * x;
                } else if x <= p.d_minus_v {
                    n_minus += wt;
                    y += wt * x;
                }
            }
            // d/dτ (per period) of the period's ∫φ·D_d: the boundary between the two moves.
            dy_dtau += at_split * (dz(u_old) - dz(u_new));
        }
        let row = [win.j, win.b, win.c, n_plus, n_minus, -dy_dtau];
        let res =
            p.j * row[0] + p.b * row[1] + p.coulomb_v * row[2] + p.d_plus_v * row[3] + p.d_minus_v * row[4]
                - y;
        g.push(row);
        r.push(res);
    }
    (g, r)
}

/// Linear least squares of the five at fixed sides and τ: (J, B, T_c, d₊, d₋), and the SSR.
fn solve5(g: &[[f64; 6]], r: &[f64], p: &Plant) -> Option<([f64; 5], f64)> {
    // r = G·θ − y, so y = G·θ_now − r.
    let n = g.len();
    let theta_now = [p.j, p.b, p.coulomb_v, p.d_plus_v, p.d_minus_v];
    let scale: Vec<f64> =
        (0..5).map(|c| g.iter().map(|row| row[c] * row[c]).sum::<f64>().sqrt().max(1e-300)).collect();
    let a = DMatrix::from_fn(n, 5, |i, c| g[i][c] / scale[c]);
    let y = DVector::from_fn(n, |i, _| (0..5).map(|c| g[i][c] * theta_now[c]).sum::<f64>() - r[i]);
    let svd = a.clone().svd(true, true);
    let x = svd.solve(&y, 1e-12).ok()?;
    let sol = [x[0] / scale[0], x[1] / scale[1], x[2] / scale[2], x[3] / scale[3], x[4] / scale[4]];
    let res = &a * &x - &y;
    Some((sol, res.norm_squared()))
}

/// Gauss–Newton at fixed τ from `start`: reassign the sides, solve, until nothing changes.
fn fit_at_delay(w: &[Window], u: &[f64], dt_s: f64, start: &Plant) -> Option<(Plant, f64, usize)> {
    let mut p = *start;
    let mut best: Option<(Plant, f64)> = None;
    for it in 0..60 {
        let (g, r) = rows(w, u, dt_s, &p);
        let (sol, _) = solve5(&g, &r, &p)?;
        let mut next =
            Plant { j: sol[0], b: sol[1], coulomb_v: sol[2], d_plus_v: sol[3], d_minus_v: sol[4], ..p };
        // The sides are only defined for d₋ ≤ d₊; a step that crosses them over is halved.
        if next.d_minus_v > next.d_plus_v {
            let mid = 0.5 * (next.d_minus_v + next.d_plus_v);
            next.d_plus_v = mid;
            next.d_minus_v = mid;
        }
        let ssr = rows(w, u, dt_s, &next).1.iter().map(|x| x * x).sum::<f64>();
        match best {
            Some((_, b)) if ssr >= b * (1.0 - 1e-13) => {
                // No progress: the side assignment has settled (or would cycle); keep the best.
                let (bp, bs) = best?;
                return Some((bp, bs, it));
            }
            _ => best = Some((next, ssr)),
        }
        p = next;
    }
    best.map(|(p, s)| (p, s, 60))
}

/// Checks that each direction was excited: a command beyond each break point while the axis
/// moved. Named error otherwise.
fn check_directions(w: &[Window], u: &[f64], omega_hat: &[f64], eps: f64) -> Result<(), FitError> {
    // Against a zero deadzone: any drive in that direction at all while moving that way.
    let (mut plus, mut minus) = (0usize, 0usize);
    for win in w {
        for k in win.start..win.end {
            if u[k] > 0.0 && omega_hat[k] > eps {
                plus += 1;
            } else if u[k] < 0.0 && omega_hat[k] < -eps {
                minus += 1;
            }
        }
    }
    let total: usize = w.iter().map(|x| x.end - x.start).sum();
    let least = (total / 100).max(10);
    if plus < least {
        return Err(FitError::NotIdentifiable {
            param: "d_plus_v",
            why: format!(
                "the record has no excitation in the positive direction: only {plus} of {total} periods drive the axis forward (u > 0 while θ̇ > 0), at least {least} needed; the deadzone's upper break point never shows"
            ),
        });
    }
    if minus < least {
        return Err(FitError::NotIdentifiable {
            param: "d_minus_v",
            why: format!(
                "the record has no excitation in the negative direction: only {minus} of {total} periods drive the axis backward (u < 0 while θ̇ < 0), at least {least} needed; the deadzone's lower break point never shows"
            ),
        });
    }
    Ok(())
}

/// Names the parameter the windows cannot tell from the others (collinear regressors).
fn check_conditioning(g: &[[f64; 6]]) -> Result<(), FitError> {
    let mut m = SMatrix::<f64, 5, 5>::zeros();
    for row in g {
        let v = SVector::<f64, 5>::from_fn(|i, _| row[i]);
        m += v * v.transpose();
    }
    let d = SVector::<f64, 5>::from_fn(|i, _| m[(i, i)].sqrt().max(1e-300));
    let scaled = SMatrix::<f64, 5, 5>::from_fn(|i, j| m[(i, j)] / (d[i] * d[j]));
    let why = [
        "no acceleration to tell inertia from friction: excite with a chirp or steps",
        "no change of speed to tell viscous from Coulomb friction: excite at several speeds",
        "Coulomb friction cannot be told from the break points: no window drives against the motion or coasts inside the deadzone",
        "the upper break point cannot be told from Coulomb friction",
        "the lower break point cannot be told from Coulomb friction",
    ];
    let inv = scaled.try_inverse();
    let vif: Vec<f64> = (0..5).map(|i| inv.map_or(f64::INFINITY, |v| v[(i, i)].abs())).collect();
    let (worst, v) =
        vif.iter().copied().enumerate().fold((0, 0.0), |b, (i, x)| if x > b.1 { (i, x) } else { b });
    // NaN (a singular matrix) fails too.
    if v.is_nan() || v >= 1e8 {
        return Err(FitError::NotIdentifiable {
            param: NAMES[worst],
            why: format!("{} (variance inflation {v:.1e})", why[worst]),
        });
    }
    Ok(())
}

/// The sandwich covariance of the six at `p`: (GᵀG)⁻¹·(Σ rᵢ²/(1 − hᵢᵢ)²·gᵢgᵢᵀ)·(GᵀG)⁻¹, White's
/// with the HC3 small-sample correction (hᵢᵢ a window's leverage). The windows are disjoint, so
/// their residuals are independent, but not equal in variance (a fast window's smoother error
/// is larger); with a hundred windows and six parameters plain White (HC0) covered the truth
/// too rarely.
fn covariance(g: &[[f64; 6]], r: &[f64]) -> Option<SMatrix<f64, 6, 6>> {
    let gv: Vec<SVector<f64, 6>> = g.iter().map(|row| SVector::<f64, 6>::from_fn(|i, _| row[i])).collect();
    let mut h = SMatrix::<f64, 6, 6>::zeros();
    for gi in &gv {
        h += gi * gi.transpose();
    }
    let d = SVector::<f64, 6>::from_fn(|i, _| h[(i, i)].sqrt().max(1e-300));
    let hs = SMatrix::<f64, 6, 6>::from_fn(|i, j| h[(i, j)] / (d[i] * d[j]));
    let hinv_s = hs.try_inverse()?;
    let hinv = SMatrix::<f64, 6, 6>::from_fn(|i, j| hinv_s[(i, j)] / (d[i] * d[j]));
    let mut m = SMatrix::<f64, 6, 6>::zeros();
    for (gi, ri) in gv.iter().zip(r) {
        let leverage = (gi.transpose() * hinv * gi)[(0, 0)].clamp(0.0, 0.99);
        m += gi * gi.transpose() * (ri * ri / (1.0 - leverage).powi(2));
    }
    Some(hinv * m * hinv)
}

/// The two-sided 95 % quantile of Student's t with `dof` degrees of freedom (Cornish–Fisher
/// expansion about the normal's 1.96; within 1e-3 from 5 dof on).
fn t95(dof: usize) -> f64 {
    let z: f64 = 1.959_963_984_540_054;
    let n = dof.max(1) as f64;
    let z3 = z.powi(3);
    let z5 = z.powi(5);
    let z7 = z.powi(7);
    z + (z3 + z) / (4.0 * n)
        + (5.0 * z5 + 16.0 * z3 + 3.0 * z) / (96.0 * n * n)
        + (3.0 * z7 + 19.0 * z5 + 17.0 * z3 - 15.0 * z) / (384.0 * n * n * n)
}

/// Fits the plant to periods `range` of `theta` (measured, rad), `omega_hat` (smoothed, rad/s)
/// and `u` (the voltage commanded for each period, V), sampled every `dt_s`.
pub fn fit(
    theta: &[f64],
    omega_hat: &[f64],
    u: &[f64],
    dt_s: f64,
    range: Range<usize>,
    s: &Settings,
) -> Result<Fit, FitError> {
    let sigma_theta = position_noise(&theta[range.clone()], s.smooth_half);
    let omega_noise = smoother_sigma(sigma_theta, dt_s, s.smooth_half);
    // Below 6 σ a sign of ω̂ is not to be trusted; 1e-3 rad/s floor for exact data.
    let eps = (6.0 * omega_noise).max(1e-3);
    let inner =
        range.start.max(s.smooth_half + 2)..range.end.min(theta.len().saturating_sub(s.smooth_half + 1));
    let (w, stuck, gaps) = windows(theta, omega_hat, dt_s, inner, s, eps);
    let needed = 12;
    if w.len() < needed {
        return Err(FitError::TooFewWindows { usable: w.len(), total: w.len() + stuck + gaps, needed });
    }
    check_directions(&w, u, omega_hat, eps)?;
    let zero = Plant { j: 0.0, b: 0.0, coulomb_v: 0.0, d_plus_v: 0.0, d_minus_v: 0.0, delay_periods: 0.0 };
    check_conditioning(&rows(&w, u, dt_s, &zero).0)?;
    // Profile over τ: a grid of half periods, then golden-section around the best.
    let mut start = zero;
    let mut best: Option<(Plant, f64, usize)> = None;
    let mut tau = -1.0;
    while tau <= s.max_delay_periods + 1e-9 {
        let at = Plant { delay_periods: tau, ..start };
        if let Some((p, ssr, it)) = fit_at_delay(&w, u, dt_s, &at) {
            start = p;
            if best.as_ref().is_none_or(|b| ssr < b.1) {
                best = Some((p, ssr, it));
            }
        }
        tau += 0.5;
    }
    let (mut p, mut ssr, mut iterations) =
        best.ok_or(FitError::TooFewWindows { usable: w.len(), total: w.len() + stuck + gaps, needed })?;
    let (mut lo, mut hi) =
        ((p.delay_periods - 0.5).max(-1.0), (p.delay_periods + 0.5).min(s.max_delay_periods));
    let golden = 0.618_033_988_749_895;
    for _ in 0..20 {
        let a = hi - golden * (hi - lo);
        let b = lo + golden * (hi - lo);
        let fa = fit_at_delay(&w, u, dt_s, &Plant { delay_periods: a, ..p });
        let fb = fit_at_delay(&w, u, dt_s, &Plant { delay_periods: b, ..p });
        match (fa, fb) {
            (Some(x), Some(y)) => {
                let better = if x.1 <= y.1 { x } else { y };
                if better.1 < ssr {
                    (p, ssr, iterations) = better;
                }
                if x.1 <= y.1 {
                    hi = b;
                } else {
                    lo = a;
                }
            }
            _ => break,
        }
    }
    let (g, r) = rows(&w, u, dt_s, &p);
    check_conditioning(&g)?;
    let cov = covariance(&g, &r).ok_or(FitError::NotIdentifiable {
        param: "delay_periods",
        why: "the delay cannot be told from the other parameters (a singular information matrix)".into(),
    })?;
    let est = p.as_array();
    let std: [f64; 6] = std::array::from_fn(|i| cov[(i, i)].max(0.0).sqrt());
    let q = t95(w.len().saturating_sub(6));
    let ci95 = std::array::from_fn(|i| [est[i] - q * std[i], est[i] + q * std[i]]);
    Ok(Fit {
        plant: Plant::from_array(est),
        std,
        ci95,
        windows: w.len(),
        windows_stuck: stuck,
        windows_gap: gaps,
        residual_rms: (ssr / w.len() as f64).sqrt(),
        omega_noise_rad_s: omega_noise,
        iterations,
        window_starts: w.iter().map(|x| x.start).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn students_t_quantiles() {
        // Tables: t(0.975; 10) = 2.228, 30: 2.042, 120: 1.980.
        for (dof, q) in [(10, 2.228), (30, 2.042), (120, 1.980)] {
            assert!((t95(dof) - q).abs() < 2e-3, "{dof}: {}", t95(dof));
        }
    }

    #[test]
    fn the_smoother_is_exact_on_a_quadratic() {
        let dt = 1e-3;
        let theta: Vec<f64> =
            (0..200).map(|k| 0.5 + 2.0 * (k as f64 * dt) - 3.0 * (k as f64 * dt).powi(2)).collect();
        let w = smooth_velocity(&theta, dt, 10);
        for (k, wk) in w.iter().enumerate().take(190).skip(10) {
            let truth = 2.0 - 6.0 * k as f64 * dt;
            assert!((wk - truth).abs() < 1e-9, "k {k}: {wk} vs {truth}");
        }
    }

    #[test]
    fn pieces_split_a_period_by_the_delay() {
        let u = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(pieces(&u, 2, 0.0), Some([(0.0, 2.0), (1.0, 3.0)]));
        assert_eq!(pieces(&u, 2, 0.25), Some([(0.25, 2.0), (0.75, 3.0)]));
        assert_eq!(pieces(&u, 2, 1.5), Some([(0.5, 1.0), (0.5, 2.0)]));
        assert_eq!(pieces(&u, 2, -1.0), Some([(0.0, 3.0), (1.0, 4.0)]));
        assert_eq!(pieces(&u, 0, 0.0), None);
    }

    /// A noise-free plant integrated exactly here: the fit returns it.
    #[test]
    fn recovers_a_synthetic_plant_exactly_enough() {
        let truth =
            Plant { j: 8e-3, b: 9e-3, coulomb_v: 0.03, d_plus_v: 0.08, d_minus_v: -0.2, delay_periods: 0.0 };
        let dt = 1e-4;
        let n = 60_000;
        let (mut th, mut om) = (0.0f64, 0.0f64);
        let (mut theta, mut u) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for k in 0..n {
            theta.push(th);
            let t = k as f64 * dt;
            let v = 0.6 * (2.0 * t).sin() + 0.4 * (13.0 * t).sin() + 0.1 * (71.0 * t).cos();
            u.push(v);
            let torque = common::deadzone::dead_zone(v, truth.d_plus_v, truth.d_minus_v);
            // Fine Euler sub-steps: an independent integrator.
            for _ in 0..20 {
                let c = truth.coulomb_v * om.signum() * f64::from(u8::from(om != 0.0));
                let a = (torque - truth.b * om - c) / truth.j;
                th += om * dt / 20.0;
                om += a * dt / 20.0;
            }
        }
        let s = Settings::for_period(dt);
        let w = smooth_velocity(&theta, dt, s.smooth_half);
        let f = fit(&theta, &w, &u, dt, 0..n, &s).expect("identifiable");
        let e = f.plant.as_array();
        let t = truth.as_array();
        for i in 0..5 {
            assert!((e[i] / t[i] - 1.0).abs() < 0.02, "{}: {} vs {}", NAMES[i], e[i], t[i]);
        }
        assert!(e[5].abs() < 0.2, "delay {}", e[5]);
    }

    #[test]
    fn one_direction_only_names_the_other_break_point() {
        let dt = 1e-4;
        let n = 30_000;
        let theta: Vec<f64> =
            (0..n).map(|k| 1.0 * k as f64 * dt + 0.01 * (k as f64 * dt * 20.0).sin()).collect();
        let u: Vec<f64> = (0..n).map(|k| 0.2 + 0.05 * (k as f64 * dt * 20.0).cos()).collect();
        let s = Settings::for_period(dt);
        let w = smooth_velocity(&theta, dt, s.smooth_half);
        let err = fit(&theta, &w, &u, dt, 0..n, &s).unwrap_err();
        match err {
            FitError::NotIdentifiable { param, ref why } => {
                assert_eq!(param, "d_minus_v", "{err}");
                assert!(why.contains("negative direction"), "{err}");
            }
            other => panic!("{other}"),
        }
    }
}
