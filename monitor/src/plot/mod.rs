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
//!
//! One file per stage: `layout` prepares every chart before the file is touched (ticks and
//! labels from `axis`, clipped and decimated lines from `data`, text measured with `font`), then
//! `draw` draws them into an RGB buffer, which [`write_png`] encodes.

mod axis;
mod data;
mod draw;
mod font;
mod layout;

use std::fmt;
use std::path::{Path, PathBuf};

use plotters::backend::BitMapBackend;
use plotters::drawing::IntoDrawingArea;
use plotters::style::{RGBColor, WHITE};

use draw::draw_chart;
use font::{fonts_registered, i32_from};
use layout::prepare;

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
    /// Sixth series.
    Teal,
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
            Color::Teal => (23, 190, 207),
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

#[cfg(test)]
mod tests {
    use super::*;
    use axis::AxisKind;
    use data::padded;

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
