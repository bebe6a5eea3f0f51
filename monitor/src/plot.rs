//! PNG figure writer for servo-loop reports (tracking, error and latency plots).
//!
//! Why this module exists instead of calling plotters directly from each report:
//!
//! * **No system fonts.** Reports are produced on CI machines and minimal containers that
//!   have no fontconfig. Text is rendered with DejaVu Sans embedded by the `dejavu` crate and
//!   registered once with plotters' `ab_glyph` backend, so a figure looks the same everywhere
//!   and never fails for lack of a font.
//! * **Axes that suit control-loop data.** Ranges come from the data (non-finite points are
//!   skipped, 5 % padding, flat signals still get a visible range), tick labels are compact
//!   (`1.5e-5` rad instead of `0.000015000000000000002`), and log axes tick at decades. A
//!   [`Scale::Percentile`] axis reproduces HdrHistogram's percentile plot: x = 1/(1-p) on a log
//!   scale, labelled `90%`, `99%`, `99.9%`, ...
//! * **Long traces stay fast.** A 10 kHz loop records 100 000 samples in 10 s. Every series is
//!   clipped to the visible window and reduced per pixel column to its first, min, max and last
//!   point (M4 decimation), which draws the same pixels as the full polyline at a tiny
//!   fraction of the cost.
//! * **Errors, not panics.** Empty input, bad ranges and I/O failures come back as
//!   [`PlotError`] naming the file, so a report run can log them and carry on.

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::backend::BitMapBackend;
use plotters::chart::ChartBuilder;
use plotters::coord::ranged1d::{KeyPointHint, KeyPointWeight, NoDefaultFormatting, Ranged, ValueFormatter};
use plotters::coord::Shift;
use plotters::drawing::{DrawingArea, IntoDrawingArea};
use plotters::element::{Circle, PathElement, Rectangle};
use plotters::style::{
    register_font, Color as _, FontDesc, FontFamily, FontStyle, RGBColor, ShapeStyle, TextStyle, WHITE,
};

/// Private font family name: registering under our own name means we never replace a font
/// some other part of the process registered as `"sans-serif"`.
const FONT_FAMILY: &str = "servo-loop-dejavu-sans";

/// Largest image we agree to allocate (RGB, 3 bytes per pixel → 192 MiB). Guards against a
/// caller passing e.g. `u32::MAX` as a height by mistake.
const MAX_PIXELS: u64 = 64 * 1024 * 1024;

/// Smallest chart cell that still leaves room for a title, tick labels and a plot.
const MIN_WIDTH: u32 = 200;
/// See [`MIN_WIDTH`].
const MIN_HEIGHT_PER_CHART: u32 = 120;

/// One line on a chart.
#[derive(Clone, Copy)]
pub struct Series<'a> {
    /// Legend text; shown when the chart has more than one series. Empty = not in the legend.
    pub label: &'a str,
    /// `(x, y)` samples in drawing order. Non-finite values (and non-positive values on a log
    /// axis) break the line instead of failing, because real traces contain NaN gaps.
    pub points: &'a [(f64, f64)],
    /// Line colour.
    pub color: Color,
}

/// Prints the point count rather than the points: a series can hold 100 000 samples and a
/// `{:?}` in a log line must stay readable.
impl fmt::Debug for Series<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Series")
            .field("label", &self.label)
            .field("points", &format_args!("[{} points]", self.points.len()))
            .field("color", &self.color)
            .finish()
    }
}

/// Line colours. A fixed palette (matplotlib's "tab10" hues) keeps figures consistent across
/// reports and readable when printed in grey scale.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Color {
    /// Usually the measured signal.
    Blue,
    /// Usually the reference / setpoint or a limit.
    Red,
    /// Third series.
    Green,
    /// Fourth series.
    Orange,
    /// Fifth series.
    Purple,
    /// Secondary / background information.
    Gray,
    /// Emphasis.
    Black,
}

impl Color {
    /// The RGB value used for this colour.
    pub fn rgb(self) -> (u8, u8, u8) {
        match self {
            Color::Blue => (31, 119, 180),
            Color::Red => (214, 39, 40),
            Color::Green => (44, 160, 44),
            Color::Orange => (255, 127, 14),
            Color::Purple => (148, 103, 189),
            Color::Gray => (127, 127, 127),
            Color::Black => (0, 0, 0),
        }
    }

    fn plotters(self) -> RGBColor {
        let (r, g, b) = self.rgb();
        RGBColor(r, g, b)
    }
}

/// How an axis maps data to pixels.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Scale {
    /// Plain linear axis with 1-2-5 ticks.
    #[default]
    Linear,
    /// Base-10 logarithmic axis: major ticks at decades (`0.01`, `1`, `100`, `1e6`), minor
    /// grid lines at 2..9 × decade. Non-positive values are skipped.
    ///
    /// An x axis whose label contains "percentile" (any case) is drawn as
    /// [`Scale::Percentile`], because callers that follow the HdrHistogram convention with
    /// [`percentile_x`] want `99.9%`, not `1000`, under the ticks.
    Log10,
    /// Log10 axis over `percentile_x(p) = 1/(1-p)` whose ticks are labelled as percentiles:
    /// 1 → `0%`, 10 → `90%`, 100 → `99%`, 1000 → `99.9%`, ...
    Percentile,
}

/// One chart (a set of axes with its lines) in the figure.
#[derive(Clone, Copy, Debug)]
pub struct Chart<'a> {
    /// Drawn centred above the plot. May be empty.
    pub title: &'a str,
    /// Axis caption; include the unit, e.g. `"time [s]"`.
    pub x_label: &'a str,
    /// Axis caption; include the unit, e.g. `"position error [rad]"`.
    pub y_label: &'a str,
    /// Lines, drawn in order (later lines on top).
    pub series: &'a [Series<'a>],
    /// X axis mapping.
    pub x_scale: Scale,
    /// Y axis mapping.
    pub y_scale: Scale,
    /// Fixed y window `(low, high)`; `None` = fit the data with 5 % padding. Lines leaving the
    /// window are clipped at its edge (not squashed onto it).
    pub y_range: Option<(f64, f64)>,
}

/// Why a figure could not be written. Every message starts with
/// `cannot write plot <path>:` so the log line alone says which report failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PlotError {
    /// `charts` was empty: there is nothing to draw, and an empty PNG would hide the bug.
    #[error("cannot write plot {}: no charts given", .path.display())]
    NoCharts {
        /// Target file.
        path: PathBuf,
    },
    /// A chart has no series, or none of its points can be drawn.
    #[error(
        "cannot write plot {}: chart {index} ({title:?}) has no drawable points \
         (no series, all empty, non-finite, or non-positive on a log axis)",
        .path.display()
    )]
    NoData {
        /// Target file.
        path: PathBuf,
        /// Position of the chart in the `charts` slice.
        index: usize,
        /// Title of that chart.
        title: String,
    },
    /// `y_range` is unusable, or the data spans more than `f64` can represent.
    #[error(
        "cannot write plot {}: chart {index} ({title:?}) has an invalid range {low}..{high}: {reason}",
        .path.display()
    )]
    InvalidRange {
        /// Target file.
        path: PathBuf,
        /// Position of the chart in the `charts` slice.
        index: usize,
        /// Title of that chart.
        title: String,
        /// Requested or computed lower bound.
        low: f64,
        /// Requested or computed upper bound.
        high: f64,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// Image too small to hold labels and a plot, or too large to allocate.
    #[error(
        "cannot write plot {}: image size {width}x{height} px is not usable \
         (need at least {MIN_WIDTH}x{MIN_HEIGHT_PER_CHART} per chart, at most {MAX_PIXELS} px in total)",
        .path.display()
    )]
    InvalidSize {
        /// Target file.
        path: PathBuf,
        /// Requested width.
        width: u32,
        /// Total height (height per chart × number of charts).
        height: u64,
    },
    /// The embedded DejaVu font was rejected by the font backend (should never happen).
    #[error("cannot write plot {}: the embedded DejaVu font could not be registered", .path.display())]
    Font {
        /// Target file.
        path: PathBuf,
    },
    /// Creating the parent directory failed.
    #[error("cannot write plot {}: {source}", .path.display())]
    Io {
        /// Target file.
        path: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// Drawing or PNG encoding failed (includes "cannot open file" from the encoder).
    #[error("cannot write plot {}: {message}", .path.display())]
    Render {
        /// Target file.
        path: PathBuf,
        /// Error reported by plotters / the PNG encoder.
        message: String,
    },
}

/// Maps a percentile `p` in `[0, 1)` to the x coordinate of an HdrHistogram-style latency
/// plot: `1/(1-p)`, so each "nine" (90 %, 99 %, 99.9 %) is one decade on a log axis and the
/// tail gets as much room as the median. Use with [`Scale::Percentile`].
///
/// `p = 1.0` gives `+inf` and `p > 1` a negative value; both are skipped when plotting, so the
/// final 100 % sample of a histogram iterator can be passed through unchanged.
pub fn percentile_x(p: f64) -> f64 {
    1.0 / (1.0 - p)
}

/// Writes a stack of charts sharing nothing but the image, one above the other
/// (1 chart = a plain figure). The image is `width` × `height_per_chart · charts.len()` pixels.
///
/// All inputs are validated before the file is touched, so a bad chart never leaves a
/// half-written PNG behind. The parent directory is created if missing.
pub fn write_png(
    path: &Path,
    width: u32,
    height_per_chart: u32,
    charts: &[Chart<'_>],
) -> Result<(), PlotError> {
    let owned_path = || path.to_path_buf();
    if charts.is_empty() {
        return Err(PlotError::NoCharts { path: owned_path() });
    }
    let total_height = u64::from(height_per_chart) * charts.len() as u64;
    let size_error = || PlotError::InvalidSize { path: owned_path(), width, height: total_height };
    if width < MIN_WIDTH
        || height_per_chart < MIN_HEIGHT_PER_CHART
        || u64::from(width) * total_height > MAX_PIXELS
    {
        return Err(size_error());
    }
    let image_height = u32::try_from(total_height).map_err(|_| size_error())?;
    if !fonts_registered() {
        return Err(PlotError::Font { path: owned_path() });
    }

    let cell = (i32_from(width), i32_from(height_per_chart));
    let mut prepared = Vec::with_capacity(charts.len());
    for (index, chart) in charts.iter().enumerate() {
        prepared.push(prepare(chart, index, cell, path)?);
    }

    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() && !parent.exists() {
            std::fs::create_dir_all(parent).map_err(|source| PlotError::Io { path: owned_path(), source })?;
        }
    }

    let render_error =
        |e: &dyn fmt::Display| PlotError::Render { path: owned_path(), message: e.to_string() };
    let mut rgb = vec![0u8; width as usize * image_height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, image_height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| render_error(&e))?;
        let cells = root.split_evenly((charts.len(), 1));
        for (cell_area, chart) in cells.iter().zip(&prepared) {
            draw_chart(cell_area, chart).map_err(|e| render_error(&e))?;
        }
        root.present().map_err(|e| render_error(&e))?;
    }
    encode_png(path, width, image_height, &rgb)
}

/// Encodes an RGB buffer as an 8-bit PNG at `path`.
fn encode_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<(), PlotError> {
    let io = |source| PlotError::Io { path: path.to_owned(), source };
    let encode = |e: png::EncodingError| PlotError::Render { path: path.to_owned(), message: e.to_string() };
    let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(io)?);
    let mut encoder = png::Encoder::new(file, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(encode)?;
    writer.write_image_data(rgb).map_err(encode)?;
    writer.finish().map_err(encode)
}

// ---------------------------------------------------------------------------------------------
// Fonts
// ---------------------------------------------------------------------------------------------

/// Registers DejaVu Sans (regular + bold) exactly once per process; later calls only read the
/// cached outcome, so concurrent report writers do not race on plotters' font table.
fn fonts_registered() -> bool {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    *REGISTERED.get_or_init(|| {
        let regular = register_font(FONT_FAMILY, FontStyle::Normal, dejavu::sans::regular());
        let bold = register_font(FONT_FAMILY, FontStyle::Bold, dejavu::sans::bold());
        regular.is_ok() && bold.is_ok()
    })
}

fn font(size: f64, style: FontStyle) -> FontDesc<'static> {
    FontDesc::new(FontFamily::Name(FONT_FAMILY), size, style)
}

/// Pixel size of `text`; falls back to a generous estimate so a measuring failure can only
/// make a layout roomier, never crash it (the same font then fails loudly when drawing).
fn text_size(font: &FontDesc<'_>, text: &str) -> (i32, i32) {
    match font.box_size(text) {
        Ok((w, h)) => (i32_from(w), i32_from(h)),
        Err(_) => {
            let size = font.get_size();
            ((text.chars().count() as f64 * size * 0.65) as i32, size as i32)
        }
    }
}

fn i32_from(v: u32) -> i32 {
    i32::try_from(v).unwrap_or(i32::MAX)
}

/// Height of one line of `font` in our text rasters: the font's full ascent + descent.
fn line_height(font: &FontDesc<'_>) -> i32 {
    font.get_size().ceil() as i32
}

/// Caller-supplied text (titles, axis captions, legend entries) rasterised glyph by glyph.
///
/// Why not plotters' text drawing: it starts every glyph's ink at the pen position, dropping
/// the side bearing. For ordinary letters that is a pixel or so, but combining marks (the
/// report writes estimates as `B̂` and `d̂₊`: base letter + U+0302, for which Unicode has no
/// precomposed form) carry all their offset in the bearing and land one letter too far right.
/// Here each glyph's ink is centred in its advance, and each combining mark is centred over,
/// and lifted clear of, its base letter.
#[derive(Debug, Default)]
struct TextRaster {
    /// `(x, y, coverage)`; y = 0 is the top of the line box, x = 0 its left end.
    pixels: Vec<(i32, i32, f32)>,
    width: i32,
    height: i32,
}

/// Unicode combining diacritical mark blocks.
fn is_combining(c: char) -> bool {
    matches!(u32::from(c), 0x0300..=0x036F | 0x1AB0..=0x1AFF | 0x1DC0..=0x1DFF | 0x20D0..=0x20FF | 0xFE20..=0xFE2F)
}

/// Coverage pixels of one glyph as plotters' ab_glyph backend lays it out at pen (0, 0):
/// ink starts at x = 0, the baseline is at y ≈ size / 2.
fn glyph_pixels(font: &FontDesc<'_>, c: char) -> Vec<(i32, i32, f32)> {
    let mut buf = [0u8; 4];
    let mut pixels = Vec::new();
    let drawn = font.draw(c.encode_utf8(&mut buf), (0, 0), |x, y, coverage| {
        if coverage > 0.0 {
            pixels.push((x, y, coverage));
        }
        Ok::<(), ()>(())
    });
    if drawn.is_err() {
        pixels.clear();
    }
    pixels
}

/// `(min_x, max_x, min_y, max_y)` of some pixels.
fn ink_box(pixels: &[(i32, i32, f32)]) -> Option<(i32, i32, i32, i32)> {
    pixels.iter().fold(None, |acc, &(x, y, _)| {
        Some(match acc {
            None => (x, x, y, y),
            Some((x0, x1, y0, y1)) => (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
        })
    })
}

fn rasterize(font: &FontDesc<'_>, text: &str) -> TextRaster {
    let size = font.get_size();
    // DejaVu's ascent is ~0.8 of the size; the baseline sits at size/2 in glyph pixels.
    let shift_down = (size * 0.3).round() as i32;
    let baseline = (size / 2.0) as i32 + shift_down;
    let gap = ((size * 0.08).round() as i32).max(1);
    let width_of = |s: &str| text_size(font, s).0;
    let mut raster = TextRaster { height: line_height(font), ..TextRaster::default() };
    let mut laid = String::new();
    // Centre x and ink top of the last base glyph (raster coordinates), for marks.
    let mut base: Option<(i32, i32)> = None;
    for c in text.chars() {
        let ink = glyph_pixels(font, c);
        let combining = is_combining(c);
        let Some((x0, x1, y0, y1)) = ink_box(&ink) else {
            if !combining {
                laid.push(c);
                base = None;
            }
            continue;
        };
        let (dx, dy) = if combining {
            let Some((centre, base_top)) = base else { continue };
            let mut dy = shift_down;
            let mark_bottom = y1 + dy;
            if mark_bottom < baseline && mark_bottom + gap > base_top {
                dy -= mark_bottom + gap - base_top;
            }
            base = Some((centre, base_top.min(y0 + dy)));
            (centre - (x0 + x1) / 2, dy)
        } else {
            let pen = width_of(&laid);
            laid.push(c);
            let advance = width_of(&laid) - pen;
            let dx = pen + (advance - (x1 - x0 + 1)) / 2 - x0;
            base = Some((dx + (x0 + x1) / 2, y0 + shift_down));
            (dx, shift_down)
        };
        raster.pixels.extend(ink.into_iter().map(|(x, y, v)| (x + dx, y + dy, v)));
    }
    raster.width = width_of(&laid);
    raster
}

/// Where a text raster goes: `origin` is the top-left of its line box, or for `rotated` text
/// (reading bottom to top, for y captions) the bottom-left.
fn draw_raster<'a>(
    area: &Area<'a>,
    raster: &TextRaster,
    color: RGBColor,
    origin: (i32, i32),
    rotated: bool,
) -> DrawResult<'a> {
    let (w, h) = area.dim_in_pixel();
    let (w, h) = (i32_from(w), i32_from(h));
    for &(x, y, coverage) in &raster.pixels {
        let (px, py) = if rotated { (origin.0 + y, origin.1 - x) } else { (origin.0 + x, origin.1 + y) };
        if px >= 0 && py >= 0 && px < w && py < h {
            area.draw_pixel((px, py), &color.mix(f64::from(coverage.min(1.0))))?;
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Axes
// ---------------------------------------------------------------------------------------------

/// How tick values are turned into text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum AxisKind {
    Linear,
    Log10,
    Percentile,
}

impl AxisKind {
    /// `x_label` is given for the x axis only: see [`Scale::Log10`] for why a log x axis
    /// labelled "percentile" gets percentile tick labels.
    fn from_scale(scale: Scale, x_label: Option<&str>) -> Self {
        match scale {
            Scale::Linear => AxisKind::Linear,
            Scale::Percentile => AxisKind::Percentile,
            Scale::Log10 if x_label.is_some_and(|l| l.to_ascii_lowercase().contains("percentile")) => {
                AxisKind::Percentile
            }
            Scale::Log10 => AxisKind::Log10,
        }
    }

    fn is_log(self) -> bool {
        !matches!(self, AxisKind::Linear)
    }

    /// Data value → plotting coordinate (`log10` on log axes); `None` = not drawable.
    fn transform(self, v: f64) -> Option<f64> {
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
struct Axis {
    lo: f64,
    hi: f64,
    kind: AxisKind,
    major: Vec<f64>,
    labels: Vec<String>,
    minor: Vec<f64>,
}

impl Axis {
    /// Chooses ticks for `[lo, hi]` such that labels measured with `font` do not collide
    /// along `length_px` pixels. `horizontal` says which label dimension must fit.
    fn new(lo: f64, hi: f64, kind: AxisKind, length_px: i32, horizontal: bool, font: &FontDesc<'_>) -> Self {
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
    fn unit(&self, v: f64) -> f64 {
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

// ---------------------------------------------------------------------------------------------
// Data preparation: transform, clip, decimate
// ---------------------------------------------------------------------------------------------

/// Visible window in plotting coordinates.
#[derive(Clone, Copy, Debug)]
struct Window {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
}

/// Liang–Barsky: the parameter interval `[t0, t1]` of segment `a→b` inside `w`, if any.
fn clip(a: (f64, f64), b: (f64, f64), w: &Window) -> Option<(f64, f64)> {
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
fn visible_paths(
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
fn is_noisy(paths: &[Vec<(f64, f64)>], y: &Axis, plot_h: i32, columns: f64) -> bool {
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
fn extent<'a>(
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
fn padded(lo: f64, hi: f64, kind: AxisKind) -> (f64, f64) {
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

// ---------------------------------------------------------------------------------------------
// Layout
// ---------------------------------------------------------------------------------------------

/// Where the legend goes: a corner inside the plot that covers no line, else a strip above
/// the plot (a legend must never hide data).
#[derive(Clone, Copy, Debug, PartialEq)]
enum LegendPlace {
    None,
    /// Top-left pixel of the legend box, relative to the plotting area.
    Inside(i32, i32),
    Above,
}

/// One series ready to draw: colour, stroke width in pixels, visible polylines.
type Line = (RGBColor, u32, Vec<Vec<(f64, f64)>>);

/// Everything needed to draw one chart, computed before the file is opened.
#[derive(Debug)]
struct Prepared {
    title: String,
    x_label: String,
    y_label: String,
    x: Axis,
    y: Axis,
    /// Per series: colour, stroke width, visible polylines (plotting coordinates).
    lines: Vec<Line>,
    legend: Vec<(String, RGBColor)>,
    legend_place: LegendPlace,
    m: Metrics,
    /// Pixel geometry: title strip, legend strip, margins and label areas.
    title_h: i32,
    legend_h: i32,
    left: i32,
    right: i32,
    top: i32,
    bottom: i32,
    y_area: i32,
    x_area: i32,
    plot_w: i32,
    plot_h: i32,
}

/// Font sizes and spacing derived from the cell size, so a 800×300 thumbnail and a
/// 1600×600 figure both have proportionate text.
#[derive(Clone, Copy, Debug)]
struct Metrics {
    base: f64,
    pad: i32,
    tick: i32,
}

impl Metrics {
    fn new(cell: (i32, i32)) -> Self {
        let raw = (f64::from(cell.0) / 75.0).min(f64::from(cell.1) / 22.0).clamp(12.0, 18.0);
        // Even pixel sizes only: plotters' ab_glyph backend places each glyph at
        // `trunc(size / 2 + top)`, which for odd or fractional sizes drops tall glyphs a pixel
        // below short ones (a "0.5" whose dot floats above the baseline).
        let base = (raw / 2.0).round() * 2.0;
        Metrics { base, pad: (base * 0.6).round() as i32, tick: 4 }
    }
    /// Tick labels, axis captions and legend share one size, like most plotting tools.
    fn tick_font(&self) -> FontDesc<'static> {
        font(self.base, FontStyle::Normal)
    }
    fn label_font(&self) -> FontDesc<'static> {
        font(self.base, FontStyle::Normal)
    }
    fn title_font(&self) -> FontDesc<'static> {
        font(self.base + 2.0, FontStyle::Bold)
    }
    fn legend_font(&self) -> FontDesc<'static> {
        font(self.base, FontStyle::Normal)
    }
    /// Space above a title: separates a chart from the x label of the one above it.
    fn title_gap(&self) -> i32 {
        self.base.round() as i32
    }
    fn legend_row(&self) -> i32 {
        (self.base * 1.4).round() as i32
    }
    fn swatch(&self) -> i32 {
        (self.base * 1.8).round() as i32
    }
}

fn prepare(chart: &Chart<'_>, index: usize, cell: (i32, i32), path: &Path) -> Result<Prepared, PlotError> {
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
fn legend_box(p: &Prepared) -> (i32, i32) {
    let f = p.m.legend_font();
    let widest = p.legend.iter().map(|(l, _)| text_size(&f, l).0).max().unwrap_or(0);
    let inner = p.m.pad;
    let w = inner + p.m.swatch() + p.m.pad + widest + inner;
    let h = p.legend.len() as i32 * p.m.legend_row() + inner;
    (w, h)
}

/// Items of the outside legend, wrapped into rows that fit the plot width.
fn legend_rows(p: &Prepared) -> Vec<Vec<usize>> {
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

// ---------------------------------------------------------------------------------------------
// Drawing
// ---------------------------------------------------------------------------------------------

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult<'a> = Result<
    (),
    plotters::drawing::DrawingAreaErrorKind<
        <BitMapBackend<'a> as plotters::backend::DrawingBackend>::ErrorType,
    >,
>;

const GRID_MAJOR: RGBColor = RGBColor(218, 218, 218);
const GRID_MINOR: RGBColor = RGBColor(240, 240, 240);
const FRAME: RGBColor = RGBColor(60, 60, 60);
const TEXT: RGBColor = RGBColor(20, 20, 20);

fn draw_chart<'a>(cell: &Area<'a>, p: &Prepared) -> DrawResult<'a> {
    let (cell_w, _) = cell.dim_in_pixel();
    let (title_area, rest) = cell.split_vertically(p.title_h);
    if !p.title.is_empty() {
        let title = rasterize(&p.m.title_font(), &p.title);
        draw_raster(
            &title_area,
            &title,
            TEXT,
            ((i32_from(cell_w) - title.width) / 2, p.m.title_gap()),
            false,
        )?;
    }
    let (legend_area, rest) = rest.split_vertically(p.legend_h);

    let mut chart = ChartBuilder::on(&rest)
        .margin_top(p.top)
        .margin_bottom(p.bottom)
        .margin_left(p.left)
        .margin_right(p.right)
        .x_label_area_size(p.x_area)
        .y_label_area_size(p.y_area)
        .build_cartesian_2d(p.x.clone(), p.y.clone())?;

    let tick_style = TextStyle::from(p.m.tick_font()).color(&TEXT);
    chart
        .configure_mesh()
        .bold_line_style(GRID_MAJOR)
        .light_line_style(GRID_MINOR)
        .axis_style(FRAME)
        .set_all_tick_mark_size(p.m.tick)
        .label_style(tick_style)
        .draw()?;

    // Axis captions: x centred below the tick labels, y rotated at the far left, both centred
    // on the plot (not on the cell, which would look off-centre next to wide y labels).
    let plot_left = p.left + p.y_area;
    let plot_top = p.title_h + p.legend_h + p.top;
    let caption_font = p.m.label_font();
    if !p.x_label.is_empty() {
        let r = rasterize(&caption_font, &p.x_label);
        let y = plot_top + p.plot_h + 2 * p.m.tick + text_size(&p.m.tick_font(), "0").1 + p.m.pad;
        draw_raster(cell, &r, TEXT, (plot_left + (p.plot_w - r.width) / 2, y), false)?;
    }
    if !p.y_label.is_empty() {
        let r = rasterize(&caption_font, &p.y_label);
        let bottom = plot_top + (p.plot_h + r.width) / 2;
        draw_raster(cell, &r, TEXT, (p.left, bottom), true)?;
    }

    // Lines are drawn in pixel coordinates of the plotting area so that the 1-pixel offsets
    // below are exact integers. A 2 px line is drawn as three 1 px copies shifted right / up
    // instead of plotters' `stroke_width(2)`: that one polygonises the path and produces
    // spikes on the near-duplicate vertices a decimated 100k-sample trace is made of.
    let plot = chart.plotting_area().strip_coord_spec();
    let (pw, ph) = plot.dim_in_pixel();
    let (pw, ph) = (i32_from(pw), i32_from(ph));
    let to_px = |&(x, y): &(f64, f64)| (p.x.map(&x, (0, pw - 1)), p.y.map(&y, (ph - 1, 0)));
    for (color, width, paths) in &p.lines {
        let style = ShapeStyle::from(color).stroke_width(1);
        let offsets: &[(i32, i32)] = if *width >= 2 { &[(0, 0), (1, 0), (0, -1)] } else { &[(0, 0)] };
        for path in paths {
            let mut pixels: Vec<(i32, i32)> = path.iter().map(to_px).collect();
            pixels.dedup();
            match pixels.as_slice() {
                [] => {}
                [single] => plot.draw(&Circle::new(*single, *width + 1, color.filled()))?,
                _ => {
                    for &(dx, dy) in offsets {
                        let shifted: Vec<(i32, i32)> =
                            pixels.iter().map(|&(x, y)| (x + dx, y + dy)).collect();
                        plot.draw(&PathElement::new(shifted, style))?;
                    }
                }
            }
        }
    }
    plot.draw(&Rectangle::new([(0, 0), (pw - 1, ph - 1)], FRAME.stroke_width(1)))?;

    match p.legend_place {
        LegendPlace::None => {}
        LegendPlace::Inside(bx, by) => draw_inside_legend(&plot, p, bx, by)?,
        LegendPlace::Above => {
            // The plot starts `left + y_area` pixels into the cell; centre the rows on it.
            draw_above_legend(&legend_area, p, p.left + p.y_area, pw)?;
        }
    }
    Ok(())
}

fn draw_inside_legend<'a>(plot: &Area<'a>, p: &Prepared, bx: i32, by: i32) -> DrawResult<'a> {
    let (bw, bh) = legend_box(p);
    plot.draw(&Rectangle::new([(bx, by), (bx + bw, by + bh)], WHITE.mix(0.9).filled()))?;
    plot.draw(&Rectangle::new([(bx, by), (bx + bw, by + bh)], RGBColor(170, 170, 170).stroke_width(1)))?;
    let row = p.m.legend_row();
    for (i, (label, color)) in p.legend.iter().enumerate() {
        let cy = by + p.m.pad / 2 + row * i as i32 + row / 2;
        let sx = bx + p.m.pad;
        legend_item(plot, (sx, cy), label, *color, p)?;
    }
    Ok(())
}

fn draw_above_legend<'a>(area: &Area<'a>, p: &Prepared, plot_x: i32, plot_w: i32) -> DrawResult<'a> {
    let f = p.m.legend_font();
    let gap = (p.m.base * 1.5) as i32;
    let row_h = p.m.legend_row();
    for (r, row) in legend_rows(p).iter().enumerate() {
        let widths: Vec<i32> = row
            .iter()
            .filter_map(|&i| p.legend.get(i))
            .map(|(l, _)| p.m.swatch() + p.m.pad + text_size(&f, l).0)
            .collect();
        let total: i32 = widths.iter().sum::<i32>() + gap * (widths.len() as i32 - 1).max(0);
        let mut x = plot_x + (plot_w - total).max(0) / 2;
        let cy = row_h * r as i32 + row_h / 2;
        for (&i, w) in row.iter().zip(&widths) {
            if let Some((label, color)) = p.legend.get(i) {
                legend_item(area, (x, cy), label, *color, p)?;
            }
            x += w + gap;
        }
    }
    Ok(())
}

fn legend_item<'a>(
    area: &Area<'a>,
    (x, cy): (i32, i32),
    label: &str,
    color: RGBColor,
    p: &Prepared,
) -> DrawResult<'a> {
    let swatch = p.m.swatch();
    area.draw(&PathElement::new(vec![(x, cy), (x + swatch, cy)], color.stroke_width(3)))?;
    let text = rasterize(&p.m.legend_font(), label);
    draw_raster(area, &text, TEXT, (x + swatch + p.m.pad, cy - text.height / 2), false)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unique file in the system temp dir; removed on drop so tests leave nothing behind.
    struct TempPng(PathBuf);
    impl TempPng {
        fn new(tag: &str) -> Self {
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0);
            TempPng(std::env::temp_dir().join(format!("servo-plot-{tag}-{}-{nanos}.png", std::process::id())))
        }
    }
    impl Drop for TempPng {
        fn drop(&mut self) {
            let _ = std::fs::remove_file(&self.0);
        }
    }

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];

    fn blank_png_size(width: u32, height: u32) -> usize {
        let file = TempPng::new("blank");
        let mut rgb = vec![0u8; width as usize * height as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
            root.fill(&WHITE).expect("fill");
            root.present().expect("present");
        }
        encode_png(&file.0, width, height, &rgb).expect("write blank");
        std::fs::read(&file.0).expect("read blank").len()
    }

    #[test]
    fn writes_two_series_with_log_axis() {
        let measured: Vec<(f64, f64)> = (0..2000)
            .map(|i| {
                let p = i as f64 / 2000.0;
                (percentile_x(p), 50.0 + 200.0 * p.powi(8))
            })
            .collect();
        let limit: Vec<(f64, f64)> = vec![(1.0, 180.0), (2000.0, 180.0)];
        let series = [
            Series { label: "cycle latency", points: &measured, color: Color::Blue },
            Series { label: "budget", points: &limit, color: Color::Red },
        ];
        let charts = [Chart {
            title: "Loop latency by percentile",
            x_label: "percentile",
            y_label: "latency [µs]",
            series: &series,
            x_scale: Scale::Log10,
            y_scale: Scale::Linear,
            y_range: None,
        }];
        let file = TempPng::new("log");
        write_png(&file.0, 900, 400, &charts).expect("write_png");
        let bytes = std::fs::read(&file.0).expect("file exists");
        assert_eq!(bytes[..8], PNG_SIGNATURE);
        assert!(
            bytes.len() > blank_png_size(900, 400) + 2000,
            "plot ({} bytes) is not much bigger than a blank image",
            bytes.len()
        );
    }

    #[test]
    fn empty_inputs_are_errors_not_panics() {
        let file = TempPng::new("empty");
        assert!(matches!(write_png(&file.0, 800, 300, &[]), Err(PlotError::NoCharts { .. })));
        let chart = |series| Chart {
            title: "empty",
            x_label: "t [s]",
            y_label: "y",
            series,
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            y_range: None,
        };
        let err = write_png(&file.0, 800, 300, &[chart(&[])]).expect_err("no series");
        assert!(matches!(err, PlotError::NoData { index: 0, .. }));
        assert!(err.to_string().contains(&*file.0.to_string_lossy()), "{err}");

        let nan = [(f64::NAN, 1.0), (1.0, f64::INFINITY)];
        let series = [
            Series { label: "a", points: &[], color: Color::Blue },
            Series { label: "b", points: &nan, color: Color::Red },
        ];
        let err = write_png(&file.0, 800, 300, &[chart(&series)]).expect_err("no finite points");
        assert!(matches!(err, PlotError::NoData { .. }));
        assert!(!file.0.exists(), "nothing is written on error");
    }

    #[test]
    fn invalid_range_and_size_are_errors() {
        let file = TempPng::new("invalid");
        let pts = [(0.0, 1.0), (1.0, 2.0)];
        let series = [Series { label: "a", points: &pts, color: Color::Blue }];
        let mut chart = Chart {
            title: "",
            x_label: "",
            y_label: "",
            series: &series,
            x_scale: Scale::Linear,
            y_scale: Scale::Log10,
            y_range: Some((-1.0, 1.0)),
        };
        assert!(matches!(write_png(&file.0, 800, 300, &[chart]), Err(PlotError::InvalidRange { .. })));
        chart.y_range = Some((2.0, 1.0));
        assert!(matches!(write_png(&file.0, 800, 300, &[chart]), Err(PlotError::InvalidRange { .. })));
        chart.y_range = None;
        assert!(matches!(write_png(&file.0, 10, 300, &[chart]), Err(PlotError::InvalidSize { .. })));
        assert!(matches!(write_png(&file.0, 800, u32::MAX, &[chart]), Err(PlotError::InvalidSize { .. })));
    }

    #[test]
    fn unwritable_path_names_the_file() {
        let dir = TempPng::new("dir");
        std::fs::write(&dir.0, b"not a directory").expect("write");
        let target = dir.0.join("x.png");
        let pts = [(0.0, 1.0), (1.0, 2.0)];
        let series = [Series { label: "a", points: &pts, color: Color::Blue }];
        let chart = Chart {
            title: "t",
            x_label: "x",
            y_label: "y",
            series: &series,
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            y_range: None,
        };
        let err = write_png(&target, 800, 300, &[chart]).expect_err("parent is a file");
        let msg = err.to_string();
        assert!(msg.starts_with("cannot write plot "), "{msg}");
        assert!(msg.contains("x.png"), "{msg}");
    }

    #[test]
    fn flat_and_single_point_series_get_a_range() {
        let flat = [(0.0, 3.0), (1.0, 3.0), (2.0, 3.0)];
        let single = [(5.0, 0.0)];
        let file = TempPng::new("flat");
        for pts in [&flat[..], &single[..]] {
            let series = [Series { label: "", points: pts, color: Color::Green }];
            let chart = Chart {
                title: "flat",
                x_label: "t [s]",
                y_label: "u [V]",
                series: &series,
                x_scale: Scale::Linear,
                y_scale: Scale::Linear,
                y_range: None,
            };
            write_png(&file.0, 600, 250, &[chart]).expect("flat series plots");
        }
        let (lo, hi) = padded(3.0, 3.0, AxisKind::Linear);
        assert!(lo < 3.0 && hi > 3.0);
        let (lo, hi) = padded(0.0, 0.0, AxisKind::Linear);
        assert!(lo < 0.0 && hi > 0.0);
    }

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
    fn combining_marks_sit_over_their_letter() {
        assert!(fonts_registered());
        let f = font(14.0, FontStyle::Normal);
        let plain = rasterize(&f, "B");
        let hat = rasterize(&f, "B\u{302}");
        assert_eq!(plain.width, hat.width, "a combining mark has no advance");
        let (x0, x1, y0, _) = ink_box(&hat.pixels).expect("ink");
        let (_, _, plain_top, _) = ink_box(&plain.pixels).expect("ink");
        assert!(x0 >= 0 && x1 < hat.width, "mark inside the letter's box: {x0}..{x1} vs {}", hat.width);
        assert!(y0 < plain_top, "mark above the letter");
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

    #[test]
    fn hundred_thousand_points_render_fast() {
        let n = 100_000;
        let a: Vec<(f64, f64)> = (0..n)
            .map(|i| {
                let t = i as f64 * 1e-4;
                (t, (t * 6.0).sin() + 0.01 * ((i * 7919 % 1000) as f64 / 1000.0 - 0.5))
            })
            .collect();
        let b: Vec<(f64, f64)> = a.iter().map(|&(t, _)| (t, (t * 6.0).sin())).collect();
        let series = [
            Series { label: "measured", points: &a, color: Color::Blue },
            Series { label: "reference", points: &b, color: Color::Red },
        ];
        let chart = Chart {
            title: "big",
            x_label: "t [s]",
            y_label: "θ [rad]",
            series: &series,
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            y_range: None,
        };
        let file = TempPng::new("big");
        let start = std::time::Instant::now();
        write_png(&file.0, 1200, 400, &[chart, chart]).expect("write");
        let took = start.elapsed();
        // Generous bound: unoptimised test builds are ~10x slower than release.
        assert!(took < std::time::Duration::from_secs(5), "{took:?}");
    }
}
