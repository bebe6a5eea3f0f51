//! The samples every servo-loop process exchanges (**contract**).
//!
//! Plain data: `#[repr(C)]`, fixed-size numbers only, largest fields first, no padding, a size
//! assert beside each type. [`LAYOUT_VERSION`] is bumped with any change to either layout and is
//! checked at connect time (iceoryx2 itself compares only type name, size and alignment).

#[cfg(feature = "runtime")]
use iceoryx2::prelude::ZeroCopySend;

/// Version of the [`StateSample`] / [`CommandSample`] layouts. Bump with any change.
pub const LAYOUT_VERSION: u32 = 2;

/// The `flags` field of both samples: a set of bits, one per condition. Same layout as a
/// `u32` (the contract's table of bits is in docs/driver-contract.md); test with
/// [`Flags::contains`], build with `|`.
#[derive(Clone, Copy, PartialEq, Eq, Default, Hash)]
#[cfg_attr(feature = "runtime", derive(ZeroCopySend))]
#[repr(C)]
pub struct Flags {
    bits: u32,
}

impl Flags {
    /// No bit set.
    pub const EMPTY: Self = Self::from_bits(0);
    /// The driver's last state of the run; controller and monitor finish on it.
    pub const END_OF_RUN: Self = Self::from_bits(1 << 0);
    /// Driver side: no fresh command within the watchdog limit, the output is zero volts.
    pub const STALE_COMMAND: Self = Self::from_bits(1 << 1);
    /// Controller side: no fresh state within the watchdog limit, the command is safe (0 V).
    pub const STALE_STATE: Self = Self::from_bits(1 << 2);
    /// Controller side: the state was rejected (NaN/Inf, out of range, `seq` not increasing).
    pub const INVALID_STATE: Self = Self::from_bits(1 << 3);
    /// Driver side: the last command was rejected (NaN/Inf, out of range).
    pub const INVALID_COMMAND: Self = Self::from_bits(1 << 4);
    /// Driver side: this period's wake-up came after the next deadline (an overrun).
    pub const OVERRUN: Self = Self::from_bits(1 << 5);
    /// The output of this sample is the safe output (zero volts), whatever the cause.
    pub const SAFE_OUTPUT: Self = Self::from_bits(1 << 6);
    /// Controller side: the estimates were frozen at this step (no adaptation).
    pub const ADAPTATION_FROZEN: Self = Self::from_bits(1 << 7);
    /// Controller side: the law's output or estimates were not finite (the law diverged): this
    /// state is answered with zero volts and the estimates start again from their initial values.
    pub const LAW_RESET: Self = Self::from_bits(1 << 8);
    /// Driver side: the driver measured no θ̇ (it reads position only); `omega_rad_s` is 0.0
    /// and means nothing, the controller estimates the speed itself (`[observer]`).
    pub const VELOCITY_NOT_MEASURED: Self = Self::from_bits(1 << 9);
    /// Driver side: an emulator that knows the plant's exact state put it in `theta_true_rad`
    /// and `omega_true_rad_s` (for the record only: a controller never reads them). A real
    /// driver leaves this bit clear and those fields 0.0.
    pub const TRUE_STATE: Self = Self::from_bits(1 << 10);

    /// Every named bit with its contract name, in bit order (docs, Debug, the monitor's counts).
    pub const NAMED: [(&'static str, Self); 11] = [
        ("END_OF_RUN", Self::END_OF_RUN),
        ("STALE_COMMAND", Self::STALE_COMMAND),
        ("STALE_STATE", Self::STALE_STATE),
        ("INVALID_STATE", Self::INVALID_STATE),
        ("INVALID_COMMAND", Self::INVALID_COMMAND),
        ("OVERRUN", Self::OVERRUN),
        ("SAFE_OUTPUT", Self::SAFE_OUTPUT),
        ("ADAPTATION_FROZEN", Self::ADAPTATION_FROZEN),
        ("LAW_RESET", Self::LAW_RESET),
        ("VELOCITY_NOT_MEASURED", Self::VELOCITY_NOT_MEASURED),
        ("TRUE_STATE", Self::TRUE_STATE),
    ];

    /// The flags of these raw bits (unknown bits are kept: a newer peer's are not lost).
    pub const fn from_bits(bits: u32) -> Self {
        Self { bits }
    }

    /// The raw bits, as they cross the shared memory.
    pub const fn bits(self) -> u32 {
        self.bits
    }

    /// Whether every bit of `other` is set.
    pub const fn contains(self, other: Self) -> bool {
        self.bits & other.bits == other.bits
    }

    /// Whether any bit of `other` is set.
    pub const fn intersects(self, other: Self) -> bool {
        self.bits & other.bits != 0
    }

    /// Whether no bit is set.
    pub const fn is_empty(self) -> bool {
        self.bits == 0
    }

    /// These flags and `other`'s.
    #[must_use]
    pub const fn union(self, other: Self) -> Self {
        Self::from_bits(self.bits | other.bits)
    }

    /// These flags without `other`'s.
    #[must_use]
    pub const fn without(self, other: Self) -> Self {
        Self::from_bits(self.bits & !other.bits)
    }

    /// Sets the bits of `other`.
    pub fn insert(&mut self, other: Self) {
        self.bits |= other.bits;
    }

    /// Clears the bits of `other`.
    pub fn remove(&mut self, other: Self) {
        self.bits &= !other.bits;
    }
}

const _: () = assert!(core::mem::size_of::<Flags>() == 4 && core::mem::align_of::<Flags>() == 4);

impl core::ops::BitOr for Flags {
    type Output = Self;
    fn bitor(self, other: Self) -> Self {
        self.union(other)
    }
}

impl core::ops::BitOrAssign for Flags {
    fn bitor_assign(&mut self, other: Self) {
        self.insert(other);
    }
}

impl core::fmt::Debug for Flags {
    /// `Flags(STALE_COMMAND | SAFE_OUTPUT)`; unknown bits as hex.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let mut rest = *self;
        let mut sep = "";
        f.write_str("Flags(")?;
        for (name, bit) in Self::NAMED.into_iter().filter(|&(_, bit)| self.contains(bit)) {
            write!(f, "{sep}{name}")?;
            sep = " | ";
            rest.remove(bit);
        }
        if !rest.is_empty() {
            write!(f, "{sep}{:#x}", rest.bits)?;
        }
        f.write_str(")")
    }
}

/// No command applied yet (`cmd_seq_applied`), or a timestamp not taken.
pub const NONE: u64 = u64::MAX;

/// The driver's sample of the plant at step `seq`, published once per period.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "runtime", derive(ZeroCopySend))]
#[repr(C)]
#[cfg_attr(feature = "runtime", type_name("servo.State.v2"))]
pub struct StateSample {
    /// Step number k, from 0, increasing by one per period.
    pub seq: u64,
    /// Sim time `k·dt` (s); the controller evaluates the reference here.
    pub t_sim_s: f64,
    /// Measured motor angle θ (rad): with an encoder (`counts_per_rev > 0`) exactly
    /// `encoder_count · 2π / counts_per_rev`.
    pub theta_rad: f64,
    /// Measured motor speed θ̇ (rad/s); 0.0 and meaningless with
    /// [`Flags::VELOCITY_NOT_MEASURED`].
    pub omega_rad_s: f64,
    /// Voltage the amplifier applied at the end of the interval that ended at this sample (V),
    /// after saturation: what the record shows as `u` for step `seq − 1`.
    pub u_applied_v: f64,
    /// Deadzone output D_d(u) at the end of that interval (V, the paper's torque units).
    pub torque_v: f64,
    /// `seq` of the command applied at the end of that interval, or [`NONE`].
    pub cmd_seq_applied: u64,
    /// The absolute deadline of this period (CLOCK_MONOTONIC ns), 0 in lockstep.
    pub t_deadline_ns: u64,
    /// When the driver woke for this period (CLOCK_MONOTONIC ns).
    pub t_wake_ns: u64,
    /// When this sample was published (CLOCK_MONOTONIC ns).
    pub t_publish_ns: u64,
    /// When the command of the previous period reached the driver (CLOCK_MONOTONIC ns), or
    /// [`NONE`]: sensor-to-actuator latency is `t_cmd_rx_ns − t_publish_ns` of the previous state.
    pub t_cmd_rx_ns: u64,
    /// The plant's exact θ now (rad), with [`Flags::TRUE_STATE`] (an emulator); else 0.0.
    pub theta_true_rad: f64,
    /// The plant's exact θ̇ now (rad/s), with [`Flags::TRUE_STATE`]; else 0.0.
    pub omega_true_rad_s: f64,
    /// The encoder's raw count behind `theta_rad` (counts from power-up), with
    /// `counts_per_rev > 0`; else 0.
    pub encoder_count: i64,
    /// Encoder counts per revolution; 0 = `theta_rad` does not come from a counting encoder.
    pub counts_per_rev: u32,
    /// [`LAYOUT_VERSION`] of the publisher.
    pub layout_version: u32,
    /// Condition bits, [`Flags`].
    pub flags: Flags,
    /// Reserved, zero.
    pub _reserved: u32,
}

const _: () = assert!(core::mem::size_of::<StateSample>() == 128);

/// The controller's answer to the state with the same `seq`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "runtime", derive(ZeroCopySend))]
#[repr(C)]
#[cfg_attr(feature = "runtime", type_name("servo.Command.v2"))]
pub struct CommandSample {
    /// The `seq` of the state this command answers.
    pub seq: u64,
    /// Sim time of that state (s).
    pub t_sim_s: f64,
    /// Commanded amplifier input u (V), after the deadzone precompensator.
    pub u_v: f64,
    /// Control law output w (V), before the precompensator.
    pub w_v: f64,
    /// Tracking error e = θd − θ (rad).
    pub e_rad: f64,
    /// Error metric s = ė + λe (rad/s).
    pub s_rad_s: f64,
    /// Ĵ used at this step (V·s²/rad).
    pub j_hat: f64,
    /// B̂ used at this step (V·s/rad).
    pub b_hat: f64,
    /// d̂₊ used at this step (V).
    pub d_plus_hat_v: f64,
    /// d̂₋ used at this step (V).
    pub d_minus_hat_v: f64,
    /// The PD term k_d·s of w (V).
    pub pd_v: f64,
    /// The model terms Ĵ(θ̈d + λė) + B̂·θ̇ of w (V).
    pub model_v: f64,
    /// The robust term k*·sat(s/Φ) of w (V).
    pub robust_v: f64,
    /// The precompensation u − w (V).
    pub precomp_v: f64,
    /// θ̂, the angle the law used (rad): the observer's estimate, or the measured θ without one.
    pub theta_hat_rad: f64,
    /// The speed the law used (rad/s): the observer's estimate, or the measured θ̇.
    pub omega_hat_rad_s: f64,
    /// The observer's lumped disturbance estimate (V, the torque its model misses); 0.0 for an
    /// observer without one.
    pub disturbance_hat_v: f64,
    /// When the answered state reached the controller (CLOCK_MONOTONIC ns), 0 offline.
    pub t_state_rx_ns: u64,
    /// When this command was published (CLOCK_MONOTONIC ns), 0 offline.
    pub t_publish_ns: u64,
    /// [`LAYOUT_VERSION`] of the publisher.
    pub layout_version: u32,
    /// Condition bits, [`Flags`].
    pub flags: Flags,
}

const _: () = assert!(core::mem::size_of::<CommandSample>() == 160);

impl StateSample {
    /// A zeroed sample carrying the current layout version.
    pub const fn zeroed() -> Self {
        Self {
            seq: 0,
            t_sim_s: 0.0,
            theta_rad: 0.0,
            omega_rad_s: 0.0,
            u_applied_v: 0.0,
            torque_v: 0.0,
            cmd_seq_applied: NONE,
            t_deadline_ns: 0,
            t_wake_ns: 0,
            t_publish_ns: 0,
            t_cmd_rx_ns: NONE,
            theta_true_rad: 0.0,
            omega_true_rad_s: 0.0,
            encoder_count: 0,
            counts_per_rev: 0,
            layout_version: LAYOUT_VERSION,
            flags: Flags::EMPTY,
            _reserved: 0,
        }
    }

    /// Whether this is the driver's last state of the run.
    pub const fn is_end_of_run(&self) -> bool {
        self.flags.contains(Flags::END_OF_RUN)
    }

    /// The measured θ̇, or `None` when the driver measured none.
    pub const fn measured_omega(&self) -> Option<f64> {
        if self.flags.contains(Flags::VELOCITY_NOT_MEASURED) {
            None
        } else {
            Some(self.omega_rad_s)
        }
    }

    /// The plant's exact (θ, θ̇), when an emulator gave them.
    pub const fn true_state(&self) -> Option<(f64, f64)> {
        if self.flags.contains(Flags::TRUE_STATE) {
            Some((self.theta_true_rad, self.omega_true_rad_s))
        } else {
            None
        }
    }
}

impl CommandSample {
    /// A zeroed (0 V) command carrying the current layout version.
    pub const fn zeroed() -> Self {
        Self {
            seq: 0,
            t_sim_s: 0.0,
            u_v: 0.0,
            w_v: 0.0,
            e_rad: 0.0,
            s_rad_s: 0.0,
            j_hat: 0.0,
            b_hat: 0.0,
            d_plus_hat_v: 0.0,
            d_minus_hat_v: 0.0,
            pd_v: 0.0,
            model_v: 0.0,
            robust_v: 0.0,
            precomp_v: 0.0,
            theta_hat_rad: 0.0,
            omega_hat_rad_s: 0.0,
            disturbance_hat_v: 0.0,
            t_state_rx_ns: 0,
            t_publish_ns: 0,
            layout_version: LAYOUT_VERSION,
            flags: Flags::EMPTY,
        }
    }
}

/// The monitor's report of how far it has recorded, published every time it drains its
/// buffers. Only a lockstep driver reads it: lockstep runs as fast as IPC allows and must not
/// outrun the monitor's subscriber buffer, or the record would lose samples. In realtime the
/// driver never waits for the monitor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "runtime", derive(ZeroCopySend))]
#[repr(C)]
#[cfg_attr(feature = "runtime", type_name("servo.MonitorProgress.v1"))]
pub struct MonitorProgress {
    /// The highest state `seq` the monitor has taken out of its buffer.
    pub state_seq: u64,
    /// [`LAYOUT_VERSION`] of the publisher.
    pub layout_version: u32,
    /// Reserved, zero.
    pub _reserved: u32,
}

const _: () = assert!(core::mem::size_of::<MonitorProgress>() == 16);

/// Bytes of text a [`StatusSample`] carries.
pub const STATUS_TEXT_BYTES: usize = 1016;

/// A loop process's report of itself, for the run's `report.json`: what its real-time settings
/// did (published once, after it applied them) and its counters at the end of the run. Rare,
/// never in a period's path. The text is UTF-8 JSON lines (docs/driver-contract.md, "Status"),
/// so a driver in any language can write it and a newer field needs no layout change.
#[derive(Clone, Copy)]
#[cfg_attr(feature = "runtime", derive(ZeroCopySend))]
#[repr(C)]
#[cfg_attr(feature = "runtime", type_name("servo.Status.v1"))]
pub struct StatusSample {
    /// [`LAYOUT_VERSION`] of the publisher.
    pub layout_version: u32,
    /// Bytes of `text` used.
    pub len: u32,
    /// JSON lines, `len` bytes of them; the rest is zero.
    pub text: [u8; STATUS_TEXT_BYTES],
}

const _: () = assert!(core::mem::size_of::<StatusSample>() == 1024);

/// The text is longer than a [`StatusSample`] carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a status text of {len} bytes does not fit in {STATUS_TEXT_BYTES}")]
pub struct StatusTooLong {
    /// Its length (bytes).
    pub len: usize,
}

impl StatusSample {
    /// A sample carrying `text`.
    pub fn new(text: &str) -> Result<Self, StatusTooLong> {
        let bytes = text.as_bytes();
        if bytes.len() > STATUS_TEXT_BYTES {
            return Err(StatusTooLong { len: bytes.len() });
        }
        let mut sample =
            Self { layout_version: LAYOUT_VERSION, len: bytes.len() as u32, text: [0; STATUS_TEXT_BYTES] };
        sample.text[..bytes.len()].copy_from_slice(bytes);
        Ok(sample)
    }

    /// The text, or `None` if `len` is out of range or the bytes are not UTF-8.
    pub fn text(&self) -> Option<&str> {
        let bytes = self.text.get(..self.len as usize)?;
        core::str::from_utf8(bytes).ok()
    }
}

impl core::fmt::Debug for StatusSample {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("StatusSample")
            .field("layout_version", &self.layout_version)
            .field("text", &self.text())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::Flags;

    #[test]
    fn flags_test_build_and_print_by_name() {
        let f = Flags::STALE_COMMAND | Flags::SAFE_OUTPUT;
        assert!(f.contains(Flags::SAFE_OUTPUT) && !f.contains(Flags::SAFE_OUTPUT | Flags::OVERRUN));
        assert!(f.intersects(Flags::SAFE_OUTPUT | Flags::OVERRUN));
        assert_eq!(f.bits(), 0b100_0010);
        assert_eq!(f.without(Flags::SAFE_OUTPUT), Flags::STALE_COMMAND);
        assert_eq!(format!("{f:?}"), "Flags(STALE_COMMAND | SAFE_OUTPUT)");
        assert_eq!(format!("{:?}", Flags::from_bits(1 << 20 | 1)), "Flags(END_OF_RUN | 0x100000)");
        assert_eq!(format!("{:?}", Flags::EMPTY), "Flags()");
        let bits: Vec<u32> = Flags::NAMED.iter().map(|(_, b)| b.bits()).collect();
        assert!(bits.iter().enumerate().all(|(i, &b)| b == 1 << i), "NAMED is in bit order: {bits:?}");
    }

    #[test]
    fn a_status_carries_its_text_up_to_the_limit() {
        use super::{StatusSample, STATUS_TEXT_BYTES};
        let s = StatusSample::new("{\"a\":1}\n").expect("fits");
        assert_eq!(s.text(), Some("{\"a\":1}\n"));
        assert!(StatusSample::new(&"x".repeat(STATUS_TEXT_BYTES)).is_ok());
        assert_eq!(
            StatusSample::new(&"x".repeat(STATUS_TEXT_BYTES + 1)).unwrap_err().len,
            STATUS_TEXT_BYTES + 1
        );
        let mut bad = s;
        bad.len = STATUS_TEXT_BYTES as u32 + 1;
        assert_eq!(bad.text(), None);
    }
}
