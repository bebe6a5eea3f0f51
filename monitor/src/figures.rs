//! The PNG figures of a run folder and of the paper reproduction, drawn from trace rows.

use crate::latency::{LatencySet, Metric, METRICS};
use crate::plot::{percentile_x, write_png, Chart, Color, PlotError, Scale, Series};
use crate::report::Truth;
use crate::trace::TraceRow;
use hdrhistogram::Histogram;
use std::path::Path;

const WIDTH: u32 = 1200;
const HEIGHT: u32 = 420;

fn points(rows: &[TraceRow], f: impl Fn(&TraceRow) -> f64) -> Vec<(f64, f64)> {
    rows.iter().map(|r| (r.t_s, f(r))).collect()
}

fn chart<'a>(title: &'a str, y_label: &'a str, series: &'a [Series<'a>]) -> Chart<'a> {
    Chart {
        title,
        x_label: "t (s)",
        y_label,
        series,
        x_scale: Scale::Linear,
        y_scale: Scale::Linear,
        y_range: None,
    }
}

/// θ and θd against time.
pub fn tracking(path: &Path, title: &str, rows: &[TraceRow]) -> Result<(), PlotError> {
    let theta = points(rows, |r| r.theta_rad);
    let theta_d = points(rows, |r| r.theta_d_rad);
    let series = [
        Series { label: "θd (desired)", points: &theta_d, color: Color::Red },
        Series { label: "θ (output)", points: &theta, color: Color::Blue },
    ];
    write_png(path, WIDTH, HEIGHT, &[chart(title, "angle (rad)", &series)])
}

/// e against time.
pub fn error(path: &Path, title: &str, rows: &[TraceRow]) -> Result<(), PlotError> {
    let e = points(rows, |r| r.e_rad);
    let series = [Series { label: "e", points: &e, color: Color::Blue }];
    write_png(path, WIDTH, HEIGHT, &[chart(title, "e = θd − θ (rad)", &series)])
}

/// |e| of several runs against time, log scale: one line per (label, rows).
pub fn error_compare(path: &Path, title: &str, runs: &[(&str, &[TraceRow])]) -> Result<(), PlotError> {
    const COLORS: [Color; 5] = [Color::Blue, Color::Red, Color::Green, Color::Orange, Color::Purple];
    // A zero |e| (a step exactly on the reference) has no place on a log axis.
    let lines: Vec<Vec<(f64, f64)>> = runs
        .iter()
        .map(|(_, rows)| points(rows, |r| r.e_rad.abs()).into_iter().filter(|p| p.1 > 0.0).collect())
        .collect();
    let series: Vec<Series<'_>> = runs
        .iter()
        .zip(&lines)
        .enumerate()
        .map(|(i, ((label, _), pts))| Series { label, points: pts, color: COLORS[i % COLORS.len()] })
        .collect();
    let chart = Chart { y_scale: Scale::Log10, ..chart(title, "|e| = |θd − θ| (rad, true θ)", &series) };
    write_png(path, WIDTH, HEIGHT + 80, &[chart])
}

/// The speed the law used against the true one and the driver's measurement, over a window
/// of `window_s` from `from_s` (a whole run would be a band of noise), and the estimate's error
/// over the whole run.
pub fn sensing(
    path: &Path,
    title: &str,
    rows: &[TraceRow],
    from_s: f64,
    window_s: f64,
) -> Result<(), PlotError> {
    let window: Vec<TraceRow> =
        rows.iter().filter(|r| r.t_s >= from_s && r.t_s <= from_s + window_s).copied().collect();
    let measured = points(&window, |r| r.omega_meas_rad_s);
    let estimate = points(&window, |r| r.omega_hat_rad_s);
    let truth = points(&window, |r| r.omega_rad_s);
    let mut speed = Vec::new();
    if measured.iter().any(|p| p.1.is_finite()) {
        speed.push(Series { label: "θ̇ measured (driver)", points: &measured, color: Color::Gray });
    }
    speed.push(Series { label: "θ̇ the law used", points: &estimate, color: Color::Blue });
    speed.push(Series { label: "θ̇ true", points: &truth, color: Color::Red });
    // Zero errors (the exact speed, at rows the law saw it) have no place on a log axis.
    let error: Vec<(f64, f64)> = points(rows, |r| (r.omega_hat_rad_s - r.omega_rad_s).abs())
        .into_iter()
        .filter(|&(_, e)| e.is_finite() && e > 0.0)
        .collect();
    let error = [Series { label: "|θ̇ used − θ̇ true|", points: &error, color: Color::Blue }];
    let zoom_title = format!("{title}: speed, t = {from_s} … {} s", from_s + window_s);
    let error_title = format!("{title}: error of the speed the law used");
    let mut charts = vec![chart(&zoom_title, "θ̇ (rad/s)", &speed)];
    if !error[0].points.is_empty() {
        charts.push(Chart { y_scale: Scale::Log10, ..chart(&error_title, "rad/s", &error) });
    }
    write_png(path, WIDTH, charts.len() as u32 * HEIGHT, &charts)
}

/// The applied u against time.
pub fn input(path: &Path, title: &str, rows: &[TraceRow]) -> Result<(), PlotError> {
    let u = points(rows, |r| r.u_v);
    let series = [Series { label: "u", points: &u, color: Color::Blue }];
    write_png(path, WIDTH, HEIGHT, &[chart(title, "u (V)", &series)])
}

/// Ĵ, B̂, d̂₊, d̂₋ against time, each beside its true value.
pub fn estimates(
    path: &Path,
    title: &str,
    rows: &[TraceRow],
    truth: Option<&Truth>,
) -> Result<(), PlotError> {
    let est = [
        points(rows, |r| r.j_hat),
        points(rows, |r| r.b_hat),
        points(rows, |r| r.d_plus_hat_v),
        points(rows, |r| r.d_minus_hat_v),
    ];
    let truths = truth.map(|t| [t.j, t.b, t.d_plus, t.d_minus]);
    let (t0, t1) = (rows.first().map_or(0.0, |r| r.t_s), rows.last().map_or(0.0, |r| r.t_s));
    let truth_lines: Vec<Vec<(f64, f64)>> =
        (0..4).map(|i| truths.map_or_else(Vec::new, |t| vec![(t0, t[i]), (t1, t[i])])).collect();
    let labels = [
        ("Ĵ", "J", "Ĵ (V·s²/rad)"),
        ("B̂", "B", "B̂ (V·s/rad)"),
        ("d̂₊", "d₊", "d̂₊ (V)"),
        ("d̂₋", "d₋", "d̂₋ (V)"),
    ];
    let series: Vec<[Series<'_>; 2]> = (0..4)
        .map(|i| {
            [
                Series { label: labels[i].0, points: &est[i], color: Color::Blue },
                Series { label: labels[i].1, points: &truth_lines[i], color: Color::Gray },
            ]
        })
        .collect();
    let titles: Vec<String> =
        (0..4).map(|i| format!("{title}: {} vs true {}", labels[i].0, labels[i].1)).collect();
    let charts: Vec<Chart<'_>> = (0..4)
        .map(|i| {
            let n = if truths.is_some() { 2 } else { 1 };
            chart(&titles[i], labels[i].2, &series[i][..n])
        })
        .collect();
    write_png(path, WIDTH, 300, &charts)
}

/// e against time, over the whole run and again from `zoom_from_s` on, where the converged
/// error is small enough to see.
pub fn error_with_zoom(
    path: &Path,
    title: &str,
    rows: &[TraceRow],
    zoom_from_s: f64,
) -> Result<(), PlotError> {
    let e = points(rows, |r| r.e_rad);
    let late: Vec<(f64, f64)> = e.iter().copied().filter(|&(t, _)| t >= zoom_from_s).collect();
    let full = [Series { label: "e", points: &e, color: Color::Blue }];
    let zoom = [Series { label: "e", points: &late, color: Color::Blue }];
    let zoom_title = format!("{title} (from t = {zoom_from_s} s)");
    write_png(
        path,
        WIDTH,
        HEIGHT,
        &[chart(title, "e = θd − θ (rad)", &full), chart(&zoom_title, "e = θd − θ (rad)", &zoom)],
    )
}

/// The colour of each latency metric, the same in every figure.
pub const fn metric_color(metric: Metric) -> Color {
    match metric {
        Metric::WakeLatency => Color::Blue,
        Metric::PeriodJitter => Color::Orange,
        Metric::CtrlLatency => Color::Green,
        Metric::Compute => Color::Purple,
        Metric::CmdLatency => Color::Teal,
        Metric::IoLatency => Color::Red,
    }
}

/// The percentile curve of `h` in µs against `percentile_x(p)` (HdrHistogram's plot), ending
/// at the max, placed at the last sample's rank.
fn percentile_curve(h: &Histogram<u64>) -> Vec<(f64, f64)> {
    let mut points: Vec<(f64, f64)> = h
        .iter_quantiles(5)
        .map(|v| (v.quantile_iterated_to(), h.highest_equivalent(v.value_iterated_to())))
        .filter(|&(q, _)| q < 1.0)
        .map(|(q, v)| (percentile_x(q), v as f64 * 1e-3))
        .collect();
    if !h.is_empty() {
        points.push((h.len().max(2) as f64, h.max() as f64 * 1e-3));
    }
    points
}

/// `latency.png`: the percentile curve of each recorded metric (x = percentile on HdrHistogram's
/// log scale, y = µs on a log scale), with the period as a reference line in `realtime`.
pub fn latency_percentiles(
    path: &Path,
    title: &str,
    set: &LatencySet,
    period_us: Option<f64>,
) -> Result<(), PlotError> {
    let recorded: Vec<Metric> = METRICS.iter().copied().filter(|&m| !set.histogram(m).is_empty()).collect();
    let curves: Vec<Vec<(f64, f64)>> = recorded.iter().map(|&m| percentile_curve(set.histogram(m))).collect();
    let x_max = curves.iter().flatten().map(|p| p.0).fold(10.0, f64::max);
    let period_line = period_us.map(|p| vec![(1.0, p), (x_max, p)]).unwrap_or_default();
    let period_label = period_us.map(|p| format!("period ({p} µs)")).unwrap_or_default();
    let mut series: Vec<Series<'_>> = recorded
        .iter()
        .zip(&curves)
        .map(|(&m, points)| Series { label: m.name(), points, color: metric_color(m) })
        .collect();
    if period_us.is_some() {
        series.push(Series { label: &period_label, points: &period_line, color: Color::Gray });
    }
    let chart = Chart {
        title,
        x_label: "percentile",
        y_label: "latency (µs)",
        series: &series,
        x_scale: Scale::Percentile,
        y_scale: Scale::Log10,
        y_range: None,
    };
    write_png(path, WIDTH, 560, &[chart])
}

/// `timeline.png`, two stacked charts over sim time: the worst sample of each metric per
/// timeline bin (µs, log scale; the period as a reference line in `realtime`), and the tracking
/// error, so a stall can be matched with what it did to tracking.
pub fn timeline(
    path: &Path,
    title: &str,
    set: &LatencySet,
    rows: &[TraceRow],
    period_us: Option<f64>,
) -> Result<(), PlotError> {
    let (bins, steps_per_bin) = set.timeline();
    let bin_s = steps_per_bin as f64 * set.dt_s();
    let recorded: Vec<Metric> = METRICS.iter().copied().filter(|&m| !set.histogram(m).is_empty()).collect();
    let worst: Vec<Vec<(f64, f64)>> = recorded
        .iter()
        .map(|&m| {
            bins.iter()
                .enumerate()
                .map(|(i, b)| {
                    let v = b[m.index()];
                    (i as f64 * bin_s, if v == 0 { f64::NAN } else { v as f64 * 1e-3 })
                })
                .collect()
        })
        .collect();
    let t_end = (bins.len() as f64 * bin_s).max(rows.last().map_or(0.0, |r| r.t_s));
    let period_line = period_us.map(|p| vec![(0.0, p), (t_end, p)]).unwrap_or_default();
    let period_label = period_us.map(|p| format!("period ({p} µs)")).unwrap_or_default();
    let mut series: Vec<Series<'_>> = recorded
        .iter()
        .zip(&worst)
        .map(|(&m, points)| Series { label: m.name(), points, color: metric_color(m) })
        .collect();
    if period_us.is_some() {
        series.push(Series { label: &period_label, points: &period_line, color: Color::Gray });
    }
    let latency_title = format!("{title}: worst latency per {} ms of sim time", bin_s * 1e3);
    let latency_chart = Chart {
        title: &latency_title,
        x_label: "t (s)",
        y_label: "latency (µs)",
        series: &series,
        x_scale: Scale::Linear,
        y_scale: Scale::Log10,
        y_range: None,
    };
    // |e| on a log scale: the start-up transient (radians) and the converged error (µrad) on
    // one chart, so what a stall does to a settled loop shows.
    let e = points(rows, |r| r.e_rad.abs());
    let e_series = [Series { label: "|e|", points: &e, color: Color::Black }];
    let error_title = format!("{title}: tracking error |e| (trace rows)");
    let mut charts = vec![latency_chart];
    if !rows.is_empty() {
        charts
            .push(Chart {
                y_scale: Scale::Log10, ..chart(&error_title, "|e| = |θd − θ| (rad)", &e_series)
            });
    }
    write_png(path, WIDTH, HEIGHT, &charts)
}

/// `latency-hist.png`, as OSADL plots a latency histogram: the number of periods (log axis)
/// against µs in 1 µs bins, the worst case in the title. Above, the driver's wake latency; below, the signed
/// period error (early left of 0, late right).
pub fn latency_histograms(
    path: &Path,
    title: &str,
    hists: &crate::jitterhist::JitterHists,
) -> Result<(), PlotError> {
    // One impulse per non-empty bin (gnuplot's `with impulses`): a line through sparse bins
    // would draw counts between them that are not there, and hide an isolated worst case.
    let line = |h: &crate::jitterhist::LinearHist| -> Vec<(f64, f64)> {
        h.nonzero()
            .flat_map(|(us, c)| {
                let x = us as f64 + 0.5;
                [(x, 0.5), (x, c as f64), (f64::NAN, f64::NAN)]
            })
            .collect()
    };
    let (wake, error) = (line(&hists.wake), line(&hists.period_error));
    let worst = hists.wake.signed_summary().max_us;
    let pe = hists.period_error.signed_summary();
    let wake_title = format!("{title}: wake latency, worst {worst:.0} µs");
    let error_title = format!("signed period error, {:.0} to {:+.0} µs", pe.min_us, pe.max_us);
    let wake_series =
        [Series { label: "wake latency", points: &wake, color: metric_color(Metric::WakeLatency) }];
    let error_series =
        [Series { label: "period error", points: &error, color: metric_color(Metric::PeriodJitter) }];
    let chart = |title, x_label, series| Chart {
        title,
        x_label,
        y_label: "periods",
        series,
        x_scale: Scale::Linear,
        y_scale: Scale::Log10,
        y_range: None,
    };
    write_png(
        path,
        WIDTH,
        760,
        &[
            chart(&wake_title, "wake-up − deadline (µs)", &wake_series),
            chart(&error_title, "state spacing − period (µs)", &error_series),
        ],
    )
}
