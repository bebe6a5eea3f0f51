//! `ecat-lab`: the EtherCAT lab in one command. Creates a private network namespace with a
//! veth pair, starts the SubDevice (`ecat-drive-sim`, or `--sim`) on one end, runs the
//! master command on the other end (`{iface}` in its arguments and `ECAT_IFACE` name it),
//! and removes the namespace afterwards — also on SIGTERM/SIGINT, and, after a SIGKILL, at
//! the next lab's start (namespaces of dead labs are swept). Nothing outside the namespace
//! is touched. Needs root (CAP_SYS_ADMIN for namespaces, CAP_NET_RAW for the sockets).
//!
//! ```text
//! ecat-lab [--sim PROGRAM] [--sim-arg ARG]... -- CMD [ARGS...]
//! ```
//! Exit code: the master command's; 2 for bad arguments; 1 if the lab could not be set up.
#![allow(unsafe_code, reason = "signal handlers and kill(2) are libc calls")]

use std::os::fd::AsFd;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Namespaces this tool creates are named `ecat-lab-<pid>`.
const PREFIX: &str = "ecat-lab-";
/// The SubDevice's end of the veth pair, inside the namespace.
const SUB_END: &str = "ecat-sub";
/// The master's end.
const MAIN_END: &str = "ecat-main";
/// How long the SubDevice may take to open its socket.
const READY_LIMIT: Duration = Duration::from_secs(20);

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

fn usage(msg: &str) -> ExitCode {
    eprintln!("ecat-lab: {msg}");
    eprintln!("usage: ecat-lab [--sim PROGRAM] [--sim-arg ARG]... -- CMD [ARGS...]");
    ExitCode::from(2)
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip").args(args).stdin(Stdio::null()).output().map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// Removes namespaces of labs whose process is gone (a lab killed with SIGKILL).
fn sweep_stale() {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else { return };
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let name = line.split_whitespace().next().unwrap_or("");
        let Some(pid) = name.strip_prefix(PREFIX).and_then(|p| p.parse::<i32>().ok()) else { continue };
        // SAFETY: signal 0 only checks that the process exists.
        let alive = unsafe { libc::kill(pid, 0) } == 0
            || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
        if !alive {
            // Its processes outlived it only if they ignored SIGTERM (see `spawn`): end them.
            if let Ok(out) = Command::new("ip").args(["netns", "pids", name]).output() {
                for pid in String::from_utf8_lossy(&out.stdout)
                    .split_whitespace()
                    .filter_map(|p| p.parse::<i32>().ok())
                {
                    // SAFETY: kill(2) on a pid `ip` listed in the dead lab's namespace.
                    unsafe { libc::kill(pid, libc::SIGKILL) };
                }
            }
            let _ = ip(&["netns", "del", name]);
        }
    }
}

/// The namespace and its veth pair; dropped, it kills what runs in it and removes it.
struct Lab {
    name: String,
    children: Vec<Child>,
}

impl Lab {
    fn create() -> Result<Self, String> {
        let name = format!("{PREFIX}{}", std::process::id());
        ip(&["netns", "add", &name])?;
        let lab = Self { name, children: Vec::new() };
        // No IPv6 (its router solicitations and MLD reports), so only EtherCAT crosses. Written
        // to /proc/sys from inside the namespace (its net.* sysctls are its own), without
        // needing procps' sysctl; a kernel without IPv6 has nothing to turn off.
        let _ = Command::new("ip")
            .args(["netns", "exec", &lab.name, "sh", "-c"])
            .arg("for f in all default; do echo 1 > /proc/sys/net/ipv6/conf/$f/disable_ipv6; done")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status();
        ip(&["-n", &lab.name, "link", "add", MAIN_END, "type", "veth", "peer", "name", SUB_END])?;
        for end in [MAIN_END, SUB_END] {
            ip(&["-n", &lab.name, "link", "set", end, "up"])?;
        }
        Ok(lab)
    }

    /// Runs `program` in the namespace; with `quiet_stdout` its stdout goes to our stderr
    /// (the SubDevice's chatter stays out of the master's output).
    fn spawn(
        &mut self,
        program: &str,
        args: &[String],
        env: &[(&str, String)],
        quiet_stdout: bool,
    ) -> Result<usize, String> {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.name, program]).args(args).stdin(Stdio::null());
        // SAFETY: prctl is async-signal-safe and touches only the child's own state. The
        // signal survives the exec of `ip` and of the command `ip netns exec` execs.
        unsafe {
            cmd.pre_exec(|| {
                // When the lab dies (even by SIGKILL), what it started is told to stop.
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        if quiet_stdout {
            let err = std::io::stderr().as_fd().try_clone_to_owned().map_err(|e| format!("stderr: {e}"))?;
            cmd.stdout(Stdio::from(err));
        }
        for (k, v) in env {
            cmd.env(k, v);
        }
        let child = cmd.spawn().map_err(|e| format!("{program}: {e}"))?;
        self.children.push(child);
        Ok(self.children.len() - 1)
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        for child in self.children.iter_mut().rev() {
            if let Ok(None) = child.try_wait() {
                // SAFETY: signalling our own child by its pid.
                unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
                let deadline = Instant::now() + Duration::from_secs(5);
                while matches!(child.try_wait(), Ok(None)) && Instant::now() < deadline {
                    std::thread::sleep(Duration::from_millis(10));
                }
                let _ = child.kill();
                let _ = child.wait();
            }
        }
        let _ = ip(&["netns", "del", &self.name]);
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(split) = args.iter().position(|a| a == "--") else {
        return usage("missing `--` before the master command");
    };
    let (opts, cmd) = (&args[..split], &args[split + 1..]);
    if cmd.is_empty() {
        return usage("no master command after `--`");
    }
    let mut sim: Option<String> = None;
    let mut sim_args: Vec<String> = Vec::new();
    let mut it = opts.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--sim" => match it.next() {
                Some(v) => sim = Some(v.clone()),
                None => return usage("--sim needs a program"),
            },
            "--sim-arg" => match it.next() {
                Some(v) => sim_args.push(v.clone()),
                None => return usage("--sim-arg needs a value"),
            },
            other => return usage(&format!("unknown option {other:?}")),
        }
    }
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("ecat-lab: needs root (network namespaces and raw sockets)");
        return ExitCode::from(1);
    }
    for sig in [libc::SIGTERM, libc::SIGINT, libc::SIGHUP] {
        // SAFETY: the handler only stores to an atomic.
        unsafe { libc::signal(sig, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t) };
    }
    sweep_stale();
    match run(sim, sim_args, cmd) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("ecat-lab: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(sim: Option<String>, mut sim_args: Vec<String>, cmd: &[String]) -> Result<ExitCode, String> {
    let sim = match sim {
        Some(s) => s,
        None => {
            // The emulator beside this binary; it takes its interface as `--iface`.
            let me = std::env::current_exe().map_err(|e| format!("own path: {e}"))?;
            sim_args.splice(0..0, ["--iface".to_owned(), SUB_END.to_owned()]);
            me.with_file_name("ecat-drive-sim").to_string_lossy().into_owned()
        }
    };
    let subst = |a: &String, end: &str| a.replace("{iface}", end);
    let sim_args: Vec<String> = sim_args.iter().map(|a| subst(a, SUB_END)).collect();
    let mut lab = Lab::create()?;
    let ready = PathBuf::from(format!("/tmp/{}.ready", lab.name));
    let _ = std::fs::remove_file(&ready);
    let ready_s = ready.to_string_lossy().into_owned();
    let sub = lab.spawn(
        &sim,
        &sim_args,
        &[("ECAT_IFACE", SUB_END.to_owned()), (ethercat::socket::READY_ENV, ready_s)],
        true,
    )?;
    let deadline = Instant::now() + READY_LIMIT;
    while !ready.exists() {
        if let Ok(Some(status)) = lab.children[sub].try_wait() {
            return Err(format!("the SubDevice {sim} exited before it was ready: {status}"));
        }
        if Instant::now() > deadline || STOP.load(Ordering::Relaxed) {
            return Err(format!("the SubDevice {sim} was not ready within {READY_LIMIT:?}"));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = std::fs::remove_file(&ready);
    let args: Vec<String> = cmd[1..].iter().map(|a| subst(a, MAIN_END)).collect();
    let main = lab.spawn(&cmd[0], &args, &[("ECAT_IFACE", MAIN_END.to_owned())], false)?;
    let mut sub_gone = false;
    loop {
        if let Ok(Some(status)) = lab.children[main].try_wait() {
            let code = status.code().map_or(1, |c| c.clamp(0, 255) as u8);
            return Ok(ExitCode::from(code));
        }
        if !sub_gone {
            if let Ok(Some(status)) = lab.children[sub].try_wait() {
                eprintln!("ecat-lab: the SubDevice exited while the master ran: {status}");
                sub_gone = true;
            }
        }
        if STOP.load(Ordering::Relaxed) {
            return Ok(ExitCode::from(1));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}
