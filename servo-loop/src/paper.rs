//! `servo-loop paper`: every built-in paper scenario offline, the paper's Figs. 3–7 and a
//! side-by-side summary; and what they become through a real drive's encoder (`encoder.png`,
//! the summary's last section).

use crate::sim::simulate;
use common::config::{Scenario, BUILTIN_NAMES};
use monitor::figures;
use monitor::output::{write_run, OutputWriteError};
use monitor::{Recorder, Report};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One scenario's result.
#[derive(Debug)]
pub(crate) struct PaperRun {
    /// The recorder after the run.
    pub(crate) recorder: Recorder,
    /// Its report.
    pub(crate) report: Report,
}

/// Runs every built-in scenario (in parallel, one thread each), writes `DIR/NAME/` for each,
/// `fig3.png` … `fig7.png`, `encoder.png` and `summary.md`. Returns the runs in [`BUILTIN_NAMES`] order.
#[allow(
    clippy::expect_used,
    reason = "the built-ins are valid (unit-tested); a simulation thread that panicked is a bug, passed on"
)]
pub(crate) fn reproduce(out: &Path, trace_every: u64) -> Result<Vec<PaperRun>, OutputWriteError> {
    let scenarios: Vec<Scenario> = BUILTIN_NAMES
        .iter()
        .map(|n| Scenario::builtin(n).expect("built-in scenarios are valid (unit-tested)"))
        .collect();
    let results: Vec<Result<PaperRun, OutputWriteError>> = std::thread::scope(|scope| {
        let handles: Vec<_> = scenarios
            .iter()
            .map(|s| {
                scope.spawn(move || {
                    let (recorder, report) = simulate(s, trace_every);
                    write_run(&out.join(s.name()), &recorder, &report)?;
                    Ok(PaperRun { recorder, report })
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("a simulation thread panicked")).collect()
    });
    let runs = results.into_iter().collect::<Result<Vec<_>, _>>()?;
    let by_name = |name: &str| &runs[BUILTIN_NAMES.iter().position(|n| *n == name).unwrap_or(0)];
    let (pd, ad, dist) = (by_name("paper-pd"), by_name("paper-adaptive"), by_name("paper-disturbance"));
    figures::error(&out.join("fig3.png"), "Fig. 3: tracking error with PD controller", pd.recorder.rows())?;
    figures::tracking(
        &out.join("fig4.png"),
        "Fig. 4: output θ and desired θd (robust adaptive)",
        ad.recorder.rows(),
    )?;
    figures::error_with_zoom(
        &out.join("fig5.png"),
        "Fig. 5: tracking error with robust adaptive deadzone compensation",
        ad.recorder.rows(),
        1.0,
    )?;
    figures::input(
        &out.join("fig6.png"),
        "Fig. 6: input u with robust adaptive compensation",
        ad.recorder.rows(),
    )?;
    figures::error_with_zoom(
        &out.join("fig7.png"),
        "Fig. 7: tracking error, T_d = +0.4 V (−0.4 V at the input) from t = 2 s",
        dist.recorder.rows(),
        1.0,
    )?;
    let (enc, obs) = (by_name("encoder-16k"), by_name("encoder-16k-observer"));
    figures::error_compare(
        &out.join("encoder.png"),
        "Figs. 4-6 through a 16384-count encoder: |e| of the true θ",
        &[
            ("exact θ, θ̇ (the paper)", ad.recorder.rows()),
            ("encoder, differenced θ̇, no observer", enc.recorder.rows()),
            ("encoder, Kalman observer", obs.recorder.rows()),
            ("PD, exact θ, θ̇ (Fig. 3)", pd.recorder.rows()),
        ],
    )?;
    let summary = out.join("summary.md");
    std::fs::write(&summary, summary_markdown(&runs))
        .map_err(|source| OutputWriteError::Io { path: summary.clone(), source })?;
    Ok(runs)
}

/// The side-by-side table of `summary.md`.
pub(crate) fn summary_markdown(runs: &[PaperRun]) -> String {
    let mut md = String::from("# servo-loop: the seed paper's Section 4, reproduced offline\n\n");
    md += "Every figure is computed over every step (dt = 1e-4 s, 10 s), not the decimated trace. ";
    md += "\"late\" is the second half of the run (t ≥ 5 s); settle time is the first time after which ";
    md += "|e| < 0.01 rad holds to the end. Estimates are those used at the last step.\n\n";
    md += "| figure |";
    for r in runs {
        let _ = write!(md, " {} |", r.report.scenario);
    }
    md += "\n|---|";
    md += &"---:|".repeat(runs.len());
    md += "\n";
    let sci = |v: Option<f64>| v.map_or_else(|| "—".to_owned(), |x| format!("{x:.3e}"));
    let mut row = |name: &str, f: &dyn Fn(&Report) -> String| {
        let _ = write!(md, "| {name} |");
        for r in runs {
            let _ = write!(md, " {} |", f(&r.report));
        }
        md += "\n";
    };
    row("max \\|e\\| (rad)", &|r| sci(r.tracking.max_abs_e));
    row("RMS e (rad)", &|r| sci(r.tracking.rms_e));
    row("max \\|e\\|, t ≥ 5 s (rad)", &|r| sci(r.tracking.max_abs_e_late));
    row("RMS e, t ≥ 5 s (rad)", &|r| sci(r.tracking.rms_e_late));
    row("settle time (s)", &|r| {
        r.tracking.settle_time_s.map_or_else(|| "never".into(), |t| format!("{t:.4}"))
    });
    row("max \\|u\\| (V)", &|r| r.input.max_abs_u.map_or_else(|| "—".into(), |u| format!("{u:.3}")));
    let est = |f: fn(&monitor::report::EstimatesReport) -> (f64, f64)| {
        move |r: &Report| {
            r.estimates.as_ref().map_or_else(
                || "—".into(),
                |e| {
                    let (v, t) = f(e);
                    format!("{v:.4e} ({t:.4e})")
                },
            )
        }
    };
    row("Ĵ final (true J)", &est(|e| (e.j_hat, e.truth.map_or(f64::NAN, |t| t.j))));
    row("B̂ final (true B)", &est(|e| (e.b_hat, e.truth.map_or(f64::NAN, |t| t.b))));
    row("d̂₊ final (true d₊) (V)", &est(|e| (e.d_plus_hat, e.truth.map_or(f64::NAN, |t| t.d_plus))));
    row("d̂₋ final (true d₋) (V)", &est(|e| (e.d_minus_hat, e.truth.map_or(f64::NAN, |t| t.d_minus))));
    row("loop wall time (ms)", &|r| format!("{:.1}", r.wall.loop_s * 1e3));
    md += "\nPD keeps its estimates at zero (it has none). The adaptive estimates are not expected to reach ";
    md += "the truth: the σ-modification caps d̂ near ±1/k and Ĵ, B̂ freeze once s stays inside the ";
    md += "boundary layer (see docs/paper-notes.md in the repository).\n";
    md += &encoder_markdown(runs);
    md
}

/// The summary's last section: the paper's figures through a real drive's encoder.
fn encoder_markdown(runs: &[PaperRun]) -> String {
    let find = |name: &str| runs.iter().find(|r| r.report.scenario == name).map(|r| &r.report);
    let (Some(exact), Some(pd)) = (find("paper-adaptive"), find("paper-pd")) else {
        return String::new();
    };
    let mut md = String::from("\n## What the paper's figures become with a real encoder\n\n");
    md += "The same law and gains, the plant's θ seen through a 16384-count encoder (θ in whole counts, ";
    md += "2π/16384 rad each) and the drive's θ̇ differenced from it (`encoder-16k`), then with the ";
    md += "controller's Kalman observer (`encoder-16k-observer`). |e| is of the plant's true θ. ";
    md += "`encoder.png` shows |e| against time.\n\n";
    md += "| run | max \\|e\\|, t ≥ 5 s (rad) | × the paper's | RMS e, t ≥ 5 s (rad) | RMS θ̇ error the law saw, t ≥ 5 s (rad/s) |\n";
    md += "|---|---:|---:|---:|---:|\n";
    let late = |r: &Report| r.tracking.max_abs_e_late.unwrap_or(f64::NAN);
    let speed = |r: &Report| {
        r.sensing.map_or_else(|| "—".to_owned(), |s| format!("{:.3e}", s.rms_omega_hat_err_late))
    };
    let rows = [
        ("paper-adaptive: exact θ, θ̇", Some(exact)),
        ("encoder-16k: no observer", find("encoder-16k")),
        ("encoder-16k-observer: Kalman", find("encoder-16k-observer")),
        ("paper-pd: PD, exact θ, θ̇", Some(pd)),
    ];
    for (label, report) in rows {
        let Some(r) = report else { continue };
        let _ = writeln!(
            md,
            "| {label} | {:.3e} | {:.0} | {:.3e} | {} |",
            late(r),
            late(r) / late(exact),
            r.tracking.rms_e_late.unwrap_or(f64::NAN),
            speed(r)
        );
    }
    md
}

/// `servo-loop paper`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct PaperArgs {
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Keep every N-th step in trace.csv.
    #[arg(long, default_value_t = 10)]
    pub trace_every: u64,
}

/// Why `servo-loop paper` failed: a file could not be written (exit 1).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct PaperError(#[from] OutputWriteError);

impl common::exit::Fault for PaperError {
    fn is_input(&self) -> bool {
        false
    }
}

/// `servo-loop paper`: `reproduce`, then each scenario's summary and what was written.
pub fn main(args: &PaperArgs) -> Result<(), PaperError> {
    let runs = reproduce(&args.out, args.trace_every)?;
    for r in &runs {
        print!("{}", r.report.summary());
    }
    println!(
        "wrote {0}/fig3.png … fig7.png, {0}/encoder.png, {0}/summary.md and one folder per scenario",
        args.out.display()
    );
    Ok(())
}
