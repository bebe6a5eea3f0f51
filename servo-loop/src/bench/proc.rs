//! Child processes of the bench: started with their stderr in a log file, their stdout read
//! line by line with deadlines, killed (by their own pid) if the bench is done with them
//! before they end (a [`crate::child::Child`] each).

use crate::child::{describe, Child, Group};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

/// Why a measurement could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum MeasureError {
    /// A process could not be started.
    #[error("cannot start {what}: {source}")]
    Spawn {
        /// The process.
        what: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// A process failed.
    #[error("{what} {status}{stderr}")]
    Failed {
        /// The process.
        what: String,
        /// How it ended.
        status: String,
        /// The last lines of its stderr, indented.
        stderr: String,
    },
    /// A process did not answer in time (it was killed).
    #[error("{what} did not {expected} within {limit:?} (killed){stderr}")]
    Timeout {
        /// The process.
        what: String,
        /// What it should have done.
        expected: String,
        /// The deadline.
        limit: Duration,
        /// The last lines of its stderr, indented.
        stderr: String,
    },
    /// A process printed something that is not what the protocol says.
    #[error("{what} printed {line:?}: {reason}")]
    Protocol {
        /// The process.
        what: String,
        /// The line.
        line: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A file could not be read or written.
    #[error("cannot write or read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A report did not parse.
    #[error("{path}: {message}")]
    Report {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// The last lines of a log file, indented on new lines (empty if there are none).
pub fn tail(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().filter(|l| !l.trim().is_empty()).collect();
    let tail = &lines[lines.len().saturating_sub(4)..];
    if tail.is_empty() {
        return String::new();
    }
    format!("\n      | {}", tail.join("\n      | "))
}

/// A child whose stdout lines arrive on a channel.
#[derive(Debug)]
pub struct Proc {
    /// Its name, for messages.
    pub what: String,
    child: Child,
    lines: Receiver<String>,
    stderr: PathBuf,
}

impl Proc {
    /// Starts `program args…` with stdout piped and stderr to `log_dir/<name>.err`.
    pub fn spawn(
        what: &str,
        program: &Path,
        args: &[String],
        log_dir: &Path,
        name: &str,
    ) -> Result<Self, MeasureError> {
        let stderr = log_dir.join(format!("{name}.err"));
        let err_file = std::fs::File::create(&stderr)
            .map_err(|source| MeasureError::Io { path: stderr.clone(), source })?;
        let mut cmd = Command::new(program);
        cmd.args(args).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(err_file);
        let mut child = Child::spawn(what, &mut cmd, Group::Inherit)
            .map_err(|source| MeasureError::Spawn { what: what.to_owned(), source })?;
        let (tx, lines) = mpsc::channel();
        if let Some(out) = child.take_stdout() {
            std::thread::spawn(move || {
                for line in BufReader::new(out).lines() {
                    let Ok(line) = line else { break };
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        Ok(Self { what: what.to_owned(), child, lines, stderr })
    }

    fn timeout(&mut self, expected: &str, limit: Duration) -> MeasureError {
        self.kill();
        MeasureError::Timeout {
            what: self.what.clone(),
            expected: expected.to_owned(),
            limit,
            stderr: tail(&self.stderr),
        }
    }

    fn failed(&mut self) -> MeasureError {
        let status = match self.child.wait() {
            Ok(s) if s.success() => "ended before it was done".to_owned(),
            Ok(s) => describe(s),
            Err(e) => format!("cannot be waited for: {e}"),
        };
        MeasureError::Failed { what: self.what.clone(), status, stderr: tail(&self.stderr) }
    }

    /// Waits for a line starting with `prefix` (other lines are skipped) and returns the rest of
    /// it, trimmed.
    pub fn expect(&mut self, prefix: &str, limit: Duration) -> Result<String, MeasureError> {
        let until = Instant::now() + limit;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    if let Some(rest) = line.strip_prefix(prefix) {
                        return Ok(rest.trim().to_owned());
                    }
                }
                Err(RecvTimeoutError::Timeout) => {
                    return Err(self.timeout(&format!("print {prefix:?}"), limit))
                }
                Err(RecvTimeoutError::Disconnected) => return Err(self.failed()),
            }
        }
    }

    /// Waits for the process to end successfully.
    pub fn finish(&mut self, limit: Duration) -> Result<(), MeasureError> {
        match self.child.wait_timeout(limit) {
            Ok(Some(status)) if status.success() => Ok(()),
            Ok(Some(status)) => Err(MeasureError::Failed {
                what: self.what.clone(),
                status: describe(status),
                stderr: tail(&self.stderr),
            }),
            Ok(None) => Err(self.timeout("end", limit)),
            Err(source) => Err(MeasureError::Spawn { what: self.what.clone(), source }),
        }
    }

    /// Kills it (SIGKILL, by its pid) if it still runs, and reaps it.
    pub fn kill(&mut self) {
        self.child.kill();
    }

    /// Asks it to stop (SIGINT, by its pid), waits up to `grace`, then kills it.
    pub fn interrupt(&mut self, grace: Duration) {
        self.child.terminate(libc::SIGINT, grace);
    }
}
