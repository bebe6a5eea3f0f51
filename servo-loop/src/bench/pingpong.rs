//! The raw ping-pong between two processes: `StateSample`-sized messages (128 B) out,
//! `CommandSample`-sized ones (160 B) back, one in flight at a time, back to back.
//!
//! - iceoryx2: the loop's own services and QoS (`common::service`), zero-copy; busy-poll (as the
//!   plant polls for its command) or an iceoryx2 event after each sample (as the controller's
//!   `event` strategy sleeps on). Each side loans its next sample while it waits
//!   ([`LoanedPublisher`]), as the loop's processes do: the round trip is the transport's best.
//! - Unix domain stream socket, the transport baseline: the same bytes copied through the
//!   kernel; busy-poll (non-blocking reads) or blocking reads.
//!
//! The ping is the plant's side (it stamps the send and the answer with `CLOCK_MONOTONIC`), the
//! echo the controller's. Port creation follows the loop's start-up order (`common::service`).

use super::peer::{announce_ready, rt_items, Parent, PeerError, PeerResult, RtArgs, Transport};
use super::stats::{histogram, record, Dist};
use common::rt::{apply_rt, monotonic_ns};
use common::sample::{CommandSample, Flags, StateSample};
use common::service::{
    LoanedPublisher, NodeCreateError, PeerCounts, PeersWaitError, PortCreateError, PortIoError,
    PublisherConnectError, ServiceNames, ServiceNamesCreateError, ServiceOpenError, ServoNode, SetupError,
    CONTROLLER_BUFFER_SIZE,
};
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::time::{Duration, Instant};

/// The axis of the bench's services (under a prefix of its own).
const AXIS: &str = "x";
/// A round trip not answered within this is lost (and the next one started).
const ROUND_TRIP_TIMEOUT: Duration = Duration::from_millis(100);
/// More lost round trips than this and the ping-pong gives up.
const MAX_LOST: u64 = 1_000;
/// How long either side waits for the other at start-up.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(30);
/// An echo that hears nothing for this long gives up.
const IDLE_LIMIT: Duration = Duration::from_secs(60);
/// Bytes of a ping (a `StateSample`) and of an answer (a `CommandSample`).
const PING_BYTES: usize = core::mem::size_of::<StateSample>();
const ANSWER_BYTES: usize = core::mem::size_of::<CommandSample>();

/// Why the iceoryx2 side of a ping-pong failed.
#[derive(Debug, thiserror::Error)]
pub enum IoxError {
    /// The prefix is not a service name.
    #[error(transparent)]
    Names(#[from] ServiceNamesCreateError),
    /// Start-up failed: node, services, ports, or the other side did not appear.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// A call of the round trip failed.
    #[error(transparent)]
    Io(#[from] PortIoError),
}

macro_rules! iox_from {
    ($($t:ty => $via:ty),*) => {$(
        impl From<$t> for PeerError {
            fn from(e: $t) -> Self {
                Self::Iox(<$via>::from(e).into())
            }
        }
    )*};
}
iox_from!(
    ServiceNamesCreateError => ServiceNamesCreateError,
    NodeCreateError => SetupError,
    ServiceOpenError => SetupError,
    PortCreateError => SetupError,
    PublisherConnectError => SetupError,
    PeersWaitError => SetupError,
    PortIoError => PortIoError
);

fn io(what: &'static str) -> impl FnOnce(std::io::Error) -> PeerError {
    move |source| PeerError::Io { what, source }
}

/// The echo side: answers every ping until the ping ends (or is gone).
pub fn echo(rt: &RtArgs, transport: Transport, endpoint: &str) -> Result<(), PeerError> {
    let report = apply_rt(&rt.settings());
    let items = rt_items("echo", &report);
    match transport {
        Transport::IoxBusy | Transport::IoxEvent => {
            iox_echo(&items, endpoint, transport == Transport::IoxEvent)
        }
        Transport::UdsBusy | Transport::UdsBlocking => {
            uds_echo(&items, endpoint, transport == Transport::UdsBusy)
        }
    }
}

/// The ping side: `warmup` round trips, then `round_trips` measured.
pub fn ping(
    rt: &RtArgs,
    transport: Transport,
    endpoint: &str,
    round_trips: u64,
    warmup: u64,
) -> Result<PeerResult, PeerError> {
    let report = apply_rt(&rt.settings());
    let items = rt_items("ping", &report);
    let mut m = Measure::new(round_trips, warmup);
    match transport {
        Transport::IoxBusy | Transport::IoxEvent => {
            iox_ping(&items, endpoint, transport == Transport::IoxEvent, &mut m)?
        }
        Transport::UdsBusy | Transport::UdsBlocking => {
            uds_ping(&items, endpoint, transport == Transport::UdsBusy, &mut m)?
        }
    }
    Ok(PeerResult {
        rt: items,
        dist: Dist::of(&m.h, Some(m.max)),
        lost: m.lost,
        stale: m.stale,
        overrun_periods: 0,
    })
}

/// The round trips of one ping-pong.
struct Measure {
    h: hdrhistogram::Histogram<u64>,
    max: u64,
    lost: u64,
    stale: u64,
    round_trips: u64,
    warmup: u64,
}

impl Measure {
    fn new(round_trips: u64, warmup: u64) -> Self {
        Self { h: histogram(), max: 0, lost: 0, stale: 0, round_trips, warmup }
    }

    fn total(&self) -> u64 {
        self.warmup + self.round_trips
    }

    /// The outcome of round trip `seq` (1-based): its time, or lost.
    #[inline]
    fn done(&mut self, seq: u64, round_trip_ns: Option<u64>) -> Result<(), PeerError> {
        if seq <= self.warmup {
            return Ok(());
        }
        match round_trip_ns {
            Some(ns) => {
                record(&mut self.h, ns);
                self.max = self.max.max(ns);
            }
            None => self.lost += 1,
        }
        if self.lost > MAX_LOST {
            return Err(PeerError::Protocol(format!(
                "{} round trips lost (none answered within {ROUND_TRIP_TIMEOUT:?})",
                self.lost
            )));
        }
        Ok(())
    }
}

fn iox_ping(
    items: &[monitor::report::RtItem],
    prefix: &str,
    event: bool,
    m: &mut Measure,
) -> Result<(), PeerError> {
    let names = ServiceNames::new(prefix, AXIS)?;
    let node = ServoNode::create("bench-ping")?;
    let services = node.open_services(&names)?;
    // The plant's order: command subscriber (and listener), wait for the echo, then the state
    // publisher, then the notifier (service/mod.rs: created after the handshake).
    let commands = services.command_subscriber(CONTROLLER_BUFFER_SIZE)?;
    let listener = if event { Some(services.command_listener()?) } else { None };
    announce_ready(items)?;
    let need = PeerCounts { state_subscribers: 1, command_publishers: 1, ..PeerCounts::NONE };
    let mut states =
        LoanedPublisher::new(services.connect_state_publisher(need, Instant::now() + CONNECT_TIMEOUT)?);
    let notifier = if event { Some(services.state_notifier()?) } else { None };
    let timeout_ns = ROUND_TRIP_TIMEOUT.as_nanos() as u64;
    let mut seq = 0u64;
    let outcome = loop {
        if seq >= m.total() {
            break Ok(());
        }
        seq += 1;
        let mut state = StateSample::zeroed();
        state.seq = seq;
        state.t_sim_s = seq as f64 * 1e-4;
        // Loaned ahead and stamped just before the write, as the plant's state: the loop's
        // io_latency and this round trip start at the same point.
        let mut t0 = 0;
        states.send(state, |state| {
            t0 = monotonic_ns();
            state.t_publish_ns = t0;
        })?;
        if let Some(n) = &notifier {
            n.notify()?;
        }
        states.prepare()?;
        let mut polls = 0u32;
        let answer = loop {
            match commands.receive()? {
                Some(cmd) if cmd.seq == seq => break Some(monotonic_ns() - t0),
                Some(_) => {
                    m.stale += 1;
                    continue;
                }
                None => {}
            }
            if let Some(l) = &listener {
                l.timed_wait(ROUND_TRIP_TIMEOUT)?;
                if monotonic_ns() - t0 > timeout_ns {
                    break None;
                }
            } else {
                polls = polls.wrapping_add(1);
                if polls.is_multiple_of(1024) && monotonic_ns() - t0 > timeout_ns {
                    break None;
                }
                core::hint::spin_loop();
            }
        };
        if let Err(e) = m.done(seq, answer) {
            break Err(e);
        }
    };
    // The echo ends on it (or on noticing we are gone).
    let mut end = StateSample::zeroed();
    end.seq = seq + 1;
    end.flags = Flags::END_OF_RUN;
    if states.send(end, |_| {}).is_ok() {
        if let Some(n) = &notifier {
            let _ = n.notify();
        }
    }
    outcome
}

fn iox_echo(items: &[monitor::report::RtItem], prefix: &str, event: bool) -> Result<(), PeerError> {
    let names = ServiceNames::new(prefix, AXIS)?;
    let node = ServoNode::create("bench-echo")?;
    let services = node.open_services(&names)?;
    // The controller's order: state subscriber, listener, then the command publisher the ping
    // waits for (which proves the ports before it are registered).
    let states = services.state_subscriber(CONTROLLER_BUFFER_SIZE)?;
    let listener = if event { Some(services.state_listener()?) } else { None };
    let mut commands = LoanedPublisher::new(services.command_publisher()?);
    announce_ready(items)?;
    services.wait_for_peers(
        PeerCounts { state_publishers: 1, ..PeerCounts::NONE },
        Instant::now() + CONNECT_TIMEOUT,
    )?;
    let notifier = if event { Some(services.command_notifier()?) } else { None };
    let parent = Parent::now();
    let mut idle = 0u32;
    let mut idle_since: Option<Instant> = None;
    loop {
        let mut answered = false;
        while let Some(sample) = states.receive()? {
            let rx_ns = monotonic_ns();
            let state = *sample;
            drop(sample);
            if state.flags.contains(Flags::END_OF_RUN) {
                return Ok(());
            }
            let mut cmd = CommandSample::zeroed();
            cmd.seq = state.seq;
            cmd.t_sim_s = state.t_sim_s;
            cmd.t_state_rx_ns = rx_ns;
            commands.send(cmd, |cmd| cmd.t_publish_ns = monotonic_ns())?;
            if let Some(n) = &notifier {
                n.notify()?;
            }
            commands.prepare()?;
            answered = true;
        }
        if answered {
            idle = 0;
            idle_since = None;
            continue;
        }
        let check = if let Some(l) = &listener {
            l.timed_wait(Duration::from_secs(1))?;
            true
        } else {
            idle = idle.wrapping_add(1);
            core::hint::spin_loop();
            idle.is_multiple_of(65_536)
        };
        if check {
            if parent.is_gone() {
                return Err(PeerError::Protocol("the bench is gone".into()));
            }
            if idle_since.get_or_insert_with(Instant::now).elapsed() > IDLE_LIMIT {
                return Err(PeerError::Protocol(format!("no ping for {IDLE_LIMIT:?}")));
            }
        }
    }
}

/// Reads exactly `buf.len()` bytes; `Ok(false)` on a clean end of stream before the first byte,
/// `Ok(true)` when read; a non-blocking stream is polled, a blocking one waits (a read timeout
/// set on it ends the wait with `WouldBlock`/`TimedOut`, passed to `on_timeout`).
fn read_full(
    stream: &mut UnixStream,
    buf: &mut [u8],
    mut on_timeout: impl FnMut() -> Result<(), PeerError>,
) -> Result<bool, PeerError> {
    let mut n = 0;
    let mut polls = 0u32;
    while n < buf.len() {
        match stream.read(&mut buf[n..]) {
            Ok(0) if n == 0 => return Ok(false),
            Ok(0) => return Err(PeerError::Protocol("the stream ended mid-message".into())),
            Ok(k) => n += k,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                polls = polls.wrapping_add(1);
                if polls.is_multiple_of(1024) || stream.read_timeout().ok().flatten().is_some() {
                    on_timeout()?;
                }
                core::hint::spin_loop();
            }
            Err(source) => return Err(PeerError::Io { what: "socket read", source }),
        }
    }
    Ok(true)
}

fn write_full(stream: &mut UnixStream, buf: &[u8]) -> Result<(), PeerError> {
    let mut n = 0;
    while n < buf.len() {
        match stream.write(&buf[n..]) {
            Ok(k) => n += k,
            Err(e) if matches!(e.kind(), ErrorKind::Interrupted | ErrorKind::WouldBlock) => {
                core::hint::spin_loop()
            }
            Err(source) => return Err(PeerError::Io { what: "socket write", source }),
        }
    }
    Ok(())
}

fn uds_echo(items: &[monitor::report::RtItem], path: &str, busy: bool) -> Result<(), PeerError> {
    let _ = std::fs::remove_file(path);
    let listener = UnixListener::bind(path).map_err(io("bind the socket"))?;
    announce_ready(items)?;
    listener.set_nonblocking(true).map_err(io("socket option"))?;
    let until = Instant::now() + CONNECT_TIMEOUT;
    let mut stream = loop {
        match listener.accept() {
            Ok((stream, _)) => break stream,
            Err(e) if e.kind() == ErrorKind::WouldBlock && Instant::now() < until => {
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(source) => return Err(PeerError::Io { what: "accept the ping", source }),
        }
    };
    let _ = std::fs::remove_file(path);
    stream.set_nonblocking(busy).map_err(io("socket option"))?;
    if !busy {
        stream.set_read_timeout(Some(Duration::from_secs(1))).map_err(io("socket option"))?;
    }
    let parent = Parent::now();
    let mut idle_since: Option<Instant> = None;
    let mut ping = [0u8; PING_BYTES];
    let mut answer = [0u8; ANSWER_BYTES];
    loop {
        let got = read_full(&mut stream, &mut ping, || {
            if parent.is_gone() {
                return Err(PeerError::Protocol("the bench is gone".into()));
            }
            if idle_since.get_or_insert_with(Instant::now).elapsed() > IDLE_LIMIT {
                return Err(PeerError::Protocol(format!("no ping for {IDLE_LIMIT:?}")));
            }
            Ok(())
        })?;
        if !got {
            return Ok(());
        }
        idle_since = None;
        answer[..8].copy_from_slice(&ping[..8]);
        write_full(&mut stream, &answer)?;
    }
}

fn uds_ping(
    items: &[monitor::report::RtItem],
    path: &str,
    busy: bool,
    m: &mut Measure,
) -> Result<(), PeerError> {
    announce_ready(items)?;
    let until = Instant::now() + CONNECT_TIMEOUT;
    let mut stream = loop {
        match UnixStream::connect(path) {
            Ok(s) => break s,
            Err(e)
                if matches!(e.kind(), ErrorKind::NotFound | ErrorKind::ConnectionRefused)
                    && Instant::now() < until =>
            {
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(source) => return Err(PeerError::Io { what: "connect to the echo", source }),
        }
    };
    stream.set_nonblocking(busy).map_err(io("socket option"))?;
    if !busy {
        stream.set_read_timeout(Some(ROUND_TRIP_TIMEOUT)).map_err(io("socket option"))?;
    }
    let timeout_ns = ROUND_TRIP_TIMEOUT.as_nanos() as u64;
    let mut ping = [0u8; PING_BYTES];
    let mut answer = [0u8; ANSWER_BYTES];
    for seq in 1..=m.total() {
        ping[..8].copy_from_slice(&seq.to_le_bytes());
        let t0 = monotonic_ns();
        write_full(&mut stream, &ping)?;
        let rtt = loop {
            let mut timed_out = false;
            let got = read_full(&mut stream, &mut answer, || {
                if monotonic_ns() - t0 > timeout_ns {
                    timed_out = true;
                    return Err(PeerError::Protocol(String::new()));
                }
                Ok(())
            });
            match got {
                Ok(true) => {}
                Ok(false) => return Err(PeerError::Protocol("the echo closed the socket".into())),
                Err(_) if timed_out => break None,
                Err(e) => return Err(e),
            }
            let mut answered = [0u8; 8];
            answered.copy_from_slice(&answer[..8]);
            if u64::from_le_bytes(answered) == seq {
                break Some(monotonic_ns() - t0);
            }
            m.stale += 1;
        };
        m.done(seq, rtt)?;
    }
    // Closing the stream ends the echo.
    Ok(())
}
