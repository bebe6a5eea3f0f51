//! Axes in plotting coordinates: the axis kinds, tick placement (1-2-5 steps, decades on log
//! axes) and the compact tick labels, all decided before drawing so the layout can measure them.

use std::ops::Range;

use plotters::coord::ranged1d::{KeyPointHint, KeyPointWeight, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::style::FontDesc;

use super::font::text_size;
use super::Scale;

/// How tick values are turned into text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum AxisKind {
    Linear,
    Log10,
    Percentile,
}

impl AxisKind {
    /// `x_label` is given for the x axis only: see [`Scale::Log10`] for why a log x axis
    /// labelled "percentile" gets percentile tick labels.
    pub(super) fn from_scale(scale: Scale, x_label: Option<&str>) -> Self {
        match scale {
            Scale::Linear => AxisKind::Linear,
            Scale::Percentile => AxisKind::Percentile,
            Scale::Log10 if x_label.is_some_and(|l| l.to_ascii_lowercase().contains("percentile")) => {
                AxisKind::Percentile
            }
            Scale::Log10 => AxisKind::Log10,
        }
    }

    pub(super) fn is_log(self) -> bool {
        !matches!(self, AxisKind::Linear)
    }

    /// Data value → plotting coordinate (`log10` on log axes); `None` = not drawable.
    pub(super) fn transform(self, v: f64) -> Option<f64> {
        if !v.is_finite() {
            return None;
        }
        if self.is_log() {
            (v > 0.0).then(|| v.log10())
        } else {
            Some(v)
        }
    }
}

/// One axis in *plotting coordinates* (data for linear axes, `log10(data)` for log axes), with
/// its ticks and labels decided up front so the layout can measure the labels before drawing.
///
/// Implements plotters' [`Ranged`] itself rather than using `RangedCoordf64` / `LogCoord`
/// because plotters' log axis puts unlabeled-looking ticks at 1, 2, …, 9 of every decade and
/// formats values with `{:?}`; here we control both.
#[derive(Clone, Debug)]
pub(super) struct Axis {
    pub(super) lo: f64,
    pub(super) hi: f64,
    pub(super) kind: AxisKind,
    pub(super) major: Vec<f64>,
    pub(super) labels: Vec<String>,
    pub(super) minor: Vec<f64>,
}

impl Axis {
    /// Chooses ticks for `[lo, hi]` such that labels measured with `font` do not collide
    /// along `length_px` pixels. `horizontal` says which label dimension must fit.
    pub(super) fn new(
        lo: f64,
        hi: f64,
        kind: AxisKind,
        length_px: i32,
        horizontal: bool,
        font: &FontDesc<'_>,
    ) -> Self {
        let length = f64::from(length_px.max(1));
        let mut max_ticks =
            if horizontal { (length / 70.0) as usize } else { (length / (font.get_size() * 2.2)) as usize }
                .clamp(2, 16);
        loop {
            let (major, minor) = ticks(lo, hi, kind, max_ticks, length);
            let labels = tick_labels(&major, kind);
            let fits = {
                let need = labels
                    .iter()
                    .map(|l| {
                        let (w, h) = text_size(font, l);
                        if horizontal {
                            f64::from(w) + font.get_size() * 1.2
                        } else {
                            f64::from(h) * 1.8
                        }
                    })
                    .fold(0.0, f64::max);
                let gap = major
                    .windows(2)
                    .map(|w| (w[1] - w[0]) / (hi - lo) * length)
                    .fold(f64::INFINITY, f64::min);
                need <= gap
            };
            if fits || max_ticks <= 2 {
                return Axis { lo, hi, kind, major, labels, minor };
            }
            max_ticks -= 1;
        }
    }

    /// Position of `v` as a fraction of the axis, 0 at `lo`, 1 at `hi`.
    pub(super) fn unit(&self, v: f64) -> f64 {
        (v - self.lo) / (self.hi - self.lo)
    }
}

impl Ranged for Axis {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let px = f64::from(limit.0) + self.unit(*value) * f64::from(limit.1 - limit.0);
        // `as` saturates (NaN → 0), and plotters clamps to the plotting area afterwards.
        px.round() as i32
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        match hint.weight() {
            KeyPointWeight::Bold => self.major.clone(),
            KeyPointWeight::Any => self.minor.clone(),
        }
    }

    fn range(&self) -> Range<f64> {
        self.lo..self.hi
    }
}

impl ValueFormatter<f64> for Axis {
    fn format(value: &f64) -> String {
        compact_number(*value)
    }

    fn format_ext(&self, value: &f64) -> String {
        let tolerance = (self.hi - self.lo).abs() * 1e-9;
        self.major
            .iter()
            .position(|m| (m - value).abs() <= tolerance)
            .and_then(|i| self.labels.get(i).cloned())
            .unwrap_or_else(|| match self.kind {
                AxisKind::Linear => compact_number(*value),
                AxisKind::Log10 => compact_number(10f64.powf(*value)),
                AxisKind::Percentile => percentile_label(10f64.powf(*value)),
            })
    }
}

/// Upper bound on ticks generated for one axis; protects the loops below from absurd spans.
const MAX_TICKS: f64 = 4096.0;

/// Multiples of `step` inside `[lo, hi]`, computed as `k · step` so rounding errors do not
/// accumulate (no `0.30000000000000004` tick).
fn multiples(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    if !step.is_finite() || step <= 0.0 {
        return Vec::new();
    }
    let eps = 1e-9;
    let first = (lo / step - eps).ceil();
    let last = (hi / step + eps).floor();
    if first.is_nan() || last.is_nan() || last < first || last - first > MAX_TICKS {
        return Vec::new();
    }
    let (first, last) = (first as i64, last as i64);
    (first..=last).map(|k| k as f64 * step).collect()
}

/// 1-2-5 linear ticks: the smallest "nice" step giving at most `max_ticks` majors.
/// Returns `(major, minor, step)`.
fn linear_ticks(lo: f64, hi: f64, max_ticks: usize) -> (Vec<f64>, Vec<f64>, f64) {
    let span = hi - lo;
    let raw = span / max_ticks.max(1) as f64;
    let mut exp = raw.log10().floor() as i32;
    let mut best = (Vec::new(), Vec::new(), span);
    'search: for _ in 0..4 {
        for mantissa in [1.0, 2.0, 5.0] {
            let step = mantissa * 10f64.powi(exp);
            if step < raw * (1.0 - 1e-9) {
                continue;
            }
            let major = multiples(lo, hi, step);
            if major.len() <= max_ticks {
                let minor_step = if mantissa == 2.0 { step / 4.0 } else { step / 5.0 };
                best = (major, multiples(lo, hi, minor_step), step);
                break 'search;
            }
        }
        exp += 1;
    }
    best
}

/// Ticks in plotting coordinates. For log axes: decades (every n-th if crowded, 1-2-5 if
/// roomy), falling back to linear-in-data ticks when the axis spans less than one decade.
fn ticks(lo: f64, hi: f64, kind: AxisKind, max_ticks: usize, length_px: f64) -> (Vec<f64>, Vec<f64>) {
    if !kind.is_log() {
        let (major, minor, _) = linear_ticks(lo, hi, max_ticks);
        return (major, minor);
    }
    let decades = multiples(lo, hi, 1.0);
    let px_per_decade = length_px / (hi - lo);
    let in_range = |t: &f64| *t >= lo - 1e-9 && *t <= hi + 1e-9;
    // Every m·10^k (m = 1..9) in range: the classic log-paper grid.
    let paper = |ms: &[f64]| -> Vec<f64> {
        let first = lo.floor() as i64;
        let last = hi.ceil() as i64;
        if (last - first) as f64 > MAX_TICKS {
            return Vec::new();
        }
        (first..=last).flat_map(|k| ms.iter().map(move |m| k as f64 + m.log10())).filter(in_range).collect()
    };
    let all_minor = || paper(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]);

    let one_two_five = paper(&[1.0, 2.0, 5.0]);
    if decades.len() <= 3 && one_two_five.len() >= 2 && one_two_five.len() <= max_ticks {
        return (one_two_five, all_minor());
    }
    if decades.len() >= 2 {
        if decades.len() <= max_ticks {
            let minor = if px_per_decade >= 40.0 { all_minor() } else { Vec::new() };
            return (decades, minor);
        }
        // Too many decades to label: label every `stride`-th, grid line on every decade.
        for stride in [2.0, 3.0, 5.0, 10.0, 20.0, 50.0, 100.0] {
            let major = multiples(lo, hi, stride);
            if major.len() <= max_ticks && major.len() >= 2 {
                return (major, decades);
            }
        }
        return (decades.clone(), Vec::new());
    }
    // Less than a decade: nice linear steps in data space, placed on the log axis.
    let (major, minor, _) = linear_ticks(10f64.powf(lo), 10f64.powf(hi), max_ticks);
    let to_log = |v: Vec<f64>| -> Vec<f64> {
        v.into_iter().filter(|x| *x > 0.0).map(f64::log10).filter(in_range).collect()
    };
    (to_log(major), to_log(minor))
}

/// Text for each major tick (given in plotting coordinates).
fn tick_labels(major: &[f64], kind: AxisKind) -> Vec<String> {
    match kind {
        AxisKind::Linear => {
            let step = major.windows(2).map(|w| w[1] - w[0]).fold(f64::INFINITY, f64::min);
            linear_labels(major, step)
        }
        AxisKind::Log10 => major.iter().map(|t| compact_number(10f64.powf(*t))).collect(),
        AxisKind::Percentile => major.iter().map(|t| percentile_label(10f64.powf(*t))).collect(),
    }
}

/// Labels for evenly spaced ticks: fixed notation with as many decimals as the step needs
/// (`0.0 0.5 1.0`), or scientific with as many mantissa digits as the step needs
/// (`-2e-5 0 2e-5`, `1.0e-5 1.5e-5`) once values are tiny (< 1e-3) or large (≥ 1e5), which is
/// where fixed notation becomes unreadable. Equal precision along an axis reads as a scale.
fn linear_labels(ticks: &[f64], step: f64) -> Vec<String> {
    let step = if step.is_finite() && step > 0.0 {
        step
    } else {
        ticks.first().map_or(1.0, |t| t.abs().max(1e-300))
    };
    let biggest = ticks.iter().map(|t| t.abs()).fold(0.0, f64::max);
    let scientific = biggest >= 1e5 || (biggest > 0.0 && biggest < 1e-3);
    let step_exp = (step.log10() + 1e-9).floor() as i32;
    ticks
        .iter()
        .map(|&t| {
            if scientific {
                if t.abs() < step * 1e-6 {
                    return "0".to_string();
                }
                let exp = (t.abs().log10() + 1e-9).floor() as i32;
                let decimals = (exp - step_exp).clamp(0, 6) as usize;
                let mantissa = t / 10f64.powi(exp);
                format!("{mantissa:.decimals$}e{exp}")
            } else {
                let decimals = (-step_exp).clamp(0, 12) as usize;
                // `+ 0.0` turns a `-0.0` tick into `0.0` so no "-0.0" label appears.
                let t = if t.abs() < step * 1e-6 { 0.0 } else { t + 0.0 };
                format!("{t:.decimals$}")
            }
        })
        .collect()
}

/// Short, exact-looking rendering of a single value: `0.001`, `250`, `1.5e-5`, `2e6`.
fn compact_number(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return if v.is_nan() {
            "NaN".into()
        } else if v == 0.0 {
            "0".into()
        } else {
            format!("{v}")
        };
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        trim_zeros(&format!("{v:.6}"))
    } else {
        let exp = (a.log10() + 1e-9).floor() as i32;
        let mantissa = v / 10f64.powi(exp);
        format!("{}e{exp}", trim_zeros(&format!("{mantissa:.3}")))
    }
}

/// `x = 1/(1-p)` → `"99.9%"`, with the fewest decimals that represent the tick.
fn percentile_label(x: f64) -> String {
    if !(x.is_finite() && x > 0.0) {
        return String::new();
    }
    let pct = 100.0 * (1.0 - 1.0 / x);
    let tail = (100.0 - pct).abs().max(1e-12);
    for decimals in 0..=9usize {
        let text = format!("{pct:.decimals$}");
        if let Ok(back) = text.parse::<f64>() {
            if (back - pct).abs() <= tail * 1e-4 {
                return format!("{text}%");
            }
        }
    }
    format!("{pct:.9}%")
}

fn trim_zeros(s: &str) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::percentile_x;

    #[test]
    fn percentile_helper_and_labels() {
        assert!((percentile_x(0.99) - 100.0).abs() < 1e-9);
        assert_eq!(percentile_x(0.0), 1.0);
        assert!(percentile_x(1.0).is_infinite());
        let labels: Vec<String> =
            [1.0, 10.0, 100.0, 1000.0, 10000.0, 2.0, 20.0].into_iter().map(percentile_label).collect();
        assert_eq!(labels, ["0%", "90%", "99%", "99.9%", "99.99%", "50%", "95%"]);
    }

    #[test]
    fn tick_labels_are_compact() {
        assert_eq!(
            linear_labels(&[-2e-5, -1e-5, 0.0, 1e-5, 2e-5], 1e-5),
            ["-2e-5", "-1e-5", "0", "1e-5", "2e-5"]
        );
        assert_eq!(linear_labels(&[1e-5, 1.5e-5, 2e-5], 5e-6), ["1.0e-5", "1.5e-5", "2.0e-5"]);
        assert_eq!(linear_labels(&[1e6, 2e6], 1e6), ["1e6", "2e6"]);
        assert_eq!(linear_labels(&[-0.5, -1e-17, 0.5, 1.0], 0.5), ["-0.5", "0.0", "0.5", "1.0"]);
        assert_eq!(linear_labels(&[0.1, 0.2, 0.30000000000000004], 0.1), ["0.1", "0.2", "0.3"]);
        assert_eq!(compact_number(1e-5), "1e-5");
        assert_eq!(compact_number(1000.0), "1000");
        assert_eq!(compact_number(0.01), "0.01");
        assert_eq!(compact_number(1e6), "1e6");
    }

    #[test]
    fn log_ticks_sit_on_decades() {
        let (major, _) = ticks(0.0, 4.0, AxisKind::Percentile, 10, 800.0);
        assert_eq!(major, [0.0, 1.0, 2.0, 3.0, 4.0]);
        let (major, _) = ticks(-6.0, 6.0, AxisKind::Log10, 5, 300.0);
        assert!(major.len() <= 5 && major.iter().all(|t| t.fract() == 0.0), "{major:?}");
    }
}
