//! The loop processes' status reports (`common::status`): what their real-time settings did and
//! their counters at the end, taken off the status service and put into `report.json` (`rt`,
//! `processes`). The monitor is the report's one owner; no process writes a side file.
//!
//! In the loop the monitor only copies the raw samples into a buffer sized at start-up (a
//! report arrives twice per process per run); they are parsed after the loop.

use crate::report::{Report, RtItem};
use common::sample::{StatusSample, LAYOUT_VERSION};
use common::service::StatusSubscriber;
use serde::Deserialize;
use std::collections::BTreeMap;

/// Reports kept per run: two per process (start-up, end), room for restarts and a second
/// driver or controller that was refused after its report.
pub const MAX_REPORTS: usize = 32;

/// One line of a status report.
#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum Line {
    /// A real-time setting.
    Rt(RtItem),
    /// The run's counters.
    Counters {
        /// The reporting process.
        process: String,
        /// Its counters.
        counters: BTreeMap<String, u64>,
    },
}

/// The status reports of a run, as received.
#[derive(Debug)]
pub struct StatusBook {
    samples: Vec<StatusSample>,
    /// When each of `samples` was received (CLOCK_MONOTONIC ns), for the record.
    received_ns: Vec<u64>,
    /// Reports beyond [`MAX_REPORTS`], or of another layout.
    dropped: u64,
}

impl Default for StatusBook {
    fn default() -> Self {
        Self {
            samples: Vec::with_capacity(MAX_REPORTS),
            received_ns: Vec::with_capacity(MAX_REPORTS),
            dropped: 0,
        }
    }
}

impl StatusBook {
    /// Takes every report waiting. No allocation: the buffer was sized at start-up. A receive
    /// error is counted, never fatal: the report matters more than a process's note on it.
    pub fn drain(&mut self, subscriber: &StatusSubscriber) {
        loop {
            match subscriber.receive() {
                Ok(Some(sample)) => {
                    if sample.layout_version != LAYOUT_VERSION || self.samples.len() == MAX_REPORTS {
                        self.dropped += 1;
                        continue;
                    }
                    self.samples.push(*sample);
                    self.received_ns.push(common::rt::monotonic_ns());
                }
                Ok(None) => return,
                Err(_) => {
                    self.dropped += 1;
                    return;
                }
            }
        }
    }

    /// Every report's text with when it was received (0 if unknown), for the record.
    pub fn texts(&self) -> Vec<(u64, String)> {
        let time = |i: usize| self.received_ns.get(i).copied().unwrap_or(0);
        self.samples
            .iter()
            .enumerate()
            .map(|(i, s)| (time(i), s.text().unwrap_or_default().to_owned()))
            .collect()
    }

    /// Every line received, parsed, grouped by report; a line that is neither a setting nor
    /// counters is counted (returned) and named once on stderr.
    fn reports(&self) -> (Vec<Vec<Line>>, u64) {
        let mut bad = 0;
        let mut reports = Vec::new();
        for sample in &self.samples {
            let mut lines = Vec::new();
            for text in sample.text().into_iter().flat_map(str::lines).filter(|l| !l.trim().is_empty()) {
                match serde_json::from_str::<Line>(text) {
                    Ok(line) => lines.push(line),
                    Err(e) => {
                        if bad == 0 {
                            eprintln!("monitor: a status report line is not understood ({e}): {text}");
                        }
                        bad += 1;
                    }
                }
            }
            reports.push(lines);
        }
        (reports, bad)
    }

    fn lines(&self) -> (Vec<Line>, u64) {
        let (reports, bad) = self.reports();
        (reports.into_iter().flatten().collect(), bad)
    }

    /// Whether every process that reported its settings has also sent its counters: the
    /// monitor waits a little for them after the end of run.
    pub fn counters_complete(&self) -> bool {
        let (lines, _) = self.lines();
        let mut pending: Vec<&str> = lines
            .iter()
            .filter_map(|l| match l {
                Line::Rt(item) => Some(item.process.as_str()),
                Line::Counters { .. } => None,
            })
            .collect();
        for line in &lines {
            if let Line::Counters { process, .. } = line {
                pending.retain(|p| p != process);
            }
        }
        pending.is_empty()
    }

    /// Puts the reports into `report`: `rt` (in the order received: the driver's come first,
    /// it applies its settings first; a process that reports its settings again, a restarted
    /// driver, replaces its earlier ones) and `processes` (the last counters of each process).
    pub fn fill(&self, report: &mut Report) {
        let (reports, bad) = self.reports();
        for lines in reports {
            // The processes whose settings this report carries: their earlier ones go.
            let mut renewed: Vec<String> = Vec::new();
            for line in lines {
                match line {
                    Line::Rt(item) => {
                        if !renewed.contains(&item.process) {
                            report.rt.retain(|old| old.process != item.process);
                            renewed.push(item.process.clone());
                        }
                        report.rt.push(item);
                    }
                    Line::Counters { process, counters } => {
                        report.processes.insert(process, counters);
                    }
                }
            }
        }
        report.counters.status_reports_dropped = self.dropped + bad;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::rt::{RtItem as Setting, RtReport};
    use common::status::{counters_line, json_lines};

    fn book(texts: &[String]) -> StatusBook {
        let mut b = StatusBook::default();
        b.samples.extend(texts.iter().map(|t| StatusSample::new(t).expect("fits")));
        b
    }

    #[test]
    fn settings_and_counters_reach_the_report() {
        let rt = RtReport {
            items: vec![Setting {
                name: "core",
                requested: "core 1".into(),
                applied: false,
                reason: "EINVAL".into(),
            }],
        };
        let mut b = book(&[json_lines("plant-sim", &rt), json_lines("controller", &rt)]);
        assert!(!b.counters_complete());
        b.samples.push(StatusSample::new(&counters_line("plant-sim", &[("periods", 7)])).expect("fits"));
        assert!(!b.counters_complete(), "the controller's are missing");
        b.samples.push(StatusSample::new(&counters_line("controller", &[("answered", 6)])).expect("fits"));
        assert!(b.counters_complete());
        b.samples.push(StatusSample::new("not json\n").expect("fits"));
        let mut report =
            crate::Recorder::new(&common::config::Scenario::builtin("paper-pd").expect("built-in"), 1)
                .report("realtime", 0.0);
        b.fill(&mut report);
        assert_eq!(report.rt.len(), 2);
        assert_eq!(
            (report.rt[0].process.as_str(), report.rt[0].detail.as_str()),
            ("plant-sim", "core 1 (refused: EINVAL)")
        );
        assert_eq!(report.processes["plant-sim"]["periods"], 7);
        assert_eq!(report.processes["controller"]["answered"], 6);
        assert_eq!(report.counters.status_reports_dropped, 1);
    }

    #[test]
    fn a_restarted_process_reports_its_settings_once() {
        let rt = RtReport {
            items: vec![Setting {
                name: "mlockall",
                requested: "mlockall".into(),
                applied: true,
                reason: String::new(),
            }],
        };
        let b = book(&[
            json_lines("plant-sim", &rt),
            json_lines("plant-sim", &rt),
            counters_line("plant-sim", &[("periods", 5)]),
        ]);
        let mut report =
            crate::Recorder::new(&common::config::Scenario::builtin("paper-pd").expect("built-in"), 1)
                .report("realtime", 0.0);
        b.fill(&mut report);
        assert_eq!(report.rt.len(), 1, "{:?}", report.rt);
        assert_eq!(report.processes["plant-sim"]["periods"], 5);
    }
}
