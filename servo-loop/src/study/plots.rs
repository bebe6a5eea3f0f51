//! The study's plots: a figure against one `--vary` axis (one line per combination of the
//! others), and |e| against time for each ablation.

use super::{PlotPlan, StudyOutcome, StudyWriteError, FIGURES};
use common::config::overrides::{label, number};
use monitor::plot::{write_png, Chart, Color, Scale, Series};
use std::path::{Path, PathBuf};

const PALETTE: [Color; 7] =
    [Color::Blue, Color::Red, Color::Green, Color::Orange, Color::Purple, Color::Black, Color::Gray];

/// The grid plot: the chosen figure against the chosen axis, one line per combination of the
/// other axes; diverged runs are left out. `None` when nothing is drawable.
pub(super) fn grid_plot(
    dir: &Path,
    outcome: &StudyOutcome,
    p: PlotPlan,
) -> Result<Option<PathBuf>, StudyWriteError> {
    let plan = &outcome.plan;
    let figure = &FIGURES[p.figure];
    let x_name = &plan.columns[p.x];
    let mut groups: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    let mut left_out = 0usize;
    for r in &outcome.results {
        let values = &plan.jobs[r.job].values;
        let (Some(x), Some(y)) = (number(&values[p.x]), (figure.get)(r)) else { continue };
        if !r.status.is_ok() || !y.is_finite() {
            left_out += 1;
            continue;
        }
        let key: Vec<String> = plan
            .columns
            .iter()
            .zip(values)
            .enumerate()
            .filter(|&(i, _)| i != p.x)
            .map(|(_, (c, v))| format!("{c}={}", label(v)))
            .collect();
        let key = if key.is_empty() { figure.name.to_owned() } else { key.join(", ") };
        match groups.iter_mut().find(|(k, _)| *k == key) {
            Some((_, pts)) => pts.push((x, y)),
            None => groups.push((key, vec![(x, y)])),
        }
    }
    if groups.is_empty() {
        return Ok(None);
    }
    for (_, pts) in &mut groups {
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    let all = || groups.iter().flat_map(|(_, pts)| pts.iter());
    let positive_y = all().all(|&(_, y)| y > 0.0);
    let (x_lo, x_hi) =
        all().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(x, _)| (lo.min(x), hi.max(x)));
    let y_scale = if positive_y { Scale::Log10 } else { Scale::Linear };
    let x_scale = if x_lo > 0.0 && x_hi / x_lo >= 100.0 { Scale::Log10 } else { Scale::Linear };
    let series: Vec<Series<'_>> = groups
        .iter()
        .enumerate()
        .map(|(i, (label, pts))| Series { label, points: pts, color: PALETTE[i % PALETTE.len()] })
        .collect();
    let title = format!(
        "{}: {} against {x_name}{}",
        plan.scenario,
        figure.caption,
        if left_out > 0 { format!(" ({left_out} diverged runs left out)") } else { String::new() }
    );
    let chart = Chart {
        title: &title,
        x_label: x_name,
        y_label: figure.caption,
        series: &series,
        x_scale,
        y_scale,
        y_range: None,
    };
    let file: String = format!("{}_vs_{x_name}.png", figure.name)
        .chars()
        .map(|c| if c.is_alphanumeric() || "_-.".contains(c) { c } else { '_' })
        .collect();
    let path = dir.join(file);
    write_png(&path, 1000, 560, &[chart])?;
    Ok(Some(path))
}

/// A labelled line of points.
type Line = (String, Vec<(f64, f64)>);

/// `ablation.png`: |e| against time for every variant, without and with the disturbance.
pub(super) fn ablation_plot(dir: &Path, outcome: &StudyOutcome) -> Result<Option<PathBuf>, StudyWriteError> {
    let plan = &outcome.plan;
    let mut lines: [Vec<Line>; 2] = [Vec::new(), Vec::new()];
    for r in &outcome.results {
        let with = usize::from(number(&plan.jobs[r.job].values[1]).is_some_and(|d| d != 0.0));
        let pts: Vec<(f64, f64)> = r.rows.iter().map(|row| (row.t_s, row.e_rad.abs())).collect();
        lines[with].push((label(&plan.jobs[r.job].values[0]), pts));
    }
    let drawable = |ls: &[Line]| ls.iter().any(|(_, pts)| pts.iter().any(|&(_, y)| y.is_finite() && y > 0.0));
    if !drawable(&lines[0]) || !drawable(&lines[1]) {
        return Ok(None);
    }
    let series: Vec<Vec<Series<'_>>> = lines
        .iter()
        .map(|ls| {
            ls.iter()
                .enumerate()
                .map(|(i, (label, pts))| Series { label, points: pts, color: PALETTE[i % PALETTE.len()] })
                .collect()
        })
        .collect();
    let d = plan.jobs.get(1).and_then(|j| number(&j.values[1])).unwrap_or(0.0);
    let titles = [
        format!("{}: |e| of each ablation, no disturbance", plan.scenario),
        format!("{}: |e| of each ablation, T_d = {d:+} V", plan.scenario),
    ];
    let charts: Vec<Chart<'_>> = (0..2)
        .map(|i| Chart {
            title: &titles[i],
            x_label: "t (s)",
            y_label: "|e| (rad)",
            series: &series[i],
            x_scale: Scale::Linear,
            y_scale: Scale::Log10,
            y_range: None,
        })
        .collect();
    let path = dir.join("ablation.png");
    write_png(&path, 1200, 480, &charts)?;
    Ok(Some(path))
}
