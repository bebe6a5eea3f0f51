//! What a loop process's real-time settings did, written for the run's report: one JSON object
//! per setting and line (`{"process", "setting", "applied", "detail"}`, the fields of
//! `report.json`'s `rt` array). A process started with `--rt-report FILE` writes it; the
//! launcher merges the files of the plant and the controller into `report.json`.
//!
//! Formatted by hand: four fields do not need a JSON library in the contract crate.

use crate::rt::{RtItem, RtReport};

/// The environment variable that names the file for a driver's real-time report when
/// `servo-loop run --driver` starts it (a driver that does not know it ignores it, where an
/// unknown argument would make it exit 2); plant-sim takes it as the default of `--rt-report`.
pub const RT_REPORT_ENV: &str = "SERVO_RT_REPORT";
use std::fmt::Write as _;
use std::path::Path;

/// `detail` of one item: what was asked, and why it was refused if it was, e.g. `core 1` or
/// `SCHED_FIFO 80 (refused: EPERM)`.
pub fn detail(item: &RtItem) -> String {
    match item.applied {
        true => item.requested.clone(),
        false => format!("{} (refused: {})", item.requested, item.reason),
    }
}

/// The JSON lines of `report` for `process`, one per setting, each ending in `\n`.
pub fn json_lines(process: &str, report: &RtReport) -> String {
    let mut out = String::new();
    for item in &report.items {
        out.push_str("{\"process\":");
        push_json_string(&mut out, process);
        out.push_str(",\"setting\":");
        push_json_string(&mut out, item.name);
        let _ = write!(out, ",\"applied\":{},\"detail\":", item.applied);
        push_json_string(&mut out, &detail(item));
        out.push_str("}\n");
    }
    out
}

/// Writes [`json_lines`] to `path` (replacing the file).
pub fn write_json_lines(path: &Path, process: &str, report: &RtReport) -> std::io::Result<()> {
    std::fs::write(path, json_lines(process, report))
}

/// `--rt-report FILE` of a loop process: writes [`json_lines`] there if a file was given; a
/// failure is one warning line on stderr (the run itself went fine).
pub fn write_if_asked(path: Option<&Path>, process: &str, report: &RtReport) {
    if let Some(path) = path {
        if let Err(e) = write_json_lines(path, process, report) {
            eprintln!("{process}: cannot write the real-time report {}: {e}", path.display());
        }
    }
}

/// Appends `s` as a JSON string literal (RFC 8259 escapes).
fn push_json_string(out: &mut String, s: &str) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if u32::from(c) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", u32::from(c));
            }
            c => out.push(c),
        }
    }
    out.push('"');
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_setting_is_one_json_line() {
        let report = RtReport {
            items: vec![
                RtItem { name: "core", requested: "core 1".into(), applied: true, reason: String::new() },
                RtItem {
                    name: "sched_fifo",
                    requested: "SCHED_FIFO 80".into(),
                    applied: false,
                    reason: "EPERM \"quoted\"\\\u{1}".into(),
                },
            ],
        };
        let text = json_lines("plant-sim", &report);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        assert_eq!(lines[0], r#"{"process":"plant-sim","setting":"core","applied":true,"detail":"core 1"}"#);
        assert_eq!(
            lines[1],
            r#"{"process":"plant-sim","setting":"sched_fifo","applied":false,"detail":"SCHED_FIFO 80 (refused: EPERM \"quoted\"\\\u0001)"}"#
        );
        assert_eq!(json_lines("x", &RtReport::default()), "");
    }
}
