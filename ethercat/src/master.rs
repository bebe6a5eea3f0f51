//! The master's side of one CST drive, as pure functions and plain data: what `ecat-driver`
//! maps, writes and reads each cycle, and how it turns the drive's inputs into the contract's
//! [`Measurement`](common::driver::Measurement). No bus here (the binary owns ethercrab); everything is table-tested.
//!
//! - **The process image** ([`RX_MAPPING`], [`TX_MAPPING`]): RxPDO 0x1600 = controlword,
//!   modes of operation, target torque (5 bytes); TxPDO 0x1A00 = statusword, position actual,
//!   velocity actual, torque actual, error code, modes display (15 bytes), little-endian, in
//!   that order. [`CstInputs::parse`], [`pack_outputs`].
//! - **The drive's state** ([`drive_state`]): CiA 402 "operation enabled" in CST is
//!   [`DriveState::Enabled`]; quick stop active, fault reaction/fault (0x603F) and everything
//!   else (not ready, disabled, enabled in another mode) as the contract's flags say.
//! - **The master's controlword** ([`next_controlword`]): `cia402::master_controlword`, with
//!   the fault reset left out when the user said so (`--fault-reset never`).
//! - **Sensing** ([`Sensing`]): the 32-bit position extended to the contract's 64-bit count,
//!   θ from it exactly as plant-sim's encoder computes it, θ̇ from 0x606C, or differenced from
//!   the counts as plant-sim's `velocity = "difference"` does (bit for bit), or not measured.
//! - **The SM watchdog** ([`sm_watchdog`]): the divider and time registers for a time in ms.

use crate::cia402::{self, State};
use crate::od::MODE_CST;
use crate::units::Units;
use common::config::{Scenario, VelocitySource};
use common::driver::EncoderReading;
use common::sample::DriveState;

/// RxPDO 0x1600 entries, as 0x1600:01.. values (index << 16 | subindex << 8 | bits).
pub const RX_MAPPING: [u32; 3] = [0x6040_0010, 0x6060_0008, 0x6071_0010];
/// TxPDO 0x1A00 entries, see [`RX_MAPPING`].
pub const TX_MAPPING: [u32; 6] =
    [0x6041_0010, 0x6064_0020, 0x606C_0020, 0x6077_0010, 0x603F_0010, 0x6061_0008];
/// Output bytes of [`RX_MAPPING`].
pub const OUTPUTS_LEN: usize = 5;
/// Input bytes of [`TX_MAPPING`].
pub const INPUTS_LEN: usize = 15;
/// 0x1000 device type: the profile in the low 16 bits (402 = drives and motion control).
pub const CIA402_PROFILE: u32 = 402;
/// 0x6502 supported drive modes: bit 9, cyclic synchronous torque.
pub const SUPPORTS_CST: u32 = 1 << 9;
/// The error code a drive in fault shows when its 0x603F says 0 (a drive's bug, or a fault
/// without a code): 0x1000 "generic error" (CiA 301), so that `DRIVE_FAULT` always has one.
pub const GENERIC_ERROR: u16 = 0x1000;

/// The inputs of one cycle ([`TX_MAPPING`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CstInputs {
    /// 0x6041.
    pub statusword: u16,
    /// 0x6064 (counts, wrapping).
    pub position: i32,
    /// 0x606C (velocity units).
    pub velocity: i32,
    /// 0x6077 (‰ of rated torque).
    pub torque: i16,
    /// 0x603F.
    pub error_code: u16,
    /// 0x6061.
    pub mode_display: i8,
}

impl CstInputs {
    /// The inputs in `b` (at least [`INPUTS_LEN`] bytes), or `None` when it is shorter.
    pub fn parse(b: &[u8]) -> Option<Self> {
        let b: &[u8; INPUTS_LEN] = b.get(..INPUTS_LEN)?.try_into().ok()?;
        Some(Self {
            statusword: u16::from_le_bytes([b[0], b[1]]),
            position: i32::from_le_bytes([b[2], b[3], b[4], b[5]]),
            velocity: i32::from_le_bytes([b[6], b[7], b[8], b[9]]),
            torque: i16::from_le_bytes([b[10], b[11]]),
            error_code: u16::from_le_bytes([b[12], b[13]]),
            mode_display: b[14] as i8,
        })
    }
}

/// Writes controlword, CST and `torque` into `out` (at least [`OUTPUTS_LEN`] bytes; shorter is
/// left alone and returns false).
pub fn pack_outputs(out: &mut [u8], controlword: u16, torque: i16) -> bool {
    let Some(out) = out.get_mut(..OUTPUTS_LEN) else { return false };
    out[0..2].copy_from_slice(&controlword.to_le_bytes());
    out[2] = MODE_CST as u8;
    out[3..5].copy_from_slice(&torque.to_le_bytes());
    true
}

/// The contract's drive state of what the drive shows.
pub const fn drive_state(inputs: &CstInputs) -> DriveState {
    match cia402::state_of(inputs.statusword) {
        State::OperationEnabled if inputs.mode_display == MODE_CST => DriveState::Enabled,
        State::QuickStopActive => DriveState::QuickStop,
        State::Fault | State::FaultReactionActive => DriveState::Fault {
            error_code: if inputs.error_code == 0 { GENERIC_ERROR } else { inputs.error_code },
        },
        _ => DriveState::Disabled,
    }
}

/// The controlword to send after the drive showed `statusword`: the master's walk to
/// "operation enabled" (`cia402::master_controlword`), without the fault reset unless
/// `reset_faults` (a drive in fault then gets "disable voltage" and stays there).
pub const fn next_controlword(statusword: u16, previous: u16, reset_faults: bool) -> u16 {
    let state = cia402::state_of(statusword);
    if !reset_faults && matches!(state, State::Fault) {
        return cia402::cw::DISABLE_VOLTAGE;
    }
    cia402::master_controlword(statusword, previous)
}

/// How θ̇ reaches the contract.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Velocity {
    /// 0x606C, the drive's own.
    Drive,
    /// The backward difference of the counts, as plant-sim's `velocity = "difference"`.
    Difference,
    /// None: the state says velocity not measured.
    None,
}

impl Velocity {
    /// The scenario's `[sensor] velocity`: `exact` and `filtered` are the drive's 0x606C (its
    /// own speed measurement), `difference` is differenced here, `none` is none.
    pub const fn of(source: VelocitySource) -> Self {
        match source {
            VelocitySource::Exact | VelocitySource::Filtered => Self::Drive,
            VelocitySource::Difference => Self::Difference,
            VelocitySource::None => Self::None,
        }
    }
}

/// The sensing path: position counts → θ and the count, velocity → θ̇.
#[derive(Debug, Clone)]
pub struct Sensing {
    units: Units,
    velocity: Velocity,
    dt_s: f64,
    count_rad: f64,
    /// The last raw position and the extended count behind it.
    count: Option<(i32, i64)>,
    /// The last (seq, θ) differenced against.
    previous: Option<(u64, f64)>,
}

/// What [`Sensing::measure`] gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensed {
    /// θ (rad) = count · 2π/N.
    pub theta_rad: f64,
    /// θ̇ (rad/s), `None` when not measured.
    pub omega_rad_s: Option<f64>,
    /// The count behind θ.
    pub encoder: EncoderReading,
}

impl Sensing {
    /// The sensing of `scenario` over a drive of `units`.
    pub fn new(scenario: &Scenario, units: Units) -> Self {
        let velocity = Velocity::of(scenario.sensor().velocity);
        // As plant-sim's encoder computes one count (plant_sim::sensor): θ = count · (2π/N).
        let count_rad = units.count_rad();
        Self { units, velocity, dt_s: scenario.dt_s(), count_rad, count: None, previous: None }
    }

    /// The count from power-up: the first reading as it is, then the 32-bit differences
    /// (wrapping) added up, as a 64-bit counter that does not wrap.
    pub fn extend(&mut self, raw: i32) -> i64 {
        let count = match self.count {
            Some((last, count)) => count + i64::from(raw.wrapping_sub(last)),
            None => i64::from(raw),
        };
        self.count = Some((raw, count));
        count
    }

    /// The measurement of period `seq` from `inputs` (once per period: the difference is
    /// taken against the last call).
    pub fn measure(&mut self, seq: u64, inputs: &CstInputs) -> Sensed {
        let count = self.extend(inputs.position);
        let theta_rad = count as f64 * self.count_rad;
        let omega_rad_s = match self.velocity {
            Velocity::Drive => Some(self.units.velocity_rad_s(inputs.velocity)),
            Velocity::Difference => Some(match self.previous {
                Some((prev_seq, prev_rad)) if seq > prev_seq => {
                    (theta_rad - prev_rad) / ((seq - prev_seq) as f64 * self.dt_s)
                }
                _ => 0.0,
            }),
            Velocity::None => None,
        };
        self.previous = Some((seq, theta_rad));
        Sensed {
            theta_rad,
            omega_rad_s,
            encoder: EncoderReading { count, counts_per_rev: self.units.counts_per_rev },
        }
    }
}

/// The SM watchdog registers (0x0400 divider, 0x0420 time) for `ms`: 10 µs units up to
/// 655.35 ms, 100 µs units beyond (up to 6553.5 ms); `None` for 0 (off: time 0). The time is
/// rounded up, so the watchdog never fires before `ms`.
pub fn sm_watchdog(ms: f64) -> Option<(u16, u16)> {
    if ms.is_nan() || ms <= 0.0 {
        return None;
    }
    // The divider counts 40 ns ticks, minus 2: 248 → 10 µs, 2498 → 100 µs.
    let (divider, unit_ms) = if ms <= 655.35 { (248u16, 0.01) } else { (2498u16, 0.1) };
    let units = (ms / unit_ms - 1e-9).ceil().clamp(1.0, f64::from(u16::MAX));
    Some((divider, units as u16))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::cw;

    fn inputs(statusword: u16, mode: i8, error_code: u16) -> CstInputs {
        CstInputs { statusword, mode_display: mode, error_code, ..CstInputs::default() }
    }

    #[test]
    fn the_image_round_trips_and_short_buffers_are_refused() {
        let mut b = [0u8; INPUTS_LEN];
        b[0..2].copy_from_slice(&0x1237u16.to_le_bytes());
        b[2..6].copy_from_slice(&(-5i32).to_le_bytes());
        b[6..10].copy_from_slice(&1234i32.to_le_bytes());
        b[10..12].copy_from_slice(&(-200i16).to_le_bytes());
        b[12..14].copy_from_slice(&0x2310u16.to_le_bytes());
        b[14] = 10;
        let i = CstInputs::parse(&b).unwrap();
        assert_eq!(
            i,
            CstInputs {
                statusword: 0x1237,
                position: -5,
                velocity: 1234,
                torque: -200,
                error_code: 0x2310,
                mode_display: 10
            }
        );
        assert_eq!(CstInputs::parse(&b[..14]), None);
        let mut out = [0u8; OUTPUTS_LEN];
        assert!(pack_outputs(&mut out, 0x000F, -3));
        assert_eq!(out, [0x0F, 0, 10, 0xFD, 0xFF]);
        assert!(!pack_outputs(&mut out[..4], 0, 0));
    }

    #[test]
    fn every_cia402_state_maps_to_the_contract() {
        let table: &[(u16, i8, u16, DriveState)] = &[
            (0x0237, 10, 0, DriveState::Enabled),
            (0x0237, 9, 0, DriveState::Disabled),
            (0x0237, 0, 0, DriveState::Disabled),
            (0x0250, 10, 0, DriveState::Disabled),
            (0x0231, 10, 0, DriveState::Disabled),
            (0x0233, 10, 0, DriveState::Disabled),
            (0x0000, 0, 0, DriveState::Disabled),
            (0x0217, 10, 0, DriveState::QuickStop),
            (0x021F, 10, 0x2310, DriveState::Fault { error_code: 0x2310 }),
            (0x0218, 10, 0x8130, DriveState::Fault { error_code: 0x8130 }),
            (0x0218, 10, 0, DriveState::Fault { error_code: GENERIC_ERROR }),
        ];
        for &(sw, mode, code, want) in table {
            assert_eq!(drive_state(&inputs(sw, mode, code)), want, "statusword {sw:#06x} mode {mode}");
        }
    }

    #[test]
    fn faults_are_reset_only_when_asked() {
        assert_eq!(next_controlword(0x0218, 0, true), cw::FAULT_RESET);
        assert_eq!(next_controlword(0x0218, cw::FAULT_RESET, true), cw::DISABLE_VOLTAGE);
        assert_eq!(next_controlword(0x0218, 0, false), cw::DISABLE_VOLTAGE);
        assert_eq!(next_controlword(0x0218, cw::DISABLE_VOLTAGE, false), cw::DISABLE_VOLTAGE);
        // Anywhere else the walk is the same either way.
        for sw in [0x0250u16, 0x0231, 0x0233, 0x0237, 0x0217] {
            assert_eq!(next_controlword(sw, 0, false), next_controlword(sw, 0, true), "{sw:#06x}");
        }
        assert_eq!(next_controlword(0x0233, cw::SWITCH_ON_CMD, false), cw::ENABLE_OPERATION_CMD);
    }

    #[test]
    fn the_count_extends_across_the_32_bit_wrap() {
        let s = Scenario::builtin("encoder-16k").unwrap();
        let mut sensing = Sensing::new(&s, Units::of(&s));
        assert_eq!(sensing.extend(i32::MAX - 1), i64::from(i32::MAX) - 1);
        assert_eq!(sensing.extend(i32::MIN + 1), i64::from(i32::MAX) + 2);
        assert_eq!(sensing.extend(i32::MAX), i64::from(i32::MAX));
    }

    #[test]
    fn velocity_is_the_drives_or_differenced_as_plant_sim_does() {
        let s = Scenario::builtin("encoder-16k").unwrap();
        let units = Units::of(&s);
        let mut sensing = Sensing::new(&s, units);
        let at = |position, velocity| CstInputs { position, velocity, ..CstInputs::default() };
        let first = sensing.measure(0, &at(100, 999));
        assert_eq!(
            (first.omega_rad_s, first.encoder.count, first.encoder.counts_per_rev),
            (Some(0.0), 100, 16384)
        );
        assert_eq!(first.theta_rad, 100.0 * (core::f64::consts::TAU / 16384.0));
        let next = sensing.measure(1, &at(103, 999));
        let want = (103.0 * units.count_rad() - 100.0 * units.count_rad()) / (1.0 * s.dt_s());
        assert_eq!(next.omega_rad_s.unwrap().to_bits(), want.to_bits());
        let exact = Scenario::builtin("paper-adaptive").unwrap();
        let mut drive = Sensing::new(&exact, Units::of(&exact));
        assert_eq!(drive.measure(0, &at(0, 1 << 20)).omega_rad_s, Some(core::f64::consts::TAU));
    }

    #[test]
    fn the_watchdog_registers_round_up_and_switch_units() {
        assert_eq!(sm_watchdog(0.0), None);
        assert_eq!(sm_watchdog(f64::NAN), None);
        assert_eq!(sm_watchdog(0.3), Some((248, 30)));
        assert_eq!(sm_watchdog(0.75), Some((248, 75)));
        assert_eq!(sm_watchdog(0.301), Some((248, 31)));
        assert_eq!(sm_watchdog(100.0), Some((248, 10_000)));
        assert_eq!(sm_watchdog(1000.0), Some((2498, 10_000)));
        assert_eq!(sm_watchdog(0.001), Some((248, 1)));
    }
}
