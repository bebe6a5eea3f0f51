//! The output folder of one run (**contract**, docs/design.md "Output folder"): `trace.csv`,
//! `report.json`, the PNG plots, and for `lockstep` and `realtime` runs the latency files
//! (`latency.hlog`, `latency.txt`, `latency.png`, `timeline.png`). Files servo-loop did not write
//! are never touched.

use crate::figures;
use crate::hlog::HlogWriteError;
use crate::plot::PlotError;
use crate::trace::TraceWriter;
use crate::{Recorder, Report};
use std::path::{Path, PathBuf};

/// Why the output folder could not be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputWriteError {
    /// A file or the folder could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// The interval log could not be written.
    #[error(transparent)]
    Hlog(#[from] HlogWriteError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OutputWriteError + '_ {
    move |source| OutputWriteError::Io { path: path.to_owned(), source }
}

/// Creates `dir` if needed and writes `trace.csv` and `report.json`.
pub fn write_data(dir: &Path, recorder: &Recorder, report: &Report) -> Result<(), OutputWriteError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let trace = dir.join("trace.csv");
    let mut w = TraceWriter::create(&trace).map_err(io(&trace))?;
    w.write_rows(recorder.rows()).map_err(io(&trace))?;
    w.flush().map_err(io(&trace))?;
    let json = dir.join("report.json");
    report.write_json(&json).map_err(io(&json))?;
    Ok(())
}

/// Writes the run's plots: `tracking.png`, `error.png`, `input.png`, `estimates.png`, and
/// `sensing.png` when the law did not see the plant's exact speed (a sensor model or a driver
/// whose truth is known).
pub fn write_plots(dir: &Path, recorder: &Recorder, report: &Report) -> Result<(), OutputWriteError> {
    let rows = recorder.rows();
    let name = &report.scenario;
    figures::tracking(&dir.join("tracking.png"), &format!("{name}: output θ and desired θd"), rows)?;
    figures::error(&dir.join("error.png"), &format!("{name}: tracking error"), rows)?;
    figures::input(&dir.join("input.png"), &format!("{name}: applied input u"), rows)?;
    let truth = report.estimates.as_ref().and_then(|e| e.truth.as_ref());
    figures::estimates(&dir.join("estimates.png"), name, rows, truth)?;
    if report.sensing.is_some_and(|s| s.max_abs_omega_hat_err_late > 0.0) {
        let from_s = report.tracking.late_from_s;
        figures::sensing(&dir.join("sensing.png"), name, rows, from_s, 0.2)?;
    }
    Ok(())
}

/// The latency files of a `lockstep` or `realtime` run: `latency.hlog` (HdrHistogram interval
/// log, one tag per metric), `latency.txt` (the percentile table), and when anything was
/// recorded `latency.png` (percentile curves) and `timeline.png` (worst latency per 10 ms of sim
/// time above the tracking error).
pub fn write_latency_files(dir: &Path, recorder: &Recorder, report: &Report) -> Result<(), OutputWriteError> {
    let set = recorder.latency();
    set.write_hlog(&dir.join("latency.hlog"), &report.scenario, &report.mode)?;
    let txt = dir.join("latency.txt");
    std::fs::write(&txt, crate::table::latency_text(set, report)).map_err(io(&txt))?;
    if let Some(j) = recorder.jitter() {
        // The layouts cyclictest's and jitterdebugger's users read (docs/jitter.md).
        let files = [
            ("wake_latency.hist", j.wake.cyclictest_text()),
            ("period_error.hist", j.period_error.cyclictest_text()),
            ("jitterdebugger.json", format!("{:#}\n", j.wake.jitterdebugger_json())),
        ];
        for (name, text) in files {
            let path = dir.join(name);
            std::fs::write(&path, text).map_err(io(&path))?;
        }
        if j.wake.count() > 0 {
            let title = format!("{} ({})", report.scenario, report.mode);
            figures::latency_histograms(&dir.join("latency-hist.png"), &title, j)?;
        }
    }
    if set.is_empty() {
        return Ok(());
    }
    // Only a free-running loop has a period to hold; lockstep's latencies have none.
    let period_us = (report.mode == "realtime").then_some(report.dt_s * 1e6);
    let name = &report.scenario;
    let title = format!("{name} ({}): latency by percentile", report.mode);
    figures::latency_percentiles(&dir.join("latency.png"), &title, set, period_us)?;
    let title = format!("{name} ({})", report.mode);
    figures::timeline(&dir.join("timeline.png"), &title, set, recorder.rows(), period_us)?;
    Ok(())
}

/// Everything but the trace (which a monitor writes as it goes): `report.json`, the latency
/// files (not for `sim`: an offline run has no latency) and the plots.
pub fn write_report_files(dir: &Path, recorder: &Recorder, report: &Report) -> Result<(), OutputWriteError> {
    let json = dir.join("report.json");
    report.write_json(&json).map_err(io(&json))?;
    if report.mode != "sim" {
        write_latency_files(dir, recorder, report)?;
    }
    if recorder.rows().is_empty() {
        return Ok(());
    }
    write_plots(dir, recorder, report)
}

/// The whole folder of an offline run: [`write_data`] then [`write_plots`].
pub fn write_run(dir: &Path, recorder: &Recorder, report: &Report) -> Result<(), OutputWriteError> {
    write_data(dir, recorder, report)?;
    write_plots(dir, recorder, report)
}
