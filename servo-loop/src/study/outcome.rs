//! What a study's runs gave: each run's status and report, the whole outcome, and the figures
//! read from a run (the columns of `study.csv`, the y of the grid plot).

use super::Plan;
use crate::sim::DelayStats;
use monitor::trace::TraceRow;
use monitor::Report;
use std::fmt::Write as _;
use std::path::PathBuf;

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// Every figure is finite and the error stayed within `limits.theta_max_rad`.
    Ok,
    /// It blew up; the reason says how.
    Diverged(&'static str),
}

impl Status {
    /// Whether the run stayed bounded.
    pub fn is_ok(&self) -> bool {
        matches!(self, Self::Ok)
    }

    /// `ok` or `diverged`.
    pub fn word(&self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Diverged(_) => "diverged",
        }
    }

    /// Why it diverged (empty when ok).
    pub fn reason(&self) -> &'static str {
        match self {
            Self::Ok => "",
            Self::Diverged(r) => r,
        }
    }
}

/// One run's outcome.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Index into [`Plan::jobs`].
    pub job: usize,
    /// ok or diverged.
    pub status: Status,
    /// The run's `report.json`.
    pub report: Report,
    /// What the delay did (zeros without one).
    pub delay: DelayStats,
    /// The trace rows kept ([`Plan::trace_every`]).
    pub rows: Vec<TraceRow>,
}

/// What a whole study did.
#[derive(Debug)]
pub struct StudyOutcome {
    /// The plan.
    pub plan: Plan,
    /// One result per job, in job order.
    pub results: Vec<RunResult>,
    /// Worker threads used.
    pub threads: usize,
    /// Wall time of all the runs (s).
    pub wall_s: f64,
    /// The files written.
    pub files: Vec<PathBuf>,
}

impl StudyOutcome {
    /// A few lines for a person.
    pub fn summary(&self) -> String {
        let n = self.results.len();
        let diverged = self.results.iter().filter(|r| !r.status.is_ok()).count();
        let loops: f64 = self.results.iter().map(|r| r.report.wall.loop_s).sum();
        let mut out = format!(
            "study of {}: {n} runs ({diverged} diverged) on {} threads in {:.2} s wall \
             ({:.1} runs/s; loops {:.2} s CPU, {:.2}x parallel)\n",
            self.plan.scenario,
            self.threads,
            self.wall_s,
            n as f64 / self.wall_s.max(1e-9),
            loops,
            loops / self.wall_s.max(1e-9),
        );
        for f in &self.files {
            let _ = writeln!(out, "  wrote {}", f.display());
        }
        out
    }
}

/// A number of a run, as a `study.csv` column.
#[derive(Debug, Clone, Copy)]
pub struct Figure {
    /// The column name (report.json's key).
    pub name: &'static str,
    /// How a person reads it, with its unit.
    pub caption: &'static str,
    /// The value (`None`: report.json's null).
    pub get: fn(&RunResult) -> Option<f64>,
}

fn est(r: &RunResult, f: fn(&monitor::report::EstimatesReport) -> Option<f64>) -> Option<f64> {
    r.report.estimates.as_ref().and_then(f)
}

/// Every figure of `report.json`'s tracking and estimates sections, the applied input, and what
/// the delay did, in `study.csv` order.
pub const FIGURES: [Figure; 21] = [
    Figure { name: "max_abs_e", caption: "max |e| (rad)", get: |r| r.report.tracking.max_abs_e },
    Figure { name: "rms_e", caption: "RMS e (rad)", get: |r| r.report.tracking.rms_e },
    Figure {
        name: "max_abs_e_late",
        caption: "max |e|, late half (rad)",
        get: |r| r.report.tracking.max_abs_e_late,
    },
    Figure { name: "rms_e_late", caption: "RMS e, late half (rad)", get: |r| r.report.tracking.rms_e_late },
    Figure {
        name: "late_from_s",
        caption: "late half from (s)",
        get: |r| Some(r.report.tracking.late_from_s),
    },
    Figure {
        name: "settle_band",
        caption: "settle band (rad)",
        get: |r| Some(r.report.tracking.settle_band),
    },
    Figure { name: "settle_time_s", caption: "settle time (s)", get: |r| r.report.tracking.settle_time_s },
    Figure { name: "j_hat", caption: "Ĵ final", get: |r| est(r, |e| Some(e.j_hat)) },
    Figure { name: "b_hat", caption: "B̂ final", get: |r| est(r, |e| Some(e.b_hat)) },
    Figure { name: "d_plus_hat", caption: "d̂₊ final (V)", get: |r| est(r, |e| Some(e.d_plus_hat)) },
    Figure { name: "d_minus_hat", caption: "d̂₋ final (V)", get: |r| est(r, |e| Some(e.d_minus_hat)) },
    Figure { name: "truth_j", caption: "true J", get: |r| est(r, |e| e.truth.map(|t| t.j)) },
    Figure { name: "truth_b", caption: "true B", get: |r| est(r, |e| e.truth.map(|t| t.b)) },
    Figure { name: "truth_d_plus", caption: "true d₊ (V)", get: |r| est(r, |e| e.truth.map(|t| t.d_plus)) },
    Figure {
        name: "truth_d_minus", caption: "true d₋ (V)", get: |r| est(r, |e| e.truth.map(|t| t.d_minus))
    },
    Figure { name: "max_abs_u", caption: "max |u| (V)", get: |r| r.report.input.max_abs_u },
    Figure { name: "rms_u", caption: "RMS u (V)", get: |r| r.report.input.rms_u },
    Figure { name: "delay_mean_us", caption: "mean delay (µs)", get: |r| Some(r.delay.mean_ns * 1e-3) },
    Figure { name: "delay_max_us", caption: "max delay (µs)", get: |r| Some(r.delay.max_ns as f64 * 1e-3) },
    Figure {
        name: "max_abs_theta_meas_err_late",
        caption: "late max |θ measured − θ| (rad)",
        get: |r| r.report.sensing.map(|s| s.max_abs_theta_meas_err_late),
    },
    Figure {
        name: "rms_omega_hat_err_late",
        caption: "late RMS θ̇ error the law saw (rad/s)",
        get: |r| r.report.sensing.map(|s| s.rms_omega_hat_err_late),
    },
];
