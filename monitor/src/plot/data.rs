//! Data preparation: each series transformed to plotting coordinates, broken at undrawable
//! points, clipped to the visible window and M4-decimated per pixel column, so a 100 000-sample
//! trace draws the same pixels at a fraction of the cost; plus the data extent and its padding.

use super::axis::{Axis, AxisKind};
use super::Series;

/// Visible window in plotting coordinates.
#[derive(Clone, Copy, Debug)]
pub(super) struct Window {
    pub(super) x0: f64,
    pub(super) x1: f64,
    pub(super) y0: f64,
    pub(super) y1: f64,
}

/// Liang–Barsky: the parameter interval `[t0, t1]` of segment `a→b` inside `w`, if any.
pub(super) fn clip(a: (f64, f64), b: (f64, f64), w: &Window) -> Option<(f64, f64)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, a.0 - w.x0), (dx, w.x1 - a.0), (-dy, a.1 - w.y0), (dy, w.y1 - a.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                if t > t1 {
                    return None;
                }
                t0 = t0.max(t);
            } else {
                if t < t0 {
                    return None;
                }
                t1 = t1.min(t);
            }
        }
    }
    Some((t0, t1))
}

fn lerp(a: (f64, f64), b: (f64, f64), t: f64) -> (f64, f64) {
    (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)
}

/// Splits a series into visible polylines (in plotting coordinates): breaks at undrawable
/// points, clips at the window, then M4-decimates each piece to `columns` pixel columns.
pub(super) fn visible_paths(
    points: &[(f64, f64)],
    xk: AxisKind,
    yk: AxisKind,
    w: &Window,
    columns: f64,
) -> Vec<Vec<(f64, f64)>> {
    let mut paths = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    let mut finish = |current: &mut Vec<(f64, f64)>| {
        if !current.is_empty() {
            paths.push(decimate(current, w, columns));
            current.clear();
        }
    };
    let inside = |p: (f64, f64)| p.0 >= w.x0 && p.0 <= w.x1 && p.1 >= w.y0 && p.1 <= w.y1;
    let mut prev: Option<(f64, f64)> = None;
    for &(x, y) in points {
        let p = match (xk.transform(x), yk.transform(y)) {
            (Some(px), Some(py)) => (px, py),
            _ => {
                finish(&mut current);
                prev = None;
                continue;
            }
        };
        match prev {
            None => {
                if inside(p) {
                    current.push(p);
                }
            }
            Some(a) => match clip(a, p, w) {
                None => finish(&mut current),
                Some((t0, t1)) => {
                    if t0 > 0.0 {
                        finish(&mut current);
                    }
                    if current.is_empty() {
                        current.push(lerp(a, p, t0));
                    }
                    current.push(lerp(a, p, t1));
                    if t1 < 1.0 {
                        finish(&mut current);
                    }
                }
            },
        }
        prev = Some(p);
    }
    finish(&mut current);
    paths
}

/// M4 decimation: within each pixel column keep the first, lowest, highest and last point in
/// their original order. Rasterised at that width this is pixel-identical to the full line,
/// and it bounds the work at ~4 points per column however long the trace is.
fn decimate(points: &[(f64, f64)], w: &Window, columns: f64) -> Vec<(f64, f64)> {
    let scale = columns / (w.x1 - w.x0);
    let column = |x: f64| ((x - w.x0) * scale).floor();
    let mut out = Vec::with_capacity(points.len().min(columns as usize * 4 + 8));
    // (column, [(index, point); first, min, max, last])
    type Bucket = (f64, [(usize, (f64, f64)); 4]);
    let mut bucket: Option<Bucket> = None;
    let flush = |out: &mut Vec<(f64, f64)>, picks: &mut [(usize, (f64, f64)); 4]| {
        picks.sort_by_key(|(i, _)| *i);
        let mut last = usize::MAX;
        for &(i, p) in picks.iter() {
            if i != last {
                out.push(p);
                last = i;
            }
        }
    };
    for (i, &p) in points.iter().enumerate() {
        let c = column(p.0);
        match &mut bucket {
            Some((col, picks)) if *col == c => {
                if p.1 < picks[1].1 .1 {
                    picks[1] = (i, p);
                }
                if p.1 > picks[2].1 .1 {
                    picks[2] = (i, p);
                }
                picks[3] = (i, p);
            }
            _ => {
                if let Some((_, picks)) = &mut bucket {
                    flush(&mut out, picks);
                }
                bucket = Some((c, [(i, p); 4]));
            }
        }
    }
    if let Some((_, picks)) = &mut bucket {
        flush(&mut out, picks);
    }
    out
}

/// True when a line changes vertical direction (by more than half a pixel) in more than a
/// fifth of the pixel columns, i.e. it is measurement noise rather than a smooth curve.
pub(super) fn is_noisy(paths: &[Vec<(f64, f64)>], y: &Axis, plot_h: i32, columns: f64) -> bool {
    let px = |v: f64| y.unit(v) * f64::from(plot_h);
    let mut reversals = 0usize;
    for path in paths {
        let mut last_dir = 0i8;
        let mut anchor = match path.first() {
            Some(p) => px(p.1),
            None => continue,
        };
        for p in &path[1..] {
            let v = px(p.1);
            let d = v - anchor;
            if d.abs() < 0.5 {
                continue;
            }
            let dir = if d > 0.0 { 1 } else { -1 };
            if last_dir != 0 && dir != last_dir {
                reversals += 1;
            }
            last_dir = dir;
            anchor = v;
        }
    }
    reversals as f64 > columns * 0.2
}

/// Data extent of one axis over all series, in plotting coordinates.
pub(super) fn extent<'a>(
    series: &[Series<'a>],
    pick: impl Fn(&(f64, f64)) -> f64,
    kind: AxisKind,
) -> Option<(f64, f64)> {
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for s in series {
        for p in s.points {
            if let Some(v) = kind.transform(pick(p)) {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    (lo <= hi).then_some((lo, hi))
}

/// 5 % padding each side; a flat signal gets ±5 % of its value (±1 at zero, ±half a decade on
/// log axes) so it is drawn as a line inside the frame rather than on it.
pub(super) fn padded(lo: f64, hi: f64, kind: AxisKind) -> (f64, f64) {
    let span = hi - lo;
    if span > 0.0 {
        (lo - span * 0.05, hi + span * 0.05)
    } else if kind.is_log() {
        (lo - 0.5, hi + 0.5)
    } else {
        let half = if lo == 0.0 { 1.0 } else { lo.abs() * 0.05 };
        (lo - half, hi + half)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decimation_keeps_extremes_and_clipping_splits() {
        let w = Window { x0: 0.0, x1: 1.0, y0: -1.0, y1: 1.0 };
        let pts: Vec<(f64, f64)> =
            (0..10_000).map(|i| (i as f64 / 10_000.0, if i == 5_003 { 0.9 } else { 0.0 })).collect();
        let out = decimate(&pts, &w, 100.0);
        assert!(out.len() <= 400, "{}", out.len());
        assert!(out.iter().any(|p| p.1 == 0.9), "spike kept");

        // A line that leaves the window and comes back is split in two, clipped at the edge.
        let zig = [(0.0, 0.0), (0.25, 2.0), (0.5, 0.0)];
        let paths = visible_paths(&zig, AxisKind::Linear, AxisKind::Linear, &w, 100.0);
        assert_eq!(paths.len(), 2);
        assert!(paths.iter().flatten().all(|p| p.1 <= 1.0 + 1e-12));

        // NaN gaps and non-positive values on a log axis break the line.
        let gappy = [(0.1, 0.5), (0.2, f64::NAN), (0.3, 0.5), (0.4, 0.5)];
        let paths = visible_paths(&gappy, AxisKind::Linear, AxisKind::Linear, &w, 100.0);
        assert_eq!(paths.len(), 2);
        let log_w = Window { x0: 0.0, x1: 1.0, y0: -3.0, y1: 3.0 };
        let with_zero = [(0.1, 1.0), (0.2, 0.0), (0.3, 10.0), (0.4, 100.0)];
        let paths = visible_paths(&with_zero, AxisKind::Linear, AxisKind::Log10, &log_w, 100.0);
        assert_eq!(paths.len(), 2);
        assert_eq!(paths[1], [(0.3, 1.0), (0.4, 2.0)]);
    }
}
