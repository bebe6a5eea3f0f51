//! One guard for every child process a launcher starts (`servo-loop run`, `conform`, `faults`,
//! `bench`, the test harness): never an orphan, never left behind.
//!
//! [`Child::spawn`] starts a command with [`end_with_parent`] (the child gets SIGTERM if this
//! process dies, even by SIGKILL), in the process group the caller asks for ([`Group`]), with a
//! name for messages. The guard waits with deadlines, sends signals, stops the child with a
//! grace ([`Child::terminate`]) and kills and reaps it when dropped, so that an early return or
//! a panic in the launcher leaves no process running. [`describe`] says how one ended.
//!
//! Signals go only to a child not yet reaped: once its exit has been seen, its pid may belong
//! to another process. With [`Group::OwnAll`] they go to its whole group, which outlives the
//! child while the group has other members (a wrapper's children).
#![allow(unsafe_code, reason = "kill and killpg: signals to our own child or the group it leads")]

use crate::orphan::end_with_parent;
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{ChildStderr, ChildStdout, Command, ExitStatus};
use std::time::{Duration, Instant};

/// How often [`Child::wait_until`] looks whether the child has exited.
const POLL: Duration = Duration::from_millis(5);

/// The process group a child runs in, and where the guard's signals go.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    /// The group the command gives it (this process's, unless the command sets one, or a
    /// session, itself); signals go to the child alone.
    Inherit,
    /// A group of its own, led by the child: a Ctrl-C at the terminal does not reach it, so it
    /// gets a stop only from its launcher. Signals go to the child alone.
    Own,
    /// A group of its own, and every signal (the kill on drop too) goes to the whole group: a
    /// wrapper's children go with it.
    OwnAll,
}

/// A child process that ends with this process, and is killed (and reaped) when dropped.
#[derive(Debug)]
pub struct Child {
    inner: std::process::Child,
    name: String,
    group: Group,
    /// Its exit, once seen (then it is reaped: its pid is no longer ours to signal).
    status: Option<ExitStatus>,
}

impl Child {
    /// Starts `cmd` in `group`, ending with this process ([`end_with_parent`]: spawn from a
    /// thread that lives as long as the child); `name` is what messages call it.
    pub fn spawn(name: impl Into<String>, cmd: &mut Command, group: Group) -> std::io::Result<Self> {
        if group != Group::Inherit {
            cmd.process_group(0);
        }
        let inner = end_with_parent(cmd).spawn()?;
        Ok(Self { inner, name: name.into(), group, status: None })
    }

    /// Its name, for messages.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its process id (its group's id too, with [`Group::Own`] and [`Group::OwnAll`]).
    pub fn id(&self) -> u32 {
        self.inner.id()
    }

    /// Its standard output, if piped and not taken yet.
    pub fn take_stdout(&mut self) -> Option<ChildStdout> {
        self.inner.stdout.take()
    }

    /// Its standard error, if piped and not taken yet.
    pub fn take_stderr(&mut self) -> Option<ChildStderr> {
        self.inner.stderr.take()
    }

    /// Its exit status if it has exited, without waiting.
    pub fn try_wait(&mut self) -> std::io::Result<Option<ExitStatus>> {
        if self.status.is_none() {
            self.status = self.inner.try_wait()?;
        }
        Ok(self.status)
    }

    /// Its exit status if it has exited (`None` too if it cannot be waited for).
    pub fn status(&mut self) -> Option<ExitStatus> {
        self.try_wait().ok().flatten()
    }

    /// Whether it is still running.
    pub fn is_running(&mut self) -> bool {
        matches!(self.try_wait(), Ok(None))
    }

    /// Waits for it to exit, however long it takes.
    pub fn wait(&mut self) -> std::io::Result<ExitStatus> {
        if let Some(status) = self.status {
            return Ok(status);
        }
        let status = self.inner.wait()?;
        self.status = Some(status);
        Ok(status)
    }

    /// Waits at most `limit` for it to exit; `Ok(None)` if it still runs.
    pub fn wait_timeout(&mut self, limit: Duration) -> std::io::Result<Option<ExitStatus>> {
        self.wait_until(Instant::now() + limit)
    }

    /// Waits until `deadline` at most for it to exit; `Ok(None)` if it still runs.
    pub fn wait_until(&mut self, deadline: Instant) -> std::io::Result<Option<ExitStatus>> {
        loop {
            if let Some(status) = self.try_wait()? {
                return Ok(Some(status));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            std::thread::sleep(POLL.min(deadline - now));
        }
    }

    /// Sends `sig` to it (to its group with [`Group::OwnAll`]); nothing once it has been reaped
    /// (but to a group, which may still have members).
    pub fn signal(&self, sig: libc::c_int) {
        let Ok(pid) = libc::pid_t::try_from(self.inner.id()) else { return };
        if self.group == Group::OwnAll {
            // SAFETY: killpg has no memory preconditions; the group is the one our child leads.
            unsafe { libc::killpg(pid, sig) };
        } else if self.status.is_none() {
            // SAFETY: kill has no memory preconditions; the pid is our own child, not yet reaped.
            unsafe { libc::kill(pid, sig) };
        }
    }

    /// Stops it: `sig` (SIGTERM is every loop process's ordinary stop), up to `grace` to exit,
    /// then SIGKILL. Its exit status if it exited within the grace.
    pub fn terminate(&mut self, sig: libc::c_int, grace: Duration) -> Option<ExitStatus> {
        if self.group == Group::OwnAll || self.is_running() {
            self.signal(sig);
        }
        let status = self.wait_timeout(grace).ok().flatten();
        self.kill();
        status
    }

    /// SIGKILL (to the whole group with [`Group::OwnAll`], even if the child itself has
    /// exited), then reaps it.
    pub fn kill(&mut self) {
        if self.group == Group::OwnAll {
            self.signal(libc::SIGKILL);
        }
        if self.is_running() {
            let _ = self.inner.kill();
        }
        let _ = self.wait();
    }
}

impl Drop for Child {
    fn drop(&mut self) {
        self.kill();
    }
}

/// How a process ended, for people: "exited with code 1", "was killed by signal 9".
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with code {code}"),
        (None, Some(sig)) => format!("was killed by signal {sig}"),
        _ => "ended".to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;

    const LIMIT: Duration = Duration::from_secs(10);

    fn sh(script: &str) -> Command {
        let mut cmd = Command::new("sh");
        cmd.args(["-c", script]).stdin(Stdio::null());
        cmd
    }

    /// Whether `pid` is a live process (not gone, not a zombie).
    fn alive(pid: u32) -> bool {
        std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .ok()
            .and_then(|s| s.rsplit_once(')').and_then(|(_, rest)| rest.trim_start().chars().next()))
            .is_some_and(|state| state != 'Z')
    }

    fn pgid(pid: u32) -> libc::pid_t {
        // SAFETY: getpgid has no memory preconditions.
        unsafe { libc::getpgid(libc::pid_t::try_from(pid).expect("pid fits")) }
    }

    #[test]
    fn an_exit_code_is_waited_for_and_described() {
        let mut c = Child::spawn("three", &mut sh("exit 3"), Group::Inherit).unwrap();
        assert_eq!(c.name(), "three");
        let status = c.wait_timeout(LIMIT).unwrap().expect("sh exits at once");
        assert_eq!(status.code(), Some(3));
        assert_eq!(describe(status), "exited with code 3");
        assert!(!c.is_running());
        assert_eq!(c.status(), Some(status));
        // Reaped: a signal is no longer sent (its pid may be another process's by now).
        c.signal(libc::SIGKILL);
        assert_eq!(c.wait().unwrap().code(), Some(3));
    }

    #[test]
    fn a_deadline_passes_and_terminate_stops_the_child_with_its_signal() {
        let mut c = Child::spawn("sleep", Command::new("sleep").arg("30"), Group::Inherit).unwrap();
        assert_eq!(pgid(c.id()), pgid(std::process::id()), "Inherit: this process's group");
        assert_eq!(c.wait_timeout(Duration::from_millis(50)).unwrap(), None);
        assert!(c.is_running());
        let status = c.terminate(libc::SIGTERM, LIMIT).expect("sleep ends on SIGTERM");
        assert_eq!(status.signal(), Some(libc::SIGTERM));
        assert_eq!(describe(status), format!("was killed by signal {}", libc::SIGTERM));
    }

    #[test]
    fn own_all_kills_the_whole_group_after_the_grace() {
        // A wrapper that ignores SIGTERM, as does the child it starts (an ignored signal stays
        // ignored across exec).
        let mut cmd = sh("trap '' TERM; sleep 30 & echo $!; wait");
        cmd.stdout(Stdio::piped());
        let mut c = Child::spawn("wrapper", &mut cmd, Group::OwnAll).unwrap();
        assert_eq!(pgid(c.id()), libc::pid_t::try_from(c.id()).unwrap(), "a group of its own");
        let mut line = String::new();
        BufReader::new(c.take_stdout().unwrap()).read_line(&mut line).unwrap();
        let grandchild: u32 = line.trim().parse().unwrap();
        assert!(alive(grandchild));
        assert_eq!(c.terminate(libc::SIGTERM, Duration::from_millis(200)), None, "SIGTERM ignored");
        assert_eq!(c.status().and_then(|s| s.signal()), Some(libc::SIGKILL));
        let until = Instant::now() + LIMIT;
        while alive(grandchild) && Instant::now() < until {
            std::thread::sleep(POLL);
        }
        assert!(!alive(grandchild), "the wrapper's child went with its group");
    }

    #[test]
    fn a_dropped_child_is_killed_and_reaped() {
        let c = Child::spawn("sleep", Command::new("sleep").arg("30"), Group::Own).unwrap();
        let pid = c.id();
        assert_eq!(pgid(pid), libc::pid_t::try_from(pid).unwrap(), "Own: a group of its own");
        assert!(alive(pid));
        drop(c);
        assert!(!std::path::Path::new(&format!("/proc/{pid}")).exists(), "killed and reaped");
    }
}
