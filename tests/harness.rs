//! Shared helpers of the multi-process tests: find the built binaries, give every test its own
//! service prefix, kill children on drop, and wait on conditions with deadlines (never sleeps
//! that synchronise, never wall-clock maxima asserted).
#![allow(unsafe_code, reason = "openpty and setsid for the child processes of the tests")]
#![allow(
    clippy::expect_used,
    reason = "the test harness: a panic is the failure report of the test that called it"
)]
use servo_loop::child::{Child, Group};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Where cargo put the binaries of this build (`target/<profile>`), found from the test
/// executable itself (`target/<profile>/deps/<test>`). `cargo test --workspace` builds every
/// binary of the workspace before running any test.
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    exe.parent().and_then(Path::parent).expect("target/<profile>/deps/<test>").to_path_buf()
}

/// The path of a workspace binary; panics with how to build it.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(path.is_file(), "{} missing: run `cargo build --release --workspace` first", path.display());
    path
}

pub use common::service::unique_prefix;

/// A fresh temporary folder for one test.
pub fn temp_dir(test: &str) -> TempDir {
    let dir = std::env::temp_dir().join(unique_prefix(test).replace('/', "_"));
    std::fs::create_dir_all(&dir).expect("temp dir");
    TempDir(dir)
}

/// A test's temporary folder: removed when the test passes, kept (and named on stderr) when it
/// fails, so its logs and records can be read. A run writes hundreds of MB of records; a suite
/// that kept them all would fill a CI machine's disk.
#[derive(Debug)]
pub struct TempDir(PathBuf);

impl std::ops::Deref for TempDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for TempDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("kept for the failure above: {}", self.0.display());
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// A child process killed (SIGKILL) when dropped, so a failing test leaves nothing behind
/// (a [`servo_loop::child::Child`], which also ends with the test's thread).
#[derive(Debug)]
pub struct Proc {
    /// The child.
    pub child: Child,
    /// Its name, for messages.
    pub name: String,
    /// Where its stdout and stderr go (`NAME.out`, `NAME.err`); `None` on a terminal.
    log_dir: Option<PathBuf>,
}

impl Proc {
    /// Spawns `bin(name)` with `args`, stdout and stderr piped to files in `log_dir`.
    pub fn spawn(name: &str, args: &[&str], log_dir: &Path) -> Self {
        Self::spawn_env(name, args, &[], log_dir)
    }

    /// [`Proc::spawn`] with extra environment variables `envs`.
    pub fn spawn_env(name: &str, args: &[&str], envs: &[(&str, &str)], log_dir: &Path) -> Self {
        Self::spawn_with(name, args, envs, log_dir, None)
    }

    /// [`Proc::spawn`] confined to one core: its affinity, set before `exec`, is inherited by
    /// every process it starts (a launcher's whole loop on one core).
    pub fn spawn_on_core(name: &str, args: &[&str], core: usize, log_dir: &Path) -> Self {
        Self::spawn_with(name, args, &[], log_dir, Some(core))
    }

    fn spawn_with(
        name: &str,
        args: &[&str],
        envs: &[(&str, &str)],
        log_dir: &Path,
        core: Option<usize>,
    ) -> Self {
        use std::os::unix::process::CommandExt;
        let log = |ext: &str| std::fs::File::create(log_dir.join(format!("{name}.{ext}"))).expect("log file");
        let mut cmd = Command::new(bin(name));
        cmd.args(args).envs(envs.iter().copied()).stdin(Stdio::null()).stdout(log("out")).stderr(log("err"));
        if let Some(core) = core {
            // SAFETY: runs in the child between fork and exec; sched_setaffinity is
            // async-signal-safe, and the cpu set is a local of the child's copy of the stack.
            unsafe {
                cmd.pre_exec(move || {
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(core, &mut set);
                    if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                })
            };
        }
        let child = Child::spawn(name, &mut cmd, Group::Inherit)
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Self { child, name: name.to_owned(), log_dir: Some(log_dir.to_owned()) }
    }

    /// Sends `sig` to the child (nothing once it has been waited for).
    pub fn signal(&self, sig: libc::c_int) {
        self.child.signal(sig);
    }

    /// Waits for the child to exit, at most `limit` (a generous deadline against a hang, not
    /// a timing assertion). Past it the child is killed and the test fails with the last lines
    /// it printed, so a hang names the step it hung in.
    pub fn wait(&mut self, limit: Duration) -> ExitStatus {
        if let Some(status) = self.child.wait_timeout(limit).expect("try_wait") {
            return status;
        }
        self.child.kill();
        let tail = |ext: &str| {
            let file = self.log_dir.as_ref().map(|d| d.join(format!("{}.{ext}", self.name)));
            let text = file.and_then(|f| std::fs::read_to_string(f).ok()).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            lines[lines.len().saturating_sub(12)..].join("\n  | ")
        };
        panic!(
            "{} did not exit within {limit:?} (killed)\n stderr:\n  | {}\n stdout:\n  | {}",
            self.name,
            tail("err"),
            tail("out")
        )
    }
}

/// Runs a command to completion (deadline `limit`), returning its status and stderr.
pub fn run(name: &str, args: &[&str], log_dir: &Path, limit: Duration) -> (ExitStatus, String) {
    let mut p = Proc::spawn(name, args, log_dir);
    let status = p.wait(limit);
    let err = std::fs::read_to_string(log_dir.join(format!("{name}.err"))).unwrap_or_default();
    (status, err)
}

/// Polls `cond` until it holds or `limit` passes; returns whether it held.
pub fn wait_for(limit: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + limit;
    while Instant::now() < until {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    cond()
}

/// Busy-polls `cond` until it holds or `limit` passes; returns whether it held. For a test
/// that plays a loop peer, where [`wait_for`]'s 5 ms sleeps would make it miss its periods.
pub fn spin_until(limit: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + limit;
    while Instant::now() < until {
        if cond() {
            return true;
        }
        std::hint::spin_loop();
    }
    cond()
}

/// `report.json` of a run folder.
pub fn report(dir: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("report.json"))
        .unwrap_or_else(|e| panic!("{}/report.json: {e}", dir.display()));
    serde_json::from_str(&text).expect("report.json is JSON")
}

/// A file of the repository, from its root.
pub fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// The Python of the venv with `pip install -r python/requirements.txt` (iceoryx2, mcap), or
/// `None`: the test is skipped, and says so on stderr. Under CI a missing venv is a failure.
pub fn python() -> Option<String> {
    match std::env::var("SERVO_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ if std::env::var_os("CI").is_some() => {
            panic!("CI is set but SERVO_PYTHON is not: .ci/run must install python/requirements.txt")
        }
        _ => {
            say("skipped: SERVO_PYTHON is not set (a python with `pip install -r python/requirements.txt`)");
            None
        }
    }
}

/// One line straight to stderr, past the test harness's capture, so that a skip is seen.
pub fn say(line: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// The Python driver's command line, as one string for `--driver`.
pub fn python_driver(python: &str) -> String {
    format!("{python} {}", repo("python/servo_driver.py").display())
}

/// The generous deadline of one multi-process run on a loaded 2-core machine.
pub const RUN_LIMIT: Duration = Duration::from_secs(120);

/// A pseudo-terminal of a given size: what a user's terminal is to a process that draws on it.
#[derive(Debug)]
pub struct Pty {
    master: std::fs::File,
    slave: std::fs::File,
}

impl Pty {
    /// Opens one, `cols` × `rows`.
    pub fn open(cols: u16, rows: u16) -> Self {
        use std::os::fd::FromRawFd;
        let (mut master, mut slave) = (-1, -1);
        let size = libc::winsize { ws_row: rows, ws_col: cols, ws_xpixel: 0, ws_ypixel: 0 };
        // SAFETY: openpty writes two fds into the out-pointers; a null name and termios are
        // allowed; `size` lives across the call.
        let rc =
            unsafe { libc::openpty(&mut master, &mut slave, std::ptr::null_mut(), std::ptr::null(), &size) };
        assert_eq!(rc, 0, "openpty: {}", std::io::Error::last_os_error());
        // SAFETY: both fds were just opened by openpty and are owned by nobody else.
        unsafe {
            Self { master: std::fs::File::from_raw_fd(master), slave: std::fs::File::from_raw_fd(slave) }
        }
    }

    /// Spawns `bin(name)` with `args`, its stdin, stdout and stderr on the terminal, in a
    /// session of its own (as a shell starts a job), and returns it with a thread that
    /// collects everything it writes until the last process holding the terminal has exited.
    pub fn spawn(self, name: &str, args: &[&str]) -> (Proc, std::thread::JoinHandle<Vec<u8>>) {
        use std::os::unix::process::CommandExt;
        let stdio = || Stdio::from(self.slave.try_clone().expect("dup the pty slave"));
        let mut cmd = Command::new(bin(name));
        cmd.args(args).stdin(stdio()).stdout(stdio()).stderr(stdio());
        // SAFETY: setsid is async-signal-safe and touches no memory of the parent.
        unsafe {
            cmd.pre_exec(|| {
                libc::setsid();
                Ok(())
            })
        };
        // Its session is its group: the guard's signals go to the child alone.
        let child = Child::spawn(name, &mut cmd, Group::Inherit)
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        // Only the child (and its children) hold the slave now: reading ends when they exit.
        drop(self.slave);
        let mut master = self.master;
        let reader = std::thread::spawn(move || {
            use std::io::Read;
            let mut out = Vec::new();
            let mut buf = [0u8; 8192];
            // Linux answers EIO once the slave side is closed: the end of the output.
            while let Ok(n) = master.read(&mut buf) {
                if n == 0 {
                    break;
                }
                out.extend_from_slice(&buf[..n]);
            }
            out
        });
        (Proc { child, name: name.to_owned(), log_dir: None }, reader)
    }
}
