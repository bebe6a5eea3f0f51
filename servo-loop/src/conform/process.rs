//! The driver process conform started: its output kept for failure messages, and never left
//! behind (a [`crate::child::Child`] of its own process group, killed as a group).

pub(super) use crate::child::describe;
use crate::child::{Child, Group};
use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Lines of the driver's output kept for failure messages.
const OUTPUT_LINES: usize = 12;

/// The driver process: in a process group of its own, its output kept, killed (the whole
/// group) on drop.
#[derive(Debug)]
pub(super) struct DriverProcess {
    child: Child,
    output: Arc<Mutex<VecDeque<String>>>,
}

impl DriverProcess {
    /// Starts the driver command `words`. If conform dies (even by SIGKILL), the driver gets
    /// SIGTERM: it goes to 0 V and ends. Its group of its own takes a wrapper's children along.
    pub(super) fn spawn(words: &[String]) -> std::io::Result<Self> {
        let mut cmd = Command::new(&words[0]);
        cmd.args(&words[1..]).stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
        let mut child = Child::spawn("the driver", &mut cmd, Group::OwnAll)?;
        let output = Arc::new(Mutex::new(VecDeque::with_capacity(OUTPUT_LINES + 1)));
        if let Some(out) = child.take_stdout() {
            keep_lines(out, Arc::clone(&output));
        }
        if let Some(err) = child.take_stderr() {
            keep_lines(err, Arc::clone(&output));
        }
        Ok(Self { child, output })
    }

    /// The exit status, once it has exited.
    pub(super) fn exited(&mut self) -> Option<ExitStatus> {
        self.child.status()
    }

    /// Sends `sig` to the driver's process group.
    pub(super) fn signal(&self, sig: libc::c_int) {
        self.child.signal(sig);
    }

    /// The last lines the driver printed, joined with " | ".
    pub(super) fn tail(&self) -> String {
        // Give the reader threads a moment to take the last lines of a process that just ended.
        std::thread::sleep(Duration::from_millis(20));
        let lines = self.output.lock().map(|l| l.iter().cloned().collect::<Vec<_>>()).unwrap_or_default();
        if lines.is_empty() {
            "it printed nothing".to_owned()
        } else {
            format!("its output: {}", lines.join(" | "))
        }
    }
}

/// Keeps the last [`OUTPUT_LINES`] lines of `pipe` in `output`, on a thread of its own.
fn keep_lines(pipe: impl Read + Send + 'static, output: Arc<Mutex<VecDeque<String>>>) {
    std::thread::spawn(move || {
        let mut reader = BufReader::new(pipe);
        let mut buf = Vec::new();
        while matches!(reader.read_until(b'\n', &mut buf), Ok(n) if n > 0) {
            let line = String::from_utf8_lossy(&buf).trim_end().to_owned();
            buf.clear();
            if let Ok(mut lines) = output.lock() {
                lines.push_back(line);
                while lines.len() > OUTPUT_LINES {
                    lines.pop_front();
                }
            }
        }
    });
}

/// Why the driver is gone, if it is.
pub(super) fn gone(driver: &mut Option<DriverProcess>) -> Option<String> {
    driver.as_mut().and_then(DriverProcess::exited).map(describe)
}
