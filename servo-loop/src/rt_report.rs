//! What the real-time settings did in each loop process, into the run's `report.json`.
//!
//! `servo-loop run` starts `plant-sim` and `controller` with `--rt-report FILE` (a hidden file in
//! the output folder, [`path`]; a `--driver` command gets the file's name in the environment); each writes its `common::rt::RtReport` there as JSON lines
//! (`common::rt_report`). After the run, [`merge_into_report`] puts them into `report.json`'s
//! `rt` array (plant first) and removes the files. The monitor asks the OS for nothing.

use monitor::report::{Report, RtItem};
use std::path::{Path, PathBuf};

/// The processes that write a real-time report, in report order: the driver slot (plant-sim,
/// or a `run --driver` command that writes the file named by `launch::RT_REPORT_ENV`), then the
/// controller.
pub const PROCESSES: [&str; 3] = ["plant-sim", crate::launch::DRIVER, "controller"];

/// Where `process` writes its real-time report for a run into `out`.
pub fn path(out: &Path, process: &str) -> PathBuf {
    out.join(format!(".rt-{process}.jsonl"))
}

/// Why the real-time reports could not be merged.
#[derive(Debug, thiserror::Error)]
pub enum RtMergeError {
    /// A file could not be read or written.
    #[error("cannot merge the real-time reports into {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A line of a real-time report is not a setting.
    #[error("{path} line {line}: not a real-time setting: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The line number, from 1.
        line: usize,
        /// The JSON error.
        source: serde_json::Error,
    },
}

/// Reads the settings of one process's report (none if it wrote no file: it failed early or
/// was started by hand).
pub fn read(file: &Path) -> Result<Vec<RtItem>, RtMergeError> {
    let text = match std::fs::read_to_string(file) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(RtMergeError::Io { path: file.to_owned(), source }),
    };
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|source| RtMergeError::Parse {
                path: file.to_owned(),
                line: i + 1,
                source,
            })
        })
        .collect()
}

/// Puts the real-time reports of [`PROCESSES`] into `out/report.json`'s `rt` array and removes
/// their files; returns the settings merged. Nothing to merge leaves `report.json` as it is.
pub fn merge_into_report(out: &Path) -> Result<Vec<RtItem>, RtMergeError> {
    let mut items = Vec::new();
    for process in PROCESSES {
        items.extend(read(&path(out, process))?);
    }
    if !items.is_empty() {
        let json = out.join("report.json");
        let io = |source| RtMergeError::Io { path: json.clone(), source };
        let mut report = Report::read_json(&json).map_err(io)?;
        report.rt = items.clone();
        report.write_json(&json).map_err(io)?;
    }
    for process in PROCESSES {
        let file = path(out, process);
        if let Err(source) = std::fs::remove_file(&file) {
            if source.kind() != std::io::ErrorKind::NotFound {
                return Err(RtMergeError::Io { path: file, source });
            }
        }
    }
    Ok(items)
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::rt::{RtItem as Applied, RtReport};

    #[test]
    fn the_reports_of_both_processes_land_in_report_json_in_order() {
        let dir = std::env::temp_dir().join(format!("servo-rt-merge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let scenario = common::config::Scenario::builtin("paper-pd").unwrap();
        let report = monitor::Recorder::new(&scenario, 10).report("realtime", 1.0);
        report.write_json(&dir.join("report.json")).unwrap();
        let refused = RtReport {
            items: vec![Applied {
                name: "core",
                requested: "core 10000".into(),
                applied: false,
                reason: "not available: 2 cores".into(),
            }],
        };
        let applied = RtReport {
            items: vec![Applied {
                name: "mlockall",
                requested: "mlockall".into(),
                applied: true,
                reason: String::new(),
            }],
        };
        common::rt_report::write_json_lines(&path(&dir, "controller"), "controller", &applied).unwrap();
        common::rt_report::write_json_lines(&path(&dir, "plant-sim"), "plant-sim", &refused).unwrap();
        let merged = merge_into_report(&dir).unwrap();
        assert_eq!(merged.len(), 2);
        let back = Report::read_json(&dir.join("report.json")).unwrap();
        assert_eq!(back.rt, merged);
        assert_eq!(back.rt[0].process, "plant-sim");
        assert_eq!(back.rt[0].detail, "core 10000 (refused: not available: 2 cores)");
        assert!(!back.rt[0].applied);
        assert_eq!((back.rt[1].setting.as_str(), back.rt[1].applied), ("mlockall", true));
        assert!(!path(&dir, "plant-sim").exists() && !path(&dir, "controller").exists());
        // Again: nothing left to merge, report.json untouched.
        assert!(merge_into_report(&dir).unwrap().is_empty());
        assert_eq!(Report::read_json(&dir.join("report.json")).unwrap().rt.len(), 2);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
