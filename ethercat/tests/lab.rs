//! The lab helper itself: the master command sees its end of the veth pair in a namespace of
//! its own, its exit code comes back, and the namespace is gone afterwards — after a normal
//! end, after SIGTERM, and (swept by the next lab) after SIGKILL. The emulator's and the lab's
//! bad input: exit code 2 and one line naming the field.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

mod support;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use support::{lab, lab_available, Sim};

fn namespaces() -> String {
    String::from_utf8_lossy(&Command::new("ip").args(["netns", "list"]).output().unwrap().stdout).into_owned()
}

/// Some process runs with exactly this command line (NUL-separated, as /proc shows it).
fn running(cmdline: &[u8]) -> bool {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .any(|e| std::fs::read(e.path().join("cmdline")).is_ok_and(|c| c == cmdline))
}

fn wait_until(limit: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + limit;
    while Instant::now() < deadline {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    cond()
}

#[test]
fn the_master_runs_in_the_namespace_and_its_exit_code_comes_back() {
    let test = "the_master_runs_in_the_namespace_and_its_exit_code_comes_back";
    if !lab_available(test) {
        return;
    }
    // The master's end exists, is up, and is the only interface but loopback; IPv6 is off.
    let script = "ip -o link show {iface} | grep -q 'state UP' && [ \"$ECAT_IFACE\" = {iface} ] \
                  && [ $(ip -o link | wc -l) -eq 3 ] && { [ ! -e /proc/sys/net/ipv6 ] || [ $(cat /proc/sys/net/ipv6/conf/all/disable_ipv6) = 1 ]; } \
                  && echo ns=$(ip netns identify $$) && exit 7";
    let out = lab(Sim::Drive(&[]), &["sh", "-c", script], &[]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(7), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    let ns = stdout.lines().find_map(|l| l.strip_prefix("ns=")).unwrap().to_owned();
    assert!(ns.starts_with("ecat-lab-"), "{stdout}");
    assert!(!namespaces().contains(&ns), "{ns} removed after the run");
}

#[test]
fn sigterm_and_sigkill_leave_no_namespace_behind() {
    let test = "sigterm_and_sigkill_leave_no_namespace_behind";
    if !lab_available(test) {
        return;
    }
    for signal in [libc::SIGTERM, libc::SIGKILL] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_ecat-lab"))
            .args(["--", "sleep", "3600"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let ns = format!("ecat-lab-{}", child.id());
        assert!(wait_until(Duration::from_secs(30), || namespaces().contains(&ns)), "{ns} created");
        // SAFETY: signalling our own child, not yet waited for.
        #[allow(unsafe_code)]
        unsafe {
            libc::kill(child.id() as i32, signal)
        };
        child.wait().unwrap();
        // What it started is gone too (SIGKILL: by the parent-death signal it gave them).
        assert!(
            wait_until(Duration::from_secs(10), || !running(b"sleep\x003600\x00")),
            "the master command outlived the lab"
        );
        if signal == libc::SIGKILL {
            // Nothing could clean up: the next lab sweeps the namespace of the dead one.
            assert!(namespaces().contains(&ns), "a SIGKILLed lab cannot remove {ns} itself");
            let out = lab(Sim::Drive(&[]), &["true"], &[]);
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        }
        assert!(
            wait_until(Duration::from_secs(10), || !namespaces().contains(&ns)),
            "{ns} left after signal {signal}"
        );
    }
}

#[test]
fn bad_input_is_one_line_and_exit_code_2() {
    let sim = env!("CARGO_BIN_EXE_ecat-drive-sim");
    let cases: &[(&[&str], &str)] = &[
        (&["--iface", "x", "--drop-every", "1"], "--drop-every = 1 (must be >= 2)"),
        (&["--iface", "x", "--fault-at-step", "5", "--fault-code", "0"], "--fault-code"),
        (&["--iface", "x", "--fault-code", "0x2310"], "--fault-code needs --fault-at-step"),
        (&["--iface", "x", "--scenario", "no-such-scenario"], "--scenario"),
        (&["--iface", "x", "--fifo-priority", "120"], "--fifo-priority = 120 (must be 1..=99)"),
        (&["--iface", "no-such-if0"], "--iface = no-such-if0: no such network interface"),
    ];
    for (args, expected) in cases {
        let out = Command::new(sim).args(*args).output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{args:?}: one line: {stderr}");
        assert!(stderr.contains(expected), "{args:?}: {stderr}");
    }
    let out = Command::new(env!("CARGO_BIN_EXE_ecat-lab")).args(["--sim"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
}
