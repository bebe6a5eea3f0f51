//! The wire: an AF_PACKET raw socket for EtherType 0x88A4 bound to one interface, a pcapng
//! writer for what crosses it, and the serve loop that hands each frame to the [`Esc`] and
//! sends it back — with the faults a test may ask for on the way.
//!
//! After start-up nothing here allocates: one receive buffer, reused; the capture writes into
//! a buffer sized at open.
#![allow(unsafe_code, reason = "AF_PACKET sockets, ppoll and clock_gettime are libc calls")]

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::app::{AlState, Application};
use crate::esc::Esc;
use crate::frame::{self, DATAGRAM_HEADER, WKC_LEN};

/// The largest Ethernet frame without FCS (EtherCAT frames have no VLAN tag here).
pub const MAX_FRAME: usize = 1514;

/// CLOCK_MONOTONIC in ns: the ESC's local time.
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// CLOCK_REALTIME in ns (capture timestamps).
pub fn realtime_ns() -> u64 {
    clock_ns(libc::CLOCK_REALTIME)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; both clocks exist on every Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A raw socket that sends and receives EtherCAT frames on one interface.
#[derive(Debug)]
pub struct RawSocket {
    fd: OwnedFd,
    ifindex: i32,
}

/// `--iface` names a network interface of this host (its index is what a socket binds to), or
/// the one-line input error (exit 2) both the driver and the emulator give.
pub fn require_interface(iface: &str) -> Result<(), common::exit::InputError> {
    // SAFETY: `name` is a valid NUL-terminated string for the call's duration.
    let exists =
        std::ffi::CString::new(iface).is_ok_and(|name| unsafe { libc::if_nametoindex(name.as_ptr()) } != 0);
    if exists {
        Ok(())
    } else {
        Err(common::exit::InputError(format!(
            "--iface = {iface}: no such network interface (`ip link` lists them)"
        )))
    }
}

impl RawSocket {
    /// Opens a socket for EtherType 0x88A4 on `iface`, in promiscuous mode (a SubDevice takes
    /// every EtherCAT frame, whatever its destination address). Needs CAP_NET_RAW.
    pub fn open(iface: &str) -> io::Result<Self> {
        let name = std::ffi::CString::new(iface)
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "interface name contains a NUL byte"))?;
        // SAFETY: `name` is a valid NUL-terminated string for the call's duration.
        let ifindex = unsafe { libc::if_nametoindex(name.as_ptr()) } as i32;
        if ifindex == 0 {
            return Err(io::Error::new(io::ErrorKind::NotFound, format!("no network interface {iface:?}")));
        }
        let proto = frame::ETHERTYPE.to_be();
        // SAFETY: plain socket(2) call; the result is checked before use.
        let raw =
            unsafe { libc::socket(libc::AF_PACKET, libc::SOCK_RAW | libc::SOCK_CLOEXEC, i32::from(proto)) };
        if raw < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: `raw` is a socket we just opened and own alone.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        // SAFETY: sockaddr_ll is plain data; all-zero is a valid value before we fill it.
        let mut addr: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        addr.sll_family = libc::AF_PACKET as u16;
        addr.sll_protocol = proto;
        addr.sll_ifindex = ifindex;
        // SAFETY: `addr` is a valid sockaddr_ll and its size is passed with it.
        let rc = unsafe {
            libc::bind(
                fd.as_raw_fd(),
                (&addr as *const libc::sockaddr_ll).cast(),
                std::mem::size_of::<libc::sockaddr_ll>() as u32,
            )
        };
        if rc < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: packet_mreq is plain data; zeroed then filled.
        let mut mreq: libc::packet_mreq = unsafe { std::mem::zeroed() };
        mreq.mr_ifindex = ifindex;
        mreq.mr_type = libc::PACKET_MR_PROMISC as u16;
        // SAFETY: a valid packet_mreq and its size.
        let rc = unsafe {
            libc::setsockopt(
                fd.as_raw_fd(),
                libc::SOL_PACKET,
                libc::PACKET_ADD_MEMBERSHIP,
                (&mreq as *const libc::packet_mreq).cast(),
                std::mem::size_of::<libc::packet_mreq>() as u32,
            )
        };
        if rc < 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(Self { fd, ifindex })
    }

    /// The interface's index.
    pub fn ifindex(&self) -> i32 {
        self.ifindex
    }

    /// The socket's file descriptor (to poll it with others).
    pub fn raw_fd(&self) -> i32 {
        self.fd.as_raw_fd()
    }

    /// Waits up to `timeout_ns` for a frame and receives it into `buf`: its length, or `None`
    /// on timeout (or a signal). Frames this host sent are skipped.
    pub fn recv(&self, buf: &mut [u8], timeout_ns: u64) -> io::Result<Option<usize>> {
        let mut pfd = libc::pollfd { fd: self.fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        let ts = libc::timespec {
            tv_sec: (timeout_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (timeout_ns % 1_000_000_000) as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
        let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if rc < 0 {
            let e = io::Error::last_os_error();
            return if e.kind() == io::ErrorKind::Interrupted { Ok(None) } else { Err(e) };
        }
        if rc == 0 {
            return Ok(None);
        }
        // SAFETY: sockaddr_ll is plain data.
        let mut from: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        let mut from_len = std::mem::size_of::<libc::sockaddr_ll>() as libc::socklen_t;
        // SAFETY: `buf` is writable for its length; `from` and `from_len` describe a valid
        // sockaddr_ll; MSG_DONTWAIT since poll said a frame is there.
        let n = unsafe {
            libc::recvfrom(
                self.fd.as_raw_fd(),
                buf.as_mut_ptr().cast(),
                buf.len(),
                libc::MSG_DONTWAIT,
                (&mut from as *mut libc::sockaddr_ll).cast(),
                &mut from_len,
            )
        };
        if n < 0 {
            let e = io::Error::last_os_error();
            return match e.kind() {
                io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted => Ok(None),
                _ => Err(e),
            };
        }
        if from.sll_pkttype == libc::PACKET_OUTGOING {
            return Ok(None);
        }
        Ok(Some(n as usize))
    }

    /// Sends one frame.
    pub fn send(&self, frame: &[u8]) -> io::Result<()> {
        // SAFETY: `frame` is readable for its length; the socket is bound to an interface.
        let n = unsafe { libc::send(self.fd.as_raw_fd(), frame.as_ptr().cast(), frame.len(), 0) };
        if n < 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(())
    }
}

/// A pcapng file (one Ethernet interface, ns timestamps, each packet's direction), as
/// Wireshark and tshark read it.
#[derive(Debug)]
pub struct Pcapng {
    out: BufWriter<File>,
}

impl Pcapng {
    /// Creates `path` and writes the section and interface headers.
    pub fn create(path: &Path) -> io::Result<Self> {
        let mut out = BufWriter::with_capacity(1 << 16, File::create(path)?);
        // Section header block: byte-order magic, version 1.0, section length unknown.
        let mut shb = [0u8; 28];
        shb[0..4].copy_from_slice(&0x0A0D_0D0Au32.to_le_bytes());
        shb[4..8].copy_from_slice(&28u32.to_le_bytes());
        shb[8..12].copy_from_slice(&0x1A2B_3C4Du32.to_le_bytes());
        shb[12..14].copy_from_slice(&1u16.to_le_bytes());
        shb[16..24].copy_from_slice(&(-1i64).to_le_bytes());
        shb[24..28].copy_from_slice(&28u32.to_le_bytes());
        out.write_all(&shb)?;
        // Interface description block: Ethernet, snaplen 65535, if_tsresol = 9 (ns).
        let mut idb = [0u8; 32];
        idb[0..4].copy_from_slice(&1u32.to_le_bytes());
        idb[4..8].copy_from_slice(&32u32.to_le_bytes());
        idb[8..10].copy_from_slice(&1u16.to_le_bytes());
        idb[12..16].copy_from_slice(&65535u32.to_le_bytes());
        idb[16..18].copy_from_slice(&9u16.to_le_bytes());
        idb[18..20].copy_from_slice(&1u16.to_le_bytes());
        idb[20] = 9;
        // 21..24 padding, 24..28 end of options (zero)
        idb[28..32].copy_from_slice(&32u32.to_le_bytes());
        out.write_all(&idb)?;
        Ok(Self { out })
    }

    /// Appends one packet at `realtime_ns`, `inbound` (received) or outbound (sent).
    pub fn packet(&mut self, frame: &[u8], realtime_ns: u64, inbound: bool) -> io::Result<()> {
        let padded = frame.len().div_ceil(4) * 4;
        // header 28 + data + epb_flags option (4 + 4) + end of options (4) + length 4
        let total = (28 + padded + 8 + 4 + 4) as u32;
        let mut head = [0u8; 28];
        head[0..4].copy_from_slice(&6u32.to_le_bytes());
        head[4..8].copy_from_slice(&total.to_le_bytes());
        head[12..16].copy_from_slice(&((realtime_ns >> 32) as u32).to_le_bytes());
        head[16..20].copy_from_slice(&(realtime_ns as u32).to_le_bytes());
        head[20..24].copy_from_slice(&(frame.len() as u32).to_le_bytes());
        head[24..28].copy_from_slice(&(frame.len() as u32).to_le_bytes());
        self.out.write_all(&head)?;
        self.out.write_all(frame)?;
        self.out.write_all(&[0u8; 3][..padded - frame.len()])?;
        let flags: u32 = if inbound { 1 } else { 2 };
        let mut tail = [0u8; 16];
        tail[0..2].copy_from_slice(&2u16.to_le_bytes());
        tail[2..4].copy_from_slice(&4u16.to_le_bytes());
        tail[4..8].copy_from_slice(&flags.to_le_bytes());
        tail[12..16].copy_from_slice(&total.to_le_bytes());
        self.out.write_all(&tail)
    }

    /// Writes out what is buffered.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

/// Faults the serve loop injects. Drops and short working counters are counted in the frames
/// that arrive while the device is in OP (the cyclic traffic a fieldbus fault disturbs; start-up
/// stays clean, so every master reaches OP first); the silent link in all frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Faults {
    /// Every Nth frame in OP is dropped: neither processed nor answered (lost on the wire).
    pub drop_every: Option<u64>,
    /// Every Nth frame in OP is processed but its working counters are left as they arrived,
    /// as if the device had not taken part.
    pub short_wkc_every: Option<u64>,
    /// After N frames the link goes silent: nothing more is answered.
    pub silent_after: Option<u64>,
}

impl Faults {
    /// What to do with the `n`th frame (1-based), the `op`th of those in OP (0: not in OP).
    pub fn verdict(&self, n: u64, op: u64) -> Verdict {
        let hits = |every: Option<u64>| every.is_some_and(|e| e > 0 && op > 0 && op.is_multiple_of(e));
        if self.silent_after.is_some_and(|s| n > s) {
            Verdict::Silent
        } else if hits(self.drop_every) {
            Verdict::Drop
        } else if hits(self.short_wkc_every) {
            Verdict::ShortWkc
        } else {
            Verdict::Answer
        }
    }
}

/// What the serve loop does with one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Process and answer.
    Answer,
    /// Drop it.
    Drop,
    /// Process, answer with the working counters unchanged.
    ShortWkc,
    /// The link is silent.
    Silent,
}

/// What the serve loop counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServeStats {
    /// Frames received.
    pub received: u64,
    /// Frames answered.
    pub answered: u64,
    /// Frames dropped on request.
    pub dropped: u64,
    /// Frames answered with their working counters left short on request.
    pub short_wkc: u64,
    /// Frames not answered because the link was silent.
    pub silent: u64,
    /// Frames that were not well-formed EtherCAT (not answered).
    pub malformed: u64,
}

/// Most datagrams one frame's working counters are remembered for (the short-WKC fault).
const MAX_DATAGRAMS: usize = 64;

/// Serves frames on `sock` until `stop` is set: each frame is processed by `esc` at its
/// arrival time and sent back; between frames [`Esc::tick`] runs at the ESC's deadlines and
/// at least every `tick_ns`. `on_op` is called once, the first time the ESC is in OP (the
/// emulator marks its steady state there).
pub fn serve<A: Application>(
    esc: &mut Esc<A>,
    sock: &RawSocket,
    tick_ns: u64,
    faults: Faults,
    mut capture: Option<&mut Pcapng>,
    stop: &AtomicBool,
    mut on_op: impl FnMut(),
) -> io::Result<ServeStats> {
    let mut buf = [0u8; MAX_FRAME + 4];
    let mut wkcs = [0u16; MAX_DATAGRAMS];
    let mut stats = ServeStats::default();
    let mut next_tick = monotonic_ns();
    let mut reached_op = false;
    let mut op_frames = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let now = monotonic_ns();
        if now >= next_tick || esc.next_deadline().is_some_and(|d| now >= d) {
            esc.tick(now);
            next_tick = now + tick_ns;
        }
        let deadline = esc.next_deadline().map_or(next_tick, |d| d.min(next_tick));
        let timeout = deadline.saturating_sub(monotonic_ns()).clamp(1, 100_000_000);
        let Some(n) = sock.recv(&mut buf, timeout)? else { continue };
        let arrived = monotonic_ns();
        stats.received += 1;
        if let Some(c) = capture.as_deref_mut() {
            c.packet(&buf[..n], realtime_ns(), true)?;
        }
        if esc.state() == AlState::Op {
            op_frames += 1;
        }
        let op = if esc.state() == AlState::Op { op_frames } else { 0 };
        let verdict = faults.verdict(stats.received, op);
        match verdict {
            Verdict::Drop => {
                stats.dropped += 1;
                continue;
            }
            Verdict::Silent => {
                stats.silent += 1;
                continue;
            }
            Verdict::Answer | Verdict::ShortWkc => {}
        }
        if esc.next_deadline().is_some_and(|d| arrived >= d) {
            esc.tick(arrived);
        }
        let kept = if verdict == Verdict::ShortWkc { working_counters(&buf[..n], &mut wkcs) } else { 0 };
        if esc.process_frame(&mut buf[..n], arrived).is_err() {
            stats.malformed += 1;
            continue;
        }
        if verdict == Verdict::ShortWkc {
            restore_working_counters(&mut buf[..n], &wkcs[..kept]);
            stats.short_wkc += 1;
        }
        sock.send(&buf[..n])?;
        stats.answered += 1;
        if let Some(c) = capture.as_deref_mut() {
            c.packet(&buf[..n], realtime_ns(), false)?;
        }
        if !reached_op && esc.state() == AlState::Op {
            reached_op = true;
            on_op();
        }
    }
    if let Some(c) = capture {
        c.flush()?;
    }
    Ok(stats)
}

/// Set by SIGTERM, SIGINT or SIGHUP: the serve loop ends and the device reports.
pub static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::Relaxed);
}

/// Routes SIGTERM, SIGINT and SIGHUP to [`STOP`] (without SA_RESTART, so a waiting `ppoll`
/// returns at once).
pub fn stop_on_signals() {
    for sig in [libc::SIGTERM, libc::SIGINT, libc::SIGHUP] {
        // SAFETY: sigaction is plain data, zeroed then filled; the handler only stores to an
        // atomic, which is async-signal-safe.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

/// How a device process serves its interface.
#[derive(Debug, Clone, Default)]
pub struct DeviceOptions {
    /// The interface (one end of the lab's veth pair, or a NIC).
    pub iface: String,
    /// Longest time between two ticks of the application (its period in realtime), ns.
    pub tick_ns: u64,
    /// Faults to inject.
    pub faults: Faults,
    /// A pcapng file to record every frame in and out.
    pub capture: Option<std::path::PathBuf>,
    /// Station alias in the SII image (0 = none).
    pub alias: u16,
}

/// The environment variable naming a file the device creates once its socket is open (the
/// lab waits for it before it starts the master).
pub const READY_ENV: &str = "ECAT_READY_FILE";

/// A device process's life: opens the socket, serves `app` until SIGTERM/SIGINT (marking the
/// allocation counter's loop from the first OP to the end), then returns what was counted.
pub fn run_device<A: Application>(app: A, opts: &DeviceOptions) -> io::Result<(ServeStats, Esc<A>)> {
    stop_on_signals();
    let sock = RawSocket::open(&opts.iface)?;
    let mut capture = opts.capture.as_deref().map(Pcapng::create).transpose()?;
    let mut esc = Esc::new(app, opts.alias);
    if let Some(path) = std::env::var_os(READY_ENV) {
        std::fs::write(path, b"ready\n")?;
    }
    let stats = serve(&mut esc, &sock, opts.tick_ns.max(1), opts.faults, capture.as_mut(), &STOP, || {
        common::alloc_count::loop_started()
    })?;
    common::alloc_count::loop_finished();
    Ok((stats, esc))
}

/// The one line a device prints at exit: what it served.
pub fn summary<A: Application>(stats: &ServeStats, esc: &Esc<A>) -> String {
    let c = esc.counters();
    format!(
        "frames received {} answered {} dropped {} short-wkc {} silent {} malformed {}; \
         outputs {} mailboxes {} sync0 {} watchdog expiries {} (set to {} ns); state {:?} code {:#06x}",
        stats.received,
        stats.answered,
        stats.dropped,
        stats.short_wkc,
        stats.silent,
        stats.malformed,
        c.outputs,
        c.mailboxes,
        c.sync0,
        c.watchdog_expiries,
        esc.watchdog_ns().unwrap_or(0),
        esc.state(),
        esc.status_code()
    )
}

/// The working counters of a frame's datagrams, in order, into `out`: how many.
fn working_counters(frame: &[u8], out: &mut [u16]) -> usize {
    let mut k = 0;
    for_each_wkc(frame, |at| {
        if k < out.len() {
            out[k] = u16::from_le_bytes([frame[at], frame[at + 1]]);
            k += 1;
        }
    });
    k
}

fn restore_working_counters(frame: &mut [u8], wkcs: &[u16]) {
    let mut k = 0;
    let mut positions = [0usize; MAX_DATAGRAMS];
    for_each_wkc(frame, |at| {
        if k < positions.len() {
            positions[k] = at;
            k += 1;
        }
    });
    for (&at, &w) in positions[..k].iter().zip(wkcs) {
        frame[at..at + 2].copy_from_slice(&w.to_le_bytes());
    }
}

/// Calls `f` with the offset of each datagram's working counter.
fn for_each_wkc(frame: &[u8], mut f: impl FnMut(usize)) {
    let Ok((start, end)) = frame::datagrams_span(frame) else { return };
    let mut at = start;
    while let Ok(h) = frame::parse_header(frame, at, end) {
        let wkc_at = at + DATAGRAM_HEADER + h.len;
        f(wkc_at);
        at = wkc_at + WKC_LEN;
        if !h.more {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_verdicts() {
        let f = Faults { drop_every: Some(10), short_wkc_every: Some(4), silent_after: Some(25) };
        let v: Vec<Verdict> = (1..=30).map(|n| f.verdict(n, n)).collect();
        assert_eq!(v[3], Verdict::ShortWkc);
        assert_eq!(v[9], Verdict::Drop);
        assert_eq!(v[19], Verdict::Drop, "a drop wins over a short counter");
        assert_eq!(v[24], Verdict::Answer);
        assert!(v[25..].iter().all(|&x| x == Verdict::Silent));
        assert_eq!(Faults::default().verdict(7, 7), Verdict::Answer);
        assert_eq!(f.verdict(10, 0), Verdict::Answer, "outside OP only the silent link");
        assert_eq!(f.verdict(26, 0), Verdict::Silent);
    }

    #[test]
    fn short_wkc_restores_every_counter() {
        use crate::frame::{put_datagram, put_headers, Command, ECAT_HEADER, ETH_HEADER};
        let mut buf = [0u8; 100];
        let mut at = ETH_HEADER + ECAT_HEADER;
        at = put_datagram(&mut buf, at, Command::Brd, 0, 0, &[0; 2], true);
        buf[at - 2] = 5;
        at = put_datagram(&mut buf, at, Command::Lrw, 0, 0, &[0; 4], false);
        buf[at - 2] = 9;
        let n = put_headers(&mut buf, [0; 6], at - ETH_HEADER - ECAT_HEADER);
        let mut w = [0u16; MAX_DATAGRAMS];
        assert_eq!(working_counters(&buf[..n], &mut w), 2);
        assert_eq!(&w[..2], &[5, 9]);
        let first = ETH_HEADER + ECAT_HEADER + DATAGRAM_HEADER + 2;
        buf[first] = 6;
        restore_working_counters(&mut buf[..n], &w[..2]);
        assert_eq!(buf[first], 5);
    }
}
