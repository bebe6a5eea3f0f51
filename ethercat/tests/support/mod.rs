//! What the ESC's integration tests share: the lab (root, `ip`), the test-only stand-in
//! device, and the masters' Python.
#![allow(dead_code, reason = "each test binary uses a part")]

use std::path::PathBuf;
use std::process::{Command, Output};

use ethercat::app::{AlState, Application, DeviceDescription, Pdo, PdoEntry};

/// One line straight to stderr, past the test harness's capture, so that a skip is seen.
pub fn say(line: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr(), "{line}");
}

fn in_ci() -> bool {
    std::env::var_os("CI").is_some()
}

/// Root and `ip` are here (the lab's needs), or the test is skipped with one line (in CI
/// that is a failure).
pub fn lab_available(test: &str) -> bool {
    // SAFETY: geteuid has no preconditions.
    #[allow(unsafe_code)]
    let root = unsafe { libc::geteuid() } == 0;
    let ip = Command::new("ip").arg("-V").output().is_ok_and(|o| o.status.success());
    if root && ip {
        return true;
    }
    let why = if root { "`ip` (iproute2) is missing" } else { "not root (the lab needs network namespaces)" };
    assert!(!in_ci(), "{test}: CI is set but {why}");
    say(&format!("skipped {test}: {why}"));
    false
}

/// The Python with the masters' packages (pysoem, kickcat), or `None` with one line.
pub fn python(test: &str) -> Option<String> {
    match std::env::var("SERVO_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ => {
            assert!(!in_ci(), "{test}: CI is set but SERVO_PYTHON is not");
            say(&format!("skipped {test}: SERVO_PYTHON is not set (a python with `pip install -r python/requirements.txt`)"));
            None
        }
    }
}

/// A tool on PATH, or `None` with one line.
pub fn tool(test: &str, name: &str) -> Option<()> {
    if Command::new(name).arg("--version").output().is_ok_and(|o| o.status.success()) {
        return Some(());
    }
    assert!(!in_ci(), "{test}: CI is set but {name} is missing (.ci/run installs it)");
    say(&format!("skipped {test}: {name} is not installed"));
    None
}

/// A file of the repository, from its root.
pub fn repo(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// A fresh directory for one test's files, removed when the test passes.
pub fn temp_dir(tag: &str) -> TempDir {
    let dir = std::env::temp_dir().join(format!("ecat-test-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temporary directory");
    TempDir(dir)
}

/// A test's temporary folder: removed when the test passes, kept (and named) when it fails.
#[derive(Debug)]
pub struct TempDir(PathBuf);

impl std::ops::Deref for TempDir {
    type Target = std::path::Path;
    fn deref(&self) -> &std::path::Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            say(&format!("kept for the failure above: {}", self.0.display()));
        } else {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// Which SubDevice the lab starts.
pub enum Sim<'a> {
    /// `ecat-drive-sim` with these arguments (the lab adds `--iface`).
    Drive(&'a [&'a str]),
    /// This test binary's test `name` as the device (the stand-in): the lab passes the
    /// interface in `ECAT_IFACE`; `env` is set for it.
    Child(&'a str),
}

/// One lab at a time per test binary: each runs a master that polls as fast as it can and a
/// SCHED_FIFO device, and on 2 cores two such pairs starve the softirqs that carry the frames
/// across the veth (a 10 ms frame timeout was seen missed).
static ONE_LAB: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// This test binary's turn to run a lab (held while one runs; see [`ONE_LAB`]).
#[allow(dead_code, reason = "not every test binary runs labs of its own making")]
pub fn lab_turn() -> std::sync::MutexGuard<'static, ()> {
    ONE_LAB.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Runs `master` (its `{iface}` replaced) against `sim` in a fresh lab: the lab's output.
pub fn lab(sim: Sim<'_>, master: &[&str], env: &[(&str, &str)]) -> Output {
    let _one = lab_turn();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ecat-lab"));
    match sim {
        Sim::Drive(args) => {
            for a in args {
                cmd.args(["--sim-arg", a]);
            }
        }
        Sim::Child(name) => {
            let me = std::env::current_exe().expect("the test binary's path");
            cmd.arg("--sim").arg(me);
            for a in ["--exact", name, "--ignored", "--nocapture", "--test-threads=1"] {
                cmd.args(["--sim-arg", a]);
            }
            cmd.env("ECAT_CHILD", name);
        }
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.arg("--").args(master);
    cmd.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped());
    let child = cmd.spawn().expect("ecat-lab runs");
    // A run that hangs is stopped with SIGTERM (the lab then removes its namespace) and
    // fails, instead of blocking the suite.
    let pid = child.id() as i32;
    let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = done.clone();
    let guard = std::thread::spawn(move || {
        let deadline = std::time::Instant::now() + LAB_LIMIT;
        while !flag.load(std::sync::atomic::Ordering::Relaxed) {
            if std::time::Instant::now() > deadline {
                // SAFETY: signalling our own child, which has not been waited for yet.
                #[allow(unsafe_code)]
                unsafe {
                    libc::kill(pid, libc::SIGTERM)
                };
                return true;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        false
    });
    let out = child.wait_with_output().expect("ecat-lab's output");
    done.store(true, std::sync::atomic::Ordering::Relaxed);
    let timed_out = guard.join().expect("the guard thread");
    assert!(!timed_out, "the lab ran past {LAB_LIMIT:?}:\n{}", String::from_utf8_lossy(&out.stderr));
    out
}

/// The longest a lab run may take on a loaded 2-core machine.
pub const LAB_LIMIT: std::time::Duration = std::time::Duration::from_secs(120);

/// This process is the lab's device child for test `name` (and not a normal test run): its
/// interface.
pub fn child_iface(name: &str) -> Option<String> {
    if std::env::var("ECAT_CHILD").ok()? != name {
        return None;
    }
    std::env::var("ECAT_IFACE").ok()
}

const ENTRIES_OUT: &[PdoEntry] = &[PdoEntry { index: 0x7000, subindex: 1, bits: 32, name: "Echo out" }];
const ENTRIES_IN: &[PdoEntry] = &[PdoEntry { index: 0x6000, subindex: 1, bits: 32, name: "Echo in" }];

/// The stand-in's identity.
pub const ECHO: DeviceDescription = DeviceDescription {
    vendor_id: 0x0000_0E5C,
    product_code: 0x0000_EC40,
    revision: 0x0001_0002,
    serial: 77,
    name: "ESC test echo",
    group: "Test",
    order: "ESC-ECHO-1",
    mailbox_out: (0x1000, 128),
    mailbox_in: (0x1080, 128),
    outputs_start: 0x1100,
    inputs_start: 0x1180,
    rx_pdos: &[Pdo { index: 0x1600, sync_manager: 2, entries: ENTRIES_OUT, name: "Echo RxPDO" }],
    tx_pdos: &[Pdo { index: 0x1A00, sync_manager: 3, entries: ENTRIES_IN, name: "Echo TxPDO" }],
};

/// The test-only stand-in device behind the ESC: 4 output bytes, 4 input bytes that echo
/// them (from OP on), no mailbox service (requests get no answer). Not a drive: it checks the
/// ESC alone, against masters, before and beside the real drive.
#[derive(Debug, Default)]
pub struct Echo {
    last: [u8; 4],
}

impl Application for Echo {
    fn description(&self) -> &DeviceDescription {
        &ECHO
    }
    fn mailbox(&mut self, _request: &[u8], _reply: &mut [u8]) -> usize {
        0
    }
    fn request_state(&mut self, _from: AlState, _to: AlState) -> Result<(), u16> {
        Ok(())
    }
    fn process_data_len(&self) -> (usize, usize) {
        (4, 4)
    }
    fn write_outputs(&mut self, outputs: &[u8], op: bool, _now_ns: u64) {
        if op {
            self.last.copy_from_slice(&outputs[..4]);
        }
    }
    fn read_inputs(&mut self, inputs: &mut [u8]) {
        inputs[..4].copy_from_slice(&self.last);
    }
    fn sync0(&mut self, _now_ns: u64) {}
    fn watchdog_expired(&mut self, _now_ns: u64) {
        self.last = [0; 4];
    }
    fn tick(&mut self, _now_ns: u64) {}
}
