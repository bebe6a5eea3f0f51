//! The driver side of the contract: the [`Driver`] trait a plant emulator or a real amplifier
//! implements, and [`run_driver`], the loop every driver gets — the clock, the state publisher,
//! command reception, the watchdog and the start-up handshake. A real driver is one `impl` of
//! three methods plus a `main` that calls [`run_driver`].
//!
//! Timing model (docs/design.md): the driver is the clock master. In `realtime` it wakes on an
//! absolute-deadline grid every period, reads the sensors, publishes the state, then polls for
//! the answering command and applies it the moment it arrives. In `lockstep` it publishes a
//! state, waits for the command answering it, applies it at the start of the period, and only
//! then advances one period: deterministic, and bit-identical to the offline runner.

//!
//! The trait and what it reads are plain data, on the pure side of the feature split (a driver's
//! own model and tests build without the runtime); the kit ([`run_driver`] and its options,
//! summary and error) is the `runtime` feature's.

use crate::sample::{DriveState, Flags, StateSample, NONE};

#[cfg(feature = "runtime")]
mod kit;
#[cfg(feature = "runtime")]
mod pacing;
#[cfg(feature = "runtime")]
pub use kit::{run_driver, DriverOptions, DriverRunError, DriverSummary, LAST_LOOK_DIVISOR};

/// What a driver reads at the start of a period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Measured motor angle θ (rad); with an encoder, `count · 2π / counts_per_rev`.
    pub theta_rad: f64,
    /// Measured motor speed θ̇ (rad/s), or `None` when the drive measures position only.
    pub omega_rad_s: Option<f64>,
    /// The encoder reading behind `theta_rad`, when θ comes from a counting encoder.
    pub encoder: Option<EncoderReading>,
    /// The plant's exact (θ, θ̇) now: an emulator knows them, a real driver gives `None`.
    pub true_state: Option<(f64, f64)>,
    /// The voltage the amplifier puts out now (V).
    pub u_applied_v: f64,
    /// The torque the amplifier produces, D_d(u) (V); the emulator knows it exactly, a real
    /// driver that cannot measure it reports 0.0 and says so.
    pub torque_v: f64,
    /// `seq` of the command being applied, or [`NONE`].
    pub cmd_seq_applied: u64,
    /// The drive's state now: a driver without a drive state machine says
    /// [`DriveState::Enabled`]. Not enabled, the amplifier puts out 0 V whatever it is told
    /// (`u_applied_v` 0, `cmd_seq_applied` [`NONE`]) and the controller answers 0 V.
    pub drive: DriveState,
}

/// An encoder's raw reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncoderReading {
    /// Counts from power-up.
    pub count: i64,
    /// Counts per revolution (> 0).
    pub counts_per_rev: u32,
}

impl Measurement {
    /// The state sample of this measurement at step `seq`, sim time `t_sim_s`: timestamps and
    /// the timing flags left for the caller (the sensing flags, `VELOCITY_NOT_MEASURED` and
    /// `TRUE_STATE`, and the drive's state, its bit and `drive_error_code`, are set here).
    #[inline]
    pub const fn state(&self, seq: u64, t_sim_s: f64) -> StateSample {
        let mut s = StateSample {
            seq,
            t_sim_s,
            theta_rad: self.theta_rad,
            u_applied_v: self.u_applied_v,
            torque_v: self.torque_v,
            cmd_seq_applied: self.cmd_seq_applied,
            flags: self.drive.flags(),
            drive_error_code: self.drive.error_code(),
            ..StateSample::zeroed()
        };
        match self.omega_rad_s {
            Some(omega) => s.omega_rad_s = omega,
            None => s.flags = s.flags.union(Flags::VELOCITY_NOT_MEASURED),
        }
        if let Some(e) = self.encoder {
            s.encoder_count = e.count;
            s.counts_per_rev = e.counts_per_rev;
        }
        if let Some((theta, omega)) = self.true_state {
            s.theta_true_rad = theta;
            s.omega_true_rad_s = omega;
            s.flags = s.flags.union(Flags::TRUE_STATE);
        }
        s
    }
}

/// A plant, emulated or real, driven by [`run_driver`].
pub trait Driver {
    /// Reads the sensors at the start of period `seq`, sim time `t_sim_s = seq·dt`. An emulator
    /// advances its physics up to here first, with the voltage it was last given. A second read
    /// of the same `seq` returns the same reading, with the output as it is now (the kit reads
    /// again after its watchdog cut the output, and at the end of the run).
    fn read(&mut self, seq: u64, t_sim_s: f64) -> Measurement;
    /// Puts out `u_v` from now on; `since_read_s` is the time since this period's `read` (0 in
    /// lockstep). `cmd_seq` is the command's `seq`, [`NONE`] for the safe zero.
    fn apply(&mut self, u_v: f64, cmd_seq: u64, since_read_s: f64);
    /// Puts out zero volts now (watchdog, invalid command, shutdown).
    fn go_safe(&mut self, since_read_s: f64) {
        self.apply(0.0, NONE, since_read_s);
    }
}

/// What [`Injection`] puts in a state (`--inject nan|inf|out-of-range|frozen-seq`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "runtime", derive(clap::ValueEnum))]
pub enum FaultKind {
    /// θ = NaN.
    Nan,
    /// θ̇ = +∞.
    Inf,
    /// θ far outside any physical range (1e9 rad).
    OutOfRange,
    /// `seq` repeats the previous state's (realtime only: lockstep would wait for an answer to
    /// a state that was never sent).
    FrozenSeq,
}

/// Fault injection: every `every`-th published state (k = every−1, 2·every−1, …) is corrupted
/// with `kind`. The plant itself is not affected: only what it publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Injection {
    /// What to corrupt.
    pub kind: FaultKind,
    /// One state in this many (≥ 2).
    pub every: u64,
}

impl Injection {
    /// Corrupts `state` if step `k` is due; returns whether it did.
    #[inline]
    pub fn apply(&self, k: u64, state: &mut StateSample) -> bool {
        if k % self.every != self.every - 1 {
            return false;
        }
        match self.kind {
            FaultKind::Nan => state.theta_rad = f64::NAN,
            FaultKind::Inf => state.omega_rad_s = f64::INFINITY,
            FaultKind::OutOfRange => state.theta_rad = 1e9,
            FaultKind::FrozenSeq => state.seq = k.saturating_sub(1),
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn measurement() -> Measurement {
        Measurement {
            theta_rad: 1.0,
            omega_rad_s: Some(2.0),
            encoder: None,
            true_state: None,
            u_applied_v: 0.5,
            torque_v: 0.25,
            cmd_seq_applied: 6,
            drive: DriveState::Enabled,
        }
    }

    #[test]
    fn a_measurement_says_what_was_measured() {
        let s = measurement().state(7, 0.0007);
        assert_eq!((s.seq, s.theta_rad, s.omega_rad_s, s.cmd_seq_applied), (7, 1.0, 2.0, 6));
        assert!(s.flags.is_empty(), "{:?}", s.flags);
        let m = Measurement {
            omega_rad_s: None,
            encoder: Some(EncoderReading { count: 100, counts_per_rev: 4096 }),
            true_state: Some((1.5, 2.5)),
            ..measurement()
        };
        let s = m.state(7, 0.0007);
        assert!(s.flags.contains(Flags::VELOCITY_NOT_MEASURED | Flags::TRUE_STATE));
        assert_eq!((s.encoder_count, s.counts_per_rev), (100, 4096));
        assert_eq!((s.theta_true_rad, s.omega_true_rad_s), (1.5, 2.5));
        let s =
            Measurement { drive: DriveState::Fault { error_code: 0x2310 }, ..measurement() }.state(7, 0.0);
        assert_eq!((s.flags, s.drive_error_code), (Flags::DRIVE_FAULT, 0x2310));
        assert_eq!(s.drive_state(), DriveState::Fault { error_code: 0x2310 });
    }

    #[test]
    fn an_injection_corrupts_every_nth_state_and_no_other() {
        let inject = Injection { kind: FaultKind::Nan, every: 3 };
        let hits: Vec<u64> = (0..9)
            .filter(|&k| {
                let mut s = measurement().state(k, 0.0);
                inject.apply(k, &mut s)
            })
            .collect();
        assert_eq!(hits, [2, 5, 8]);
        let mut s = measurement().state(5, 0.0);
        Injection { kind: FaultKind::FrozenSeq, every: 3 }.apply(5, &mut s);
        assert_eq!(s.seq, 4, "a frozen seq repeats the previous state's");
    }
}
