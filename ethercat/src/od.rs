//! The object dictionary of the emulated CiA 402 drive: every object the SDO server
//! ([`crate::coe`]) reads and writes, the PDO assignment (0x1C12/0x1C13) and mapping
//! (0x1600/0x1A00) the master may change in PRE-OP, and the process image packed and unpacked
//! per that mapping ([`PdoLayout`]).
//!
//! Plain data and `match`es: no allocation, no lock. The drive ([`crate::drive`]) writes the
//! actual values ([`Values`]) each cycle and reads the commands from it.
//!
//! Rules (the SDO abort code in parentheses, [`crate::coe::abort`]):
//! - an unknown index (0x06020000), an unknown subindex (0x06090011);
//! - a write to a read-only entry (0x06010002), of the wrong length (0x06070010);
//! - the PDO assignment and mapping are written only in PRE-OP (0x08000022), the mapping's
//!   entries only while its subindex 0 is 0 (0x08000022); an entry that is not a mappable
//!   object of that direction, or whose length is not the object's (0x06040041); more than
//!   [`MAX_ENTRIES`] entries (0x06090031); an assignment other than 0x1600/0x1A00 (0x06090030);
//! - modes of operation 0x6060: 0 (no mode) and 10 (CST) only (0x06090030) (CSP and CSV are
//!   refused: the loop commands torque, see docs/ethercat-drive.md).

use crate::app::AlState;
use crate::coe::abort;

/// Most entries one PDO maps (its mapping object's subindices 1–8).
pub const MAX_ENTRIES: usize = 8;

/// CiA 402 "modes of operation" value of Cyclic Synchronous Torque, the one mode served.
pub const MODE_CST: i8 = 10;

/// Device type 0x1000: CiA 402 (0x0192), servo drive (0x0002 in the high word).
pub const DEVICE_TYPE: u32 = 0x0002_0192;

/// 0x6502 supported drive modes: bit 9 = CST only.
pub const SUPPORTED_MODES: u32 = 1 << 9;

/// 0x1C32/0x1C33:04 synchronisation types supported (ETG.1020): free run (bit 0), SM
/// synchronous (bit 1), DC SYNC0 (bits 2–4 = 001).
pub const SYNC_TYPES_SUPPORTED: u16 = 0x0007;
/// 0x1C32/0x1C33:05 minimum cycle time (ns) the emulator states.
pub const MIN_CYCLE_NS: u32 = 50_000;
/// 0x1C32/0x1C33:01 synchronisation type: free run.
pub const SYNC_FREE_RUN: u16 = 0;
/// 0x1C32/0x1C33:01 synchronisation type: DC SYNC0.
pub const SYNC_DC_SYNC0: u16 = 2;

/// A data type of an entry, as the SDO server encodes it (little-endian).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// UNSIGNED8
    U8,
    /// UNSIGNED16
    U16,
    /// UNSIGNED32
    U32,
    /// INTEGER8
    I8,
    /// INTEGER16
    I16,
    /// INTEGER32
    I32,
    /// VISIBLE_STRING (read-only here).
    Str,
}

impl Kind {
    /// Bytes of a fixed-size value (0 for a string).
    pub const fn bytes(self) -> usize {
        match self {
            Self::U8 | Self::I8 => 1,
            Self::U16 | Self::I16 => 2,
            Self::U32 | Self::I32 => 4,
            Self::Str => 0,
        }
    }
}

/// Who may write an entry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Read-only.
    Ro,
    /// Read and write in any state with a mailbox.
    Rw,
    /// Read always, write in PRE-OP only (PDO assignment and mapping).
    RwPreOp,
    /// Read always, write in PRE-OP and SAFE-OP (synchronisation parameters).
    RwSafeOp,
}

/// What an entry is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Entry {
    /// Its data type.
    pub kind: Kind,
    /// Who may write it.
    pub access: Access,
}

/// The process-data variables a PDO can map, and the padding between them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Var {
    /// 0x6040 controlword (RxPDO).
    Controlword,
    /// 0x6060 modes of operation (RxPDO).
    ModesOfOperation,
    /// 0x6071 target torque (RxPDO).
    TargetTorque,
    /// 0x6072 max torque (RxPDO).
    MaxTorque,
    /// 0x607A target position (RxPDO; stored, unused in CST).
    TargetPosition,
    /// 0x6041 statusword (TxPDO).
    Statusword,
    /// 0x603F error code (TxPDO).
    ErrorCode,
    /// 0x6061 modes of operation display (TxPDO).
    ModesDisplay,
    /// 0x6064 position actual value (TxPDO).
    PositionActual,
    /// 0x606C velocity actual value (TxPDO).
    VelocityActual,
    /// 0x6077 torque actual value (TxPDO).
    TorqueActual,
    /// A gap of this many bytes (mapping entry index 0x0000): written as 0, ignored when read.
    Pad(u8),
}

impl Var {
    /// The mappable variable at `index:sub` in the RxPDO (`outputs`) or TxPDO direction.
    pub const fn of(index: u16, sub: u8, outputs: bool) -> Option<Self> {
        if sub != 0 {
            return None;
        }
        Some(match (index, outputs) {
            (0x6040, true) => Self::Controlword,
            (0x6060, true) => Self::ModesOfOperation,
            (0x6071, true) => Self::TargetTorque,
            (0x6072, true) => Self::MaxTorque,
            (0x607A, true) => Self::TargetPosition,
            (0x6041, false) => Self::Statusword,
            (0x603F, false) => Self::ErrorCode,
            (0x6061, false) => Self::ModesDisplay,
            (0x6064, false) => Self::PositionActual,
            (0x606C, false) => Self::VelocityActual,
            (0x6077, false) => Self::TorqueActual,
            _ => return None,
        })
    }

    /// Its length in the process image (bytes).
    pub const fn bytes(self) -> usize {
        match self {
            Self::ModesOfOperation | Self::ModesDisplay => 1,
            Self::Controlword | Self::TargetTorque | Self::MaxTorque => 2,
            Self::Statusword | Self::ErrorCode | Self::TorqueActual => 2,
            Self::TargetPosition | Self::PositionActual | Self::VelocityActual => 4,
            Self::Pad(n) => n as usize,
        }
    }

    /// The variable a mapping entry (`index << 16 | sub << 8 | bits`) names, if it can be mapped
    /// in that direction with that length; padding is index 0x0000 with whole bytes (8–32 bits).
    pub const fn of_entry(entry: u32, outputs: bool) -> Option<Self> {
        let (index, sub, bits) = ((entry >> 16) as u16, (entry >> 8) as u8, entry as u8);
        if index == 0 {
            return if sub == 0 && bits > 0 && bits <= 32 && bits % 8 == 0 {
                Some(Self::Pad(bits / 8))
            } else {
                None
            };
        }
        match Self::of(index, sub, outputs) {
            Some(v) if v.bytes() * 8 == bits as usize => Some(v),
            _ => None,
        }
    }
}

/// The drive's variables behind the CiA 402 objects: the drive writes the actual values, the
/// master (by PDO or SDO) the commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Values {
    /// 0x1001 error register (bit 0: generic error, set in fault).
    pub error_register: u8,
    /// 0x603F error code (0 = none).
    pub error_code: u16,
    /// 0x6040 controlword.
    pub controlword: u16,
    /// 0x6041 statusword.
    pub statusword: u16,
    /// 0x6060 modes of operation.
    pub modes_of_operation: i8,
    /// 0x6061 modes of operation display.
    pub modes_display: i8,
    /// 0x6064 position actual value (encoder counts).
    pub position_actual: i32,
    /// 0x606C velocity actual value ([`crate::units`]).
    pub velocity_actual: i32,
    /// 0x6071 target torque (‰ of rated torque).
    pub target_torque: i16,
    /// 0x6072 max torque (‰ of rated torque).
    pub max_torque: u16,
    /// 0x6077 torque actual value (‰ of rated torque).
    pub torque_actual: i16,
    /// 0x607A target position (counts; stored, unused in CST).
    pub target_position: i32,
}

/// The fixed facts the dictionary serves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fixed {
    /// 0x1018:01–04.
    pub identity: [u32; 4],
    /// 0x1008 manufacturer device name.
    pub name: &'static str,
    /// 0x1009 manufacturer hardware version.
    pub hw_version: &'static str,
    /// 0x100A manufacturer software version.
    pub sw_version: &'static str,
    /// 0x6076 rated torque ([`crate::units`]: mN·m-equivalent, 1 unit = 1 mV of the plant's
    /// torque).
    pub rated_torque: u32,
    /// 0x608F:01 encoder increments per 0x608F:02 (= 1) motor revolution.
    pub encoder_increments: u32,
    /// 0x1C32/0x1C33:02 cycle time at power-up (ns): the scenario's period.
    pub cycle_ns: u32,
}

/// One PDO's mapping object (0x1600 or 0x1A00): count and entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mapping {
    /// Subindex 0: entries in use.
    pub count: u8,
    /// Subindices 1–8: `index << 16 | sub << 8 | bits`.
    pub entries: [u32; MAX_ENTRIES],
}

impl Mapping {
    /// A mapping of `entries` (at most [`MAX_ENTRIES`]; more are cut).
    pub fn of(entries: &[u32]) -> Self {
        let mut m = Self { count: 0, entries: [0; MAX_ENTRIES] };
        for (slot, e) in m.entries.iter_mut().zip(entries) {
            *slot = *e;
            m.count += 1;
        }
        m
    }
}

/// The process image of one direction, as the mapping stood when SAFE-OP was entered: each
/// variable at its byte offset. Precomputed so that a cycle only copies bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoLayout {
    vars: [(Var, usize); MAX_ENTRIES],
    count: usize,
    len: usize,
}

impl PdoLayout {
    /// The layout of `mapping` (`assigned`: the PDO is in 0x1C12/0x1C13) for `outputs` or
    /// inputs; `None` if an entry is not mappable there (the dictionary refuses those, so only
    /// a bug makes one).
    pub fn of(mapping: &Mapping, assigned: bool, outputs: bool) -> Option<Self> {
        let mut layout = Self { vars: [(Var::Pad(0), 0); MAX_ENTRIES], count: 0, len: 0 };
        if !assigned {
            return Some(layout);
        }
        for &e in &mapping.entries[..usize::from(mapping.count).min(MAX_ENTRIES)] {
            let var = Var::of_entry(e, outputs)?;
            layout.vars[layout.count] = (var, layout.len);
            layout.count += 1;
            layout.len += var.bytes();
        }
        Some(layout)
    }

    /// Bytes of the process image.
    pub const fn len(&self) -> usize {
        self.len
    }

    /// Whether it maps nothing.
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The variables and their offsets.
    pub fn vars(&self) -> &[(Var, usize)] {
        &self.vars[..self.count]
    }

    /// Packs `values` into `out` (inputs, TxPDO); bytes beyond the layout are left alone.
    #[inline]
    pub fn pack(&self, values: &Values, out: &mut [u8]) {
        for &(var, at) in self.vars() {
            let n = var.bytes();
            let Some(dst) = out.get_mut(at..at + n) else { return };
            match var {
                Var::Statusword => dst.copy_from_slice(&values.statusword.to_le_bytes()),
                Var::ErrorCode => dst.copy_from_slice(&values.error_code.to_le_bytes()),
                Var::ModesDisplay => dst.copy_from_slice(&values.modes_display.to_le_bytes()),
                Var::PositionActual => dst.copy_from_slice(&values.position_actual.to_le_bytes()),
                Var::VelocityActual => dst.copy_from_slice(&values.velocity_actual.to_le_bytes()),
                Var::TorqueActual => dst.copy_from_slice(&values.torque_actual.to_le_bytes()),
                Var::Controlword => dst.copy_from_slice(&values.controlword.to_le_bytes()),
                Var::ModesOfOperation => dst.copy_from_slice(&values.modes_of_operation.to_le_bytes()),
                Var::TargetTorque => dst.copy_from_slice(&values.target_torque.to_le_bytes()),
                Var::MaxTorque => dst.copy_from_slice(&values.max_torque.to_le_bytes()),
                Var::TargetPosition => dst.copy_from_slice(&values.target_position.to_le_bytes()),
                Var::Pad(_) => dst.fill(0),
            }
        }
    }

    /// Unpacks `data` (outputs, RxPDO) into `values`; a short buffer leaves the rest alone.
    #[inline]
    pub fn unpack(&self, data: &[u8], values: &mut Values) {
        for &(var, at) in self.vars() {
            let Some(src) = data.get(at..at + var.bytes()) else { return };
            let u16_of = |s: &[u8]| u16::from_le_bytes([s[0], s[1]]);
            let i32_of = |s: &[u8]| i32::from_le_bytes([s[0], s[1], s[2], s[3]]);
            match var {
                Var::Controlword => values.controlword = u16_of(src),
                Var::ModesOfOperation => values.modes_of_operation = src[0] as i8,
                Var::TargetTorque => values.target_torque = u16_of(src) as i16,
                Var::MaxTorque => values.max_torque = u16_of(src),
                Var::TargetPosition => values.target_position = i32_of(src),
                // Inputs and padding mapped into the outputs cannot happen (refused); ignored.
                _ => {}
            }
        }
    }
}

/// The default RxPDO 0x1600 (what issue 24's driver maps): controlword, modes of operation,
/// target torque.
pub const DEFAULT_RX: [u32; 3] = [0x6040_0010, 0x6060_0008, 0x6071_0010];
/// The default TxPDO 0x1A00: statusword, position actual, velocity actual, torque actual,
/// error code, modes display.
pub const DEFAULT_TX: [u32; 6] =
    [0x6041_0010, 0x6064_0020, 0x606C_0020, 0x6077_0010, 0x603F_0010, 0x6061_0008];

/// The object dictionary. See the module docs for its rules.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ObjectDictionary {
    /// The variables behind the CiA 402 objects.
    pub values: Values,
    fixed: Fixed,
    /// 0x1C12 / 0x1C13 subindex 0: 0 or 1 PDO assigned (0x1600 / 0x1A00).
    rx_assigned: u8,
    tx_assigned: u8,
    rx: Mapping,
    tx: Mapping,
    /// 0x1C32 (outputs) and 0x1C33 (inputs) subindex 1 (synchronisation type) and 2 (cycle
    /// time, ns), as the master set them: stated, not acted on (the drive's timing is the ESC's
    /// Sync0 or its frames, see `crate::drive`).
    sync_type: [u16; 2],
    cycle_ns: [u32; 2],
}

/// A value read from the dictionary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Value {
    /// A number of its [`Kind`], as its little-endian bytes (`len` of them).
    Num {
        /// The bytes, low first.
        bytes: [u8; 4],
        /// How many count.
        len: usize,
    },
    /// A string.
    Str(&'static str),
}

impl Value {
    fn u8(v: u8) -> Self {
        Self::Num { bytes: [v, 0, 0, 0], len: 1 }
    }
    fn u16(v: u16) -> Self {
        let b = v.to_le_bytes();
        Self::Num { bytes: [b[0], b[1], 0, 0], len: 2 }
    }
    fn u32(v: u32) -> Self {
        Self::Num { bytes: v.to_le_bytes(), len: 4 }
    }

    /// Its encoded bytes.
    pub fn bytes(&self) -> &[u8] {
        match self {
            Self::Num { bytes, len } => &bytes[..*len],
            Self::Str(s) => s.as_bytes(),
        }
    }
}

/// How many subindices (beyond 0) a record or array has, `None` for a plain variable; `None`
/// also for an unknown index (see [`ObjectDictionary::entry`]).
const fn max_sub(index: u16) -> Option<u8> {
    match index {
        0x1018 => Some(4),
        0x1C00 => Some(4),
        0x1C12 | 0x1C13 => Some(1),
        0x1600 | 0x1A00 => Some(MAX_ENTRIES as u8),
        0x608F => Some(2),
        0x1C32 | 0x1C33 => Some(5),
        _ => None,
    }
}

impl ObjectDictionary {
    /// The dictionary at power-up: default mapping, no mode selected, max torque unlimited
    /// (32767 ‰: the amplifier's own `u_max_v` saturates).
    pub fn new(fixed: Fixed) -> Self {
        Self {
            values: Values { max_torque: i16::MAX as u16, ..Values::default() },
            fixed,
            rx_assigned: 1,
            tx_assigned: 1,
            rx: Mapping::of(&DEFAULT_RX),
            tx: Mapping::of(&DEFAULT_TX),
            sync_type: [SYNC_FREE_RUN; 2],
            cycle_ns: [fixed.cycle_ns; 2],
        }
    }

    /// The fixed facts.
    pub fn fixed(&self) -> &Fixed {
        &self.fixed
    }

    /// The process-image layouts (outputs, inputs) of the mapping as it is now.
    pub fn layouts(&self) -> Option<(PdoLayout, PdoLayout)> {
        Some((
            PdoLayout::of(&self.rx, self.rx_assigned == 1, true)?,
            PdoLayout::of(&self.tx, self.tx_assigned == 1, false)?,
        ))
    }

    /// The mapping objects (RxPDO 0x1600, TxPDO 0x1A00).
    pub fn mappings(&self) -> (&Mapping, &Mapping) {
        (&self.rx, &self.tx)
    }

    /// Whether the object exists, and if it is a record or array its highest subindex.
    pub fn object(&self, index: u16) -> Result<Option<u8>, u32> {
        match self.entry(index, 0) {
            Ok(_) => Ok(max_sub(index)),
            Err(e) => Err(e),
        }
    }

    /// What entry `index:sub` is, or the abort code saying it does not exist.
    pub fn entry(&self, index: u16, sub: u8) -> Result<Entry, u32> {
        use Access::*;
        use Kind::*;
        let e = |kind, access| Ok(Entry { kind, access });
        if let Some(max) = max_sub(index) {
            if sub > max {
                return Err(abort::NO_SUBINDEX);
            }
            return match (index, sub) {
                (0x1C12 | 0x1C13 | 0x1600 | 0x1A00, 0) => e(U8, RwPreOp),
                (_, 0) => e(U8, Ro),
                (0x1C00, _) => e(U8, Ro),
                (0x1018, _) | (0x608F, _) => e(U32, Ro),
                (0x1C12 | 0x1C13, _) => e(U16, RwPreOp),
                (0x1C32 | 0x1C33, 1) => e(U16, RwSafeOp),
                (0x1C32 | 0x1C33, 2) => e(U32, RwSafeOp),
                (0x1C32 | 0x1C33, 4) => e(U16, Ro),
                (0x1C32 | 0x1C33, _) => e(U32, Ro),
                _ => e(U32, RwPreOp),
            };
        }
        let entry = match index {
            0x1000 => e(U32, Ro),
            0x1001 => e(U8, Ro),
            0x1008..=0x100A => e(Str, Ro),
            0x603F | 0x6041 => e(U16, Ro),
            0x6040 | 0x6072 => e(U16, Rw),
            0x6060 => e(I8, Rw),
            0x6061 => e(I8, Ro),
            0x6064 | 0x606C => e(I32, Ro),
            0x6071 => e(I16, Rw),
            0x6076 | 0x6502 => e(U32, Ro),
            0x6077 => e(I16, Ro),
            0x607A => e(I32, Rw),
            _ => return Err(abort::NO_OBJECT),
        };
        if sub != 0 {
            return Err(abort::NO_SUBINDEX);
        }
        entry
    }

    /// Reads `index:sub`.
    pub fn read(&self, index: u16, sub: u8) -> Result<Value, u32> {
        self.entry(index, sub)?;
        let v = &self.values;
        let f = &self.fixed;
        Ok(match (index, sub) {
            (0x1000, _) => Value::u32(DEVICE_TYPE),
            (0x1001, _) => Value::u8(v.error_register),
            (0x1008, _) => Value::Str(f.name),
            (0x1009, _) => Value::Str(f.hw_version),
            (0x100A, _) => Value::Str(f.sw_version),
            (0x1018, 0) => Value::u8(4),
            (0x1018, s) => Value::u32(f.identity[usize::from(s - 1)]),
            (0x1C00, 0) => Value::u8(4),
            // SM0 mailbox out, SM1 mailbox in, SM2 outputs, SM3 inputs.
            (0x1C00, s) => Value::u8(s),
            (0x1C12, 0) => Value::u8(self.rx_assigned),
            (0x1C13, 0) => Value::u8(self.tx_assigned),
            (0x1C12, _) => Value::u16(0x1600),
            (0x1C13, _) => Value::u16(0x1A00),
            (0x1600, 0) => Value::u8(self.rx.count),
            (0x1A00, 0) => Value::u8(self.tx.count),
            (0x1600, s) => Value::u32(self.rx.entries[usize::from(s - 1)]),
            (0x1A00, s) => Value::u32(self.tx.entries[usize::from(s - 1)]),
            (0x603F, _) => Value::u16(v.error_code),
            (0x6040, _) => Value::u16(v.controlword),
            (0x6041, _) => Value::u16(v.statusword),
            (0x6060, _) => Value::u8(v.modes_of_operation as u8),
            (0x6061, _) => Value::u8(v.modes_display as u8),
            (0x6064, _) => Value::u32(v.position_actual as u32),
            (0x606C, _) => Value::u32(v.velocity_actual as u32),
            (0x6071, _) => Value::u16(v.target_torque as u16),
            (0x6072, _) => Value::u16(v.max_torque),
            (0x6076, _) => Value::u32(f.rated_torque),
            (0x6077, _) => Value::u16(v.torque_actual as u16),
            (0x607A, _) => Value::u32(v.target_position as u32),
            (0x1C32 | 0x1C33, 0) => Value::u8(5),
            (0x1C32 | 0x1C33, 1) => Value::u16(self.sync_type[usize::from(index - 0x1C32)]),
            (0x1C32 | 0x1C33, 2) => Value::u32(self.cycle_ns[usize::from(index - 0x1C32)]),
            (0x1C32 | 0x1C33, 3) => Value::u32(0),
            (0x1C32 | 0x1C33, 4) => Value::u16(SYNC_TYPES_SUPPORTED),
            (0x1C32 | 0x1C33, _) => Value::u32(MIN_CYCLE_NS),
            (0x608F, 0) => Value::u8(2),
            (0x608F, 1) => Value::u32(f.encoder_increments),
            (0x608F, _) => Value::u32(1),
            (0x6502, _) => Value::u32(SUPPORTED_MODES),
            _ => return Err(abort::NO_OBJECT),
        })
    }

    /// Writes `data` (exactly the entry's length) to `index:sub` in AL state `state`.
    pub fn write(&mut self, index: u16, sub: u8, data: &[u8], state: AlState) -> Result<(), u32> {
        let entry = self.entry(index, sub)?;
        match entry.access {
            Access::Ro => return Err(abort::READ_ONLY),
            Access::RwPreOp if state != AlState::PreOp => return Err(abort::NOT_IN_THIS_STATE),
            Access::RwSafeOp if !matches!(state, AlState::PreOp | AlState::SafeOp) => {
                return Err(abort::NOT_IN_THIS_STATE)
            }
            _ => {}
        }
        if data.len() != entry.kind.bytes() {
            return Err(abort::LENGTH_MISMATCH);
        }
        let mut b = [0u8; 4];
        b[..data.len()].copy_from_slice(data);
        let (u8v, u16v, u32v) = (b[0], u16::from_le_bytes([b[0], b[1]]), u32::from_le_bytes(b));
        let v = &mut self.values;
        match (index, sub) {
            (0x6040, _) => v.controlword = u16v,
            (0x6060, _) => match u8v as i8 {
                m @ (0 | MODE_CST) => v.modes_of_operation = m,
                _ => return Err(abort::VALUE_RANGE),
            },
            (0x6071, _) => v.target_torque = u16v as i16,
            (0x6072, _) => v.max_torque = u16v,
            (0x607A, _) => v.target_position = u32v as i32,
            (0x1C32 | 0x1C33, 1) => match u16v {
                0..=SYNC_DC_SYNC0 => self.sync_type[usize::from(index - 0x1C32)] = u16v,
                _ => return Err(abort::VALUE_RANGE),
            },
            (0x1C32 | 0x1C33, 2) if u32v < MIN_CYCLE_NS && u32v != 0 => return Err(abort::VALUE_TOO_LOW),
            (0x1C32 | 0x1C33, 2) => self.cycle_ns[usize::from(index - 0x1C32)] = u32v,
            (0x1C12 | 0x1C13, 0) if u8v > 1 => return Err(abort::VALUE_TOO_HIGH),
            (0x1C12, 0) => self.rx_assigned = u8v,
            (0x1C13, 0) => self.tx_assigned = u8v,
            (0x1C12 | 0x1C13, _) => {
                let own = if index == 0x1C12 { 0x1600 } else { 0x1A00 };
                let assigned = if index == 0x1C12 { self.rx_assigned } else { self.tx_assigned };
                if assigned != 0 {
                    return Err(abort::NOT_IN_THIS_STATE);
                }
                if u16v != own {
                    return Err(abort::VALUE_RANGE);
                }
            }
            (0x1600 | 0x1A00, 0) => {
                let outputs = index == 0x1600;
                let m = if outputs { &mut self.rx } else { &mut self.tx };
                if usize::from(u8v) > MAX_ENTRIES {
                    return Err(abort::VALUE_TOO_HIGH);
                }
                let candidate = Mapping { count: u8v, ..*m };
                if PdoLayout::of(&candidate, true, outputs).is_none() {
                    return Err(abort::CANNOT_MAP);
                }
                m.count = u8v;
            }
            (0x1600 | 0x1A00, s) => {
                let outputs = index == 0x1600;
                let m = if outputs { &mut self.rx } else { &mut self.tx };
                if m.count != 0 {
                    return Err(abort::NOT_IN_THIS_STATE);
                }
                if Var::of_entry(u32v, outputs).is_none() {
                    return Err(abort::CANNOT_MAP);
                }
                m.entries[usize::from(s - 1)] = u32v;
            }
            _ => return Err(abort::READ_ONLY),
        }
        Ok(())
    }

    /// Reads a whole object (complete access from subindex `from`, 0 or 1) into `out`:
    /// subindex 0 as 16 bits (its byte and a zero pad, as ETG.1000.6 packs it), then each
    /// subindex up to the count. Returns the length, or the abort code (a plain variable or a
    /// `from` above 1: [`abort::UNSUPPORTED_ACCESS`]; `out` too small: [`abort::LENGTH_TOO_HIGH`]).
    pub fn read_complete(&self, index: u16, from: u8, out: &mut [u8]) -> Result<usize, u32> {
        let Some(max) = self.object(index)? else { return Err(abort::UNSUPPORTED_ACCESS) };
        if from > 1 {
            return Err(abort::UNSUPPORTED_ACCESS);
        }
        let count = match self.read(index, 0)?.bytes() {
            [c] => (*c).min(max),
            _ => max,
        };
        let mut at = 0;
        let mut put = |bytes: &[u8]| -> Result<(), u32> {
            let dst = out.get_mut(at..at + bytes.len()).ok_or(abort::LENGTH_TOO_HIGH)?;
            dst.copy_from_slice(bytes);
            at += bytes.len();
            Ok(())
        };
        if from == 0 {
            put(&[count, 0])?;
        }
        for s in 1..=count {
            put(self.read(index, s)?.bytes())?;
        }
        Ok(at)
    }

    /// Writes a whole PDO assignment or mapping object by complete access from subindex 0
    /// (`data`: count as 16 bits, then the entries): the entries first, then the count, each
    /// by the rules of [`Self::write`]. Other objects: [`abort::UNSUPPORTED_ACCESS`].
    pub fn write_complete(&mut self, index: u16, from: u8, data: &[u8], state: AlState) -> Result<(), u32> {
        let Some(max) = self.object(index)? else { return Err(abort::UNSUPPORTED_ACCESS) };
        if from != 0 || !matches!(index, 0x1C12 | 0x1C13 | 0x1600 | 0x1A00) {
            return Err(abort::UNSUPPORTED_ACCESS);
        }
        let width = if matches!(index, 0x1C12 | 0x1C13) { 2 } else { 4 };
        let (&count, rest) = data.split_first().ok_or(abort::LENGTH_MISMATCH)?;
        let rest = rest.get(1..).ok_or(abort::LENGTH_MISMATCH)?;
        if count > max {
            return Err(abort::VALUE_TOO_HIGH);
        }
        if rest.len() != usize::from(count) * width {
            return Err(abort::LENGTH_MISMATCH);
        }
        self.write(index, 0, &[0], state)?;
        for (s, chunk) in (1..=count).zip(rest.chunks_exact(width)) {
            self.write(index, s, chunk, state)?;
        }
        self.write(index, 0, &[count], state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn od() -> ObjectDictionary {
        ObjectDictionary::new(Fixed {
            identity: [0x0E5E_0000, 0x0402, 1, 7],
            name: "drive",
            hw_version: "hw",
            sw_version: "sw",
            rated_torque: 1000,
            encoder_increments: 16384,
            cycle_ns: 100_000,
        })
    }

    #[test]
    fn reads_give_each_object_its_type_and_value() {
        let d = od();
        let table: &[(u16, u8, &[u8])] = &[
            (0x1000, 0, &[0x92, 0x01, 0x02, 0x00]),
            (0x1008, 0, b"drive"),
            (0x1018, 0, &[4]),
            (0x1018, 1, &[0x00, 0x00, 0x5E, 0x0E]),
            (0x1018, 4, &[7, 0, 0, 0]),
            (0x1C00, 3, &[3]),
            (0x1C12, 0, &[1]),
            (0x1C12, 1, &[0x00, 0x16]),
            (0x1C13, 1, &[0x00, 0x1A]),
            (0x1600, 0, &[3]),
            (0x1600, 3, &[0x10, 0x00, 0x71, 0x60]),
            (0x1A00, 0, &[6]),
            (0x6072, 0, &[0xFF, 0x7F]),
            (0x6076, 0, &[0xE8, 0x03, 0, 0]),
            (0x608F, 1, &[0x00, 0x40, 0, 0]),
            (0x608F, 2, &[1, 0, 0, 0]),
            (0x6502, 0, &[0x00, 0x02, 0, 0]),
            (0x1C32, 0, &[5]),
            (0x1C32, 1, &[0, 0]),
            (0x1C33, 2, &[0xA0, 0x86, 0x01, 0x00]),
            (0x1C32, 4, &[0x07, 0x00]),
        ];
        for &(index, sub, want) in table {
            assert_eq!(d.read(index, sub).unwrap().bytes(), want, "{index:04X}:{sub}");
        }
    }

    #[test]
    fn each_rule_has_its_abort_code() {
        let mut d = od();
        let pre = AlState::PreOp;
        let table: &[(u16, u8, &[u8], AlState, u32)] = &[
            (0x2000, 0, &[0], pre, abort::NO_OBJECT),
            (0x6040, 1, &[0, 0], pre, abort::NO_SUBINDEX),
            (0x1018, 5, &[0; 4], pre, abort::NO_SUBINDEX),
            (0x6041, 0, &[0, 0], pre, abort::READ_ONLY),
            (0x1018, 1, &[0; 4], pre, abort::READ_ONLY),
            (0x1008, 0, b"x", pre, abort::READ_ONLY),
            (0x6040, 0, &[0], pre, abort::LENGTH_MISMATCH),
            (0x6040, 0, &[0; 4], pre, abort::LENGTH_MISMATCH),
            (0x6060, 0, &[8], pre, abort::VALUE_RANGE),
            (0x6060, 0, &[9], pre, abort::VALUE_RANGE),
            (0x1C12, 0, &[0], AlState::SafeOp, abort::NOT_IN_THIS_STATE),
            (0x1600, 0, &[0], AlState::Op, abort::NOT_IN_THIS_STATE),
            (0x1600, 1, &[0x10, 0, 0x40, 0x60], pre, abort::NOT_IN_THIS_STATE),
            (0x1C12, 0, &[2], pre, abort::VALUE_TOO_HIGH),
            (0x1600, 0, &[9], pre, abort::VALUE_TOO_HIGH),
            (0x1600, 0, &[4], pre, abort::CANNOT_MAP),
        ];
        for &(index, sub, data, state, code) in table {
            assert_eq!(d.write(index, sub, data, state), Err(code), "{index:04X}:{sub} {data:?}");
        }
        assert_eq!(d.write(0x1C32, 1, &[3, 0], pre), Err(abort::VALUE_RANGE));
        assert_eq!(d.write(0x1C32, 2, &1000u32.to_le_bytes(), pre), Err(abort::VALUE_TOO_LOW));
        assert_eq!(d.write(0x1C32, 1, &[2, 0], AlState::Op), Err(abort::NOT_IN_THIS_STATE));
        assert_eq!(d.write(0x1C32, 1, &[2, 0], AlState::SafeOp), Ok(()));
        assert_eq!(d.write(0x1C33, 2, &250_000u32.to_le_bytes(), AlState::SafeOp), Ok(()));
        assert_eq!(d.read(0x1C32, 1).unwrap().bytes(), &[2, 0]);
        assert_eq!(d.read(0x1C33, 2).unwrap().bytes(), &250_000u32.to_le_bytes());
        assert_eq!(d.write(0x1C32, 3, &[0; 4], pre), Err(abort::READ_ONLY));
        assert_eq!(d.write(0x6060, 0, &[10], pre), Ok(()));
        assert_eq!(d.values.modes_of_operation, MODE_CST);
    }

    #[test]
    fn remapping_follows_the_zero_entries_count_order_and_checks_each_entry() {
        let mut d = od();
        let pre = AlState::PreOp;
        d.write(0x1A00, 0, &[0], pre).unwrap();
        // An output object in the TxPDO, a wrong length, a non-mappable object: refused.
        for bad in [0x6040_0010u32, 0x6041_0020, 0x6076_0020, 0x0000_0004] {
            assert_eq!(d.write(0x1A00, 1, &bad.to_le_bytes(), pre), Err(abort::CANNOT_MAP), "{bad:08X}");
        }
        d.write(0x1A00, 1, &0x6064_0020u32.to_le_bytes(), pre).unwrap();
        d.write(0x1A00, 2, &0x0000_0010u32.to_le_bytes(), pre).unwrap();
        d.write(0x1A00, 3, &0x6041_0010u32.to_le_bytes(), pre).unwrap();
        d.write(0x1A00, 0, &[3], pre).unwrap();
        let (_, tx) = d.layouts().unwrap();
        assert_eq!(tx.vars(), &[(Var::PositionActual, 0), (Var::Pad(2), 4), (Var::Statusword, 6)]);
        d.values.position_actual = -2;
        d.values.statusword = 0x1237;
        let mut buf = [0xAAu8; 9];
        tx.pack(&d.values, &mut buf);
        assert_eq!(buf, [0xFE, 0xFF, 0xFF, 0xFF, 0, 0, 0x37, 0x12, 0xAA]);
    }

    #[test]
    fn default_layouts_are_what_the_driver_maps() {
        let (rx, tx) = od().layouts().unwrap();
        assert_eq!((rx.len(), tx.len()), (5, 15));
        let mut v = Values::default();
        rx.unpack(&[0x0F, 0x00, 10, 0x18, 0xFC], &mut v);
        assert_eq!((v.controlword, v.modes_of_operation, v.target_torque), (0x0F, 10, -1000));
    }

    #[test]
    fn unassigning_a_pdo_empties_its_image() {
        let mut d = od();
        d.write(0x1C12, 0, &[0], AlState::PreOp).unwrap();
        assert_eq!(d.write(0x1C12, 1, &[0x01, 0x16], AlState::PreOp), Err(abort::VALUE_RANGE));
        d.write(0x1C12, 1, &[0x00, 0x16], AlState::PreOp).unwrap();
        assert!(d.layouts().unwrap().0.is_empty());
        d.write(0x1C12, 0, &[1], AlState::PreOp).unwrap();
        assert_eq!(d.layouts().unwrap().0.len(), 5);
    }

    #[test]
    fn complete_access_packs_subindex_0_in_16_bits() {
        let mut d = od();
        let mut out = [0u8; 64];
        let n = d.read_complete(0x1C12, 0, &mut out).unwrap();
        assert_eq!(&out[..n], &[1, 0, 0x00, 0x16]);
        let n = d.read_complete(0x1600, 1, &mut out).unwrap();
        assert_eq!(n, 12);
        assert_eq!(d.read_complete(0x6040, 0, &mut out), Err(abort::UNSUPPORTED_ACCESS));
        assert_eq!(d.read_complete(0x1600, 0, &mut out[..5]), Err(abort::LENGTH_TOO_HIGH));
        let mut data = vec![2, 0];
        data.extend(0x6040_0010u32.to_le_bytes());
        data.extend(0x6071_0010u32.to_le_bytes());
        d.write_complete(0x1600, 0, &data, AlState::PreOp).unwrap();
        assert_eq!(d.layouts().unwrap().0.vars(), &[(Var::Controlword, 0), (Var::TargetTorque, 2)]);
        assert_eq!(d.write_complete(0x1600, 0, &data[..6], AlState::PreOp), Err(abort::LENGTH_MISMATCH));
        assert_eq!(d.write_complete(0x1018, 0, &[0, 0], AlState::PreOp), Err(abort::UNSUPPORTED_ACCESS));
    }
}
