//! The drive behind the ESC: an [`Application`] with the object dictionary ([`crate::od`]),
//! the SDO server ([`crate::coe`]), the CiA 402 state machine ([`crate::cia402`]) and, behind
//! the process data, plant-sim's own [`Emulator`] (the plant, amplifier and `[sensor]` model,
//! the library itself).
//!
//! Timing ([`Timing`]):
//! - **lockstep**: each output write in OP is one period: the command held over it, then
//!   `hold(u, k, k·dt, dt)` — the very call the offline runner makes — and the inputs show the
//!   state of period k+1 (latched at once). A master that reads the inputs of period k, then
//!   writes the command answering them, runs the contract's lockstep loop exactly. Period 0 is
//!   the first write that finds the drive "operation enabled": the writes of the master's walk
//!   there run the state machine only, so that the plant's step k is the loop's `seq` k (from
//!   then on every write is a period, whatever the drive's state: a fault holds 0 V while the
//!   plant's time goes on).
//! - **realtime**: the plant runs on the caller's clock (`now_ns`) from the first call after
//!   SAFE-OP was entered, integrated from the last event to now with the torque held (in pieces
//!   that never cross a period boundary, so RK4 keeps its step and the disturbance acts at its
//!   time); a write's command takes effect at its `now_ns`; Sync0 latches the inputs (without
//!   DC, the frame that reads them does, at the last time the drive was given).
//!
//! Torque only in "operation enabled" with modes of operation CST; anywhere else 0 V is held.
//! Faults: the SM watchdog ([`Application::watchdog_expired`]) and an injected drive fault
//! ([`Drive::inject_fault`]) each enter fault reaction (torque off), then fault, with 0x603F set
//! ([`WATCHDOG_ERROR_CODE`], or the injected code) until a fault reset clears it.
//!
//! No allocation after [`Drive::new`]: the layouts are fixed arrays, computed at the transition
//! to SAFE-OP; the SDO server's buffers are fixed arrays.

use crate::app::{al_status, AlState, Application, DeviceDescription, Pdo, PdoEntry};
use crate::cia402::{self, State};
use crate::coe::CoeServer;
use crate::od::{Fixed, ObjectDictionary, PdoLayout, MODE_CST};
use crate::units::{wrap_i32, Units};
use common::config::Scenario;
use common::sample::NONE;
use plant_sim::Emulator;

/// 0x1018:01 vendor id: **emulated, not assigned by the ETG** (the ETG assigns vendor ids from
/// small numbers up; no vendor is known to hold this one). A real drive shows its own.
pub const VENDOR_ID: u32 = 0x5E4C_0000;
/// 0x1018:02 product code: "402" for the profile.
pub const PRODUCT_CODE: u32 = 0x0000_0402;
/// 0x1018:03 revision number.
pub const REVISION: u32 = 0x0001_0000;
/// 0x1018:04 serial number.
pub const SERIAL: u32 = 0x0000_0001;

/// 0x603F after an SM watchdog expiry: 0x8130 "life guard error or heartbeat error" (CiA 301 /
/// CiA 402 error code table, communication): the process-data watchdog is EtherCAT's life guard.
pub const WATCHDOG_ERROR_CODE: u16 = 0x8130;
/// 0x603F of an injected drive fault unless another is given: 0x2310 "continuous over-current"
/// (CiA 402 error code table, current on the device output side).
pub const INJECTED_ERROR_CODE: u16 = 0x2310;

/// SM0 (mailbox out) and SM1 (mailbox in): start, length.
pub const MAILBOX_OUT: (u16, u16) = (0x1000, 128);
/// SM1, see [`MAILBOX_OUT`].
pub const MAILBOX_IN: (u16, u16) = (0x1080, 128);
/// SM2 (outputs) start.
pub const OUTPUTS_START: u16 = 0x1100;
/// SM3 (inputs) start.
pub const INPUTS_START: u16 = 0x1180;

const RX_ENTRIES: [PdoEntry; 3] = [
    PdoEntry { index: 0x6040, subindex: 0, bits: 16, name: "Controlword" },
    PdoEntry { index: 0x6060, subindex: 0, bits: 8, name: "Modes of operation" },
    PdoEntry { index: 0x6071, subindex: 0, bits: 16, name: "Target torque" },
];
const TX_ENTRIES: [PdoEntry; 6] = [
    PdoEntry { index: 0x6041, subindex: 0, bits: 16, name: "Statusword" },
    PdoEntry { index: 0x6064, subindex: 0, bits: 32, name: "Position actual value" },
    PdoEntry { index: 0x606C, subindex: 0, bits: 32, name: "Velocity actual value" },
    PdoEntry { index: 0x6077, subindex: 0, bits: 16, name: "Torque actual value" },
    PdoEntry { index: 0x603F, subindex: 0, bits: 16, name: "Error code" },
    PdoEntry { index: 0x6061, subindex: 0, bits: 8, name: "Modes of operation display" },
];
const RX_PDOS: [Pdo; 1] = [Pdo { index: 0x1600, sync_manager: 2, entries: &RX_ENTRIES, name: "RxPDO CST" }];
const TX_PDOS: [Pdo; 1] = [Pdo { index: 0x1A00, sync_manager: 3, entries: &TX_ENTRIES, name: "TxPDO CST" }];

/// What the SII and the fixed registers say of this drive.
pub const DESCRIPTION: DeviceDescription = DeviceDescription {
    vendor_id: VENDOR_ID,
    product_code: PRODUCT_CODE,
    revision: REVISION,
    serial: SERIAL,
    name: "servo-loop CiA 402 drive (emulated)",
    group: "Drives",
    order: "ecat-drive-sim",
    mailbox_out: MAILBOX_OUT,
    mailbox_in: MAILBOX_IN,
    outputs_start: OUTPUTS_START,
    inputs_start: INPUTS_START,
    rx_pdos: &RX_PDOS,
    tx_pdos: &TX_PDOS,
};

/// How the plant's time runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Timing {
    /// One period per output write in OP (deterministic).
    Lockstep,
    /// The caller's clock.
    Realtime,
}

/// What the drive did with its torque, for the SIGKILL test of issue 24: kept as counters and
/// times (no allocation per step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TorqueRecord {
    /// Output writes in OP (lockstep: periods run).
    pub writes: u64,
    /// `now_ns` of the last output write in OP.
    pub last_write_ns: u64,
    /// The torque held now (‰ of rated).
    pub held_per_mille: i16,
    /// Since when the held torque is 0 (`now_ns`), `None` while it is not.
    pub off_since_ns: Option<u64>,
    /// Realtime: period boundaries the plant crossed with a nonzero torque since the last write
    /// (the end of the period that write was for included).
    pub periods_with_torque_since_write: u64,
    /// SM watchdog expiries.
    pub watchdog_expiries: u64,
}

/// The drive. See the module docs.
#[derive(Debug)]
pub struct Drive {
    od: ObjectDictionary,
    coe: CoeServer,
    units: Units,
    timing: Timing,
    al: AlState,
    outputs: PdoLayout,
    inputs: PdoLayout,
    state: State,
    previous_cw: u16,
    /// A fault detected and not yet seen by the state machine: its error code.
    pending_fault: Option<u16>,
    injection: Option<(u64, u16)>,
    plant: Emulator,
    period_ns: u64,
    dt_s: f64,
    /// Lockstep: periods run. Realtime: unused.
    step: u64,
    /// Lockstep: period 0 has run (the first write that found the drive enabled).
    clock_started: bool,
    /// The `seq` of the last latched measurement, `NONE` before the first.
    latched_seq: u64,
    /// Realtime: `now_ns` at the plant's time 0, once started.
    t0_ns: Option<u64>,
    /// Realtime: the plant is integrated up to this time (ns since `t0_ns`).
    plant_ns: u64,
    /// The last `now_ns` the drive was given.
    now_ns: u64,
    held_v: f64,
    held_seq: u64,
    dc: bool,
    /// Realtime: the first latch of this latching source (Sync0, or frames without DC): its
    /// time and period. Later latches are that period plus the whole periods since, rounded,
    /// so that jitter around a period boundary neither repeats nor skips a period.
    anchor: Option<(u64, u64)>,
    record: TorqueRecord,
}

impl Drive {
    /// The drive of `scenario` at power-up, its units `units`: self test done (transitions 0
    /// and 1: switch on disabled), default mapping, plant at rest.
    pub fn new(scenario: &Scenario, units: Units, timing: Timing) -> Self {
        let fixed = Fixed {
            identity: [VENDOR_ID, PRODUCT_CODE, REVISION, SERIAL],
            name: DESCRIPTION.name,
            hw_version: "emulated (plant-sim model)",
            sw_version: env!("CARGO_PKG_VERSION"),
            rated_torque: units.rated_torque(),
            encoder_increments: units.counts_per_rev,
            cycle_ns: u32::try_from(scenario.period_ns()).unwrap_or(u32::MAX),
        };
        let od = ObjectDictionary::new(fixed);
        // The default mapping is valid: its layouts exist.
        let (outputs, inputs) = od.layouts().unwrap_or_else(|| unreachable!("default mapping"));
        let mut drive = Self {
            od,
            coe: CoeServer::new(),
            units,
            timing,
            al: AlState::Init,
            outputs,
            inputs,
            state: State::NotReadyToSwitchOn,
            previous_cw: 0,
            pending_fault: None,
            injection: None,
            plant: Emulator::new(scenario),
            period_ns: scenario.period_ns(),
            dt_s: scenario.dt_s(),
            step: 0,
            clock_started: false,
            latched_seq: NONE,
            t0_ns: None,
            plant_ns: 0,
            now_ns: 0,
            held_v: 0.0,
            held_seq: NONE,
            dc: false,
            anchor: None,
            record: TorqueRecord { off_since_ns: Some(0), ..TorqueRecord::default() },
        };
        drive.evaluate(0, false);
        drive
    }

    /// A drive fault at output write `step` (0-based, counted in OP; in lockstep the plant's
    /// step, counted from period 0) with 0x603F `code`.
    pub fn inject_fault(&mut self, step: u64, code: u16) {
        self.injection = Some((step, code));
    }

    /// The CiA 402 state.
    pub fn state(&self) -> State {
        self.state
    }

    /// The AL state as the drive saw it last.
    pub fn al_state(&self) -> AlState {
        self.al
    }

    /// The dictionary (values, mapping).
    pub fn od(&self) -> &ObjectDictionary {
        &self.od
    }

    /// The units.
    pub fn units(&self) -> &Units {
        &self.units
    }

    /// The plant (for tests and truth).
    pub fn plant(&self) -> &Emulator {
        &self.plant
    }

    /// What the drive did with its torque.
    pub fn record(&self) -> TorqueRecord {
        self.record
    }

    /// The period of the inputs latched last, `None` before the first.
    pub fn latched_period(&self) -> Option<u64> {
        (self.latched_seq != NONE).then_some(self.latched_seq)
    }

    /// Periods run in lockstep.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// One evaluation of the state machine with the controlword as it is now.
    fn evaluate(&mut self, now_ns: u64, cycle: bool) {
        let cw = self.od.values.controlword;
        let fault = self.pending_fault.take();
        let s = cia402::step(self.state, cw, if cycle { self.previous_cw } else { cw }, fault.is_some());
        if cycle {
            self.previous_cw = cw;
        }
        match s.transition {
            Some(13) => {
                self.od.values.error_code = fault.unwrap_or(self.od.values.error_code);
                self.od.values.error_register |= 1;
            }
            Some(15) => {
                self.od.values.error_code = 0;
                self.od.values.error_register = 0;
            }
            _ => {}
        }
        self.state = s.state;
        let cst = self.show();
        let v = &self.od.values;
        let torque = if self.state == State::OperationEnabled && cst && self.al == AlState::Op {
            let max = i16::try_from(v.max_torque).unwrap_or(i16::MAX);
            v.target_torque.clamp(-max, max)
        } else {
            0
        };
        self.hold(torque, now_ns);
    }

    /// The mode display (0x6061: 0x6060 when served, else 0 = no mode) and the statusword of
    /// the state; whether the drive is in CST.
    fn show(&mut self) -> bool {
        let v = &mut self.od.values;
        v.modes_display = if matches!(v.modes_of_operation, 0 | MODE_CST) { v.modes_of_operation } else { 0 };
        let cst = v.modes_display == MODE_CST;
        v.statusword = cia402::statusword(self.state, cst);
        cst
    }

    /// From `now_ns` on (realtime; lockstep: from this period) the amplifier gets `per_mille`.
    fn hold(&mut self, per_mille: i16, now_ns: u64) {
        if per_mille == 0 && self.record.held_per_mille != 0 {
            self.record.off_since_ns = Some(now_ns);
        } else if per_mille != 0 {
            self.record.off_since_ns = None;
        }
        self.record.held_per_mille = per_mille;
        self.held_v = self.units.torque_v(per_mille);
    }

    /// Realtime: the plant integrated up to `now_ns` with the torque held, period by period.
    fn advance_to(&mut self, now_ns: u64) {
        self.now_ns = self.now_ns.max(now_ns);
        if self.timing != Timing::Realtime || self.al == AlState::Init || self.al == AlState::PreOp {
            return;
        }
        let t0 = *self.t0_ns.get_or_insert(now_ns);
        let target = now_ns.saturating_sub(t0);
        let period = self.period_ns.max(1);
        while self.plant_ns < target {
            let boundary = (self.plant_ns / period + 1) * period;
            let end = boundary.min(target);
            // A whole period from its start is `hold(u, k·dt, dt)` with the scenario's own
            // numbers (frames on the period grid then run exactly as lockstep does).
            let (t_s, h_s) = if self.plant_ns.is_multiple_of(period) && end == boundary {
                ((self.plant_ns / period) as f64 * self.dt_s, self.dt_s)
            } else {
                (self.plant_ns as f64 * 1e-9, (end - self.plant_ns) as f64 * 1e-9)
            };
            self.plant.hold(self.held_v, self.held_seq, t_s, h_s);
            if end == boundary && self.record.held_per_mille != 0 {
                self.record.periods_with_torque_since_write += 1;
            }
            self.plant_ns = end;
        }
    }

    /// The measurement of period `seq` into the input variables (once per period).
    fn latch(&mut self, seq: u64) {
        if self.latched_seq != NONE && seq <= self.latched_seq {
            return;
        }
        self.latched_seq = seq;
        let m = self.plant.measure(seq);
        let v = &mut self.od.values;
        v.position_actual = match m.encoder {
            Some(e) => wrap_i32(e.count),
            None => self.units.position_counts(m.theta_rad),
        };
        v.velocity_actual = self.units.velocity_units(m.omega_rad_s.unwrap_or(0.0));
        v.torque_actual = self.units.torque_per_mille(m.torque_v);
    }

    /// Realtime: the period a latch at `now_ns` reads (see `anchor`).
    fn latch_seq(&mut self, now_ns: u64) -> u64 {
        let period = self.period_ns.max(1);
        match self.anchor {
            Some((at, seq)) => seq + (now_ns.saturating_sub(at) + period / 2) / period,
            None => {
                let t0 = self.t0_ns.unwrap_or(now_ns);
                let seq = now_ns.saturating_sub(t0) / period;
                let seq = if self.latched_seq == NONE { seq } else { seq.max(self.latched_seq + 1) };
                self.anchor = Some((now_ns, seq));
                seq
            }
        }
    }

    /// Leaving OP (asked, or the watchdog): torque off, and a drive that was enabled is
    /// disabled (as "disable voltage") unless it is in fault.
    fn leave_op(&mut self, now_ns: u64) {
        if !matches!(self.state, State::Fault | State::FaultReactionActive | State::NotReadyToSwitchOn) {
            self.state = State::SwitchOnDisabled;
        }
        self.show();
        self.hold(0, now_ns);
    }
}

impl Application for Drive {
    fn description(&self) -> &DeviceDescription {
        &DESCRIPTION
    }

    fn mailbox(&mut self, request: &[u8], reply: &mut [u8]) -> usize {
        let n = self.coe.handle(&mut self.od, self.al, request, reply);
        // 0x6060 written by SDO shows in 0x6061 (and the statusword's bit 12) at once.
        self.show();
        n
    }

    fn request_state(&mut self, from: AlState, to: AlState) -> Result<(), u16> {
        match to {
            AlState::Bootstrap => return Err(al_status::BOOTSTRAP_NOT_SUPPORTED),
            AlState::SafeOp if from != AlState::Op && from != AlState::SafeOp => {
                let (outputs, inputs) = self.od.layouts().ok_or(al_status::INVALID_OUTPUT_CONFIG)?;
                self.outputs = outputs;
                self.inputs = inputs;
                if self.timing == Timing::Lockstep {
                    self.latch(self.step);
                }
            }
            AlState::Init => self.coe.reset(),
            _ => {}
        }
        let now = self.now_ns;
        if from == AlState::Op && to != AlState::Op {
            self.al = to;
            self.leave_op(now);
        }
        self.al = to;
        if self.timing == Timing::Realtime && to == AlState::SafeOp && self.t0_ns.is_none() {
            // The plant's clock starts at the first time the drive is given from here on.
            self.latched_seq = NONE;
        }
        Ok(())
    }

    fn process_data_len(&self) -> (usize, usize) {
        match self.al {
            AlState::SafeOp | AlState::Op => (self.outputs.len(), self.inputs.len()),
            _ => self.od.layouts().map_or((0, 0), |(o, i)| (o.len(), i.len())),
        }
    }

    fn write_outputs(&mut self, outputs: &[u8], op: bool, now_ns: u64) {
        self.advance_to(now_ns);
        if !op || self.al != AlState::Op {
            return;
        }
        self.outputs.unpack(outputs, &mut self.od.values);
        let lockstep = self.timing == Timing::Lockstep;
        self.clock_started |= lockstep && self.state == State::OperationEnabled;
        let at_write = if lockstep { self.step } else { self.record.writes };
        if let Some((at, code)) = self.injection {
            if at == at_write && (self.clock_started || !lockstep) {
                self.pending_fault = Some(code);
                self.injection = None;
            }
        }
        self.evaluate(now_ns, true);
        self.record.writes += 1;
        self.record.last_write_ns = now_ns;
        self.record.periods_with_torque_since_write = 0;
        if lockstep && self.clock_started {
            let k = self.step;
            // k·dt, multiplied as `Scenario::t_of_step` does: the offline runner's numbers.
            self.plant.hold(self.held_v, k, k as f64 * self.dt_s, self.dt_s);
            self.step += 1;
            self.latch(self.step);
        } else if !lockstep {
            self.held_seq = self.record.writes - 1;
        }
    }

    fn read_inputs(&mut self, inputs: &mut [u8]) {
        if self.timing == Timing::Realtime && !self.dc && self.t0_ns.is_some() {
            let seq = self.latch_seq(self.now_ns);
            self.latch(seq);
        }
        self.inputs.pack(&self.od.values, inputs);
    }

    fn sync0(&mut self, now_ns: u64) {
        if !self.dc {
            // Sync0 takes over the latching from the frames: a new anchor.
            self.dc = true;
            self.anchor = None;
        }
        self.advance_to(now_ns);
        if self.timing == Timing::Realtime && self.t0_ns.is_some() {
            let seq = self.latch_seq(now_ns);
            self.latch(seq);
        }
    }

    fn watchdog_expired(&mut self, now_ns: u64) {
        self.advance_to(now_ns);
        self.record.watchdog_expiries += 1;
        // In SAFE-OP the outputs are safe already: an expiry there is counted, not a fault.
        if self.al != AlState::Op {
            return;
        }
        self.pending_fault = Some(WATCHDOG_ERROR_CODE);
        self.evaluate(now_ns, false);
        self.al = AlState::SafeOp;
        self.leave_op(now_ns);
    }

    fn tick(&mut self, now_ns: u64) {
        self.advance_to(now_ns);
        // The fault reaction completes without a frame (realtime only: lockstep evaluates at
        // output writes, so that a run does not depend on when ticks came).
        if self.timing == Timing::Realtime && self.state == State::FaultReactionActive {
            self.evaluate(now_ns, false);
        }
    }
}
