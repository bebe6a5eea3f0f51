//! What a loop process reports of itself on the status service (**contract**,
//! docs/driver-contract.md "Status"), for the run's `report.json`, which the monitor writes:
//! one JSON object per line, either a real-time setting
//! (`{"process", "setting", "applied", "detail"}`, the fields of `report.json`'s `rt` array) or
//! the counters of the run (`{"process", "counters": {name: integer, …}}`).
//!
//! Formatted by hand: a few fields do not need a JSON library in the contract crate.

use crate::rt::{RtItem, RtReport};
use crate::sample::StatusSample;
use crate::service::{Services, StatusPublisher};

use std::fmt::Write as _;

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

/// The counters line of `process`: `{"process":"…","counters":{"name":value,…}}` and `\n`.
pub fn counters_line(process: &str, counters: &[(&str, u64)]) -> String {
    let mut out = String::from("{\"process\":");
    push_json_string(&mut out, process);
    out.push_str(",\"counters\":{");
    for (i, (name, value)) in counters.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        push_json_string(&mut out, name);
        let _ = write!(out, ":{value}");
    }
    out.push_str("}}\n");
    out
}

/// A loop process's status publisher. Reporting never fails a run: a report that cannot be
/// sent is one warning line on stderr.
#[derive(Debug)]
pub struct StatusReporter {
    publisher: Option<StatusPublisher>,
    process: String,
}

impl StatusReporter {
    /// The status publisher of `process` (e.g. `controller`). Create it after the handshake:
    /// no peer waits for it. If it cannot be created the process runs on without reports.
    pub fn new(services: &Services, process: &str) -> Self {
        let publisher = services
            .status_publisher()
            .map_err(|e| eprintln!("{process}: no status reports for this run: {e}"))
            .ok();
        Self { publisher, process: process.to_owned() }
    }

    /// Publishes what the real-time settings did.
    pub fn rt(&self, report: &RtReport) {
        self.send(&json_lines(&self.process, report));
    }

    /// Publishes the run's counters, and the process's CPU time so far (`cpu_us`: the monitor
    /// tells the loop's own use of its cores from everyone else's with it).
    pub fn counters(&self, counters: &[(&str, u64)]) {
        let cpu = [("cpu_us", crate::rt::process_cpu_ns() / 1000)];
        self.send(&counters_line(&self.process, &[counters, &cpu[..]].concat()));
    }

    fn send(&self, text: &str) {
        let Some(publisher) = &self.publisher else { return };
        let sent = StatusSample::new(text)
            .map_err(|e| e.to_string())
            .and_then(|s| publisher.send_copy(s).map(drop).map_err(|e| e.to_string()));
        if let Err(e) = sent {
            eprintln!("{}: cannot publish a status report: {e}", self.process);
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

    #[test]
    fn counters_are_one_json_line() {
        assert_eq!(
            counters_line("plant-sim", &[("periods", 3), ("watchdog_trips", 0)]),
            "{\"process\":\"plant-sim\",\"counters\":{\"periods\":3,\"watchdog_trips\":0}}\n"
        );
    }
}
