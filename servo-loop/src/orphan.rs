//! No orphaned loops: a process a launcher starts (`servo-loop run`, `conform`, `faults`,
//! `bench`, the test harness) ends, safely, when its launcher dies — even by SIGKILL, when the
//! launcher can do nothing.
//!
//! The kernel does it: `PR_SET_PDEATHSIG` sends the child SIGTERM the moment its parent dies,
//! and SIGTERM is every loop process's ordinary stop (`common::stop`): the driver puts out zero
//! volts and publishes its `END_OF_RUN` state, the controller and the monitor finish on it and
//! the monitor writes its report — within [`common::timeouts::ORPHAN_EXIT_LIMIT`].
//! Launchers call it through [`crate::child::Child`], which also kills a child it is done with.
//!
//! One caveat of the kernel's: "parent" is the *thread* that spawned the child. Spawn loop
//! processes from a thread that lives as long as they do (the main thread, or the test's own).
#![allow(unsafe_code, reason = "pre_exec runs prctl and getppid in the child between fork and exec")]

use std::os::unix::process::CommandExt;
use std::process::Command;

/// Makes the child `cmd` will start get SIGTERM when this process (the spawning thread) dies;
/// a child whose parent died before the setting took effect exits at once, before `exec`.
pub fn end_with_parent(cmd: &mut Command) -> &mut Command {
    // The parent's pid, taken before the fork: the child compares it with its own parent's.
    let parent = libc::pid_t::try_from(std::process::id()).unwrap_or(0);
    // SAFETY: runs in the child between fork and exec; prctl, getppid and _exit are
    // async-signal-safe and touch no memory of the parent.
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong, 0, 0, 0) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent died between fork and prctl: its death signal will never come.
            if libc::getppid() != parent {
                libc::_exit(1);
            }
            Ok(())
        })
    }
}
