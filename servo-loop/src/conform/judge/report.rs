//! The report: one `PASS`/`FAIL`/`SKIP` line per check, in [`CHECKS`] order, and the number
//! formats its details use. The judge ([`super::realtime`], [`super::lockstep`]) fills it; the
//! launcher fills the checks it judges while driving (`start`, `shutdown`) and prints it.

use std::fmt;

/// How a check came out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// The driver does what the contract says.
    Pass,
    /// It does not.
    Fail,
    /// Not checked (not reached, or not applicable with `--attach`).
    Skip,
}

impl fmt::Display for Verdict {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Pass => "PASS",
            Self::Fail => "FAIL",
            Self::Skip => "SKIP",
        })
    }
}

/// One line of the report.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckResult {
    /// The check's name (stable: tests and scripts match it).
    pub name: &'static str,
    /// Its verdict.
    pub verdict: Verdict,
    /// The figures or the reason.
    pub detail: String,
}

impl fmt::Display for CheckResult {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {:<16} {}", self.verdict, self.name, self.detail)
    }
}

/// The names of the checks, in the order they are reported.
pub const CHECKS: [&str; 11] = [
    "start",
    "layout",
    "handshake",
    "seq",
    "period",
    "follows commands",
    "watchdog",
    "resumes",
    "invalid commands",
    "drive state",
    "shutdown",
];

/// Every check's result.
#[derive(Debug, Clone, Default)]
pub struct ConformReport {
    /// In [`CHECKS`] order.
    pub checks: Vec<CheckResult>,
}

impl ConformReport {
    /// Sets `name`'s line (replacing an earlier one).
    pub fn set(&mut self, name: &'static str, verdict: Verdict, detail: impl Into<String>) {
        let detail = detail.into();
        match self.checks.iter_mut().find(|c| c.name == name) {
            Some(c) => *c = CheckResult { name, verdict, detail },
            None => self.checks.push(CheckResult { name, verdict, detail }),
        }
    }

    /// `name` passed.
    pub fn pass(&mut self, name: &'static str, detail: impl Into<String>) {
        self.set(name, Verdict::Pass, detail);
    }

    /// `name` failed.
    pub fn fail(&mut self, name: &'static str, detail: impl Into<String>) {
        self.set(name, Verdict::Fail, detail);
    }

    /// Fails `name`, and every check not judged yet is not reached: the run stopped there.
    pub fn fail_rest(&mut self, name: &'static str, detail: impl Into<String>) {
        self.fail(name, detail);
        self.skip_rest("not reached");
    }

    /// Every check not judged yet is skipped, for `detail`.
    pub fn skip_rest(&mut self, detail: &str) {
        for name in CHECKS {
            if !self.checks.iter().any(|c| c.name == name) {
                self.set(name, Verdict::Skip, detail);
            }
        }
    }

    /// Puts the lines in [`CHECKS`] order.
    pub fn sort(&mut self) {
        self.checks.sort_by_key(|c| CHECKS.iter().position(|n| *n == c.name));
    }

    /// The failed checks.
    pub fn failed(&self) -> impl Iterator<Item = &CheckResult> {
        self.checks.iter().filter(|c| c.verdict == Verdict::Fail)
    }

    /// Whether no check failed (the tests').
    #[cfg(test)]
    pub fn passed(&self) -> bool {
        self.failed().next().is_none()
    }

    /// The check `name` (the tests').
    #[cfg(test)]
    pub fn get(&self, name: &str) -> Option<&CheckResult> {
        self.checks.iter().find(|c| c.name == name)
    }
}

impl fmt::Display for ConformReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for c in &self.checks {
            writeln!(f, "{c}")?;
        }
        Ok(())
    }
}

/// `1st`, `2nd`, `3rd`, `4th`, … `11th`, … `21st`.
pub fn ordinal(n: u64) -> String {
    let suffix = match (n % 10, n % 100) {
        (1, 11) | (2, 12) | (3, 13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

/// A duration in ns, in ms or µs.
pub fn fmt_ns(ns: f64) -> String {
    if ns >= 1e6 {
        format!("{:.2} ms", ns / 1e6)
    } else {
        format!("{:.1} µs", ns / 1e3)
    }
}
