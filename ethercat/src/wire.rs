//! The master's wire for ethercrab: one thread that sends the frames ethercrab queues and hands
//! it the answers, on this crate's raw socket ([`crate::socket::RawSocket`]).
//!
//! Why not ethercrab's own `tx_rx_task`: a frame answered after ethercrab gave up on it (its
//! timeout released the slot) makes its task return an error and stop, which ends the bus for
//! good. A cyclic master that times a frame out within its period sees such a late answer
//! whenever the host stalls; here it is counted ([`Wire::late`]) and dropped, and the bus goes
//! on.
//!
//! The thread sleeps in `ppoll` on the socket and an eventfd; ethercrab's waker (a frame is
//! ready to send) writes the eventfd. After start-up nothing here allocates.
#![allow(unsafe_code, reason = "eventfd, ppoll, read and write are libc calls")]

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::task::{Wake, Waker};

use ethercrab::error::Error;
use ethercrab::{PduRx, PduTx, ReceiveAction};

use crate::socket::{RawSocket, MAX_FRAME};

/// The longest sleep with nothing to do (the stop flag is looked at this often).
const IDLE_NS: i64 = 10_000_000;
/// After a refused send, the wait before the next try.
const RETRY_NS: i64 = 1_000_000;

/// What the wire thread counts, shared with the loop.
#[derive(Debug, Default)]
pub struct Wire {
    /// Frames sent.
    pub sent: AtomicU64,
    /// Answers ethercrab took.
    pub answered: AtomicU64,
    /// Answers to frames ethercrab had given up on (dropped).
    pub late: AtomicU64,
    /// Sends the socket refused (each tried again 1 ms later).
    pub send_errors: AtomicU64,
    /// Set to end the thread.
    pub stop: AtomicBool,
}

/// Ethercrab's "a frame is ready" waker: one write to the eventfd the thread polls.
struct Notify(OwnedFd);

impl Wake for Notify {
    fn wake(self: Arc<Self>) {
        self.wake_by_ref();
    }
    fn wake_by_ref(self: &Arc<Self>) {
        let one = 1u64.to_ne_bytes();
        // SAFETY: writes 8 readable bytes to an eventfd we own; a full counter (EAGAIN) is
        // already a pending wake-up.
        let _ = unsafe { libc::write(self.0.as_raw_fd(), one.as_ptr().cast(), one.len()) };
    }
}

/// Runs the wire on `socket` until `wire.stop` or a socket error (returned). Call it on a
/// thread of its own.
pub fn run(
    socket: &RawSocket,
    mut tx: PduTx<'static>,
    mut rx: PduRx<'static>,
    wire: &Wire,
) -> io::Result<()> {
    // SAFETY: plain eventfd(2) call; the result is checked before use.
    let raw = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
    if raw < 0 {
        return Err(io::Error::last_os_error());
    }
    // SAFETY: `raw` is an eventfd we just opened and own alone.
    let notify = Arc::new(Notify(unsafe { OwnedFd::from_raw_fd(raw) }));
    let event_fd = notify.0.as_raw_fd();
    let waker = Waker::from(notify);
    let mut buf = [0u8; MAX_FRAME];
    let mut send_errors_seen = 0;
    tx.replace_waker(&waker);
    while !wire.stop.load(Ordering::Relaxed) {
        // A frame the socket refused (the link down, no buffer) goes back to ethercrab's
        // queue: the next try is after the poll below, not at once (no spin at SCHED_FIFO).
        while let Some(frame) = tx.next_sendable_frame() {
            let sent = frame.send_blocking(|bytes| {
                socket.send(bytes).map(|()| bytes.len()).map_err(|_| Error::SendFrame)
            });
            match sent {
                Ok(_) => {
                    wire.sent.fetch_add(1, Ordering::Relaxed);
                }
                Err(_) => {
                    wire.send_errors.fetch_add(1, Ordering::Relaxed);
                    break;
                }
            }
        }
        let mut fds = [
            libc::pollfd { fd: socket.raw_fd(), events: libc::POLLIN, revents: 0 },
            libc::pollfd { fd: event_fd, events: libc::POLLIN, revents: 0 },
        ];
        let refused = wire.send_errors.load(Ordering::Relaxed) != send_errors_seen;
        send_errors_seen = wire.send_errors.load(Ordering::Relaxed);
        let ts = libc::timespec { tv_sec: 0, tv_nsec: if refused { RETRY_NS } else { IDLE_NS } };
        // SAFETY: two valid pollfds, a valid timespec, no signal mask change.
        let rc = unsafe { libc::ppoll(fds.as_mut_ptr(), 2, &ts, std::ptr::null()) };
        if rc < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        if fds[1].revents & libc::POLLIN != 0 {
            let mut count = [0u8; 8];
            // SAFETY: reads 8 bytes into a buffer of 8 from our eventfd (non-blocking).
            let _ = unsafe { libc::read(event_fd, count.as_mut_ptr().cast(), count.len()) };
            tx.replace_waker(&waker);
        }
        // POLLERR (the link went down): the receive below returns the socket's error, and
        // the thread ends with it.
        if fds[0].revents & (libc::POLLERR | libc::POLLHUP) != 0 {
            // A pending socket error (the link went down): read it, which clears it (else
            // ppoll would return at once, forever); the link down ends the thread.
            let mut err: libc::c_int = 0;
            let mut len = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
            // SAFETY: SO_ERROR writes one c_int into `err`, its size in `len`.
            let rc = unsafe {
                libc::getsockopt(
                    socket.raw_fd(),
                    libc::SOL_SOCKET,
                    libc::SO_ERROR,
                    (&mut err as *mut libc::c_int).cast(),
                    &mut len,
                )
            };
            if rc < 0 {
                return Err(io::Error::last_os_error());
            }
            if err != 0 || fds[0].revents & libc::POLLHUP != 0 {
                return Err(io::Error::from_raw_os_error(if err != 0 { err } else { libc::ENETDOWN }));
            }
        }
        if fds[0].revents & libc::POLLIN != 0 {
            // Every frame that is there now (the socket said at least one).
            while let Some(n) = socket.recv(&mut buf, 0)? {
                match rx.receive_frame(&buf[..n]) {
                    Ok(ReceiveAction::Processed) => {
                        wire.answered.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(ReceiveAction::Ignored) => {}
                    Err(_) => {
                        wire.late.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }
    }
    Ok(())
}
