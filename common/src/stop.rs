//! A stop request from SIGINT or SIGTERM, read by the loops once per period.
//!
//! The handler only stores to an atomic (async-signal-safe); the loop sees it at its next
//! check, goes safe, and writes what it recorded. A second signal exits at once.
#![allow(unsafe_code, reason = "installs the SIGINT/SIGTERM handler and calls _exit from it")]

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_signal: libc::c_int) {
    if STOP.swap(true, Ordering::SeqCst) {
        // Second signal: the user insists. _exit is async-signal-safe.
        // SAFETY: _exit has no preconditions.
        unsafe { libc::_exit(130) };
    }
}

/// Installs the SIGINT/SIGTERM handler (idempotent).
pub fn install() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only touches an atomic and calls _exit, both async-signal-safe.
        unsafe { libc::signal(signal, handler) };
    }
}

/// Whether a stop was requested.
#[inline]
pub fn requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// Requests a stop from inside the process (tests, fault paths).
pub fn request() {
    STOP.store(true, Ordering::SeqCst);
}
