//! The drive as a master sees it through [`Application`], without the ESC: PRE-OP SDO
//! remapping, SAFE-OP, OP, the CiA 402 walk to "operation enabled" by the master's own
//! function, torque, and the plant moving exactly as plant-sim's `Emulator` stepped directly
//! with the quantised volts predicts (bit for bit); faults, the watchdog, realtime timing.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::config::Scenario;
use ethercat::app::{al_status, AlState, Application};
use ethercat::cia402::{self, master_controlword, State};
use ethercat::drive::{Drive, Timing, INJECTED_ERROR_CODE, WATCHDOG_ERROR_CODE};
use ethercat::units::Units;
use plant_sim::Emulator;

/// The drive's mailbox through SDO requests, as a master builds them.
struct Master {
    counter: u8,
}

impl Master {
    fn next(&mut self) -> u8 {
        self.counter = if self.counter >= 7 { 1 } else { self.counter + 1 };
        self.counter
    }

    fn sdo(&mut self, drive: &mut Drive, sdo: [u8; 8]) -> [u8; 8] {
        let mut req = vec![10, 0, 0, 0, 0, 0x03 | (self.next() << 4), 0x00, 0x20];
        req.extend(sdo);
        let mut reply = [0u8; 128];
        let n = drive.mailbox(&req, &mut reply);
        assert!(n >= 16, "a reply");
        assert_eq!(reply[5] & 0x0F, 3, "CoE");
        reply[8..16].try_into().unwrap()
    }

    fn write(&mut self, drive: &mut Drive, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        let mut sdo = [0x23 | (((4 - data.len()) as u8) << 2), 0, 0, sub, 0, 0, 0, 0];
        sdo[1..3].copy_from_slice(&index.to_le_bytes());
        sdo[4..4 + data.len()].copy_from_slice(data);
        let r = self.sdo(drive, sdo);
        match r[0] {
            0x60 => Ok(()),
            0x80 => Err(u32::from_le_bytes(r[4..8].try_into().unwrap())),
            other => panic!("download response {other:#04x}"),
        }
    }

    fn read(&mut self, drive: &mut Drive, index: u16, sub: u8) -> Result<u32, u32> {
        let mut sdo = [0x40, 0, 0, sub, 0, 0, 0, 0];
        sdo[1..3].copy_from_slice(&index.to_le_bytes());
        let r = self.sdo(drive, sdo);
        match r[0] {
            0x80 => Err(u32::from_le_bytes(r[4..8].try_into().unwrap())),
            c if c & 0x03 == 0x03 => Ok(u32::from_le_bytes(r[4..8].try_into().unwrap())),
            other => panic!("upload response {other:#04x}"),
        }
    }
}

/// The remapped process image of the test: outputs controlword, target torque, modes of
/// operation (5 bytes); inputs statusword, 16 bits of padding, position, velocity, torque,
/// error code, modes display (17 bytes).
const RX: [u32; 3] = [0x6040_0010, 0x6071_0010, 0x6060_0008];
const TX: [u32; 7] =
    [0x6041_0010, 0x0000_0010, 0x6064_0020, 0x606C_0020, 0x6077_0010, 0x603F_0010, 0x6061_0008];

fn remap(master: &mut Master, drive: &mut Drive) {
    for (assign, pdo, entries) in [(0x1C12u16, 0x1600u16, &RX[..]), (0x1C13, 0x1A00, &TX[..])] {
        master.write(drive, assign, 0, &[0]).unwrap();
        master.write(drive, pdo, 0, &[0]).unwrap();
        for (k, e) in entries.iter().enumerate() {
            master.write(drive, pdo, k as u8 + 1, &e.to_le_bytes()).unwrap();
        }
        master.write(drive, pdo, 0, &[entries.len() as u8]).unwrap();
        master.write(drive, assign, 1, &pdo.to_le_bytes()).unwrap();
        master.write(drive, assign, 0, &[1]).unwrap();
    }
}

/// The inputs of the remapped image.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Inputs {
    statusword: u16,
    position: i32,
    velocity: i32,
    torque: i16,
    error: u16,
    mode: i8,
}

fn inputs(drive: &mut Drive) -> Inputs {
    let mut b = [0xEEu8; 17];
    drive.read_inputs(&mut b);
    assert_eq!(&b[2..4], &[0, 0], "padding is zero");
    Inputs {
        statusword: u16::from_le_bytes([b[0], b[1]]),
        position: i32::from_le_bytes(b[4..8].try_into().unwrap()),
        velocity: i32::from_le_bytes(b[8..12].try_into().unwrap()),
        torque: i16::from_le_bytes([b[12], b[13]]),
        error: u16::from_le_bytes([b[14], b[15]]),
        mode: b[16] as i8,
    }
}

fn outputs(controlword: u16, torque: i16, mode: i8) -> [u8; 5] {
    let (c, t) = (controlword.to_le_bytes(), torque.to_le_bytes());
    [c[0], c[1], t[0], t[1], mode as u8]
}

/// encoder-16k with the bus's quantum in the amplifier: `sim` of it is what the bus gives.
fn scenario() -> Scenario {
    Scenario::builtin("encoder-16k").unwrap().with_overrides(&[("command_quantum_v", "0.001")]).unwrap()
}

fn to_op(drive: &mut Drive, master: &mut Master) {
    drive.request_state(AlState::Init, AlState::PreOp).unwrap();
    remap(master, drive);
    assert_eq!(drive.process_data_len(), (5, 17));
    drive.request_state(AlState::PreOp, AlState::SafeOp).unwrap();
    drive.request_state(AlState::SafeOp, AlState::Op).unwrap();
}

/// The command of step k (V): a slow sine well above the deadzone, not on the quantum grid.
fn command_v(k: u64) -> f64 {
    0.6 * (k as f64 * 1e-3).sin() + 0.123_456
}

/// Runs lockstep cycles from the drive's current state until the plant has run `until_step`
/// periods, checking every input against `reference` stepped with what the drive should apply;
/// returns the writes that left the drive operation enabled. A write runs a period once the
/// clock has started: from the first write that finds the drive enabled (period 0) on.
fn run_checked(drive: &mut Drive, reference: &mut Emulator, units: &Units, until_step: u64) -> u64 {
    let dt = scenario().dt_s();
    let mut previous = 0u16;
    let mut enabled = 0;
    let mut seen = inputs(drive);
    while drive.steps() < until_step {
        let k = drive.steps();
        let runs = k > 0 || cia402::state_of(seen.statusword) == State::OperationEnabled;
        let cw = master_controlword(seen.statusword, previous);
        previous = cw;
        let u = command_v(k);
        drive.write_outputs(&outputs(cw, units.torque_per_mille(u), 10), true, 0);
        seen = inputs(drive);
        let on = cia402::state_of(seen.statusword) == State::OperationEnabled;
        enabled += u64::from(on);
        assert_eq!(drive.steps(), k + u64::from(runs), "write at step {k}: a period iff the clock runs");
        if !runs {
            // The master's walk to "operation enabled": the inputs still show period 0.
            assert_eq!((seen.position, seen.velocity, seen.torque), (0, 0, 0), "walk");
            continue;
        }
        // The reference gets the unquantised volts: its amplifier's quantum does the rest.
        reference.hold(if on { u } else { 0.0 }, k, k as f64 * dt, dt);
        let m = reference.measure(k + 1);
        let want = (m.encoder.unwrap().count as i32, units.velocity_units(m.omega_rad_s.unwrap()));
        assert_eq!((seen.position, seen.velocity), want, "step {k}");
        assert_eq!(seen.torque, units.torque_per_mille(m.torque_v), "step {k}");
        assert_eq!(seen.mode, 10);
    }
    let (a, b) = (drive.plant().servo(), reference.servo());
    assert_eq!(
        (a.theta_rad().to_bits(), a.omega_rad_s().to_bits()),
        (b.theta_rad().to_bits(), b.omega_rad_s().to_bits())
    );
    enabled
}

#[test]
fn remapped_pdos_enable_the_drive_and_the_plant_moves_as_the_emulator_predicts() {
    let s = scenario();
    let units = Units::of(&s);
    let mut drive = Drive::new(&s, units, Timing::Lockstep);
    let mut master = Master { counter: 0 };
    assert_eq!(drive.state(), State::SwitchOnDisabled, "self test done at power-up");
    to_op(&mut drive, &mut master);
    let first = inputs(&mut drive);
    assert_eq!((first.statusword, first.position, first.error), (0x0250, 0, 0));
    let mut reference = Emulator::new(&s);
    reference.measure(0);
    let enabled = run_checked(&mut drive, &mut reference, &units, 3000);
    // Shutdown, switch on, enable operation: on from the third write, and period 0 is the
    // fourth (the first write that finds the drive enabled).
    assert_eq!(enabled, 3000 + 1);
    assert!(drive.plant().servo().theta_rad() > 0.5, "it moved: {}", drive.plant().servo().theta_rad());
    // The identity and units read back by SDO, in OP too.
    assert_eq!(master.read(&mut drive, 0x1018, 1), Ok(ethercat::drive::VENDOR_ID));
    assert_eq!(master.read(&mut drive, 0x608F, 1), Ok(16384));
    assert_eq!(master.read(&mut drive, 0x6076, 0), Ok(1000));
    assert_eq!(master.read(&mut drive, 0x6041, 0), Ok(0x1237));
    assert_eq!(master.write(&mut drive, 0x1600, 0, &[0]), Err(0x0800_0022), "no remapping in OP");
}

#[test]
fn an_injected_fault_stops_the_torque_until_reset_and_re_enable() {
    let s = scenario();
    let units = Units::of(&s);
    let mut drive = Drive::new(&s, units, Timing::Lockstep);
    let mut master = Master { counter: 0 };
    to_op(&mut drive, &mut master);
    drive.inject_fault(500, INJECTED_ERROR_CODE);
    let mut reference = Emulator::new(&s);
    reference.measure(0);
    run_checked(&mut drive, &mut reference, &units, 500);
    // Write 500: fault reaction (13), torque off; write 501: fault (14), error code shown.
    let torque = units.torque_per_mille(1.0);
    drive.write_outputs(&outputs(0x0F, torque, 10), true, 0);
    let i = inputs(&mut drive);
    assert_eq!((cia402::state_of(i.statusword), i.error), (State::FaultReactionActive, INJECTED_ERROR_CODE));
    assert_eq!(drive.record().held_per_mille, 0);
    reference.hold(0.0, 500, 500.0 * s.dt_s(), s.dt_s());
    reference.measure(501);
    drive.write_outputs(&outputs(0x0F, torque, 10), true, 0);
    let i = inputs(&mut drive);
    assert_eq!((cia402::state_of(i.statusword), i.error), (State::Fault, INJECTED_ERROR_CODE));
    reference.hold(0.0, 501, 501.0 * s.dt_s(), s.dt_s());
    reference.measure(502);
    // The master's function resets and re-enables; the error code clears with the reset.
    let enabled = run_checked(&mut drive, &mut reference, &units, 702);
    assert_eq!(enabled, 200 - 3, "fault reset, shutdown, switch on, then enable operation");
    assert_eq!((drive.state(), inputs(&mut drive).error), (State::OperationEnabled, 0));
}

#[test]
fn the_watchdog_cuts_the_torque_and_faults_the_drive() {
    let s = scenario();
    let units = Units::of(&s);
    let mut drive = Drive::new(&s, units, Timing::Lockstep);
    let mut master = Master { counter: 0 };
    to_op(&mut drive, &mut master);
    let mut reference = Emulator::new(&s);
    reference.measure(0);
    run_checked(&mut drive, &mut reference, &units, 10);
    assert_ne!(drive.record().held_per_mille, 0);
    drive.watchdog_expired(1_000);
    let record = drive.record();
    assert_eq!((record.held_per_mille, record.off_since_ns, record.watchdog_expiries), (0, Some(1_000), 1));
    assert_eq!(drive.al_state(), AlState::SafeOp);
    let i = inputs(&mut drive);
    assert_eq!((cia402::state_of(i.statusword), i.error), (State::FaultReactionActive, WATCHDOG_ERROR_CODE));
    // Outputs in SAFE-OP do nothing: no period runs, no torque.
    drive.write_outputs(&outputs(0x0F, 500, 10), false, 2_000);
    assert_eq!((drive.steps(), drive.record().held_per_mille), (10, 0));
    assert_eq!(
        drive.request_state(AlState::SafeOp, AlState::Bootstrap),
        Err(al_status::BOOTSTRAP_NOT_SUPPORTED)
    );
}

/// Realtime with every frame and Sync0 on the period grid is lockstep, bit for bit; a frame
/// half a period late acts from its arrival.
#[test]
fn realtime_on_the_grid_is_lockstep_and_a_late_frame_acts_from_its_arrival() {
    let s = scenario();
    let units = Units::of(&s);
    let period = s.period_ns();
    let t0 = 7_000_000_000u64;
    let run = |late_at: Option<u64>| {
        let mut drive = Drive::new(&s, units, Timing::Realtime);
        let mut master = Master { counter: 0 };
        to_op(&mut drive, &mut master);
        drive.tick(t0);
        let mut previous = 0;
        for k in 0..400u64 {
            let now = t0 + k * period;
            drive.sync0(now);
            let i = inputs(&mut drive);
            let cw = master_controlword(i.statusword, previous);
            previous = cw;
            let at = if late_at == Some(k) { now + period / 2 } else { now };
            drive.tick(at);
            drive.write_outputs(&outputs(cw, units.torque_per_mille(command_v(k)), 10), true, at);
        }
        drive.sync0(t0 + 400 * period);
        (drive.plant().servo().theta_rad(), drive.plant().servo().omega_rad_s(), drive)
    };
    // Lockstep's clock starts once the drive is enabled, realtime's at once: the realtime
    // drive walks to enabled in its periods 0 and 1 (0 V held), so lockstep walks first and
    // then holds 0 V over its periods 0 and 1.
    let mut lock = Drive::new(&s, units, Timing::Lockstep);
    to_op(&mut lock, &mut Master { counter: 0 });
    let mut previous = 0;
    let mut k = 0u64;
    while k < 400 {
        let i = inputs(&mut lock);
        let cw = master_controlword(i.statusword, previous);
        previous = cw;
        let on = cia402::state_of(i.statusword) == State::OperationEnabled;
        let u = if k < 2 { 0.0 } else { command_v(k) };
        lock.write_outputs(&outputs(cw, units.torque_per_mille(u), 10), true, 0);
        k += u64::from(on);
    }
    assert_eq!(lock.steps(), 400);
    let (theta, omega, mut drive) = run(None);
    let l = lock.plant().servo();
    assert_eq!((theta.to_bits(), omega.to_bits()), (l.theta_rad().to_bits(), l.omega_rad_s().to_bits()));
    assert_eq!(inputs(&mut drive), inputs(&mut lock), "the same inputs, latched by Sync0");
    let (late_theta, _, _) = run(Some(200));
    assert!(late_theta < theta, "half a period less torque: {late_theta} vs {theta}");
    // Torque held with no frame: counted per period until the watchdog (the period the last
    // write was for, ended by the Sync0 above, and 5 more).
    for k in 1..=5 {
        drive.tick(t0 + (400 + k) * period);
    }
    assert_eq!(drive.record().periods_with_torque_since_write, 1 + 5);
    drive.watchdog_expired(t0 + 405 * period + 1);
    drive.tick(t0 + 406 * period);
    let r = drive.record();
    assert_eq!((r.held_per_mille, r.off_since_ns), (0, Some(t0 + 405 * period + 1)));
    assert_eq!(drive.state(), State::Fault, "the reaction completes on the next tick");
}

#[test]
fn a_mode_written_by_sdo_shows_at_once_and_csp_is_refused() {
    let s = scenario();
    let mut drive = Drive::new(&s, Units::of(&s), Timing::Lockstep);
    let mut master = Master { counter: 0 };
    drive.request_state(AlState::Init, AlState::PreOp).unwrap();
    assert_eq!(master.read(&mut drive, 0x6061, 0), Ok(0));
    assert_eq!(master.write(&mut drive, 0x6060, 0, &[8]), Err(0x0609_0030), "CSP");
    assert_eq!(master.write(&mut drive, 0x6060, 0, &[9]), Err(0x0609_0030), "CSV");
    master.write(&mut drive, 0x6060, 0, &[10]).unwrap();
    assert_eq!(master.read(&mut drive, 0x6061, 0), Ok(10));
    assert_eq!(master.read(&mut drive, 0x6502, 0), Ok(1 << 9), "CST only");
    assert_eq!(master.read(&mut drive, 0x6041, 0), Ok(0x0250));
    // The default image: 5 bytes out, 15 in.
    assert_eq!(drive.process_data_len(), (5, 15));
}

/// Sync0 jittering ±40 % of a period, its phase near the plant's period boundary: each pulse
/// still latches the next period, none repeated, none skipped.
#[test]
fn a_jittering_sync0_latches_one_period_per_pulse() {
    let s = scenario();
    let period = s.period_ns();
    let mut drive = Drive::new(&s, Units::of(&s), Timing::Realtime);
    to_op(&mut drive, &mut Master { counter: 0 });
    let t0 = 1_000_000u64;
    drive.tick(t0);
    let first = t0 + period * 95 / 100;
    let mut from = None;
    for k in 0..1000u64 {
        let jitter = if k % 2 == 0 { period * 4 / 10 } else { 0 };
        drive.sync0(first + k * period + jitter);
        let seq = drive.latched_period().unwrap();
        let from = *from.get_or_insert(seq);
        assert_eq!(seq, from + k, "pulse {k}");
    }
}
