//! The samples every servo-loop process exchanges (**contract**).
//!
//! Plain data: `#[repr(C)]`, fixed-size numbers only, largest fields first, no padding, a size
//! assert beside each type. [`LAYOUT_VERSION`] is bumped with any change to either layout and is
//! checked at connect time (iceoryx2 itself compares only type name, size and alignment).

#[cfg(feature = "runtime")]
use iceoryx2::prelude::ZeroCopySend;

/// Version of the [`StateSample`] / [`CommandSample`] layouts. Bump with any change.
pub const LAYOUT_VERSION: u32 = 3;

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
    /// The drive is disabled (CiA 402: not ready to switch on, switch on disabled, ready to
    /// switch on, switched on): it puts out no torque. Driver side on a state; on a command,
    /// the controller's 0 V answer to such a state carries it too (why it is 0 V).
    pub const DRIVE_DISABLED: Self = Self::from_bits(1 << 11);
    /// The drive is in quick stop (CiA 402 "quick stop active"): it brakes by itself and takes
    /// no command. Driver side; echoed on the controller's 0 V answer.
    pub const DRIVE_QUICK_STOP: Self = Self::from_bits(1 << 12);
    /// The drive is in fault (CiA 402 "fault reaction active" or "fault"): `drive_error_code`
    /// says which (never 0 with this bit). Driver side; echoed on the controller's 0 V answer.
    pub const DRIVE_FAULT: Self = Self::from_bits(1 << 13);
    /// Any of the drive-state bits: the drive is not enabled. None of them = "operation
    /// enabled", so a driver without a state machine, which sets none, reports an enabled
    /// drive. (A mask, not a bit of its own: not in [`Self::NAMED`].)
    pub const DRIVE_NOT_ENABLED: Self =
        Self::from_bits(Self::DRIVE_DISABLED.bits | Self::DRIVE_QUICK_STOP.bits | Self::DRIVE_FAULT.bits);

    /// Every named bit with its contract name, in bit order (docs, Debug, the monitor's counts).
    pub const NAMED: [(&'static str, Self); 14] = [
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
        ("DRIVE_DISABLED", Self::DRIVE_DISABLED),
        ("DRIVE_QUICK_STOP", Self::DRIVE_QUICK_STOP),
        ("DRIVE_FAULT", Self::DRIVE_FAULT),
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

    /// The bits set in both.
    #[must_use]
    pub const fn intersection(self, other: Self) -> Self {
        Self::from_bits(self.bits & other.bits)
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

/// What a drive can be, as the state sample says it (the CiA 402 drive states folded into
/// what the loop must know: does the amplifier act on the command).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub enum DriveState {
    /// "Operation enabled": the amplifier puts out the command. No drive bit set.
    #[default]
    Enabled,
    /// Disabled (any CiA 402 state short of "operation enabled" that is neither quick stop
    /// nor fault): no torque. [`Flags::DRIVE_DISABLED`].
    Disabled,
    /// "Quick stop active": the drive brakes by itself. [`Flags::DRIVE_QUICK_STOP`].
    QuickStop,
    /// "Fault reaction active" or "fault", with the 0x603F error code (not 0).
    /// [`Flags::DRIVE_FAULT`].
    Fault {
        /// CiA 402 0x603F.
        error_code: u16,
    },
}

impl DriveState {
    /// Every state's name, as the report and the docs spell it, in [`Self::index`] order.
    pub const NAMES: [&'static str; 4] = ["enabled", "disabled", "quick_stop", "fault"];

    /// The state's flag bit (none when enabled).
    pub const fn flags(self) -> Flags {
        match self {
            Self::Enabled => Flags::EMPTY,
            Self::Disabled => Flags::DRIVE_DISABLED,
            Self::QuickStop => Flags::DRIVE_QUICK_STOP,
            Self::Fault { .. } => Flags::DRIVE_FAULT,
        }
    }

    /// The `drive_error_code` a sample carries in this state (0 but in fault).
    pub const fn error_code(self) -> u16 {
        match self {
            Self::Fault { error_code } => error_code,
            _ => 0,
        }
    }

    /// Whether the amplifier acts on commands.
    pub const fn is_enabled(self) -> bool {
        matches!(self, Self::Enabled)
    }

    /// 0 enabled, 1 disabled, 2 quick stop, 3 fault: the index into [`Self::NAMES`].
    pub const fn index(self) -> usize {
        match self {
            Self::Enabled => 0,
            Self::Disabled => 1,
            Self::QuickStop => 2,
            Self::Fault { .. } => 3,
        }
    }

    /// The state's name ([`Self::NAMES`]).
    pub const fn name(self) -> &'static str {
        Self::NAMES[self.index()]
    }
}

/// No command applied yet (`cmd_seq_applied`), or a timestamp not taken.
pub const NONE: u64 = u64::MAX;

/// The driver's sample of the plant at step `seq`, published once per period.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "runtime", derive(ZeroCopySend))]
#[repr(C)]
#[cfg_attr(feature = "runtime", type_name("servo.State.v3"))]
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
    /// The drive's error code (CiA 402 object 0x603F) with [`Flags::DRIVE_FAULT`]; 0 otherwise.
    pub drive_error_code: u16,
    /// Reserved, zero.
    pub _reserved: u16,
}

const _: () = assert!(core::mem::size_of::<StateSample>() == 128);
const _: () = assert!(core::mem::offset_of!(StateSample, drive_error_code) == 124);

/// The controller's answer to the state with the same `seq`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "runtime", derive(ZeroCopySend))]
#[repr(C)]
#[cfg_attr(feature = "runtime", type_name("servo.Command.v3"))]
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
            drive_error_code: 0,
            _reserved: 0,
        }
    }

    /// The drive's state as this sample reports it. Bits that contradict each other (more than
    /// one drive bit) read as the worst of them: fault, then quick stop, then disabled.
    pub const fn drive_state(&self) -> DriveState {
        if self.flags.contains(Flags::DRIVE_FAULT) {
            DriveState::Fault { error_code: self.drive_error_code }
        } else if self.flags.contains(Flags::DRIVE_QUICK_STOP) {
            DriveState::QuickStop
        } else if self.flags.contains(Flags::DRIVE_DISABLED) {
            DriveState::Disabled
        } else {
            DriveState::Enabled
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
    fn a_drive_state_round_trips_through_its_bits_and_code() {
        use super::{DriveState, StateSample};
        let states = [
            DriveState::Enabled,
            DriveState::Disabled,
            DriveState::QuickStop,
            DriveState::Fault { error_code: 0x7500 },
        ];
        for d in states {
            let s =
                StateSample { flags: d.flags(), drive_error_code: d.error_code(), ..StateSample::zeroed() };
            assert_eq!(s.drive_state(), d);
            assert_eq!(d.is_enabled(), !s.flags.intersects(Flags::DRIVE_NOT_ENABLED));
            assert_eq!(DriveState::NAMES[d.index()], d.name());
        }
        // Contradicting bits read as the worst.
        let both = StateSample {
            flags: Flags::DRIVE_DISABLED | Flags::DRIVE_FAULT,
            drive_error_code: 9,
            ..StateSample::zeroed()
        };
        assert_eq!(both.drive_state(), DriveState::Fault { error_code: 9 });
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
