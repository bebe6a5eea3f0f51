//! The output folder of one run (**contract**, DESIGN.md "Output folder"): `trace.csv`,
//! `report.json` and the PNG plots. Files servo-loop did not write are never touched.

use crate::figures;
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

/// Writes the run's plots: `tracking.png`, `error.png`, `input.png`, `estimates.png`.
pub fn write_plots(dir: &Path, recorder: &Recorder, report: &Report) -> Result<(), OutputWriteError> {
    let rows = recorder.rows();
    let name = &report.scenario;
    figures::tracking(&dir.join("tracking.png"), &format!("{name}: output θ and desired θd"), rows)?;
    figures::error(&dir.join("error.png"), &format!("{name}: tracking error"), rows)?;
    figures::input(&dir.join("input.png"), &format!("{name}: applied input u"), rows)?;
    let truth = report.estimates.as_ref().and_then(|e| e.truth.as_ref());
    figures::estimates(&dir.join("estimates.png"), name, rows, truth)?;
    Ok(())
}

/// Everything but the trace (which a monitor writes as it goes): `report.json` and the plots.
pub fn write_report_files(dir: &Path, recorder: &Recorder, report: &Report) -> Result<(), OutputWriteError> {
    let json = dir.join("report.json");
    report.write_json(&json).map_err(io(&json))?;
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
