//! The study's files: `study.csv` (every figure of every run), `study.md` (what ran, a table a
//! person reads, the ablation side by side) and, through [`super::plots`], the plots.

use super::plots::{ablation_plot, grid_plot};
use super::{RunResult, Status, StudyOutcome, StudyWriteError, ABLATIONS, FIGURES};
use common::config::overrides::{label, number};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

/// `study.csv`: a header, then one row per run — the varied values, the status, the steps, every
/// figure of `FIGURES` (shortest exact form; empty for null) and the delay counters.
pub fn csv(outcome: &StudyOutcome) -> String {
    let plan = &outcome.plan;
    let mut out = String::from("run");
    for c in &plan.columns {
        out.push(',');
        out += &csv_cell(c);
    }
    out += ",status,reason,steps";
    for f in &FIGURES {
        out.push(',');
        out += f.name;
    }
    out += ",deadline_misses,watchdog_trips,superseded_commands\n";
    for r in &outcome.results {
        let _ = write!(out, "{}", r.job);
        for v in &plan.jobs[r.job].values {
            out.push(',');
            out += &csv_cell(&label(v));
        }
        let _ = write!(out, ",{},{},{}", r.status.word(), csv_cell(r.status.reason()), r.report.steps);
        for f in &FIGURES {
            out.push(',');
            if let Some(v) = (f.get)(r) {
                let _ = write!(out, "{v:?}");
            }
        }
        let d = &r.delay;
        let _ = writeln!(out, ",{},{},{}", d.deadline_misses, d.watchdog_trips, d.superseded);
    }
    out
}

fn sci(v: Option<f64>) -> String {
    match v {
        None => "—".into(),
        Some(x) if x.is_finite() => format!("{x:.3e}"),
        Some(x) => format!("{x}"),
    }
}

fn settle(v: Option<f64>) -> String {
    v.map_or_else(|| "never".into(), |t| if t.is_finite() { format!("{t:.4}") } else { format!("{t}") })
}

fn md_escape(s: &str) -> String {
    s.replace('|', "\\|")
}

/// `study.md`: what ran, then a table a person reads (and, for an ablation, the side-by-side
/// comparison first).
///
/// Long because it is the document: one block per section, in the order written.
pub fn markdown(outcome: &StudyOutcome) -> String {
    let plan = &outcome.plan;
    let n = outcome.results.len();
    let diverged = outcome.results.iter().filter(|r| !r.status.is_ok()).count();
    let mut md = format!("# servo-loop study: {}\n\n", plan.scenario);
    let _ = writeln!(
        md,
        "{n} offline runs ({diverged} diverged) on {} threads in {:.2} s wall. Every figure is over every \
         step of the run; \"late\" is its second half; settle time is the first time after which \
         |e| < the settle band holds to the end. `study.csv` holds every figure of every run.\n",
        outcome.threads, outcome.wall_s
    );
    if plan.ablation {
        ablation_table(&mut md, outcome);
    }
    let any_delay = outcome.results.iter().any(|r| r.delay.applied > 0);
    // A sensor model or an observer: the speed the law saw was not the plant's.
    let any_sensing =
        outcome.results.iter().any(|r| r.report.sensing.is_some_and(|s| s.max_abs_omega_hat_err_late > 0.0));
    let extra = 2 * usize::from(any_delay) + usize::from(any_sensing);
    md += "## All runs\n\n| run |";
    for c in &plan.columns {
        let _ = write!(md, " {} |", md_escape(c));
    }
    md += " status | max \\|e\\| (rad) | RMS e (rad) | late max \\|e\\| (rad) | late RMS e (rad) \
           | settle (s) | max \\|u\\| (V) | Ĵ | B̂ | d̂₊ (V) | d̂₋ (V) |";
    if any_delay {
        md += " mean delay (µs) | deadline misses |";
    }
    if any_sensing {
        md += " late RMS θ̇ error the law saw (rad/s) |";
    }
    md += "\n|---:|";
    md += &"---|".repeat(plan.columns.len());
    md += "---|";
    md += &"---:|".repeat(10 + extra);
    md += "\n";
    for r in &outcome.results {
        let t = &r.report.tracking;
        let _ = write!(md, "| {} |", r.job);
        for v in &plan.jobs[r.job].values {
            let _ = write!(md, " {} |", md_escape(&label(v)));
        }
        let status = match r.status {
            Status::Ok => "ok".to_owned(),
            Status::Diverged(why) => format!("**diverged**: {}", md_escape(why)),
        };
        if !r.status.is_ok() {
            // Past a blow-up the other figures mean nothing (a NaN drops out of a maximum).
            let _ = write!(md, " {status} | {} |{}", sci(t.max_abs_e), " — |".repeat(9));
            if any_delay {
                let _ = write!(md, " {:.1} | {} |", r.delay.mean_ns * 1e-3, r.delay.deadline_misses);
            }
            if any_sensing {
                md += " — |";
            }
            md += "\n";
            continue;
        }
        let e = |f: fn(&monitor::report::EstimatesReport) -> f64| sci(r.report.estimates.as_ref().map(f));
        let _ = write!(
            md,
            " {status} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            sci(t.max_abs_e),
            sci(t.rms_e),
            sci(t.max_abs_e_late),
            sci(t.rms_e_late),
            settle(t.settle_time_s),
            sci(r.report.input.max_abs_u),
            e(|e| e.j_hat),
            e(|e| e.b_hat),
            e(|e| e.d_plus_hat),
            e(|e| e.d_minus_hat),
        );
        if any_delay {
            let _ = write!(md, " {:.1} | {} |", r.delay.mean_ns * 1e-3, r.delay.deadline_misses);
        }
        if any_sensing {
            let _ = write!(md, " {} |", sci(r.report.sensing.map(|s| s.rms_omega_hat_err_late)));
        }
        md += "\n";
    }
    md
}

fn ablation_table(md: &mut String, outcome: &StudyOutcome) {
    let plan = &outcome.plan;
    let extra = plan.columns.len() > 2;
    let disturbance = plan.jobs.get(1).and_then(|j| number(&j.values[1])).unwrap_or(0.0);
    let _ = writeln!(
        md,
        "## Ablation: which term carries the result\n\nEach variant of the paper's controller without \
         and with the disturbance (T_d = {disturbance:+} V in eq. 8 from t = {} s), side by side. \
         \"× full\" is the late max |e| over the full controller's in the same column.{}\n",
        plan.jobs.first().map_or(2.0, |j| j.scenario.disturbance().step_at_s),
        if extra { " This table shows the first point of the --vary grid; all runs are below." } else { "" },
    );
    md.push_str(
        "| variant | what it changes | late max \\|e\\| (rad), T_d = 0 | × full | settle (s), T_d = 0 \
         | late max \\|e\\| (rad), with T_d | × full | settle (s), with T_d |\n\
         |---|---|---:|---:|---:|---:|---:|---:|\n",
    );
    // The first grid point of each (variant, disturbance) pair.
    let per = plan.jobs.len() / (2 * ABLATIONS.len()).max(1);
    let at = |variant: usize, with: usize| outcome.results.get((variant * 2 + with) * per);
    let late = |r: Option<&RunResult>| r.and_then(|r| r.report.tracking.max_abs_e_late);
    for (i, (name, what)) in ABLATIONS.iter().enumerate() {
        let _ = write!(md, "| {name} | {} |", md_escape(what));
        for with in 0..2 {
            let r = at(i, with);
            let cell = match r {
                Some(r) if !r.status.is_ok() => "**diverged**".to_owned(),
                _ => sci(late(r)),
            };
            let ratio = match (late(r), late(at(0, with))) {
                (Some(a), Some(b)) if b > 0.0 && a.is_finite() && a / b < 10.0 => format!("{:.2}", a / b),
                (Some(a), Some(b)) if b > 0.0 && a.is_finite() => format!("{:.0}", a / b),
                _ => "—".into(),
            };
            let _ = write!(
                md,
                " {cell} | {ratio} | {} |",
                settle(r.and_then(|r| r.report.tracking.settle_time_s))
            );
        }
        md.push('\n');
    }
    md.push('\n');
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> StudyWriteError + '_ {
    move |source| StudyWriteError::Io { path: path.to_owned(), source }
}

/// Writes `study.csv`, `study.md` and the plots into `dir` (created if needed); returns the
/// paths written.
pub fn write(dir: &Path, outcome: &StudyOutcome) -> Result<Vec<PathBuf>, StudyWriteError> {
    std::fs::create_dir_all(dir).map_err(io_error(dir))?;
    let mut files = Vec::new();
    let csv_path = dir.join("study.csv");
    std::fs::write(&csv_path, csv(outcome)).map_err(io_error(&csv_path))?;
    files.push(csv_path);
    let md_path = dir.join("study.md");
    std::fs::write(&md_path, markdown(outcome)).map_err(io_error(&md_path))?;
    files.push(md_path);
    if let Some(p) = outcome.plan.plot {
        files.extend(grid_plot(dir, outcome, p)?);
    }
    if outcome.plan.ablation && outcome.plan.trace_every != u64::MAX {
        files.extend(ablation_plot(dir, outcome)?);
    }
    Ok(files)
}
