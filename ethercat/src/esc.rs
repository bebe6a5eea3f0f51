//! The EtherCAT slave controller (ESC) as a master sees it: 12 KiB of memory (4 KiB of
//! registers, 8 KiB of process RAM from 0x1000), the datagram commands acting on it, the SII
//! EEPROM interface, FMMUs, SyncManagers (mailbox and 3-buffer), the SM watchdog, DC time
//! registers with Sync0, and the AL state machine, which asks the [`Application`] behind it
//! before each transition.
//!
//! One [`Esc::process_frame`] handles one frame in place, in its receive buffer, as the ESC
//! processes it on the wire; [`Esc::tick`] runs the timers (Sync0, watchdog) between frames.
//! Neither allocates.

use crate::app::{al_status, AlState, Application};
use crate::frame::{self, Command, FrameError, DATAGRAM_HEADER, WKC_LEN};
use crate::sii;

/// Bytes of ESC memory: registers 0x0000–0x0FFF, process RAM 0x1000–0x2FFF.
pub const MEMORY: usize = 0x3000;
/// First byte of process RAM.
pub const PROCESS_RAM: usize = 0x1000;
/// The shortest mailbox an SM may hold: the mailbox header (6), the CoE header (2) and an SDO's
/// command, index, subindex and data (8).
pub const MAILBOX_MIN_LEN: usize = 16;
/// FMMUs this ESC has.
pub const FMMUS: usize = 4;
/// SyncManagers this ESC has.
pub const SYNC_MANAGERS: usize = 4;

/// Register addresses (ETG.1000.4 Table 31 and the ESC datasheets' register map).
pub mod reg {
    /// Type (u8), revision (u8), build (u16).
    pub const TYPE: usize = 0x0000;
    /// FMMUs supported (u8), SyncManagers supported (u8), RAM size in KiB (u8), port
    /// descriptor (u8).
    pub const FMMU_COUNT: usize = 0x0004;
    /// ESC features supported (u16).
    pub const FEATURES: usize = 0x0008;
    /// Configured station address (u16).
    pub const STATION: usize = 0x0010;
    /// Configured station alias (u16, loaded from SII word 4).
    pub const ALIAS: usize = 0x0012;
    /// DL control (u32).
    pub const DL_CONTROL: usize = 0x0100;
    /// DL status (u16).
    pub const DL_STATUS: usize = 0x0110;
    /// AL control (u16).
    pub const AL_CONTROL: usize = 0x0120;
    /// AL status (u16).
    pub const AL_STATUS: usize = 0x0130;
    /// AL status code (u16).
    pub const AL_STATUS_CODE: usize = 0x0134;
    /// PDI control (u8) and ESC configuration (u8).
    pub const PDI_CONTROL: usize = 0x0140;
    /// RX error counters, cleared by a write (0x0300–0x0313).
    pub const ERROR_COUNTERS: usize = 0x0300;
    /// Watchdog divider (u16): units of 40 ns, minus 2.
    pub const WD_DIVIDER: usize = 0x0400;
    /// PDI watchdog time (u16).
    pub const WD_PDI: usize = 0x0410;
    /// SM (process data) watchdog time (u16), in divider units.
    pub const WD_SM: usize = 0x0420;
    /// SM watchdog status (u16): bit 0 = not expired.
    pub const WD_STATUS: usize = 0x0440;
    /// SM watchdog expiries (u8), PDI watchdog expiries (u8); a write clears.
    pub const WD_COUNTER: usize = 0x0442;
    /// SII: EEPROM configuration (u8), PDI access (u8), control/status (u16), address (u32),
    /// data (8 bytes).
    pub const SII_CONFIG: usize = 0x0500;
    /// SII control/status (u16).
    pub const SII_CONTROL: usize = 0x0502;
    /// SII address (u32, in words).
    pub const SII_ADDRESS: usize = 0x0504;
    /// SII data (8 bytes).
    pub const SII_DATA: usize = 0x0508;
    /// FMMU n at 0x0600 + 16n.
    pub const FMMU: usize = 0x0600;
    /// SyncManager n at 0x0800 + 8n.
    pub const SM: usize = 0x0800;
    /// DC receive times of ports 0–3 (u32 each); a write latches them.
    pub const DC_RECEIVE_TIME: usize = 0x0900;
    /// DC system time (u64).
    pub const DC_SYSTEM_TIME: usize = 0x0910;
    /// DC receive time of the processing unit (u64).
    pub const DC_RECEIVE_TIME_PU: usize = 0x0918;
    /// DC system time offset (u64).
    pub const DC_OFFSET: usize = 0x0920;
    /// DC system time delay (u32).
    pub const DC_DELAY: usize = 0x0928;
    /// DC system time difference (u32; bit 31: local time smaller than the received).
    pub const DC_DIFF: usize = 0x092C;
    /// DC cyclic unit control (u8).
    pub const DC_CYCLIC_CONTROL: usize = 0x0980;
    /// DC activation (u8): bit 0 cyclic operation, bit 1 Sync0, bit 2 Sync1.
    pub const DC_ACTIVATION: usize = 0x0981;
    /// Sync pulse length (u16, from SII word 2).
    pub const DC_PULSE_LENGTH: usize = 0x0982;
    /// DC activation status (u8).
    pub const DC_ACTIVATION_STATUS: usize = 0x0984;
    /// Sync0 status (u8): bit 0 a pulse since the last read.
    pub const DC_SYNC0_STATUS: usize = 0x098E;
    /// Start time of cyclic operation (u64, system time); reads as the next Sync0.
    pub const DC_START_TIME: usize = 0x0990;
    /// Sync0 cycle time (u32, ns).
    pub const DC_SYNC0_CYCLE: usize = 0x09A0;
}

/// ESC type this emulator reports (ET1100's code, so that masters apply no vendor quirk).
pub const ESC_TYPE: u8 = 0x11;
/// DL status: PDI operational (EEPROM loaded), PDI watchdog not expired, link and
/// communication on port 0, ports 1–3 closed.
pub const DL_STATUS: u16 = 0x0001 | 0x0002 | 0x0010 | 0x0200 | 0x0400 | 0x1000 | 0x4000;

/// The AL state machine's rule, before the SyncManagers and the application are asked: the
/// state a request in AL control's low nibble leads to from `from`, or the AL status code of
/// its refusal (ETG.1000.6 Table 9).
pub fn al_transition(from: AlState, requested: u8) -> Result<AlState, u16> {
    use AlState::*;
    let to = AlState::from_nibble(requested).ok_or(al_status::UNKNOWN_STATE)?;
    match (from, to) {
        (_, Bootstrap) if from == Init => Err(al_status::BOOTSTRAP_NOT_SUPPORTED),
        (_, Bootstrap) => Err(al_status::INVALID_STATE_CHANGE),
        (_, Init) => Ok(Init),
        (Init | Bootstrap, PreOp) => Ok(PreOp),
        (Init | Bootstrap, SafeOp | Op) => Err(al_status::INVALID_STATE_CHANGE),
        (PreOp, Op) => Err(al_status::INVALID_STATE_CHANGE),
        (PreOp | SafeOp | Op, _) => Ok(to),
    }
}

/// Rank of a state on the way up (INIT < PRE-OP < SAFE-OP < OP; BOOT beside INIT).
fn rank(s: AlState) -> u8 {
    match s {
        AlState::Init | AlState::Bootstrap => 0,
        AlState::PreOp => 1,
        AlState::SafeOp => 2,
        AlState::Op => 3,
    }
}

/// How a SyncManager is configured (its registers), as the ESC reads them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SmConfig {
    /// Start address.
    pub start: usize,
    /// Length in bytes.
    pub len: usize,
    /// Mailbox mode (else 3-buffer).
    pub mailbox: bool,
    /// The master writes it (else the master reads it).
    pub master_writes: bool,
    /// The SM watchdog is triggered by its writes.
    pub watchdog: bool,
    /// Enabled by the master (activate bit 0).
    pub enabled: bool,
    /// Not deactivated by the PDI (the firmware enables it in the states that use it).
    pub pdi_on: bool,
}

impl SmConfig {
    /// Does it take part in accesses now?
    pub fn active(&self) -> bool {
        self.enabled && self.pdi_on && self.len > 0
    }

    fn overlaps(&self, addr: usize, len: usize) -> bool {
        addr < self.start + self.len && self.start < addr + len
    }
}

/// What the ESC counted since start (for the emulator's report and tests).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    /// Frames processed.
    pub frames: u64,
    /// Frames refused as malformed.
    pub malformed: u64,
    /// Process-data writes delivered to the application (SM2 buffers).
    pub outputs: u64,
    /// Mailbox requests delivered.
    pub mailboxes: u64,
    /// SM watchdog expiries.
    pub watchdog_expiries: u64,
    /// Sync0 pulses.
    pub sync0: u64,
}

/// The ESC in front of an [`Application`].
#[derive(Debug)]
pub struct Esc<A: Application> {
    mem: Vec<u8>,
    sii: Vec<u8>,
    app: A,
    state: AlState,
    error: bool,
    /// A copy of one datagram's incoming data, for read-write commands (which write what
    /// arrived and return what was there).
    scratch: Vec<u8>,
    /// The mailbox request handed to the application.
    request: Vec<u8>,
    /// The last mailbox reply, kept for the master's repeat request.
    reply: Vec<u8>,
    reply_len: usize,
    /// SM1's repeat-request bit as last seen.
    repeat: bool,
    now_ns: u64,
    /// The last SM watchdog trigger, or `None` before the first (the watchdog is not armed).
    watchdog_at: Option<u64>,
    watchdog_expired: bool,
    /// The next Sync0 pulse (system time), when Sync0 runs.
    next_sync0: Option<u64>,
    counters: Counters,
}

impl<A: Application> Esc<A> {
    /// An ESC after power-on: EEPROM loaded (alias, PDI control), INIT.
    pub fn new(app: A, alias: u16) -> Self {
        let sii = sii::image(app.description(), alias);
        let mailbox = usize::from(app.description().mailbox_in.1.max(app.description().mailbox_out.1));
        let mut esc = Self {
            mem: vec![0; MEMORY],
            sii,
            app,
            state: AlState::Init,
            error: false,
            scratch: vec![0; 2048],
            request: vec![0; mailbox],
            reply: vec![0; mailbox],
            reply_len: 0,
            repeat: false,
            now_ns: 0,
            watchdog_at: None,
            watchdog_expired: false,
            next_sync0: None,
            counters: Counters::default(),
        };
        esc.mem[reg::TYPE] = ESC_TYPE;
        esc.mem[reg::TYPE + 1] = 1; // revision
        esc.put16(reg::TYPE + 2, 1); // build
        esc.mem[reg::FMMU_COUNT] = FMMUS as u8;
        esc.mem[reg::FMMU_COUNT + 1] = SYNC_MANAGERS as u8;
        esc.mem[reg::FMMU_COUNT + 2] = ((MEMORY - PROCESS_RAM) / 1024) as u8;
        esc.mem[reg::FMMU_COUNT + 3] = 0x0F; // ports 0 and 1: MII; 2, 3: not implemented
                                             // FMMU bit operations not supported (byte-aligned mapping only), DC, 64-bit DC.
        esc.put16(reg::FEATURES, 0x0001 | 0x0004 | 0x0008);
        esc.put16(reg::DL_STATUS, DL_STATUS);
        esc.put16(reg::PDI_CONTROL, sii::word(&esc.sii, 0));
        esc.put16(reg::ALIAS, sii::word(&esc.sii, 4));
        esc.put16(reg::DC_PULSE_LENGTH, sii::word(&esc.sii, 2));
        esc.put16(reg::WD_DIVIDER, 2498); // 100 µs units
        esc.put16(reg::WD_PDI, 1000);
        esc.put16(reg::WD_SM, 1000); // 100 ms
        esc.put16(reg::WD_STATUS, 1);
        // SII: 8-byte reads, EEPROM not emulated, no errors.
        esc.put16(reg::SII_CONTROL, 0x0040);
        esc.set_al();
        for n in 0..SYNC_MANAGERS {
            esc.mem[reg::SM + 8 * n + 7] = 1; // deactivated by the PDI until a state needs it
        }
        esc
    }

    /// The application behind it.
    pub fn app(&self) -> &A {
        &self.app
    }

    /// The application behind it, mutable (the emulator's fault injection).
    pub fn app_mut(&mut self) -> &mut A {
        &mut self.app
    }

    /// The AL state now.
    pub fn state(&self) -> AlState {
        self.state
    }

    /// The AL status code now (0 without an error).
    pub fn status_code(&self) -> u16 {
        self.get16(reg::AL_STATUS_CODE)
    }

    /// What was counted since start.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The SII EEPROM image it serves.
    pub fn sii(&self) -> &[u8] {
        &self.sii
    }

    /// ESC memory (registers and process RAM), for tests.
    pub fn memory(&self) -> &[u8] {
        &self.mem
    }

    /// SyncManager `n`'s configuration. One whose buffer is not inside the process RAM, or a
    /// mailbox too short for a mailbox header and an SDO, is inactive (`enabled` false): the
    /// master may rewrite an SM's registers in any state, and the buffer it names is sliced.
    pub fn sm(&self, n: usize) -> SmConfig {
        let r = reg::SM + 8 * n;
        let control = self.mem[r + 4];
        let (start, len) = (usize::from(self.get16(r)), usize::from(self.get16(r + 2)));
        let mailbox = control & 0x03 == 0x02;
        let fits = start >= PROCESS_RAM && start + len <= MEMORY && (!mailbox || len >= MAILBOX_MIN_LEN);
        SmConfig {
            start,
            len,
            mailbox,
            master_writes: (control >> 2) & 0x03 == 0x01,
            watchdog: control & 0x40 != 0,
            enabled: self.mem[r + 6] & 0x01 != 0 && fits,
            pdi_on: self.mem[r + 7] & 0x01 == 0,
        }
    }

    fn get16(&self, at: usize) -> u16 {
        u16::from_le_bytes([self.mem[at], self.mem[at + 1]])
    }

    fn put16(&mut self, at: usize, v: u16) {
        self.mem[at..at + 2].copy_from_slice(&v.to_le_bytes());
    }

    fn get32(&self, at: usize) -> u32 {
        u32::from_le_bytes([self.mem[at], self.mem[at + 1], self.mem[at + 2], self.mem[at + 3]])
    }

    fn get64(&self, at: usize) -> u64 {
        let mut b = [0u8; 8];
        b.copy_from_slice(&self.mem[at..at + 8]);
        u64::from_le_bytes(b)
    }

    fn put64(&mut self, at: usize, v: u64) {
        self.mem[at..at + 8].copy_from_slice(&v.to_le_bytes());
    }

    /// DC system time now: the local clock plus the master's offset.
    pub fn system_time(&self, now_ns: u64) -> u64 {
        now_ns.wrapping_add(self.get64(reg::DC_OFFSET))
    }

    /// The SM watchdog's time in ns, or `None` when it is off (time 0).
    pub fn watchdog_ns(&self) -> Option<u64> {
        let time = u64::from(self.get16(reg::WD_SM));
        let divider = u64::from(self.get16(reg::WD_DIVIDER)) + 2;
        (time > 0).then_some(time * divider * 40)
    }

    /// When [`Self::tick`] must run next at the latest for Sync0 and the watchdog (local ns).
    pub fn next_deadline(&self) -> Option<u64> {
        let offset = self.get64(reg::DC_OFFSET);
        let sync0 = self.next_sync0.map(|t| t.wrapping_sub(offset));
        let watchdog = match (self.watchdog_at, self.watchdog_ns(), self.watchdog_expired) {
            (Some(at), Some(ns), false) => Some(at + ns),
            _ => None,
        };
        match (sync0, watchdog) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    fn set_al(&mut self) {
        let v = self.state as u16 | if self.error { 0x10 } else { 0 };
        self.put16(reg::AL_STATUS, v);
    }

    /// Runs the timers at `now_ns` (local time): Sync0 pulses due, the SM watchdog, then the
    /// application's own tick.
    pub fn tick(&mut self, now_ns: u64) {
        self.now_ns = now_ns;
        if let Some(next) = self.next_sync0 {
            let system = self.system_time(now_ns);
            if system >= next {
                let cycle = u64::from(self.get32(reg::DC_SYNC0_CYCLE)).max(1);
                // Pulses missed while nobody ticked are one pulse, late: the latch is the same.
                let following = next + cycle * ((system - next) / cycle + 1);
                self.next_sync0 = Some(following);
                self.put64(reg::DC_START_TIME, following);
                self.mem[reg::DC_SYNC0_STATUS] |= 0x01;
                self.counters.sync0 += 1;
                self.app.sync0(now_ns);
            }
        }
        if let (Some(at), Some(ns), false) = (self.watchdog_at, self.watchdog_ns(), self.watchdog_expired) {
            if now_ns >= at + ns {
                self.watchdog_expired = true;
                self.put16(reg::WD_STATUS, 0);
                self.mem[reg::WD_COUNTER] = self.mem[reg::WD_COUNTER].saturating_add(1);
                self.counters.watchdog_expiries += 1;
                self.app.watchdog_expired(now_ns);
                if self.state == AlState::Op {
                    self.enter(AlState::SafeOp);
                    self.refuse(al_status::SM_WATCHDOG);
                }
            }
        }
        self.app.tick(now_ns);
    }

    /// Processes one frame in place at local time `now_ns`: every datagram addressed to this
    /// device is executed, its data and working counter updated where they lie, and the ADP
    /// of auto-increment and broadcast datagrams incremented. The frame is then sent back as
    /// it is (with the source address's locally-administered bit set, as an ESC does).
    pub fn process_frame(&mut self, buf: &mut [u8], now_ns: u64) -> Result<(), FrameError> {
        self.now_ns = now_ns;
        let (start, end) = match frame::datagrams_span(buf) {
            Ok(span) => span,
            Err(e) => {
                self.counters.malformed += 1;
                return Err(e);
            }
        };
        // Check the chain first: an ESC never half-processes a frame it cannot parse.
        let mut at = start;
        loop {
            let h = frame::parse_header(buf, at, end).inspect_err(|_| self.counters.malformed += 1)?;
            at += DATAGRAM_HEADER + h.len + WKC_LEN;
            if !h.more {
                break;
            }
        }
        let mut at = start;
        loop {
            let h = frame::parse_header(buf, at, end)?;
            let data_at = at + DATAGRAM_HEADER;
            let (head, rest) = buf.split_at_mut(data_at);
            let (data, tail) = rest.split_at_mut(h.len);
            let wkc = u16::from_le_bytes([tail[0], tail[1]]);
            if let Some(cmd) = Command::from_u8(h.cmd) {
                let (inc, adp_out) = self.datagram(cmd, h.adp, h.ado, h.logical(), data);
                tail[..2].copy_from_slice(&wkc.wrapping_add(inc).to_le_bytes());
                head[at + 2..at + 4].copy_from_slice(&adp_out.to_le_bytes());
            }
            at = data_at + h.len + WKC_LEN;
            if !h.more {
                break;
            }
        }
        buf[6] |= 0x02;
        self.counters.frames += 1;
        Ok(())
    }

    /// One datagram: the working-counter increment and the ADP it leaves with.
    fn datagram(&mut self, cmd: Command, adp: u16, ado: u16, logical: u32, data: &mut [u8]) -> (u16, u16) {
        if cmd.addressing() == frame::Addressing::Logical {
            let role = frame::role(cmd, adp, 0, None);
            let (read, write) = self.logical(logical, data, role.read, role.write);
            return (frame::wkc_increment(cmd, read, write), role.adp_out);
        }
        let alias = (self.mem[reg::DL_CONTROL + 3] & 0x01 != 0).then(|| self.get16(reg::ALIAS));
        let role = frame::role(cmd, adp, self.get16(reg::STATION), alias);
        let addr = usize::from(ado);
        let broadcast = cmd.addressing() == frame::Addressing::Broadcast;
        let (mut read, mut write) = (false, false);
        if role.read && role.write {
            let mut incoming = std::mem::take(&mut self.scratch);
            let n = data.len().min(incoming.len());
            incoming[..n].copy_from_slice(&data[..n]);
            read = self.read(addr, data, broadcast);
            write = self.write(addr, &incoming[..n]);
            self.scratch = incoming;
        } else if role.read {
            read = self.read(addr, data, broadcast);
        } else if role.write {
            write = self.write(addr, data);
        }
        (frame::wkc_increment(cmd, read, write), role.adp_out)
    }

    /// A logical datagram through the FMMUs: (read happened, write happened).
    fn logical(&mut self, logical: u32, data: &mut [u8], may_read: bool, may_write: bool) -> (bool, bool) {
        let (mut read, mut write) = (false, false);
        let lo = u64::from(logical);
        let hi = lo + data.len() as u64;
        for n in 0..FMMUS {
            let r = reg::FMMU + 16 * n;
            if self.mem[r + 12] & 0x01 == 0 {
                continue;
            }
            let start = u64::from(self.get32(r));
            let len = u64::from(self.get16(r + 4));
            let phys = usize::from(self.get16(r + 8));
            let kind = self.mem[r + 11];
            let (from, to) = (lo.max(start), hi.min(start + len));
            if from >= to {
                continue;
            }
            let d = (from - lo) as usize;
            let k = (to - from) as usize;
            let p = phys + (from - start) as usize;
            if may_write && kind & 0x02 != 0 {
                write |= self.write(p, &data[d..d + k]);
            }
            if may_read && kind & 0x01 != 0 {
                read |= self.read(p, &mut data[d..d + k], false);
            }
        }
        (read, write)
    }

    /// The active SyncManager whose buffer `addr..addr+len` touches, if any.
    fn sm_at(&self, addr: usize, len: usize) -> Option<(usize, SmConfig)> {
        if addr + len <= PROCESS_RAM {
            return None;
        }
        (0..SYNC_MANAGERS)
            .map(|n| (n, self.sm(n)))
            .find(|(_, sm)| sm.enabled && sm.len > 0 && sm.overlaps(addr, len))
    }

    /// A master read of `out.len()` bytes at `addr` (ORed in for broadcasts): false if a
    /// SyncManager refuses it (the working counter then stays).
    fn read(&mut self, addr: usize, out: &mut [u8], or: bool) -> bool {
        let len = out.len();
        let sm = self.sm_at(addr, len);
        if let Some((n, sm)) = sm {
            let full = self.sm_full(n);
            if !sm.pdi_on || (sm.mailbox && !sm.master_writes && !full) {
                return false;
            }
            if !sm.mailbox && !sm.master_writes && addr <= sm.start {
                // A new read of the inputs buffer: the application latches its inputs into it.
                let n = sm.len.min(self.app.process_data_len().1);
                self.app.read_inputs(&mut self.mem[sm.start..sm.start + n]);
            }
        }
        if addr <= reg::DC_SYSTEM_TIME + 7 && reg::DC_SYSTEM_TIME < addr + len {
            let t = self.system_time(self.now_ns);
            self.put64(reg::DC_SYSTEM_TIME, t);
        }
        for (i, o) in out.iter_mut().enumerate() {
            let v = self.mem.get(addr + i).copied().unwrap_or(0);
            *o = if or { *o | v } else { v };
        }
        if addr <= reg::DC_SYNC0_STATUS && reg::DC_SYNC0_STATUS < addr + len {
            self.mem[reg::DC_SYNC0_STATUS] &= !0x01;
        }
        if let Some((n, sm)) = sm {
            if sm.mailbox && addr + len >= sm.start + sm.len {
                // The master read the reply's last byte: the mailbox is empty again.
                self.mem[reg::SM + 8 * n + 5] &= !0x08;
                self.service_mailbox();
            }
        }
        true
    }

    /// SyncManager `n`'s mailbox is full (status bit 3).
    fn sm_full(&self, n: usize) -> bool {
        self.mem[reg::SM + 8 * n + 5] & 0x08 != 0
    }

    /// Can the master write register byte `at`?
    fn writable(at: usize) -> bool {
        matches!(at,
            0x0010..=0x0011 | 0x0100..=0x0103 | 0x0108..=0x0109 | 0x0120..=0x0121 | 0x0200..=0x0201
            | 0x0300..=0x0313 | 0x0400..=0x0401 | 0x0410..=0x0411 | 0x0420..=0x0421 | 0x0442..=0x0443
            | 0x0500 | 0x0502..=0x050F | 0x0600..=0x06FF | 0x0910..=0x0917 | 0x0920..=0x092B
            | 0x0930..=0x0935 | 0x0980..=0x0981 | 0x0990..=0x0997 | 0x09A0..=0x09A7)
            || (0x0800..0x0800 + 8 * SYNC_MANAGERS).contains(&at) && matches!((at - 0x0800) % 8, 0..=4 | 6)
            || (PROCESS_RAM..MEMORY).contains(&at)
    }

    /// A master write of `data` at `addr`: false if a SyncManager refuses it.
    fn write(&mut self, addr: usize, data: &[u8]) -> bool {
        let len = data.len();
        let sm = self.sm_at(addr, len);
        if let Some((n, sm)) = sm {
            if !sm.pdi_on || !sm.master_writes || (sm.mailbox && self.sm_full(n)) {
                return false;
            }
        }
        let sm1_activate = reg::SM + 8 + 6;
        let repeat_before = self.mem[sm1_activate] & 0x02 != 0;
        for (i, &b) in data.iter().enumerate() {
            let at = addr + i;
            if Self::writable(at) {
                self.mem[at] = b;
            }
        }
        let touches = |from: usize, to: usize| addr <= to && from < addr + len;
        if let Some((n, sm)) = sm {
            if addr + len >= sm.start + sm.len {
                if sm.mailbox {
                    self.mem[reg::SM + 8 * n + 5] |= 0x08;
                    self.service_mailbox();
                } else {
                    self.outputs_written(sm);
                }
            }
        }
        if addr < PROCESS_RAM {
            if touches(reg::AL_CONTROL, reg::AL_CONTROL) {
                self.al_control();
            }
            if touches(reg::ERROR_COUNTERS, reg::ERROR_COUNTERS + 0x13) {
                self.mem[reg::ERROR_COUNTERS..=reg::ERROR_COUNTERS + 0x13].fill(0);
            }
            if touches(reg::WD_COUNTER, reg::WD_COUNTER + 1) {
                self.mem[reg::WD_COUNTER..=reg::WD_COUNTER + 1].fill(0);
            }
            if touches(reg::SII_CONTROL, reg::SII_CONTROL + 1) {
                self.sii_command();
            }
            if touches(reg::SM, reg::SM + 8 * SYNC_MANAGERS - 1) {
                self.sm_written(repeat_before);
            }
            if touches(reg::DC_RECEIVE_TIME, reg::DC_RECEIVE_TIME + 3) {
                // A write to port 0's receive time latches the frame's arrival on every port
                // (one device, ports 1–3 closed: the same time) and in the processing unit.
                let t = self.now_ns;
                for p in 0..4 {
                    let at = reg::DC_RECEIVE_TIME + 4 * p;
                    self.mem[at..at + 4].copy_from_slice(&(t as u32).to_le_bytes());
                }
                self.put64(reg::DC_RECEIVE_TIME_PU, t);
            }
            if touches(reg::DC_SYSTEM_TIME, reg::DC_SYSTEM_TIME + 7) {
                // A written system time is compared, not taken: the difference is what drift
                // control would act on (this ESC's clock is the host's and does not drift).
                let received = if len >= 8 || addr + len > reg::DC_SYSTEM_TIME + 4 {
                    self.get64(reg::DC_SYSTEM_TIME)
                } else {
                    u64::from(self.get32(reg::DC_SYSTEM_TIME))
                };
                let delay = u64::from(self.get32(reg::DC_DELAY));
                let local = self.system_time(self.now_ns);
                let received = received.wrapping_add(delay);
                let (diff, smaller) =
                    if local >= received { (local - received, 0) } else { (received - local, 0x8000_0000) };
                let v = (diff.min(0x7FFF_FFFF) as u32) | smaller;
                self.mem[reg::DC_DIFF..reg::DC_DIFF + 4].copy_from_slice(&v.to_le_bytes());
            }
            if touches(reg::DC_ACTIVATION, reg::DC_ACTIVATION) {
                self.dc_activation();
            }
        }
        true
    }

    /// SM2 (or any buffered SM the master writes) was written whole: the outputs.
    fn outputs_written(&mut self, sm: SmConfig) {
        if rank(self.state) < rank(AlState::SafeOp) {
            return;
        }
        let n = sm.len.min(self.app.process_data_len().0);
        let op = self.state == AlState::Op;
        self.counters.outputs += 1;
        self.app.write_outputs(&self.mem[sm.start..sm.start + n], op, self.now_ns);
        if sm.watchdog {
            self.watchdog_at = Some(self.now_ns);
            if self.watchdog_expired {
                self.watchdog_expired = false;
                self.put16(reg::WD_STATUS, 1);
            }
        }
    }

    /// The SyncManager registers were written: a disabled SM forgets its buffer state; a
    /// toggled repeat request on the mailbox-in SM puts the last reply back.
    fn sm_written(&mut self, repeat_before: bool) {
        for n in 0..SYNC_MANAGERS {
            if !self.sm(n).enabled {
                self.mem[reg::SM + 8 * n + 5] = 0;
            }
        }
        let repeat = self.mem[reg::SM + 8 + 6] & 0x02 != 0;
        if repeat != repeat_before && self.reply_len > 0 {
            let sm = self.sm(1);
            if sm.mailbox && sm.active() {
                let n = self.reply_len.min(sm.len);
                self.mem[sm.start..sm.start + n].copy_from_slice(&self.reply[..n]);
                self.mem[reg::SM + 8 + 5] |= 0x08;
            }
            // The repeat acknowledge (PDI control bit 1) follows the request.
            let pdi = reg::SM + 8 + 7;
            self.mem[pdi] = (self.mem[pdi] & !0x02) | if repeat { 0x02 } else { 0 };
        }
        self.repeat = repeat;
    }

    /// A request is in the mailbox-out SM and the mailbox-in SM is free: the application
    /// answers it (the firmware's mailbox task; a request waits while a reply is unread).
    fn service_mailbox(&mut self) {
        let (out, inn) = (self.sm(0), self.sm(1));
        if !(out.mailbox && inn.mailbox && out.active() && inn.active()) {
            return;
        }
        let out_full = self.mem[reg::SM + 5] & 0x08 != 0;
        let in_full = self.mem[reg::SM + 8 + 5] & 0x08 != 0;
        if !out_full || in_full || rank(self.state) < rank(AlState::PreOp) {
            return;
        }
        let n = out.len.min(self.request.len());
        self.request[..n].copy_from_slice(&self.mem[out.start..out.start + n]);
        self.mem[reg::SM + 5] &= !0x08;
        self.counters.mailboxes += 1;
        let m = inn.len.min(self.reply.len());
        let len = self.app.mailbox(&self.request[..n], &mut self.reply[..m]).min(m);
        if len > 0 {
            self.reply_len = len;
            self.mem[inn.start..inn.start + len].copy_from_slice(&self.reply[..len]);
            self.mem[inn.start + len..inn.start + inn.len].fill(0);
            self.mem[reg::SM + 8 + 5] |= 0x08;
        }
    }

    /// Executes the SII command just written to 0x0502.
    fn sii_command(&mut self) {
        let control = self.get16(reg::SII_CONTROL);
        let command = (control >> 8) & 0x07;
        let addr = self.get32(reg::SII_ADDRESS) as usize;
        // Status bits: 8-byte reads; errors cleared by each command.
        let mut status = 0x0040 | (control & 0x0001);
        match command {
            0 => {}
            0x01 => {
                for i in 0..4 {
                    let w = sii::word(&self.sii, addr + i);
                    self.put16(reg::SII_DATA + 2 * i, w);
                }
            }
            0x02 if control & 0x0001 != 0 => {
                let w = self.get16(reg::SII_DATA);
                if let Some(b) = self.sii.get_mut(addr * 2..addr * 2 + 2) {
                    b.copy_from_slice(&w.to_le_bytes());
                }
            }
            0x02 => status |= 0x4000, // write without write enable
            0x04 => {
                let alias = sii::word(&self.sii, 4);
                self.put16(reg::ALIAS, alias);
            }
            _ => status |= 0x2000, // more than one command bit
        }
        self.put16(reg::SII_CONTROL, status);
    }

    /// DC activation written: Sync0 starts at the start time (or the first cycle after it,
    /// when the master set it in the past) or stops.
    fn dc_activation(&mut self) {
        let act = self.mem[reg::DC_ACTIVATION];
        let cycle = u64::from(self.get32(reg::DC_SYNC0_CYCLE));
        if act & 0x03 == 0x03 {
            let start = self.get64(reg::DC_START_TIME);
            let now = self.system_time(self.now_ns);
            let first =
                if start >= now || cycle == 0 { start } else { start + cycle * ((now - start) / cycle + 1) };
            self.next_sync0 = Some(first);
            self.put64(reg::DC_START_TIME, first);
            // Sync0 active; bit 2 would say the start time was not plausible.
            self.mem[reg::DC_ACTIVATION_STATUS] = 0x01 | if start < now { 0x04 } else { 0 };
        } else {
            self.next_sync0 = None;
            self.mem[reg::DC_ACTIVATION_STATUS] = 0;
        }
    }

    /// AL control written: the state machine.
    fn al_control(&mut self) {
        let control = self.get16(reg::AL_CONTROL);
        let requested = (control & 0x0F) as u8;
        let ack = control & 0x10 != 0;
        if self.error {
            if ack {
                self.error = false;
                self.put16(reg::AL_STATUS_CODE, al_status::NO_ERROR);
                self.set_al();
            } else {
                // With an error indicated, only a way down is taken before it is acknowledged
                // (and the application goes down with it, as on any way down).
                match AlState::from_nibble(requested) {
                    Some(to) if rank(to) < rank(self.state) => {
                        let _ = self.app.request_state(self.state, to);
                        self.enter(to);
                    }
                    _ => {}
                }
                return;
            }
        }
        let to = match al_transition(self.state, requested) {
            Ok(to) => to,
            Err(code) => return self.refuse(code),
        };
        if to == self.state {
            return;
        }
        if rank(to) < rank(self.state) {
            let _ = self.app.request_state(self.state, to);
            self.enter(to);
            return;
        }
        let check = match to {
            AlState::PreOp => self.check_mailbox(),
            AlState::SafeOp => self.check_process_data(),
            _ => Ok(()),
        };
        match check.and_then(|()| self.app.request_state(self.state, to)) {
            Ok(()) => self.enter(to),
            Err(code) => self.refuse(code),
        }
    }

    /// INIT → PRE-OP: SM0/SM1 as the SII's mailbox says.
    fn check_mailbox(&self) -> Result<(), u16> {
        let desc = self.app.description();
        let (out, inn) = (self.sm(0), self.sm(1));
        let ok = |sm: SmConfig, (start, len): (u16, u16), writes: bool| {
            sm.enabled
                && sm.mailbox
                && sm.master_writes == writes
                && sm.start == usize::from(start)
                && sm.len == usize::from(len)
        };
        if ok(out, desc.mailbox_out, true) && ok(inn, desc.mailbox_in, false) {
            Ok(())
        } else {
            Err(al_status::INVALID_MAILBOX_CONFIG)
        }
    }

    /// PRE-OP → SAFE-OP: SM2/SM3 buffered, of the mapped lengths; Sync0 with a cycle time.
    fn check_process_data(&self) -> Result<(), u16> {
        let (outputs, inputs) = self.app.process_data_len();
        let ok = |sm: SmConfig, len: usize, writes: bool| {
            len == 0 && !sm.enabled
                || sm.enabled && !sm.mailbox && sm.master_writes == writes && sm.len == len
        };
        if !ok(self.sm(2), outputs, true) {
            return Err(al_status::INVALID_OUTPUT_CONFIG);
        }
        if !ok(self.sm(3), inputs, false) {
            return Err(al_status::INVALID_INPUT_CONFIG);
        }
        if self.mem[reg::DC_ACTIVATION] & 0x03 == 0x03 && self.get32(reg::DC_SYNC0_CYCLE) == 0 {
            return Err(al_status::INVALID_DC_SYNC_CONFIG);
        }
        Ok(())
    }

    /// Takes state `to`: the firmware (de)activates the SyncManagers that state uses.
    fn enter(&mut self, to: AlState) {
        let r = rank(to);
        for n in 0..SYNC_MANAGERS {
            let needed = if n < 2 { r >= rank(AlState::PreOp) } else { r >= rank(AlState::SafeOp) };
            let pdi = reg::SM + 8 * n + 7;
            let was_on = self.mem[pdi] & 0x01 == 0;
            self.mem[pdi] = (self.mem[pdi] & !0x01) | u8::from(!needed);
            if !needed && was_on {
                self.mem[reg::SM + 8 * n + 5] &= !0x08;
            }
        }
        if r < rank(AlState::SafeOp) {
            self.watchdog_at = None;
            self.watchdog_expired = false;
            self.put16(reg::WD_STATUS, 1);
        }
        self.state = to;
        self.set_al();
    }

    /// A refused transition: the state stays, with the error indicated and its code.
    fn refuse(&mut self, code: u16) {
        self.error = true;
        self.put16(reg::AL_STATUS_CODE, code);
        self.set_al();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::{DeviceDescription, Pdo, PdoEntry};
    use crate::frame::{put_datagram, put_headers, ECAT_HEADER, ETH_HEADER};
    use AlState::*;

    #[test]
    fn al_transition_rule() {
        let s = al_status::INVALID_STATE_CHANGE;
        let table: &[(AlState, u8, Result<AlState, u16>)] = &[
            (Init, 1, Ok(Init)),
            (Init, 2, Ok(PreOp)),
            (Init, 3, Err(al_status::BOOTSTRAP_NOT_SUPPORTED)),
            (Init, 4, Err(s)),
            (Init, 8, Err(s)),
            (Init, 5, Err(al_status::UNKNOWN_STATE)),
            (Init, 0, Err(al_status::UNKNOWN_STATE)),
            (PreOp, 1, Ok(Init)),
            (PreOp, 2, Ok(PreOp)),
            (PreOp, 3, Err(s)),
            (PreOp, 4, Ok(SafeOp)),
            (PreOp, 8, Err(s)),
            (SafeOp, 1, Ok(Init)),
            (SafeOp, 2, Ok(PreOp)),
            (SafeOp, 4, Ok(SafeOp)),
            (SafeOp, 8, Ok(Op)),
            (SafeOp, 3, Err(s)),
            (Op, 1, Ok(Init)),
            (Op, 2, Ok(PreOp)),
            (Op, 4, Ok(SafeOp)),
            (Op, 8, Ok(Op)),
            (Op, 3, Err(s)),
        ];
        for &(from, req, expected) in table {
            assert_eq!(al_transition(from, req), expected, "{from:?} → {req:#x}");
        }
    }

    /// 4 bytes out, 4 in: the inputs echo the outputs; the mailbox echoes the request.
    #[derive(Debug, Default)]
    struct Echo {
        last: [u8; 4],
        op_writes: u32,
        expired: u32,
    }

    const ENTRIES: &[PdoEntry] = &[PdoEntry { index: 0x7000, subindex: 1, bits: 32, name: "Value" }];
    const DESC: DeviceDescription = DeviceDescription {
        vendor_id: 1,
        product_code: 2,
        revision: 3,
        serial: 4,
        name: "echo",
        group: "test",
        order: "echo-1",
        mailbox_out: (0x1000, 128),
        mailbox_in: (0x1080, 128),
        outputs_start: 0x1100,
        inputs_start: 0x1180,
        rx_pdos: &[Pdo { index: 0x1600, sync_manager: 2, entries: ENTRIES, name: "out" }],
        tx_pdos: &[Pdo { index: 0x1A00, sync_manager: 3, entries: ENTRIES, name: "in" }],
    };

    impl Application for Echo {
        fn description(&self) -> &DeviceDescription {
            &DESC
        }
        fn mailbox(&mut self, request: &[u8], reply: &mut [u8]) -> usize {
            let n = usize::from(u16::from_le_bytes([request[0], request[1]])) + 6;
            reply[..n].copy_from_slice(&request[..n]);
            n
        }
        fn request_state(&mut self, _from: AlState, _to: AlState) -> Result<(), u16> {
            Ok(())
        }
        fn process_data_len(&self) -> (usize, usize) {
            (4, 4)
        }
        fn write_outputs(&mut self, outputs: &[u8], op: bool, _now_ns: u64) {
            if op {
                self.last.copy_from_slice(outputs);
                self.op_writes += 1;
            }
        }
        fn read_inputs(&mut self, inputs: &mut [u8]) {
            inputs.copy_from_slice(&self.last);
        }
        fn sync0(&mut self, _now_ns: u64) {}
        fn watchdog_expired(&mut self, _now_ns: u64) {
            self.last = [0; 4];
            self.expired += 1;
        }
        fn tick(&mut self, _now_ns: u64) {}
    }

    /// Sends one datagram through the ESC: (data back, working counter, ADP back).
    fn one(esc: &mut Esc<Echo>, cmd: Command, address: u32, data: &[u8], now: u64) -> (Vec<u8>, u16, u16) {
        let mut buf = [0u8; 1514];
        let at = put_datagram(&mut buf, ETH_HEADER + ECAT_HEADER, cmd, 1, address, data, false);
        let n = put_headers(&mut buf, [0x10, 0, 0, 0, 0, 1], at - ETH_HEADER - ECAT_HEADER);
        esc.process_frame(&mut buf[..n], now).expect("a well-formed frame");
        let d = ETH_HEADER + ECAT_HEADER + DATAGRAM_HEADER;
        assert_eq!(buf[6], 0x12, "the source address leaves with its local bit set");
        let wkc = u16::from_le_bytes([buf[d + data.len()], buf[d + data.len() + 1]]);
        let adp = u16::from_le_bytes([buf[d - 8], buf[d - 7]]);
        (buf[d..d + data.len()].to_vec(), wkc, adp)
    }

    fn fp(ado: u16) -> u32 {
        0x1001 | (u32::from(ado) << 16)
    }

    fn sm_regs(start: u16, len: u16, control: u8) -> [u8; 8] {
        let [s0, s1] = start.to_le_bytes();
        let [l0, l1] = len.to_le_bytes();
        [s0, s1, l0, l1, control, 0, 1, 0]
    }

    /// Station address, mailbox SMs, PRE-OP, process-data SMs and FMMUs, SAFE-OP, OP.
    fn to_op(esc: &mut Esc<Echo>) {
        assert_eq!(one(esc, Command::Apwr, 0x0010_0000, &[0x01, 0x10], 0).1, 1);
        one(esc, Command::Fpwr, fp(0x0800), &sm_regs(0x1000, 128, 0x26), 0);
        one(esc, Command::Fpwr, fp(0x0808), &sm_regs(0x1080, 128, 0x22), 0);
        one(esc, Command::Fpwr, fp(0x0120), &[2, 0], 0);
        assert_eq!(esc.state(), PreOp);
        one(esc, Command::Fpwr, fp(0x0810), &sm_regs(0x1100, 4, 0x64), 0);
        one(esc, Command::Fpwr, fp(0x0818), &sm_regs(0x1180, 4, 0x20), 0);
        // FMMU0: logical 0x10000, 4 bytes → 0x1100, write; FMMU1: 0x10004 → 0x1180, read.
        let fmmu = |logical: u32, phys: u16, kind: u8| {
            let mut f = [0u8; 16];
            f[0..4].copy_from_slice(&logical.to_le_bytes());
            f[4..6].copy_from_slice(&4u16.to_le_bytes());
            f[7] = 7;
            f[8..10].copy_from_slice(&phys.to_le_bytes());
            f[11] = kind;
            f[12] = 1;
            f
        };
        one(esc, Command::Fpwr, fp(0x0600), &fmmu(0x10000, 0x1100, 2), 0);
        one(esc, Command::Fpwr, fp(0x0610), &fmmu(0x10004, 0x1180, 1), 0);
        one(esc, Command::Fpwr, fp(0x0120), &[4, 0], 0);
        assert_eq!(esc.state(), SafeOp);
        one(esc, Command::Fpwr, fp(0x0120), &[8, 0], 0);
        assert_eq!(esc.state(), Op);
    }

    #[test]
    fn brd_counts_and_auto_increments() {
        let mut esc = Esc::new(Echo::default(), 0);
        let (data, wkc, adp) = one(&mut esc, Command::Brd, 0, &[0; 2], 0);
        assert_eq!((data[0], wkc, adp), (ESC_TYPE, 1, 1));
        let (_, wkc, adp) = one(&mut esc, Command::Aprd, 0xFFFF, &[0; 2], 0);
        assert_eq!((wkc, adp), (0, 0), "position −1 is the next device's");
    }

    #[test]
    fn read_only_registers_ignore_writes_but_count() {
        let mut esc = Esc::new(Echo::default(), 0);
        let (_, wkc, _) = one(&mut esc, Command::Bwr, 0, &[0x55], 0);
        assert_eq!(wkc, 1);
        assert_eq!(esc.memory()[0], ESC_TYPE);
        let (old, wkc, _) = one(&mut esc, Command::Aprw, 0x0010_0000, &[0x34, 0x12], 0);
        assert_eq!((old.as_slice(), wkc), (&[0u8, 0][..], 3));
        assert_eq!(esc.memory()[0x10..0x12], [0x34, 0x12]);
    }

    #[test]
    fn sii_reads_eight_bytes_per_command() {
        let mut esc = Esc::new(Echo::default(), 0x0042);
        let (alias, _, _) = one(&mut esc, Command::Aprd, 0x0012_0000, &[0; 2], 0);
        assert_eq!(alias, [0x42, 0]);
        // Read command with address word 8 (vendor, product), as SOEM writes it: one datagram.
        one(&mut esc, Command::Apwr, 0x0502_0000, &[0x00, 0x01, 8, 0, 0, 0], 0);
        let (status, _, _) = one(&mut esc, Command::Aprd, 0x0502_0000, &[0; 2], 0);
        assert_eq!(u16::from_le_bytes([status[0], status[1]]) & 0x8000, 0, "not busy");
        let (data, _, _) = one(&mut esc, Command::Aprd, 0x0508_0000, &[0; 8], 0);
        assert_eq!(data, [1, 0, 0, 0, 2, 0, 0, 0]);
    }

    #[test]
    fn state_machine_refuses_bad_configurations_with_codes() {
        let mut esc = Esc::new(Echo::default(), 0);
        one(&mut esc, Command::Apwr, 0x0010_0000, &[0x01, 0x10], 0);
        one(&mut esc, Command::Fpwr, fp(0x0120), &[2, 0], 0);
        assert_eq!((esc.state(), esc.status_code()), (Init, al_status::INVALID_MAILBOX_CONFIG));
        let (st, _, _) = one(&mut esc, Command::Fprd, fp(0x0130), &[0; 2], 0);
        assert_eq!(st, [0x11, 0], "INIT with the error bit");
        // Unacknowledged, a request up is ignored; acknowledged (with SMs right) it is taken.
        one(&mut esc, Command::Fpwr, fp(0x0800), &sm_regs(0x1000, 128, 0x26), 0);
        one(&mut esc, Command::Fpwr, fp(0x0808), &sm_regs(0x1080, 128, 0x22), 0);
        one(&mut esc, Command::Fpwr, fp(0x0120), &[2, 0], 0);
        assert_eq!(esc.state(), Init);
        one(&mut esc, Command::Fpwr, fp(0x0120), &[0x12, 0], 0);
        assert_eq!((esc.state(), esc.status_code()), (PreOp, 0));
        // SM2 of the wrong length: SAFE-OP refused with 0x1D.
        one(&mut esc, Command::Fpwr, fp(0x0810), &sm_regs(0x1100, 6, 0x64), 0);
        one(&mut esc, Command::Fpwr, fp(0x0818), &sm_regs(0x1180, 4, 0x20), 0);
        one(&mut esc, Command::Fpwr, fp(0x0120), &[4, 0], 0);
        assert_eq!((esc.state(), esc.status_code()), (PreOp, al_status::INVALID_OUTPUT_CONFIG));
        one(&mut esc, Command::Fpwr, fp(0x0120), &[0x18, 0], 0);
        assert_eq!((esc.state(), esc.status_code()), (PreOp, al_status::INVALID_STATE_CHANGE));
    }

    #[test]
    fn sync_managers_rewritten_outside_the_process_ram_or_too_short_are_inactive() {
        let mut esc = Esc::new(Echo::default(), 0);
        to_op(&mut esc);
        // SM0's buffer moved to end beyond the ESC's memory, SM1 shrunk below a reply, SM2
        // pointed into the registers: each is inactive, and no write or read slices past memory.
        one(&mut esc, Command::Fpwr, fp(0x0800), &sm_regs(0x2FF0, 128, 0x26), 0);
        one(&mut esc, Command::Fpwr, fp(0x0808), &sm_regs(0x1080, 4, 0x22), 0);
        one(&mut esc, Command::Fpwr, fp(0x0810), &sm_regs(0x0100, 4, 0x64), 0);
        for n in 0..3 {
            assert!(!esc.sm(n).enabled, "SM{n}: {:?}", esc.sm(n));
        }
        one(&mut esc, Command::Fpwr, fp(0x2FF0), &[0x55; 16], 0);
        one(&mut esc, Command::Fpwr, fp(0x1080), &[0x55; 4], 0);
        one(&mut esc, Command::Lrw, 0x10000, &[1, 2, 3, 4, 0, 0, 0, 0], 0);
        assert_eq!(esc.counters().mailboxes, 0, "no mailbox was served from the moved SMs");
    }

    #[test]
    fn mailbox_round_trip_and_repeat() {
        let mut esc = Esc::new(Echo::default(), 0);
        to_op(&mut esc);
        // SM1 empty: a read is refused (working counter 0).
        assert_eq!(one(&mut esc, Command::Fprd, fp(0x1080), &[0; 128], 0).1, 0);
        let mut request = [0u8; 128];
        request[..10].copy_from_slice(&[4, 0, 0, 0, 0, 0x13, 0xAA, 0xBB, 0xCC, 0xDD]);
        assert_eq!(one(&mut esc, Command::Fpwr, fp(0x1000), &request, 0).1, 1);
        let (st, _, _) = one(&mut esc, Command::Fprd, fp(0x080D), &[0], 0);
        assert_eq!(st[0] & 0x08, 0x08, "SM1 holds the reply");
        let (reply, wkc, _) = one(&mut esc, Command::Fprd, fp(0x1080), &[0; 128], 0);
        assert_eq!((wkc, &reply[..10]), (1, &request[..10]));
        assert_eq!(one(&mut esc, Command::Fprd, fp(0x1080), &[0; 128], 0).1, 0, "read once");
        // Repeat request: toggle SM1 activate bit 1; the reply comes back, the ack follows.
        one(&mut esc, Command::Fpwr, fp(0x080E), &[0x03], 0);
        let (pdi, _, _) = one(&mut esc, Command::Fprd, fp(0x080F), &[0], 0);
        assert_eq!(pdi[0] & 0x02, 0x02);
        let (again, wkc, _) = one(&mut esc, Command::Fprd, fp(0x1080), &[0; 128], 0);
        assert_eq!((wkc, &again[..10]), (1, &request[..10]));
        assert_eq!(esc.counters().mailboxes, 1);
    }

    #[test]
    fn lrw_exchanges_process_data_with_working_counter_3() {
        let mut esc = Esc::new(Echo::default(), 0);
        to_op(&mut esc);
        // The frame passes the outputs (lower logical addresses) first: its inputs already
        // show what it wrote, as a lockstep plant's do.
        let (data, wkc, _) = one(&mut esc, Command::Lrw, 0x10000, &[1, 2, 3, 4, 0, 0, 0, 0], 0);
        assert_eq!((wkc, &data[4..]), (3, &[1u8, 2, 3, 4][..]));
        let (data, wkc, _) = one(&mut esc, Command::Lrw, 0x10000, &[5, 6, 7, 8, 0, 0, 0, 0], 0);
        assert_eq!(
            (wkc, &data[..4]),
            (3, &[5u8, 6, 7, 8][..]),
            "a write-only FMMU leaves the frame's outputs"
        );
        let (data, wkc, _) = one(&mut esc, Command::Lrd, 0x10004, &[0; 4], 0);
        assert_eq!((wkc, data.as_slice()), (1, &[5u8, 6, 7, 8][..]));
        assert_eq!(one(&mut esc, Command::Lwr, 0x10000, &[0; 4], 0).1, 1);
        assert_eq!(one(&mut esc, Command::Lrw, 0x20000, &[0; 4], 0).1, 0, "nothing mapped there");
        assert_eq!(esc.app().op_writes, 3);
    }

    #[test]
    fn sm_watchdog_expiry_leaves_op_with_code_0x1b() {
        let mut esc = Esc::new(Echo::default(), 0);
        to_op(&mut esc);
        // 10 ms watchdog: 100 units of 100 µs.
        one(&mut esc, Command::Fpwr, fp(0x0420), &100u16.to_le_bytes(), 0);
        one(&mut esc, Command::Lrw, 0x10000, &[1, 2, 3, 4, 0, 0, 0, 0], 1_000_000);
        esc.tick(10_999_000);
        assert_eq!(esc.state(), Op);
        esc.tick(11_000_000);
        assert_eq!((esc.state(), esc.status_code(), esc.app().expired), (SafeOp, al_status::SM_WATCHDOG, 1));
        let (_, wkc, _) = one(&mut esc, Command::Fprd, fp(0x0440), &[0; 2], 0);
        assert_eq!(wkc, 1);
        assert_eq!(esc.memory()[0x0440] & 1, 0, "status says expired");
    }

    #[test]
    fn sync0_fires_at_the_start_time_then_each_cycle() {
        let mut esc = Esc::new(Echo::default(), 0);
        one(&mut esc, Command::Apwr, 0x0010_0000, &[0x01, 0x10], 0);
        one(&mut esc, Command::Fpwr, fp(0x0920), &1_000_000u64.to_le_bytes(), 0);
        let (t, _, _) = one(&mut esc, Command::Fprd, fp(0x0910), &[0; 8], 500);
        assert_eq!(u64::from_le_bytes(t.try_into().expect("8 bytes")), 1_000_500);
        one(&mut esc, Command::Fpwr, fp(0x09A0), &250_000u32.to_le_bytes(), 0);
        one(&mut esc, Command::Fpwr, fp(0x0990), &2_000_000u64.to_le_bytes(), 0);
        one(&mut esc, Command::Fpwr, fp(0x0981), &[0x03], 0);
        assert_eq!(esc.next_deadline(), Some(1_000_000));
        esc.tick(999_999);
        assert_eq!(esc.counters().sync0, 0);
        esc.tick(1_000_000);
        assert_eq!(esc.counters().sync0, 1);
        assert_eq!(esc.next_deadline(), Some(1_250_000));
        let (st, _, _) = one(&mut esc, Command::Fprd, fp(0x098E), &[0], 0);
        assert_eq!(st[0] & 1, 1);
        let (st, _, _) = one(&mut esc, Command::Fprd, fp(0x098E), &[0], 0);
        assert_eq!(st[0] & 1, 0, "cleared by the read");
    }

    #[test]
    fn dc_receive_time_latches_on_write() {
        let mut esc = Esc::new(Echo::default(), 0);
        one(&mut esc, Command::Bwr, 0x0900_0000, &[0; 4], 123_456);
        let (t, _, _) = one(&mut esc, Command::Aprd, 0x0900_0000, &[0; 16], 200_000);
        assert_eq!(u32::from_le_bytes([t[0], t[1], t[2], t[3]]), 123_456);
        let (t, _, _) = one(&mut esc, Command::Aprd, 0x0918_0000, &[0; 8], 200_000);
        assert_eq!(u64::from_le_bytes(t.try_into().expect("8 bytes")), 123_456);
    }
}
