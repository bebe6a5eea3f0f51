//! The drive on the bus as the driver kit sees it (`Driver`): the cyclic exchange, lost frames
//! and periods, the drive's state in the contract's terms, and the hand-over from the keeper
//! thread of start-up to the kit's loop.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::cli::Mode;
use common::config::Scenario;
use common::driver::{Driver, Measurement};
use common::sample::{DriveState, NONE};
use ethercat::cia402;
use ethercat::master::{drive_state, next_controlword, pack_outputs, CstInputs, Sensing};
use ethercat::units::Units;
use ethercrab::error::{Error as BusError, TimeoutError};
use ethercrab::{MainDevice, SubDeviceState};

use crate::group::{block_on_until, OpGroup};
use crate::stats::BusStats;
use crate::{AL_OP_ACK, ENABLE_TIMEOUT, RECOVERY_EVERY};

/// What came of one cyclic frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Outcome {
    /// Back with the full working counter: the inputs are new.
    Answered,
    /// Back with a short working counter (the drive did not take part): counted, inputs kept.
    Short,
    /// Not back within the frame timeout, or not sent: counted.
    Lost,
}

/// The drive on the bus, as the driver kit sees it.
pub(crate) struct Bus<'a> {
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

/// What start-up settled for the cyclic exchange.
pub(crate) struct BusSettings {
    /// Which SubDevice is the drive.
    pub(crate) index: usize,
    /// lockstep or realtime.
    pub(crate) mode: Mode,
    /// `--fault-reset auto`.
    pub(crate) reset_faults: bool,
    /// A cyclic frame not back within this is lost.
    pub(crate) frame_timeout: Duration,
    /// Lost frames in a row for this long: the link is gone.
    pub(crate) link_lost: Duration,
    /// The drive's max torque (0x6072, ‰).
    pub(crate) max_torque: u16,
    /// The SM watchdog's time, `None` off.
    pub(crate) sm_watchdog: Option<Duration>,
}

impl<'a> Bus<'a> {
    /// The bus of `group`'s device `s.index`, the drive not yet walked anywhere.
    pub(crate) fn new(
        md: &'a MainDevice<'a>,
        group: &'a OpGroup,
        scenario: &Scenario,
        s: BusSettings,
    ) -> Result<Self, String> {
        let units = Units::of(scenario);
        let amplifier = scenario.amplifier().u_max_v.unwrap_or(f64::INFINITY);
        let realtime = s.mode == Mode::Realtime;
        Ok(Self {
            md,
            group,
            index: s.index,
            mode: s.mode,
            units,
            sensing: Sensing::new(scenario, units),
            reset_faults: s.reset_faults,
            dt_s: scenario.dt_s(),
            frame_timeout: s.frame_timeout,
            link_lost: if realtime { s.link_lost } else { s.link_lost.max(Duration::from_secs(1)) },
            u_limit_v: units.torque_v(i16::try_from(s.max_torque).unwrap_or(i16::MAX)).min(amplifier),
            sm_watchdog: s.sm_watchdog,
            expected_wkc: group.expected_wkc(md),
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
            stats: BusStats::new()?,
            fatal: None,
            disabling: false,
            // Lockstep: "switched on" until the kit's first period (then enabled: the
            // emulator's period 0 is the first write that finds the drive enabled).
            hold_switched_on: !realtime,
        })
    }

    /// The end: torque 0 and "disable voltage" for a few frames; what the bus did, and why the
    /// run failed if the bus made it fail.
    pub(crate) fn disable(mut self) -> (BusStats, Option<String>) {
        self.disabling = true;
        for _ in 0..3 {
            let _ = self.exchange();
        }
        (self.stats, self.fatal)
    }

    /// One frame with the outputs as they are now, and what came of it.
    pub(crate) fn exchange(&mut self) -> Outcome {
        let before = drive_state(&self.inputs);
        self.controlword = match next_controlword(self.inputs.statusword, self.controlword, self.reset_faults)
        {
            _ if self.disabling => cia402::cw::DISABLE_VOLTAGE,
            cia402::cw::ENABLE_OPERATION_CMD if self.hold_switched_on => cia402::cw::SWITCH_ON_CMD,
            cw => cw,
        };
        let sent =
            if before.is_enabled() && !self.disabling { (self.torque, self.torque_seq) } else { (0, NONE) };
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
        let cycle = match result {
            Ok(c) => c,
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
        if let Some(ns) = cycle.dc_offset_ns {
            let _ = self.stats.dc_offset_ns.record(ns.max(1));
        }
        if cycle.state != SubDeviceState::Op {
            self.stats.not_op_frames += 1;
            self.recover();
        }
        if cycle.wkc != self.expected_wkc {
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
        let is_fault = |s| matches!(s, DriveState::Fault { .. });
        self.stats.drive_faults += u64::from(is_fault(drive_state(&self.inputs)) && !is_fault(before));
        self.carried = sent;
        self.last_answer = Some(Instant::now());
        Outcome::Answered
    }

    /// Frames every `pause` until the drive is where the walk goes ("operation enabled" in
    /// CST, or "switched on" while `hold_switched_on`), at most `limit`; else what it shows.
    pub(crate) fn walk(&mut self, limit: Duration, pause: Duration) -> Result<(), String> {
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
                Outcome::Answered => return self.link_answered(),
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

    /// A frame of this period came back: no loss in a row.
    fn link_answered(&mut self) {
        self.lost_in_row = 0;
        self.lost_since = None;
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
            match self.exchange() {
                Outcome::Answered => self.link_answered(),
                _ => self.lose_period(),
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
pub(crate) struct Handover<'scope, 'a> {
    keeper: Option<std::thread::ScopedJoinHandle<'scope, Bus<'a>>>,
    stop: StopKeeper<'scope>,
    bus: Option<Bus<'a>>,
}

/// Stops the keeper when dropped too (a panic in the kit before its first read), so that the
/// thread scope never waits for a keeper nobody stopped.
pub(crate) struct StopKeeper<'scope>(&'scope AtomicBool, std::thread::Thread);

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

impl<'scope, 'a> Handover<'scope, 'a> {
    /// The kit's driver while `keeper` (stopped by `stop`) holds the bus.
    pub(crate) fn new(
        keeper: std::thread::ScopedJoinHandle<'scope, Bus<'a>>,
        stop: &'scope AtomicBool,
    ) -> Self {
        let stop = StopKeeper(stop, keeper.thread().clone());
        Self { keeper: Some(keeper), stop, bus: None }
    }

    /// The bus back after the run (the keeper's, if the kit never read).
    pub(crate) fn into_bus(mut self) -> Option<Bus<'a>> {
        let _ = self.bus();
        self.bus.take()
    }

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
