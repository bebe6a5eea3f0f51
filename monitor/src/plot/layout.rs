//! Layout of one chart, computed before the file is opened: font sizes from the cell size,
//! label areas from the measured tick labels, the plot size, and where the legend goes (a free
//! corner inside the plot, else a strip above it).

use std::path::Path;

use plotters::style::{FontDesc, FontStyle, RGBColor};

use super::axis::{Axis, AxisKind};
use super::data::{clip, extent, is_noisy, padded, visible_paths, Window};
use super::font::{font, line_height, text_size};
use super::{Chart, PlotError};

/// Where the legend goes: a corner inside the plot that covers no line, else a strip above
/// the plot (a legend must never hide data).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) enum LegendPlace {
    None,
    /// Top-left pixel of the legend box, relative to the plotting area.
    Inside(i32, i32),
    Above,
}

/// One series ready to draw: colour, stroke width in pixels, visible polylines.
type Line = (RGBColor, u32, Vec<Vec<(f64, f64)>>);

/// Everything needed to draw one chart, computed before the file is opened.
#[derive(Debug)]
pub(super) struct Prepared {
    pub(super) title: String,
    pub(super) x_label: String,
    pub(super) y_label: String,
    pub(super) x: Axis,
    pub(super) y: Axis,
    /// Per series: colour, stroke width, visible polylines (plotting coordinates).
    pub(super) lines: Vec<Line>,
    pub(super) legend: Vec<(String, RGBColor)>,
    pub(super) legend_place: LegendPlace,
    pub(super) m: Metrics,
    /// Pixel geometry: title strip, legend strip, margins and label areas.
    pub(super) title_h: i32,
    pub(super) legend_h: i32,
    pub(super) left: i32,
    pub(super) right: i32,
    pub(super) top: i32,
    pub(super) bottom: i32,
    pub(super) y_area: i32,
    pub(super) x_area: i32,
    pub(super) plot_w: i32,
    pub(super) plot_h: i32,
}

/// Font sizes and spacing derived from the cell size, so a 800×300 thumbnail and a
/// 1600×600 figure both have proportionate text.
#[derive(Clone, Copy, Debug)]
pub(super) struct Metrics {
    pub(super) base: f64,
    pub(super) pad: i32,
    pub(super) tick: i32,
}

impl Metrics {
    pub(super) fn new(cell: (i32, i32)) -> Self {
        let raw = (f64::from(cell.0) / 75.0).min(f64::from(cell.1) / 22.0).clamp(12.0, 18.0);
        // Even pixel sizes only: plotters' ab_glyph backend places each glyph at
        // `trunc(size / 2 + top)`, which for odd or fractional sizes drops tall glyphs a pixel
        // below short ones (a "0.5" whose dot floats above the baseline).
        let base = (raw / 2.0).round() * 2.0;
        Metrics { base, pad: (base * 0.6).round() as i32, tick: 4 }
    }
    /// Tick labels, axis captions and legend share one size, like most plotting tools.
    pub(super) fn tick_font(&self) -> FontDesc<'static> {
        font(self.base, FontStyle::Normal)
    }
    pub(super) fn label_font(&self) -> FontDesc<'static> {
        font(self.base, FontStyle::Normal)
    }
    pub(super) fn title_font(&self) -> FontDesc<'static> {
        font(self.base + 2.0, FontStyle::Bold)
    }
    pub(super) fn legend_font(&self) -> FontDesc<'static> {
        font(self.base, FontStyle::Normal)
    }
    /// Space above a title: separates a chart from the x label of the one above it.
    pub(super) fn title_gap(&self) -> i32 {
        self.base.round() as i32
    }
    pub(super) fn legend_row(&self) -> i32 {
        (self.base * 1.4).round() as i32
    }
    pub(super) fn swatch(&self) -> i32 {
        (self.base * 1.8).round() as i32
    }
}

/// The chart's geometry and scales, before anything is drawn. Long because it is one
/// computation in steps (ranges, ticks, margins, legend), each using the ones before.
pub(super) fn prepare(
    chart: &Chart<'_>,
    index: usize,
    cell: (i32, i32),
    path: &Path,
) -> Result<Prepared, PlotError> {
    let no_data = || PlotError::NoData { path: path.to_path_buf(), index, title: chart.title.to_string() };
    let bad_range = |low: f64, high: f64, reason: &'static str| PlotError::InvalidRange {
        path: path.to_path_buf(),
        index,
        title: chart.title.to_string(),
        low,
        high,
        reason,
    };
    let xk = AxisKind::from_scale(chart.x_scale, Some(chart.x_label));
    let yk = AxisKind::from_scale(chart.y_scale, None);

    // A point counts only if both coordinates are drawable.
    let drawable = |p: &(f64, f64)| xk.transform(p.0).is_some() && yk.transform(p.1).is_some();
    if !chart.series.iter().any(|s| s.points.iter().any(drawable)) {
        return Err(no_data());
    }
    let (xlo, xhi) = extent(chart.series, |p| p.0, xk).ok_or_else(no_data)?;
    let (x0, x1) = padded(xlo, xhi, xk);
    let (y0, y1) = match chart.y_range {
        Some((low, high)) => {
            if !(low.is_finite() && high.is_finite() && low < high) {
                return Err(bad_range(low, high, "y_range must be finite with low < high"));
            }
            match (yk.transform(low), yk.transform(high)) {
                (Some(a), Some(b)) => (a, b),
                _ => return Err(bad_range(low, high, "a log axis needs a positive y_range")),
            }
        }
        None => {
            let (lo, hi) = extent(chart.series, |p| p.1, yk).ok_or_else(no_data)?;
            padded(lo, hi, yk)
        }
    };
    if !(x1 - x0).is_finite() || x1 <= x0 {
        return Err(bad_range(xlo, xhi, "x data span is not representable"));
    }
    if !(y1 - y0).is_finite() || y1 <= y0 {
        return Err(bad_range(y0, y1, "y data span is not representable"));
    }

    let m = Metrics::new(cell);
    let legend: Vec<(String, RGBColor)> = if chart.series.len() > 1 {
        chart
            .series
            .iter()
            .filter(|s| !s.label.is_empty())
            .map(|s| (s.label.to_string(), s.color.plotters()))
            .collect()
    } else {
        Vec::new()
    };

    let mut p = layout(chart, xk, yk, (x0, x1), (y0, y1), cell, m, 0, path)?;
    let window = Window { x0, x1, y0, y1 };
    let columns = f64::from(p.plot_w.max(1));
    p.lines = chart
        .series
        .iter()
        .map(|s| {
            let paths = visible_paths(s.points, xk, yk, &window, columns);
            // Noisy traces turn into a blob at 2 px; smooth ones look too faint at 1 px.
            let width = if is_noisy(&paths, &p.y, p.plot_h, columns) { 1 } else { 2 };
            (s.color.plotters(), width, paths)
        })
        .collect();
    p.legend = legend;
    if !p.legend.is_empty() {
        match best_corner(&p) {
            Some(place) => p.legend_place = place,
            None => {
                let strip = legend_strip_height(&p);
                let lines = std::mem::take(&mut p.lines);
                let legend = std::mem::take(&mut p.legend);
                p = layout(chart, xk, yk, (x0, x1), (y0, y1), cell, m, strip, path)?;
                p.lines = lines;
                p.legend = legend;
                p.legend_place = LegendPlace::Above;
            }
        }
    }
    Ok(p)
}

/// Computes label areas from the measured tick labels, then the plot size, then the ticks
/// that fit that size. `legend_h` reserves a strip above the plot for an outside legend.
#[allow(clippy::too_many_arguments)]
fn layout(
    chart: &Chart<'_>,
    xk: AxisKind,
    yk: AxisKind,
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    cell: (i32, i32),
    m: Metrics,
    legend_h: i32,
    path: &Path,
) -> Result<Prepared, PlotError> {
    let tick_font = m.tick_font();
    let label_font = m.label_font();
    let title_h =
        if chart.title.is_empty() { m.pad } else { line_height(&m.title_font()) + m.title_gap() + m.pad / 2 };
    let (_, tick_h) = text_size(&tick_font, "0123456789");
    let desc_h = line_height(&label_font);
    let label_dist = 2 * m.tick;
    let x_area =
        label_dist + tick_h + if chart.x_label.is_empty() { m.pad } else { m.pad + desc_h + m.pad / 2 };
    let top = m.pad / 2;
    let bottom = m.pad / 2;
    let left = m.pad;
    let plot_h = cell.1 - title_h - legend_h - top - bottom - x_area;

    let y = Axis::new(y0, y1, yk, plot_h, false, &tick_font);
    let widest = y.labels.iter().map(|l| text_size(&tick_font, l).0).max().unwrap_or(0);
    let y_area =
        label_dist + widest + if chart.y_label.is_empty() { m.pad } else { m.pad + desc_h + m.pad / 2 };
    // Room for half of a right-most x label that sits on the frame.
    let right = (m.base * 2.5).round() as i32;
    let plot_w = cell.0 - left - right - y_area;
    let x = Axis::new(x0, x1, xk, plot_w, true, &tick_font);

    if plot_w < 40 || plot_h < 30 {
        return Err(PlotError::InvalidSize {
            path: path.to_path_buf(),
            width: u32::try_from(cell.0).unwrap_or(0),
            height: u64::try_from(cell.1).unwrap_or(0),
        });
    }
    Ok(Prepared {
        title: chart.title.to_string(),
        x_label: chart.x_label.to_string(),
        y_label: chart.y_label.to_string(),
        x,
        y,
        lines: Vec::new(),
        legend: Vec::new(),
        legend_place: LegendPlace::None,
        m,
        title_h,
        legend_h,
        left,
        right,
        top,
        bottom,
        y_area,
        x_area,
        plot_w,
        plot_h,
    })
}

/// Size of the inside legend box.
pub(super) fn legend_box(p: &Prepared) -> (i32, i32) {
    let f = p.m.legend_font();
    let widest = p.legend.iter().map(|(l, _)| text_size(&f, l).0).max().unwrap_or(0);
    let inner = p.m.pad;
    let w = inner + p.m.swatch() + p.m.pad + widest + inner;
    let h = p.legend.len() as i32 * p.m.legend_row() + inner;
    (w, h)
}

/// Items of the outside legend, wrapped into rows that fit the plot width.
pub(super) fn legend_rows(p: &Prepared) -> Vec<Vec<usize>> {
    let f = p.m.legend_font();
    let gap = (p.m.base * 1.5) as i32;
    let mut rows: Vec<Vec<usize>> = vec![Vec::new()];
    let mut used = 0;
    for (i, (label, _)) in p.legend.iter().enumerate() {
        let w = p.m.swatch() + p.m.pad + text_size(&f, label).0;
        let need = if used == 0 { w } else { used + gap + w };
        if need > p.plot_w && used > 0 {
            rows.push(vec![i]);
            used = w;
        } else {
            if let Some(row) = rows.last_mut() {
                row.push(i);
            }
            used = need;
        }
    }
    rows
}

fn legend_strip_height(p: &Prepared) -> i32 {
    legend_rows(p).len() as i32 * p.m.legend_row() + p.m.pad / 2
}

/// Picks the first corner (top-right, top-left, bottom-right, bottom-left, top-centre,
/// bottom-centre) whose legend box no line passes through; `None` if every one is covered.
fn best_corner(p: &Prepared) -> Option<LegendPlace> {
    let (bw, bh) = legend_box(p);
    let inset = p.m.pad;
    let (pw, ph) = (p.plot_w, p.plot_h);
    if bw + 2 * inset > pw || bh + 2 * inset > ph {
        return None;
    }
    let left = inset;
    let right = pw - inset - bw;
    let centre = (pw - bw) / 2;
    let top = inset;
    let low = ph - inset - bh;
    let candidates = [(right, top), (left, top), (right, low), (left, low), (centre, top), (centre, low)];
    // Lines in pixel space (y down), as the legend box is.
    let to_px = |(x, y): (f64, f64)| (p.x.unit(x) * f64::from(pw), (1.0 - p.y.unit(y)) * f64::from(ph));
    let margin = 3.0; // keep a few pixels of air between box and line
    candidates.into_iter().find_map(|(bx, by)| {
        let window = Window {
            x0: f64::from(bx) - margin,
            x1: f64::from(bx + bw) + margin,
            y0: f64::from(by) - margin,
            y1: f64::from(by + bh) + margin,
        };
        let covered = p.lines.iter().flat_map(|(_, _, paths)| paths).any(|path| {
            let mut pts = path.iter().map(|&q| to_px(q));
            match pts.next() {
                None => false,
                Some(first) => {
                    if path.len() == 1 {
                        return clip(first, first, &window).is_some();
                    }
                    let mut a = first;
                    pts.any(|b| {
                        let hit = clip(a, b, &window).is_some();
                        a = b;
                        hit
                    })
                }
            }
        });
        (!covered).then_some(LegendPlace::Inside(bx, by))
    })
}
