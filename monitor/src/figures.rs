//! The PNG figures of a run folder and of the paper reproduction, drawn from trace rows.

use crate::plot::{write_png, Chart, Color, PlotError, Scale, Series};
use crate::report::Truth;
use crate::trace::TraceRow;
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
