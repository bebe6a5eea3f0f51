//! The line between the ESC and the device behind it: what a SubDevice's firmware does when its
//! EtherCAT slave controller hands it a mailbox, a state request or a process-data buffer.
//!
//! The ESC ([`crate::esc`]) calls these from its frame handler: each call is made while one
//! frame is being processed, so none may allocate or block (the emulator's hot path).

/// The AL (application layer) states, as in AL Control / AL Status (0x0120 / 0x0130), bits 0–3.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum AlState {
    /// INIT: no mailbox, no process data.
    Init = 0x01,
    /// PRE-OPERATIONAL: mailbox (CoE) runs.
    PreOp = 0x02,
    /// BOOTSTRAP: firmware update; this device refuses it.
    Bootstrap = 0x03,
    /// SAFE-OPERATIONAL: inputs are updated, outputs are held safe.
    SafeOp = 0x04,
    /// OPERATIONAL: outputs take effect.
    Op = 0x08,
}

impl AlState {
    /// The state a register's low nibble names, if any.
    pub fn from_nibble(bits: u8) -> Option<Self> {
        match bits & 0x0F {
            0x01 => Some(Self::Init),
            0x02 => Some(Self::PreOp),
            0x03 => Some(Self::Bootstrap),
            0x04 => Some(Self::SafeOp),
            0x08 => Some(Self::Op),
            _ => None,
        }
    }
}

/// AL status codes (0x0134) this device reports, from ETG.1000.6 Table 11.
pub mod al_status {
    /// No error.
    pub const NO_ERROR: u16 = 0x0000;
    /// Unspecified error.
    pub const UNSPECIFIED: u16 = 0x0001;
    /// Invalid requested state change.
    pub const INVALID_STATE_CHANGE: u16 = 0x0011;
    /// Unknown requested state.
    pub const UNKNOWN_STATE: u16 = 0x0012;
    /// Bootstrap not supported.
    pub const BOOTSTRAP_NOT_SUPPORTED: u16 = 0x0013;
    /// Invalid mailbox configuration (PRE-OP).
    pub const INVALID_MAILBOX_CONFIG: u16 = 0x0016;
    /// Invalid sync manager configuration.
    pub const INVALID_SM_CONFIG: u16 = 0x0017;
    /// Sync manager watchdog.
    pub const SM_WATCHDOG: u16 = 0x001B;
    /// Invalid output configuration (SM2 length does not match the RxPDO mapping).
    pub const INVALID_OUTPUT_CONFIG: u16 = 0x001D;
    /// Invalid input configuration (SM3 length does not match the TxPDO mapping).
    pub const INVALID_INPUT_CONFIG: u16 = 0x001E;
    /// Invalid DC SYNC configuration.
    pub const INVALID_DC_SYNC_CONFIG: u16 = 0x0030;
}

/// One PDO entry as the SII's PDO category and the mapping objects list it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoEntry {
    /// Object index, e.g. 0x6040.
    pub index: u16,
    /// Subindex.
    pub subindex: u8,
    /// Length in bits.
    pub bits: u8,
    /// Name (an SII string).
    pub name: &'static str,
}

/// One PDO (0x16xx or 0x1Axx) with its entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pdo {
    /// PDO index, 0x1600 (RxPDO, outputs) or 0x1A00 (TxPDO, inputs).
    pub index: u16,
    /// The SyncManager it is assigned to by default (2 outputs, 3 inputs).
    pub sync_manager: u8,
    /// Its default entries.
    pub entries: &'static [PdoEntry],
    /// Name (an SII string).
    pub name: &'static str,
}

/// What the SII EEPROM image and the ESC's fixed registers say of the device: identity,
/// mailbox layout, default PDOs. The drive gives it, the ESC serves it ([`crate::sii`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceDescription {
    /// 0x1018:01 and SII word 0x0008.
    pub vendor_id: u32,
    /// 0x1018:02 and SII word 0x000A.
    pub product_code: u32,
    /// 0x1018:03 and SII word 0x000C.
    pub revision: u32,
    /// 0x1018:04 and SII word 0x000E.
    pub serial: u32,
    /// Device name (SII general category, 0x1008).
    pub name: &'static str,
    /// Device group (SII general category).
    pub group: &'static str,
    /// Order code / image name (SII general category).
    pub order: &'static str,
    /// SM0 (mailbox out: master → device) start address and length.
    pub mailbox_out: (u16, u16),
    /// SM1 (mailbox in: device → master) start address and length.
    pub mailbox_in: (u16, u16),
    /// SM2 (outputs) start address.
    pub outputs_start: u16,
    /// SM3 (inputs) start address.
    pub inputs_start: u16,
    /// The default RxPDOs (outputs, SM2) and TxPDOs (inputs, SM3).
    pub rx_pdos: &'static [Pdo],
    /// The default TxPDOs (inputs, SM3).
    pub tx_pdos: &'static [Pdo],
}

/// The device application behind the ESC (the drive, [`crate::drive`]).
///
/// Time is the caller's: `now_ns` is CLOCK_MONOTONIC in realtime, and in lockstep the drive
/// ignores it (its plant advances one period per output write, see [`Self::write_outputs`]).
pub trait Application {
    /// Identity, mailbox layout and default PDOs; fixed for the device's life.
    fn description(&self) -> &DeviceDescription;

    /// A complete mailbox write arrived in SM0: `request` is the whole mailbox (6-byte mailbox
    /// header, then the service's data). Writes the reply (header and data) into `reply` and
    /// returns its length, or 0 when there is nothing to answer. `reply.len()` is SM1's length.
    /// Only called in PRE-OP, SAFE-OP and OP.
    fn mailbox(&mut self, request: &[u8], reply: &mut [u8]) -> usize;

    /// The master asks for `to` (the ESC has already checked the SyncManagers for PRE-OP, and
    /// SM2/SM3 lengths against [`Self::process_data_len`] for SAFE-OP): `Ok` to go there, or the
    /// AL status code of the refusal ([`al_status`]).
    fn request_state(&mut self, from: AlState, to: AlState) -> Result<(), u16>;

    /// Bytes of process data as mapped now: (outputs = RxPDO, SM2; inputs = TxPDO, SM3).
    fn process_data_len(&self) -> (usize, usize);

    /// A frame wrote SM2's whole buffer, in SAFE-OP or OP (`op`): the new outputs. In OP they
    /// take effect now (realtime: the command reaches the amplifier as the frame arrives; in
    /// lockstep the plant then advances one period and the inputs show the new state).
    fn write_outputs(&mut self, outputs: &[u8], op: bool, now_ns: u64);

    /// The inputs a frame reads from SM3 now (the last latched: at Sync0 with DC, else at the
    /// frame), into `inputs` (`process_data_len().1` bytes).
    fn read_inputs(&mut self, inputs: &mut [u8]);

    /// Sync0 fired (DC on): latch the inputs of this cycle.
    fn sync0(&mut self, now_ns: u64);

    /// The SM (process-data) watchdog expired: outputs go safe now; the ESC also leaves OP for
    /// SAFE-OP with [`al_status::SM_WATCHDOG`].
    fn watchdog_expired(&mut self, now_ns: u64);

    /// Called between frames, at least once per period in realtime, so that the plant runs on
    /// the wall clock with no frame arriving.
    fn tick(&mut self, now_ns: u64);
}
