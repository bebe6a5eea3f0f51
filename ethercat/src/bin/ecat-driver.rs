//! `ecat-driver`: the servo loop's driver on EtherCAT. An ethercrab MainDevice on `--iface`
//! that takes one CiA 402 drive to OP and "operation enabled" in cyclic synchronous torque
//! (CST), then speaks the driver contract (docs/driver-contract.md) through the driver kit:
//! each period's command becomes target torque, the drive's position, velocity, torque and
//! state become the state sample. `servo-loop run --driver "ecat-driver --iface IF"` and
//! `servo-loop conform --driver …` run it as any driver. Exit codes: 0 ok, 2 invalid input
//! (arguments, scenario, a drive that is not the one expected), 1 failure at run time (no
//! interface, no drive, the link gone silent).
//!
//! Per period (docs/ethercat.md, "ecat-driver"):
//! - **realtime**: at its deadline the kit reads: one frame (LRW; with DC the drive latched
//!   its inputs at Sync0) carries the outputs held and brings the inputs; the command, when it
//!   comes, goes out at once in a second frame (the contract applies a command on arrival).
//! - **lockstep**: one frame per period, the command's: the emulator runs one period per
//!   output write, and the inputs that come back are the next period's.
//!
//! A frame lost or answered with a short working counter is a lost period (counted, the last
//! inputs repeated); `loop.watchdog_periods` of them in a row and the drive's own SM watchdog
//! has cut the torque (the state says the drive is disabled); `--link-lost-ms` of them and the
//! driver goes safe and exits 1.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use common::cli::{LoopArgs, Mode};
use common::config::Scenario;
use common::driver::{run_driver, Driver, DriverOptions, Measurement};
use common::exit::{fail, InputError};
use common::sample::{DriveState, NONE};
use ethercat::cia402;
use ethercat::master::{
    drive_state, next_controlword, pack_outputs, sm_watchdog, CstInputs, Sensing, CIA402_PROFILE, RX_MAPPING,
    SUPPORTS_CST, TX_MAPPING,
};
use ethercat::units::Units;
use ethercrab::error::{Error as BusError, TimeoutError};
use ethercrab::std::ethercat_now;
use ethercrab::subdevice_group::{DcConfiguration, HasDc, NoDc, Op};
use ethercrab::{
    DcSync, DefaultLock, MainDevice, MainDeviceConfig, PduStorage, RegisterAddress, SubDeviceGroup,
    SubDeviceState, Timeouts,
};
use hdrhistogram::Histogram;

/// Counts allocations, so a run can prove its loop makes none (`common::alloc_count`).
#[global_allocator]
static ALLOC: common::alloc_count::CountingAllocator = common::alloc_count::CountingAllocator;

const PROCESS: &str = "ecat-driver";
const MAX_SUBDEVICES: usize = 16;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);
const MAX_FRAMES: usize = 16;
const PDI_LEN: usize = 256;
static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();

/// Start-up's patience for a frame, an EEPROM read (a VM stalls for tens of ms at times).
const STARTUP_PDU_TIMEOUT: Duration = Duration::from_millis(200);
/// How long the walk to "operation enabled" may take.
const ENABLE_TIMEOUT: Duration = Duration::from_secs(5);
/// Between two attempts to take a drive that fell to SAFE-OP back to OP.
const RECOVERY_EVERY: Duration = Duration::from_millis(100);
/// The SM watchdog in lockstep (ms): the kit gives the controller 5 s per answer.
const LOCKSTEP_WATCHDOG_MS: f64 = 6000.0;
/// AL control: OP with the error acknowledged.
const AL_OP_ACK: u16 = 0x0008 | 0x0010;

/// What the driver does with a drive in fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum FaultReset {
    /// Reset it at once (a rising edge of controlword bit 7) and walk back to enabled.
    Auto,
    /// Leave it in fault (0 V, the state says so) until the driver is restarted.
    Never,
}

#[derive(Parser, Debug)]
#[command(
    name = "ecat-driver",
    version,
    about = "servo-loop driver for a CiA 402 EtherCAT drive (ethercrab)"
)]
struct Args {
    #[command(flatten)]
    common: LoopArgs,
    /// The network interface of the EtherCAT segment (a dedicated NIC; needs CAP_NET_RAW).
    #[arg(long)]
    iface: String,
    /// Which SubDevice on the segment is the drive (0 = the first).
    #[arg(long, default_value_t = 0)]
    subdevice: usize,
    /// Accept any CiA 402 drive, whatever `[ethercat] expected_vendor_id/expected_product_code`
    /// say.
    #[arg(long)]
    any_drive: bool,
    /// What to do with a drive in fault.
    #[arg(long, value_enum, default_value_t = FaultReset::Auto)]
    fault_reset: FaultReset,
    /// Realtime without Distributed Clocks (no Sync0: the drive latches its inputs when the
    /// frame passes). Lockstep never uses DC.
    #[arg(long)]
    no_dc: bool,
    /// A cyclic frame not back within this is lost (µs); default: one period (realtime), 200 ms
    /// (lockstep, where a lost frame is sent again).
    #[arg(long, value_name = "US")]
    frame_timeout_us: Option<u64>,
    /// Lost frames in a row for this long: the link is gone, the driver goes safe and exits 1.
    #[arg(long, value_name = "MS", default_value_t = 100.0)]
    link_lost_ms: f64,
    /// Start without waiting for a monitor.
    #[arg(long)]
    no_monitor: bool,
    /// Write the bus figures (frames, losses, round trips, DC offset) to this JSON file.
    #[arg(long, value_name = "FILE")]
    bus_report: Option<PathBuf>,
}

/// The group in OP, with or without a DC configuration (ethercrab's typestates).
enum OpGroup {
    Plain(SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, DefaultLock, Op, NoDc>),
    Dc(SubDeviceGroup<MAX_SUBDEVICES, PDI_LEN, DefaultLock, Op, HasDc>),
}

/// One cyclic exchange: working counter, the drive's AL state, DC offset of the frame (ns).
type Cycle = (u16, SubDeviceState, Option<u64>);

impl OpGroup {
    async fn cycle(&self, md: &MainDevice<'_>, index: usize) -> Result<Cycle, BusError> {
        match self {
            Self::Plain(g) => g.tx_rx(md).await.map(|r| {
                let state = r.subdevice_states.get(index).copied().unwrap_or(SubDeviceState::None);
                (r.working_counter, state, None)
            }),
            Self::Dc(g) => g.tx_rx_dc(md).await.map(|r| {
                let state = r.subdevice_states.get(index).copied().unwrap_or(SubDeviceState::None);
                let offset = u64::try_from(r.extra.cycle_start_offset.as_nanos()).unwrap_or(u64::MAX);
                (r.working_counter, state, Some(offset))
            }),
        }
    }

    /// `f(inputs, outputs)` on the drive's slice of the process image.
    fn with_io<R>(
        &self,
        md: &MainDevice<'_>,
        index: usize,
        f: impl FnOnce(&[u8], &mut [u8]) -> R,
    ) -> Option<R> {
        macro_rules! io {
            ($g:expr) => {{
                let sub = $g.subdevice(md, index).ok()?;
                // One guard for both halves: two guards would take the PDI's lock twice.
                let mut io = sub.io_raw_mut();
                let inputs: &[u8] = &*io.inputs();
                let copy: [u8; 32] = copy32(inputs);
                let len = inputs.len().min(32);
                Some(f(&copy[..len], io.outputs()))
            }};
        }
        match self {
            Self::Plain(g) => io!(g),
            Self::Dc(g) => io!(g),
        }
    }

    /// The working counter of the cyclic LRW when every device takes part: +1 for a device
    /// with inputs (read), +2 for one with outputs (write).
    fn expected_wkc(&self, md: &MainDevice<'_>) -> u16 {
        macro_rules! sum {
            ($g:expr) => {
                $g.iter(md)
                    .map(|sub| {
                        let io = sub.io_raw();
                        u16::from(!io.inputs().is_empty()) + 2 * u16::from(!io.outputs().is_empty())
                    })
                    .sum()
            };
        }
        match self {
            Self::Plain(g) => sum!(g),
            Self::Dc(g) => sum!(g),
        }
    }

    async fn set_al_control(&self, md: &MainDevice<'_>, index: usize, value: u16) -> Result<u16, BusError> {
        match self {
            Self::Plain(g) => g.subdevice(md, index)?.register_write(RegisterAddress::AlControl, value).await,
            Self::Dc(g) => g.subdevice(md, index)?.register_write(RegisterAddress::AlControl, value).await,
        }
    }

    /// OP → SAFE-OP → PRE-OP → INIT.
    async fn down(self, md: &MainDevice<'_>) -> Result<(), BusError> {
        match self {
            Self::Plain(g) => g.into_safe_op(md).await?.into_pre_op(md).await?.into_init(md).await.map(drop),
            Self::Dc(g) => g.into_safe_op(md).await?.into_pre_op(md).await?.into_init(md).await.map(drop),
        }
    }
}

/// The first 32 bytes of `b`, zero-padded (the CST inputs are 15).
fn copy32(b: &[u8]) -> [u8; 32] {
    let mut out = [0u8; 32];
    let n = b.len().min(32);
    out[..n].copy_from_slice(&b[..n]);
    out
}

/// Polls `f` on this thread until it is ready or `deadline` passes (`None`; the future is
/// dropped, which gives its frame back to ethercrab). The waker unparks this thread: no timer
/// of an executor's, no allocation after the first call on a thread.
fn block_on_until<F: std::future::Future>(f: F, deadline: Instant) -> Option<F::Output> {
    use std::task::{Context, Poll, Wake, Waker};
    struct Unpark(std::thread::Thread);
    impl Wake for Unpark {
        fn wake(self: std::sync::Arc<Self>) {
            self.0.unpark();
        }
        fn wake_by_ref(self: &std::sync::Arc<Self>) {
            self.0.unpark();
        }
    }
    thread_local! {
        static WAKER: Waker = Waker::from(std::sync::Arc::new(Unpark(std::thread::current())));
    }
    let mut f = std::pin::pin!(f);
    WAKER.with(|waker| {
        let mut cx = Context::from_waker(waker);
        loop {
            if let Poll::Ready(out) = f.as_mut().poll(&mut cx) {
                return Some(out);
            }
            let now = Instant::now();
            if now >= deadline {
                return None;
            }
            std::thread::park_timeout(deadline - now);
        }
    })
}

/// What came of one cyclic frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    /// Back with the full working counter: the inputs are new.
    Answered,
    /// Back with a short working counter (the drive did not take part): counted, inputs kept.
    Short,
    /// Not back within the frame timeout, or not sent: counted.
    Lost,
}

/// The bus's figures, kept without allocation in the loop.
struct BusStats {
    frames: u64,
    timeouts: u64,
    short_wkc: u64,
    errors: u64,
    lost_periods: u64,
    al_recoveries: u64,
    not_op_frames: u64,
    drive_faults: u64,
    rtt_ns: Histogram<u64>,
    dc_offset_ns: Histogram<u64>,
}

impl BusStats {
    fn new() -> Result<Self, String> {
        let h = || Histogram::new_with_bounds(1, 60_000_000_000, 3).map_err(|e| format!("histogram: {e}"));
        Ok(Self {
            frames: 0,
            timeouts: 0,
            short_wkc: 0,
            errors: 0,
            lost_periods: 0,
            al_recoveries: 0,
            not_op_frames: 0,
            drive_faults: 0,
            rtt_ns: h()?,
            dc_offset_ns: h()?,
        })
    }

    fn quantiles_us(h: &Histogram<u64>) -> serde_json::Value {
        if h.is_empty() {
            return serde_json::Value::Null;
        }
        let us = |ns: u64| ns as f64 / 1000.0;
        serde_json::json!({
            "count": h.len(),
            "p50": us(h.value_at_quantile(0.5)),
            "p99": us(h.value_at_quantile(0.99)),
            "max": us(h.max()),
        })
    }

    fn line(&self) -> String {
        let q = |h: &Histogram<u64>, p: f64| h.value_at_quantile(p) as f64 / 1000.0;
        let dc = if self.dc_offset_ns.is_empty() {
            "no DC".to_owned()
        } else {
            format!(
                "DC offset p50 {:.1} µs p99 {:.1} µs",
                q(&self.dc_offset_ns, 0.5),
                q(&self.dc_offset_ns, 0.99)
            )
        };
        format!(
            "{PROCESS}: {} frames, {} lost ({} timeouts, {} short working counters, {} errors), {} lost periods, {} AL recoveries, {} drive faults; round trip p50 {:.1} µs p99 {:.1} µs max {:.1} µs; {dc}",
            self.frames,
            self.timeouts + self.short_wkc + self.errors,
            self.timeouts,
            self.short_wkc,
            self.errors,
            self.lost_periods,
            self.al_recoveries,
            self.drive_faults,
            q(&self.rtt_ns, 0.5),
            q(&self.rtt_ns, 0.99),
            self.rtt_ns.max() as f64 / 1000.0,
        )
    }
}

/// The drive on the bus, as the driver kit sees it.
struct Bus<'a> {
    md: &'a MainDevice<'a>,
    group: &'a OpGroup,
    index: usize,
    mode: Mode,
    units: Units,
    sensing: Sensing,
    reset_faults: bool,
    dt_s: f64,
    frame_timeout: Duration,
    link_lost: Duration,
    /// The largest |u| the amplifier puts out (V): 0x6072 and `amplifier.u_max_v`.
    u_limit_v: f64,
    /// The SM watchdog the drive was given: this long without an answered frame and its
    /// torque is off.
    sm_watchdog: Option<Duration>,
    expected_wkc: u16,
    inputs: CstInputs,
    controlword: u16,
    /// The command to send (‰) and its `seq`: cleared whenever the drive is not enabled, so
    /// that a drive enabled again starts from 0 and the next command, never an older one.
    torque: i16,
    torque_seq: u64,
    /// What the last answered frame carried to an enabled drive (‰, `seq`): what the state
    /// reports as applied.
    carried: (i16, u64),
    last_answer: Option<Instant>,
    seq: u64,
    measured: Option<Measurement>,
    lost_in_row: u32,
    lost_since: Option<Instant>,
    last_recovery: Option<Instant>,
    stats: BusStats,
    fatal: Option<String>,
    /// The end: "disable voltage" and 0 torque in every frame.
    disabling: bool,
    /// Lockstep before the first period: walk to "switched on" only.
    hold_switched_on: bool,
}

impl Bus<'_> {
    /// One frame with the outputs as they are now, and what came of it.
    fn exchange(&mut self) -> Outcome {
        let was_fault = matches!(drive_state(&self.inputs), DriveState::Fault { .. });
        self.controlword = match next_controlword(self.inputs.statusword, self.controlword, self.reset_faults)
        {
            _ if self.disabling => cia402::cw::DISABLE_VOLTAGE,
            cia402::cw::ENABLE_OPERATION_CMD if self.hold_switched_on => cia402::cw::SWITCH_ON_CMD,
            cw => cw,
        };
        let sent = if drive_state(&self.inputs).is_enabled() && !self.disabling {
            (self.torque, self.torque_seq)
        } else {
            (0, NONE)
        };
        let (cw, torque) = (self.controlword, sent.0);
        if self.group.with_io(self.md, self.index, |_, out| pack_outputs(out, cw, torque)) != Some(true) {
            self.stats.errors += 1;
            return Outcome::Lost;
        }
        let started = Instant::now();
        let timeout = self.frame_timeout;
        let result = block_on_until(self.group.cycle(self.md, self.index), started + timeout)
            .unwrap_or(Err(BusError::Timeout(TimeoutError::Pdu)));
        let rtt = u64::try_from(started.elapsed().as_nanos()).unwrap_or(u64::MAX);
        let (wkc, al, dc_offset) = match result {
            Ok(r) => r,
            Err(BusError::Timeout(_)) => {
                self.stats.timeouts += 1;
                return Outcome::Lost;
            }
            Err(_) => {
                self.stats.errors += 1;
                return Outcome::Lost;
            }
        };
        self.stats.frames += 1;
        let _ = self.stats.rtt_ns.record(rtt.max(1));
        if let Some(ns) = dc_offset {
            let _ = self.stats.dc_offset_ns.record(ns.max(1));
        }
        if al != SubDeviceState::Op {
            self.stats.not_op_frames += 1;
            self.recover();
        }
        if wkc != self.expected_wkc {
            self.stats.short_wkc += 1;
            return Outcome::Short;
        }
        match self.group.with_io(self.md, self.index, |inputs, _| CstInputs::parse(inputs)) {
            Some(Some(inputs)) => self.inputs = inputs,
            _ => {
                self.stats.errors += 1;
                return Outcome::Short;
            }
        }
        let is_fault = matches!(drive_state(&self.inputs), DriveState::Fault { .. });
        self.stats.drive_faults += u64::from(is_fault && !was_fault);
        self.carried = sent;
        self.last_answer = Some(Instant::now());
        Outcome::Answered
    }

    /// Frames every `pause` until the drive is where the walk goes ("operation enabled" in
    /// CST, or "switched on" while `hold_switched_on`), at most `limit`; else what it shows.
    fn walk(&mut self, limit: Duration, pause: Duration) -> Result<(), String> {
        let deadline = Instant::now() + limit;
        loop {
            let answered = self.exchange() == Outcome::Answered;
            let there = if self.hold_switched_on {
                cia402::state_of(self.inputs.statusword) == cia402::State::SwitchedOn
            } else {
                drive_state(&self.inputs).is_enabled()
            };
            if answered && there {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(format!(
                    "statusword {:#06x}, mode {}, 0x603F {:#06x}",
                    self.inputs.statusword, self.inputs.mode_display, self.inputs.error_code
                ));
            }
            std::thread::sleep(pause);
        }
    }

    /// The loop takes the bus over: lockstep enables the drive now (the frames of the walk
    /// run no period: the drive was not enabled when they came).
    fn take_over(&mut self) {
        if self.hold_switched_on {
            self.hold_switched_on = false;
            if let Err(why) = self.walk(ENABLE_TIMEOUT, Duration::ZERO) {
                self.fatal = Some(format!("the drive did not reach \"operation enabled\" in CST: {why}"));
                common::stop::request();
            }
        }
    }

    /// A drive that fell out of OP (its SM watchdog, a stall of this host): OP requested again
    /// with the error acknowledged, at most every [`RECOVERY_EVERY`].
    fn recover(&mut self) {
        if self.last_recovery.is_some_and(|t| t.elapsed() < RECOVERY_EVERY) {
            return;
        }
        self.last_recovery = Some(Instant::now());
        self.stats.al_recoveries += 1;
        let timeout = self.frame_timeout.max(Duration::from_millis(1));
        let _ = block_on_until(
            self.group.set_al_control(self.md, self.index, AL_OP_ACK),
            Instant::now() + timeout,
        );
    }

    /// Lockstep: the frame again while it is lost on the way (it ran no period), until the
    /// link is declared lost; a short working counter came back, so the frame is not sent
    /// again (the period is lost).
    fn exchange_until_answered(&mut self) {
        let from = Instant::now();
        loop {
            match self.exchange() {
                Outcome::Answered => {
                    self.lost_in_row = 0;
                    self.lost_since = None;
                    return;
                }
                Outcome::Short => return self.lose_period(),
                // The link is gone already (the end's frames): once is enough.
                Outcome::Lost if self.fatal.is_some() => return self.lose_period(),
                Outcome::Lost => {
                    self.lost_since.get_or_insert(from);
                    if from.elapsed() >= self.link_lost {
                        return self.lose_period();
                    }
                }
            }
        }
    }

    fn lose_period(&mut self) {
        self.stats.lost_periods += 1;
        self.lost_in_row += 1;
        let since = *self.lost_since.get_or_insert_with(Instant::now);
        let lost = Duration::from_secs_f64(self.lost_in_row as f64 * self.dt_s).max(since.elapsed());
        if self.fatal.is_none() && lost >= self.link_lost {
            self.fatal = Some(format!(
                "no frame answered for {:.1} ms ({} periods): the link is gone; output safe (the drive's SM watchdog has cut its torque)",
                lost.as_secs_f64() * 1e3,
                self.lost_in_row
            ));
            common::stop::request();
        }
    }

    /// The measurement of the inputs as they are, with the output as it is now.
    fn measurement(&mut self, seq: u64, fresh: bool) -> Measurement {
        let base = match (fresh, self.measured) {
            (false, Some(m)) => m,
            _ => {
                let s = self.sensing.measure(seq, &self.inputs);
                Measurement {
                    theta_rad: s.theta_rad,
                    omega_rad_s: s.omega_rad_s,
                    encoder: Some(s.encoder),
                    true_state: None,
                    u_applied_v: 0.0,
                    torque_v: self.units.torque_v(self.inputs.torque),
                    cmd_seq_applied: NONE,
                    drive: DriveState::Disabled,
                }
            }
        };
        // No frame answered for the SM watchdog's time: the drive has cut its torque.
        let cut = self.sm_watchdog.is_some_and(|wd| self.last_answer.is_none_or(|t| t.elapsed() >= wd));
        let drive = if cut { DriveState::Disabled } else { drive_state(&self.inputs) };
        let on = drive.is_enabled();
        if !on {
            (self.torque, self.torque_seq) = (0, NONE);
        }
        // What the amplifier put out: the torque the last frame carried, within the drive's
        // and the scenario's limits.
        let carried_v = self.units.torque_v(self.carried.0).clamp(-self.u_limit_v, self.u_limit_v);
        let m = Measurement {
            u_applied_v: if on { carried_v } else { 0.0 },
            torque_v: if on { base.torque_v } else { 0.0 },
            cmd_seq_applied: if on { self.carried.1 } else { NONE },
            drive,
            ..base
        };
        self.measured = Some(m);
        m
    }
}

impl Driver for Bus<'_> {
    fn read(&mut self, seq: u64, _t_sim_s: f64) -> Measurement {
        if self.measured.is_some() && seq == self.seq {
            return self.measurement(seq, false);
        }
        self.seq = seq;
        if self.mode == Mode::Realtime {
            if self.exchange() == Outcome::Answered {
                self.lost_in_row = 0;
                self.lost_since = None;
            } else {
                self.lose_period();
            }
        }
        self.measurement(seq, true)
    }

    fn apply(&mut self, u_v: f64, cmd_seq: u64, _since_read_s: f64) {
        self.torque = self.units.torque_per_mille(u_v);
        self.torque_seq = cmd_seq;
        match self.mode {
            // Lockstep: this frame is the period.
            Mode::Lockstep => self.exchange_until_answered(),
            // Realtime: on arrival; a loss here is the read frame's to make good.
            Mode::Realtime => {
                let _ = self.exchange();
            }
        }
    }
}

/// The bus driver before and after the hand-over: until the kit's first read, a keeper thread
/// sends the cyclic frames (the SM watchdog is armed, and the kit's handshake takes as long
/// as the peers take to start); at the first read the loop takes the bus over.
struct Handover<'scope, 'a> {
    keeper: Option<std::thread::ScopedJoinHandle<'scope, Bus<'a>>>,
    stop: StopKeeper<'scope>,
    bus: Option<Bus<'a>>,
}

/// Stops the keeper when dropped too (a panic in the kit before its first read), so that the
/// thread scope never waits for a keeper nobody stopped.
struct StopKeeper<'scope>(&'scope AtomicBool, std::thread::Thread);

impl StopKeeper<'_> {
    fn stop(&self) {
        self.0.store(true, Ordering::Release);
        self.1.unpark();
    }
}

impl Drop for StopKeeper<'_> {
    fn drop(&mut self) {
        self.stop();
    }
}

impl<'a> Handover<'_, 'a> {
    fn bus(&mut self) -> &mut Bus<'a> {
        if let Some(keeper) = self.keeper.take() {
            self.stop.stop();
            // The keeper returns the bus; a keeper that panicked leaves none, and the process
            // cannot go on without its bus.
            let mut bus = keeper.join().unwrap_or_else(|_| std::process::abort());
            bus.take_over();
            self.bus = Some(bus);
        }
        match self.bus.as_mut() {
            Some(bus) => bus,
            // `keeper` or `bus` is always set: the constructor sets one, the join the other.
            None => std::process::abort(),
        }
    }
}

impl Driver for Handover<'_, '_> {
    fn read(&mut self, seq: u64, t_sim_s: f64) -> Measurement {
        self.bus().read(seq, t_sim_s)
    }
    fn apply(&mut self, u_v: f64, cmd_seq: u64, since_read_s: f64) {
        self.bus().apply(u_v, cmd_seq, since_read_s);
    }
}

/// A failure of start-up: exit 2 for `Input`, else 1.
enum StartError {
    Input(String),
    Run(String),
}

fn run_err(what: &str) -> impl Fn(BusError) -> StartError + '_ {
    move |e| StartError::Run(format!("{what}: {e}"))
}

/// Checks the drive's identity and profile, maps the CST PDOs and sets the SM watchdog (in
/// PRE-OP).
async fn configure(
    sub: &ethercrab::SubDeviceRef<'_, &ethercrab::SubDevice>,
    scenario: &Scenario,
    args: &Args,
) -> Result<Configured, StartError> {
    let id = sub.identity();
    let e = scenario.ethercat();
    let described = format!(
        "{} (vendor {:#010x}, product {:#010x}, revision {:#010x})",
        sub.name(),
        id.vendor_id,
        id.product_id,
        id.revision
    );
    if !args.any_drive {
        if let Some(v) = e.expected_vendor_id.filter(|&v| v != id.vendor_id) {
            return Err(StartError::Input(format!(
                "the drive is {described}; ethercat.expected_vendor_id = {v:#010x} (--any-drive accepts any CiA 402 drive)"
            )));
        }
        if let Some(p) = e.expected_product_code.filter(|&p| p != id.product_id) {
            return Err(StartError::Input(format!(
                "the drive is {described}; ethercat.expected_product_code = {p:#010x} (--any-drive accepts any CiA 402 drive)"
            )));
        }
    }
    let device_type: u32 = sub.sdo_read(0x1000, 0).await.map_err(run_err("SDO 0x1000 (device type)"))?;
    if device_type & 0xFFFF != CIA402_PROFILE {
        return Err(StartError::Input(format!(
            "{described} is not a CiA 402 drive: 0x1000 = {device_type:#010x} (profile {}, not 402)",
            device_type & 0xFFFF
        )));
    }
    let modes: u32 = sub.sdo_read(0x6502, 0).await.map_err(run_err("SDO 0x6502 (supported drive modes)"))?;
    if modes & SUPPORTS_CST == 0 {
        return Err(StartError::Input(format!(
            "{described} does not support cyclic synchronous torque (0x6502 = {modes:#010x}, bit 9 clear): the paper's law commands torque"
        )));
    }
    let counts: u32 = sub.sdo_read(0x608F, 1).await.map_err(run_err("SDO 0x608F:01 (encoder increments)"))?;
    let units = Units::of(scenario);
    if counts != units.counts_per_rev {
        return Err(StartError::Input(format!(
            "{described} counts {counts} increments per revolution (0x608F:01); the scenario says {} ([sensor] counts_per_rev, else ethercat.position_counts_per_rev)",
            units.counts_per_rev
        )));
    }
    // The CST mapping, over CoE (PRE-OP): assignment off, entries, count, assignment on.
    let sdo = run_err("SDO write of the PDO mapping");
    for (assign, pdo, entries) in [(0x1C12u16, 0x1600u16, &RX_MAPPING[..]), (0x1C13, 0x1A00, &TX_MAPPING[..])]
    {
        sub.sdo_write(assign, 0, 0u8).await.map_err(&sdo)?;
        sub.sdo_write(pdo, 0, 0u8).await.map_err(&sdo)?;
        for (i, &entry) in entries.iter().enumerate() {
            sub.sdo_write(pdo, (i + 1) as u8, entry).await.map_err(&sdo)?;
        }
        sub.sdo_write(pdo, 0, entries.len() as u8).await.map_err(&sdo)?;
        sub.sdo_write(assign, 1, pdo).await.map_err(&sdo)?;
        sub.sdo_write(assign, 0, 1u8).await.map_err(&sdo)?;
    }
    sub.sdo_write(0x6060, 0, ethercat::od::MODE_CST).await.map_err(run_err("SDO 0x6060 (CST)"))?;
    let max_torque: u16 = sub.sdo_read(0x6072, 0).await.map_err(run_err("SDO 0x6072 (max torque)"))?;
    // The SM watchdog: realtime `ethercat.watchdog_ms`, else `loop.watchdog_periods`
    // periods; lockstep has no wall clock (a period lasts as long as the controller takes, up
    // to the kit's 5 s), so a long one that still stops a dead driver's torque.
    let ms = match args.common.mode {
        Mode::Lockstep => LOCKSTEP_WATCHDOG_MS,
        Mode::Realtime if e.watchdog_ms > 0.0 => e.watchdog_ms,
        Mode::Realtime => f64::from(scenario.loop_config().watchdog_periods) * scenario.dt_s() * 1e3,
    };
    let wd = run_err("SM watchdog registers");
    let watchdog = match sm_watchdog(ms) {
        Some((divider, time)) => {
            sub.register_write(0x0400u16, divider).await.map_err(&wd)?;
            sub.register_write(0x0420u16, time).await.map_err(&wd)?;
            // What the ESC times: (divider + 2) · 40 ns per unit.
            Some(Duration::from_nanos(u64::from(time) * (u64::from(divider) + 2) * 40))
        }
        None => None,
    };
    Ok(Configured { described: format!("{described}, SM watchdog {ms} ms"), watchdog, max_torque })
}

/// What start-up found and set.
struct Configured {
    described: String,
    watchdog: Option<Duration>,
    /// 0x6072 (‰ of rated torque).
    max_torque: u16,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let (scenario, names) = match args.common.resolve() {
        Ok(v) => v,
        Err(e) => return fail(PROCESS, &e),
    };
    if !(args.link_lost_ms.is_finite() && args.link_lost_ms > 0.0) {
        return fail(
            PROCESS,
            &InputError(format!("--link-lost-ms = {} (must be finite and > 0)", args.link_lost_ms)),
        );
    }
    if args.frame_timeout_us == Some(0) {
        return fail(PROCESS, &InputError("--frame-timeout-us = 0 (must be > 0)".into()));
    }
    common::stop::install();
    let opts = DriverOptions::from_scenario(PROCESS, &scenario, names, &args.common, !args.no_monitor);
    match smol::block_on(run(&args, &scenario, &opts)) {
        Ok(code) => code,
        Err(StartError::Input(why)) => fail(PROCESS, &InputError(why)),
        Err(StartError::Run(why)) => {
            eprintln!("{PROCESS}: {}: {why}", args.iface);
            ExitCode::from(1)
        }
    }
}

async fn run(args: &Args, scenario: &Scenario, opts: &DriverOptions) -> Result<ExitCode, StartError> {
    let realtime = args.common.mode == Mode::Realtime;
    let dc = realtime && !args.no_dc;
    let (tx, rx, pdu_loop) =
        PDU_STORAGE.try_split().map_err(|()| StartError::Run("PDU storage split twice".into()))?;
    let md = MainDevice::new(
        pdu_loop,
        Timeouts {
            pdu: STARTUP_PDU_TIMEOUT,
            eeprom: STARTUP_PDU_TIMEOUT,
            wait_loop_delay: Duration::from_millis(1),
            ..Timeouts::default()
        },
        MainDeviceConfig {
            dc_static_sync_iterations: if dc { 1000 } else { 0 },
            ..MainDeviceConfig::default()
        },
    );
    let socket = ethercat::socket::RawSocket::open(&args.iface)
        .map_err(|e| StartError::Run(format!("cannot open a raw socket (needs CAP_NET_RAW): {e}")))?;
    let wire: &'static ethercat::wire::Wire = Box::leak(Box::default());
    // The wire's thread, on the loop's core one priority above it: woken by the loop's read
    // or apply, it sends at once, even while the loop spins for its next deadline.
    let rt = common::rt::RtSettings {
        lock_memory: false,
        fifo_priority: opts.rt.fifo_priority.map(|p| (p + 1).min(99)),
        ..opts.rt
    };
    let iface = args.iface.clone();
    std::thread::Builder::new()
        .name("ecat-wire".into())
        .spawn(move || {
            if let Some(line) = common::rt::apply_rt(&rt).warning_line("ecat-driver wire") {
                eprintln!("{line}");
            }
            if let Err(e) = ethercat::wire::run(&socket, tx, rx, wire) {
                eprintln!("{PROCESS}: {iface}: the wire thread stopped: {e}");
            }
        })
        .map_err(|e| StartError::Run(format!("cannot start the wire thread: {e}")))?;
    let mut group = md
        .init_single_group::<MAX_SUBDEVICES, PDI_LEN>(ethercat_now)
        .await
        .map_err(|e| StartError::Run(format!("no EtherCAT SubDevice answered: {e}")))?;
    let index = args.subdevice;
    if index >= group.len() {
        return Err(StartError::Input(format!(
            "--subdevice = {index}: the segment has {} SubDevice(s)",
            group.len()
        )));
    }
    let configured = {
        let sub = group.subdevice(&md, index).map_err(run_err("SubDevice"))?;
        configure(&sub, scenario, args).await?
    };
    let period = Duration::from_nanos(scenario.period_ns());
    // To OP with cyclic frames all the way (the SM watchdog is armed by the first outputs; a
    // drive that sees none in SAFE-OP→OP may refuse OP).
    let deadline = Instant::now() + Duration::from_secs(10);
    let not_op = || StartError::Run("the drive did not reach OP within 10 s".into());
    let group = if dc {
        for (i, mut sub) in group.iter_mut(&md).enumerate() {
            if i == index {
                sub.set_dc_sync(DcSync::Sync0);
            }
        }
        let g = group.into_pre_op_pdi(&md).await.map_err(run_err("PRE-OP with PDI"))?;
        let g = g
            .configure_dc_sync(
                &md,
                DcConfiguration {
                    start_delay: Duration::from_millis(100),
                    sync0_period: period,
                    sync0_shift: Duration::ZERO,
                },
            )
            .await
            .map_err(run_err("DC configuration"))?;
        let g = g.into_safe_op(&md).await.map_err(run_err("SAFE-OP"))?;
        let g = g.request_into_op(&md).await.map_err(run_err("request OP"))?;
        loop {
            let r = g.tx_rx_dc(&md).await.map_err(run_err("cyclic frame on the way to OP"))?;
            if r.all_op() {
                break;
            }
            if Instant::now() > deadline {
                return Err(not_op());
            }
            smol::Timer::after(r.extra.next_cycle_wait).await;
        }
        OpGroup::Dc(g)
    } else {
        let g = group.into_pre_op_pdi(&md).await.map_err(run_err("PRE-OP with PDI"))?;
        let g = g.into_safe_op(&md).await.map_err(run_err("SAFE-OP"))?;
        let g = g.request_into_op(&md).await.map_err(run_err("request OP"))?;
        loop {
            let r = g.tx_rx(&md).await.map_err(run_err("cyclic frame on the way to OP"))?;
            if r.all_op() {
                break;
            }
            if Instant::now() > deadline {
                return Err(not_op());
            }
            smol::Timer::after(period).await;
        }
        OpGroup::Plain(g)
    };
    let frame_timeout = match (args.frame_timeout_us, realtime) {
        (Some(us), _) => Duration::from_micros(us),
        (None, true) => period.max(Duration::from_micros(200)),
        (None, false) => STARTUP_PDU_TIMEOUT,
    };
    let link_lost = Duration::from_secs_f64(args.link_lost_ms / 1e3);
    let units = Units::of(scenario);
    let stats = BusStats::new().map_err(StartError::Run)?;
    let amplifier = scenario.amplifier().u_max_v.unwrap_or(f64::INFINITY);
    let mut bus = Bus {
        md: &md,
        group: &group,
        index,
        mode: args.common.mode,
        units,
        sensing: Sensing::new(scenario, units),
        reset_faults: args.fault_reset == FaultReset::Auto,
        dt_s: scenario.dt_s(),
        frame_timeout,
        link_lost: if realtime { link_lost } else { link_lost.max(Duration::from_secs(1)) },
        u_limit_v: units.torque_v(i16::try_from(configured.max_torque).unwrap_or(i16::MAX)).min(amplifier),
        sm_watchdog: configured.watchdog,
        expected_wkc: group.expected_wkc(&md),
        inputs: CstInputs::default(),
        controlword: 0,
        torque: 0,
        torque_seq: NONE,
        carried: (0, NONE),
        last_answer: None,
        seq: NONE,
        measured: None,
        lost_in_row: 0,
        lost_since: None,
        last_recovery: None,
        stats,
        fatal: None,
        disabling: false,
        // Lockstep: "switched on" until the kit's first period (then enabled: the emulator's
        // period 0 is the first write that finds the drive enabled).
        hold_switched_on: !realtime,
    };
    let target = if realtime { "\"operation enabled\" in CST" } else { "\"switched on\"" };
    if let Err(why) = bus.walk(ENABLE_TIMEOUT, period / 4) {
        return Err(StartError::Run(format!(
            "the drive did not reach {target} within {ENABLE_TIMEOUT:?}: {why}"
        )));
    }
    eprintln!(
        "{PROCESS}: {}: OP, {target}{}",
        configured.described,
        if dc { ", DC Sync0 every period" } else { "" }
    );
    let stop_keeper = &AtomicBool::new(false);
    let (result, bus) = std::thread::scope(|s| {
        // Until the kit's first period: a keeper sends the frames (the peers' handshake takes
        // as long as they take to start), on the loop's core and priority.
        let rt = common::rt::RtSettings { lock_memory: false, ..opts.rt };
        let pause = if realtime { period / 2 } else { Duration::from_millis(1) };
        let keeper = s.spawn(move || {
            let _ = common::rt::apply_rt(&rt);
            let mut bus = bus;
            while !stop_keeper.load(Ordering::Acquire) {
                let _ = bus.exchange();
                std::thread::park_timeout(pause);
            }
            bus
        });
        let mut handover = Handover {
            stop: StopKeeper(stop_keeper, keeper.thread().clone()),
            keeper: Some(keeper),
            bus: None,
        };
        let result = run_driver(&mut handover, opts);
        let _ = handover.bus();
        (result, handover.bus.take())
    });
    // The end: torque 0 and "disable voltage", then the bus down to INIT at once (the SM
    // watchdog stops with OP), then what the bus did.
    let Some(mut bus) = bus else { return Ok(ExitCode::from(1)) };
    bus.disabling = true;
    for _ in 0..3 {
        let _ = bus.exchange();
    }
    let lines = [
        bus.stats.line(),
        format!(
            "{PROCESS}: wire: {} frames sent, {} answered, {} late answers dropped",
            wire.sent.load(Ordering::Relaxed),
            wire.answered.load(Ordering::Relaxed),
            wire.late.load(Ordering::Relaxed)
        ),
    ];
    let report = report_json(&bus, dc, frame_timeout);
    let fatal = bus.fatal.take();
    drop(bus);
    if let Err(e) = group.down(&md).await {
        eprintln!("{PROCESS}: {}: bringing the bus down to INIT: {e}", args.iface);
    }
    for line in lines {
        eprintln!("{line}");
    }
    if let Some(path) = &args.bus_report {
        if let Err(e) = std::fs::write(path, report + "\n") {
            eprintln!("{PROCESS}: cannot write {}: {e}", path.display());
        }
    }
    let code = match (&result, fatal) {
        (_, Some(why)) => {
            eprintln!("{PROCESS}: {}: {why}", args.iface);
            ExitCode::from(1)
        }
        (Ok(_), None) => ExitCode::SUCCESS,
        (Err(e), None) => fail(PROCESS, e),
    };
    common::alloc_count::report_if_requested(PROCESS);
    Ok(code)
}

/// The bus's figures as JSON (`--bus-report`).
fn report_json(bus: &Bus<'_>, dc: bool, frame_timeout: Duration) -> String {
    let s = &bus.stats;
    let report = serde_json::json!({
        "frames": s.frames,
        "lost_frames": s.timeouts + s.short_wkc + s.errors,
        "timeouts": s.timeouts,
        "short_working_counters": s.short_wkc,
        "errors": s.errors,
        "lost_periods": s.lost_periods,
        "al_recoveries": s.al_recoveries,
        "frames_not_op": s.not_op_frames,
        "drive_faults": s.drive_faults,
        "dc": dc,
        "frame_timeout_us": frame_timeout.as_secs_f64() * 1e6,
        "round_trip_us": BusStats::quantiles_us(&s.rtt_ns),
        "dc_sync_offset_us": BusStats::quantiles_us(&s.dc_offset_ns),
    });
    serde_json::to_string_pretty(&report).unwrap_or_default()
}
