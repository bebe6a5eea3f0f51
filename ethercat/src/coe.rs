//! CoE (CANopen over EtherCAT) over the mailbox: the SDO server of the drive.
//!
//! A mailbox (ETG.1000.6 §5.6) is a 6-byte header — length of the data after it (u16), address
//! (u16), channel (bits 0–5) and priority (bits 6–7), type (bits 0–3: 3 = CoE) and counter
//! (bits 4–6) — then the data. CoE data begins with a 2-byte header (number bits 0–8, service
//! bits 12–15: 2 = SDO request, 3 = SDO response, 8 = SDO information), then for an SDO the
//! command byte, index (u16), subindex and 4 data bytes (CiA 301 §7.2.4.3).
//!
//! Served: SDO upload and download, expedited and normal, with segments when the data does
//! not fit one mailbox, and complete access (whole PDO assignment and mapping objects, and
//! upload of every record: [`ObjectDictionary::read_complete`]). A master's abort ends a
//! transfer without an answer. Refused:
//! - SDO information (service 8): answered with an SDO Info error response, abort code
//!   [`abort::UNSUPPORTED_ACCESS`] (the SII's CoE details say it is not supported);
//! - other CoE services (emergency, PDO by mailbox): mailbox error "service not supported";
//! - other mailbox types (EoE, FoE, SoE, …): mailbox error "unsupported protocol".
//!
//! The counter: a request with the same non-zero counter as the one before is a repeat (the
//! master lost the answer): it gets the same answer, byte for byte, without doing it again.
//!
//! No allocation: the transfer buffers are fixed arrays inside [`CoeServer`].

use crate::app::AlState;
use crate::od::ObjectDictionary;

/// SDO abort codes (CiA 301 §7.2.4.3.17) this server sends.
pub mod abort {
    /// Toggle bit not alternated.
    pub const TOGGLE: u32 = 0x0503_0000;
    /// Client/server command specifier not valid or unknown.
    pub const COMMAND: u32 = 0x0504_0001;
    /// Unsupported access to an object (complete access to a variable, SDO information).
    pub const UNSUPPORTED_ACCESS: u32 = 0x0601_0000;
    /// Attempt to write a read-only object.
    pub const READ_ONLY: u32 = 0x0601_0002;
    /// Object does not exist in the object dictionary.
    pub const NO_OBJECT: u32 = 0x0602_0000;
    /// Object cannot be mapped to the PDO.
    pub const CANNOT_MAP: u32 = 0x0604_0041;
    /// Data type does not match, length of service parameter does not match.
    pub const LENGTH_MISMATCH: u32 = 0x0607_0010;
    /// Data type does not match, length of service parameter too high.
    pub const LENGTH_TOO_HIGH: u32 = 0x0607_0012;
    /// Subindex does not exist.
    pub const NO_SUBINDEX: u32 = 0x0609_0011;
    /// Value range of parameter exceeded (only for write access).
    pub const VALUE_RANGE: u32 = 0x0609_0030;
    /// Value of parameter written too high.
    pub const VALUE_TOO_HIGH: u32 = 0x0609_0031;
    /// Value of parameter written too low.
    pub const VALUE_TOO_LOW: u32 = 0x0609_0032;
    /// Data cannot be transferred or stored because of the present device state.
    pub const NOT_IN_THIS_STATE: u32 = 0x0800_0022;
}

/// Mailbox error detail codes (ETG.1000.6 Table 30) this server sends.
pub mod mailbox_error {
    /// Syntax of the 6-byte mailbox header is wrong.
    pub const SYNTAX: u16 = 0x0001;
    /// The mailbox protocol is not supported.
    pub const UNSUPPORTED_PROTOCOL: u16 = 0x0002;
    /// The service in the mailbox protocol is not supported.
    pub const SERVICE_NOT_SUPPORTED: u16 = 0x0004;
    /// The mailbox data is too short for its service.
    pub const SIZE_TOO_SHORT: u16 = 0x0006;
}

/// Mailbox header length.
pub const MAILBOX_HEADER: usize = 6;
/// Mailbox type: error reply.
pub const TYPE_ERROR: u8 = 0x00;
/// Mailbox type: CoE.
pub const TYPE_COE: u8 = 0x03;
/// CoE service: SDO request.
pub const SERVICE_SDO_REQUEST: u8 = 2;
/// CoE service: SDO response.
pub const SERVICE_SDO_RESPONSE: u8 = 3;
/// CoE service: SDO information.
pub const SERVICE_SDO_INFO: u8 = 8;

/// The largest object (or complete-access image) the server transfers, and the largest
/// reply it keeps for a repeat.
pub const MAX_TRANSFER: usize = 256;
/// The largest mailbox reply kept for a repeated counter (an SM1 longer than this is answered
/// from its first bytes only: no reply here is longer).
pub const MAX_REPLY: usize = 512;

/// A segmented download in progress.
#[derive(Debug, Clone, Copy)]
struct Download {
    index: u16,
    sub: u8,
    complete: bool,
    size: usize,
    got: usize,
    toggle: u8,
}

/// A segmented upload in progress.
#[derive(Debug, Clone, Copy)]
struct Upload {
    len: usize,
    sent: usize,
    toggle: u8,
}

/// The SDO server: transfer state and the last reply (for a repeated counter).
#[derive(Debug, Clone)]
pub struct CoeServer {
    data: [u8; MAX_TRANSFER],
    download: Option<Download>,
    upload: Option<Upload>,
    last: [u8; MAX_REPLY],
    last_len: usize,
    last_counter: u8,
    reply_counter: u8,
}

impl Default for CoeServer {
    fn default() -> Self {
        Self::new()
    }
}

impl CoeServer {
    /// No transfer in progress, no reply sent yet.
    pub const fn new() -> Self {
        Self {
            data: [0; MAX_TRANSFER],
            download: None,
            upload: None,
            last: [0; MAX_REPLY],
            last_len: 0,
            last_counter: 0,
            reply_counter: 0,
        }
    }

    /// Forgets transfers and the last counter (the mailbox was reset: INIT).
    pub fn reset(&mut self) {
        self.download = None;
        self.upload = None;
        self.last_len = 0;
        self.last_counter = 0;
    }

    /// One mailbox `request` (header and data) in AL state `state`: writes the reply (header and
    /// data) into `reply` and returns its length, or 0 for no reply (a master's abort, or a
    /// request too short to have a header).
    pub fn handle(
        &mut self,
        od: &mut ObjectDictionary,
        state: AlState,
        request: &[u8],
        reply: &mut [u8],
    ) -> usize {
        let Some(header) = request.get(..MAILBOX_HEADER) else { return 0 };
        let counter = (header[5] >> 4) & 0x07;
        if counter != 0 && counter == self.last_counter && self.last_len > 0 && self.last_len <= reply.len() {
            reply[..self.last_len].copy_from_slice(&self.last[..self.last_len]);
            return self.last_len;
        }
        let room = reply.len().min(MAX_REPLY);
        let reply = &mut reply[..room];
        let len = usize::from(u16::from_le_bytes([header[0], header[1]]));
        let n = match request.get(MAILBOX_HEADER..MAILBOX_HEADER + len) {
            None => mailbox_error(reply, mailbox_error::SYNTAX),
            Some(data) => match header[5] & 0x0F {
                TYPE_COE => self.coe(od, state, data, reply),
                _ => mailbox_error(reply, mailbox_error::UNSUPPORTED_PROTOCOL),
            },
        };
        if n == 0 {
            return 0;
        }
        self.reply_counter = if self.reply_counter >= 7 { 1 } else { self.reply_counter + 1 };
        reply[5] = (reply[5] & 0x0F) | (self.reply_counter << 4);
        self.last[..n].copy_from_slice(&reply[..n]);
        self.last_len = n;
        self.last_counter = counter;
        n
    }

    /// CoE `data` (after the mailbox header): the reply's length (header included).
    fn coe(&mut self, od: &mut ObjectDictionary, state: AlState, data: &[u8], reply: &mut [u8]) -> usize {
        let Some(coe) = data.get(..2) else { return mailbox_error(reply, mailbox_error::SIZE_TOO_SHORT) };
        match coe[1] >> 4 {
            SERVICE_SDO_REQUEST => {}
            SERVICE_SDO_INFO => return sdo_info_error(reply, abort::UNSUPPORTED_ACCESS),
            _ => return mailbox_error(reply, mailbox_error::SERVICE_NOT_SUPPORTED),
        }
        let sdo = &data[2..];
        if sdo.len() < 8 {
            return mailbox_error(reply, mailbox_error::SIZE_TOO_SHORT);
        }
        let (cmd, index, sub) = (sdo[0], u16::from_le_bytes([sdo[1], sdo[2]]), sdo[3]);
        let result = match cmd >> 5 {
            1 => self.initiate_download(od, state, sdo, reply),
            0 => self.download_segment(od, state, sdo, reply),
            2 => self.initiate_upload(od, cmd & 0x10 != 0, index, sub, reply),
            3 => self.upload_segment(sdo, reply),
            4 => {
                self.download = None;
                self.upload = None;
                return 0;
            }
            _ => Err(abort::COMMAND),
        };
        match result {
            Ok(n) => n,
            Err(code) => {
                self.download = None;
                self.upload = None;
                // A segment carries no index: the abort names the transfer's object.
                let (index, sub) = if cmd >> 5 == 0 || cmd >> 5 == 3 { (0, 0) } else { (index, sub) };
                sdo_abort(reply, index, sub, code)
            }
        }
    }

    fn initiate_download(
        &mut self,
        od: &mut ObjectDictionary,
        state: AlState,
        sdo: &[u8],
        reply: &mut [u8],
    ) -> Result<usize, u32> {
        self.download = None;
        self.upload = None;
        let (cmd, index, sub) = (sdo[0], u16::from_le_bytes([sdo[1], sdo[2]]), sdo[3]);
        let complete = cmd & 0x10 != 0;
        let (expedited, sized) = (cmd & 0x02 != 0, cmd & 0x01 != 0);
        if complete {
            od.object(index)?;
        } else if od.entry(index, sub)?.access == crate::od::Access::Ro {
            return Err(abort::READ_ONLY);
        }
        if expedited {
            let len = if sized {
                4 - usize::from((cmd >> 2) & 0x03)
            } else {
                // Size not indicated: the entry's own length.
                od.entry(index, sub)?.kind.bytes().clamp(1, 4)
            };
            store(od, index, sub, complete, &sdo[4..4 + len], state)?;
            return Ok(sdo_reply(reply, 0x60, index, sub, &[0; 4]));
        }
        if !sized {
            return Err(abort::COMMAND);
        }
        let size = u32::from_le_bytes([sdo[4], sdo[5], sdo[6], sdo[7]]) as usize;
        if size > MAX_TRANSFER {
            return Err(abort::LENGTH_TOO_HIGH);
        }
        let here = &sdo[8..];
        if here.len() > size {
            return Err(abort::LENGTH_MISMATCH);
        }
        if here.len() == size {
            store(od, index, sub, complete, here, state)?;
        } else {
            self.data[..here.len()].copy_from_slice(here);
            self.download = Some(Download { index, sub, complete, size, got: here.len(), toggle: 0 });
        }
        Ok(sdo_reply(reply, 0x60, index, sub, &[0; 4]))
    }

    fn download_segment(
        &mut self,
        od: &mut ObjectDictionary,
        state: AlState,
        sdo: &[u8],
        reply: &mut [u8],
    ) -> Result<usize, u32> {
        let Some(mut d) = self.download else { return Err(abort::COMMAND) };
        let cmd = sdo[0];
        let toggle = (cmd >> 4) & 1;
        if toggle != d.toggle {
            return Err(abort::TOGGLE);
        }
        // 7 bytes or fewer: the unused count is in the command; longer: the mailbox's length.
        let seg = if sdo.len() == 8 { 7 - usize::from((cmd >> 1) & 0x07) } else { sdo.len() - 1 };
        let bytes = &sdo[1..1 + seg];
        if d.got + seg > d.size {
            return Err(abort::LENGTH_MISMATCH);
        }
        self.data[d.got..d.got + seg].copy_from_slice(bytes);
        d.got += seg;
        let last = cmd & 0x01 != 0;
        if last {
            self.download = None;
            if d.got != d.size {
                return Err(abort::LENGTH_MISMATCH);
            }
            let mut data = [0u8; MAX_TRANSFER];
            data[..d.size].copy_from_slice(&self.data[..d.size]);
            store(od, d.index, d.sub, d.complete, &data[..d.size], state)?;
        } else {
            d.toggle ^= 1;
            self.download = Some(d);
        }
        Ok(segment_reply(reply, 0x20 | (toggle << 4), &[]))
    }

    fn initiate_upload(
        &mut self,
        od: &ObjectDictionary,
        complete: bool,
        index: u16,
        sub: u8,
        reply: &mut [u8],
    ) -> Result<usize, u32> {
        self.download = None;
        self.upload = None;
        let len = if complete {
            od.read_complete(index, sub, &mut self.data)?
        } else {
            let value = od.read(index, sub)?;
            let bytes = value.bytes();
            let n = bytes.len().min(MAX_TRANSFER);
            self.data[..n].copy_from_slice(&bytes[..n]);
            n
        };
        let ca = if complete { 0x10 } else { 0 };
        if !complete && (1..=4).contains(&len) {
            let mut four = [0u8; 4];
            four[..len].copy_from_slice(&self.data[..len]);
            let cmd = 0x43 | (((4 - len) as u8) << 2);
            return Ok(sdo_reply(reply, cmd, index, sub, &four));
        }
        // Normal: the complete size, then as much of the data as fits.
        let room = reply.len().saturating_sub(MAILBOX_HEADER + 10);
        let first = len.min(room);
        let n = sdo_reply(reply, 0x41 | ca, index, sub, &(len as u32).to_le_bytes());
        reply[n..n + first].copy_from_slice(&self.data[..first]);
        set_length(reply, n + first);
        if first < len {
            self.upload = Some(Upload { len, sent: first, toggle: 0 });
        }
        Ok(n + first)
    }

    fn upload_segment(&mut self, sdo: &[u8], reply: &mut [u8]) -> Result<usize, u32> {
        let Some(mut u) = self.upload else { return Err(abort::COMMAND) };
        let toggle = (sdo[0] >> 4) & 1;
        if toggle != u.toggle {
            return Err(abort::TOGGLE);
        }
        let room = reply.len().saturating_sub(MAILBOX_HEADER + 3);
        let chunk = (u.len - u.sent).min(room);
        let last = u.sent + chunk == u.len;
        let unused = if chunk < 7 { (7 - chunk) as u8 } else { 0 };
        let cmd = (toggle << 4) | (unused << 1) | u8::from(last);
        let mut data = [0u8; MAX_TRANSFER];
        data[..chunk].copy_from_slice(&self.data[u.sent..u.sent + chunk]);
        let n = segment_reply(reply, cmd, &data[..chunk]);
        u.sent += chunk;
        u.toggle ^= 1;
        self.upload = if last { None } else { Some(u) };
        Ok(n)
    }
}

/// Writes a value or (complete access) a whole object.
fn store(
    od: &mut ObjectDictionary,
    index: u16,
    sub: u8,
    complete: bool,
    data: &[u8],
    state: AlState,
) -> Result<(), u32> {
    if complete {
        od.write_complete(index, sub, data, state)
    } else {
        od.write(index, sub, data, state)
    }
}

/// The mailbox header of a reply of `len` data bytes and `kind`; the counter is set by
/// [`CoeServer::handle`].
fn mailbox_header(reply: &mut [u8], len: usize, kind: u8) {
    reply[..2].copy_from_slice(&(len as u16).to_le_bytes());
    reply[2..4].fill(0);
    reply[4] = 0;
    reply[5] = kind;
}

/// Sets the mailbox length of a reply whose whole length (header included) is `total`.
fn set_length(reply: &mut [u8], total: usize) {
    reply[..2].copy_from_slice(&((total - MAILBOX_HEADER) as u16).to_le_bytes());
}

/// A CoE SDO response (10 data bytes): command, index, subindex, 4 data bytes.
fn sdo_reply(reply: &mut [u8], cmd: u8, index: u16, sub: u8, four: &[u8; 4]) -> usize {
    if reply.len() < MAILBOX_HEADER + 10 {
        return 0;
    }
    mailbox_header(reply, 10, TYPE_COE);
    reply[6..8].copy_from_slice(&(u16::from(SERVICE_SDO_RESPONSE) << 12).to_le_bytes());
    reply[8] = cmd;
    reply[9..11].copy_from_slice(&index.to_le_bytes());
    reply[11] = sub;
    reply[12..16].copy_from_slice(four);
    MAILBOX_HEADER + 10
}

/// A segment response: command, then the data, padded to 7 bytes.
fn segment_reply(reply: &mut [u8], cmd: u8, data: &[u8]) -> usize {
    let body = data.len().max(7);
    if reply.len() < MAILBOX_HEADER + 3 + body {
        return 0;
    }
    mailbox_header(reply, 3 + body, TYPE_COE);
    reply[6..8].copy_from_slice(&(u16::from(SERVICE_SDO_RESPONSE) << 12).to_le_bytes());
    reply[8] = cmd;
    reply[9..9 + data.len()].copy_from_slice(data);
    reply[9 + data.len()..9 + body].fill(0);
    MAILBOX_HEADER + 3 + body
}

/// An SDO abort (command 0x80) with `code`.
fn sdo_abort(reply: &mut [u8], index: u16, sub: u8, code: u32) -> usize {
    sdo_reply(reply, 0x80, index, sub, &code.to_le_bytes())
}

/// The SDO Info error response (opcode 7): the service is refused with `code`.
fn sdo_info_error(reply: &mut [u8], code: u32) -> usize {
    if reply.len() < MAILBOX_HEADER + 10 {
        return 0;
    }
    mailbox_header(reply, 10, TYPE_COE);
    reply[6..8].copy_from_slice(&(u16::from(SERVICE_SDO_INFO) << 12).to_le_bytes());
    reply[8] = 0x07;
    reply[9] = 0;
    reply[10..12].fill(0);
    reply[12..16].copy_from_slice(&code.to_le_bytes());
    MAILBOX_HEADER + 10
}

/// A mailbox error reply (type 0): service 0x0001, then `detail`.
fn mailbox_error(reply: &mut [u8], detail: u16) -> usize {
    if reply.len() < MAILBOX_HEADER + 4 {
        return 0;
    }
    mailbox_header(reply, 4, TYPE_ERROR);
    reply[6..8].copy_from_slice(&1u16.to_le_bytes());
    reply[8..10].copy_from_slice(&detail.to_le_bytes());
    MAILBOX_HEADER + 4
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::od::Fixed;

    const NAME: &str = "servo-loop emulated CiA 402 drive";

    fn od() -> ObjectDictionary {
        ObjectDictionary::new(Fixed {
            identity: [0x0E5E_0000, 0x0402, 1, 7],
            name: NAME,
            hw_version: "hw",
            sw_version: "sw",
            rated_torque: 1000,
            encoder_increments: 16384,
            cycle_ns: 100_000,
        })
    }

    /// A CoE SDO request: mailbox header with `counter`, CoE header, `sdo` bytes.
    fn request(counter: u8, sdo: &[u8]) -> Vec<u8> {
        let mut r = vec![0u8; 6];
        r[..2].copy_from_slice(&((sdo.len() + 2) as u16).to_le_bytes());
        r[5] = TYPE_COE | (counter << 4);
        r.extend((u16::from(SERVICE_SDO_REQUEST) << 12).to_le_bytes());
        r.extend(sdo);
        r
    }

    /// The reply's bytes after the mailbox header (the counter varies).
    fn ask(s: &mut CoeServer, od: &mut ObjectDictionary, counter: u8, sdo: &[u8], mbx: usize) -> Vec<u8> {
        let mut reply = vec![0u8; mbx];
        let n = s.handle(od, AlState::PreOp, &request(counter, sdo), &mut reply);
        reply.truncate(n);
        reply
    }

    fn body(reply: &[u8]) -> &[u8] {
        &reply[6..]
    }

    #[test]
    fn expedited_upload_and_download_round_trip() {
        let (mut s, mut d) = (CoeServer::new(), od());
        // 0x1018:01 vendor id: 4 bytes, n = 0.
        let r = ask(&mut s, &mut d, 1, &[0x40, 0x18, 0x10, 0x01, 0, 0, 0, 0], 128);
        assert_eq!(&r[..2], &[10, 0], "mailbox length");
        assert_eq!(r[5] & 0x0F, TYPE_COE);
        assert_eq!(body(&r), &[0x00, 0x30, 0x43, 0x18, 0x10, 0x01, 0x00, 0x00, 0x5E, 0x0E]);
        // 0x6060 (1 byte): n = 3 unused.
        let r = ask(&mut s, &mut d, 2, &[0x40, 0x60, 0x60, 0x00, 0, 0, 0, 0], 128);
        assert_eq!(body(&r), &[0x00, 0x30, 0x4F, 0x60, 0x60, 0x00, 0, 0, 0, 0]);
        // Download 0x6060 = 10 (1 byte: 0x2F).
        let r = ask(&mut s, &mut d, 3, &[0x2F, 0x60, 0x60, 0x00, 10, 0, 0, 0], 128);
        assert_eq!(body(&r), &[0x00, 0x30, 0x60, 0x60, 0x60, 0x00, 0, 0, 0, 0]);
        assert_eq!(d.values.modes_of_operation, 10);
        // Size not indicated (0x22): the entry's length, 2 bytes for 0x6040.
        let r = ask(&mut s, &mut d, 4, &[0x22, 0x40, 0x60, 0x00, 0x06, 0, 0xAA, 0xAA], 128);
        assert_eq!(body(&r)[2], 0x60);
        assert_eq!(d.values.controlword, 6);
    }

    #[test]
    fn aborts_carry_the_object_and_the_code() {
        let (mut s, mut d) = (CoeServer::new(), od());
        let table: &[(&[u8], u32)] = &[
            (&[0x40, 0x00, 0x20, 0x00, 0, 0, 0, 0], abort::NO_OBJECT),
            (&[0x40, 0x18, 0x10, 0x09, 0, 0, 0, 0], abort::NO_SUBINDEX),
            (&[0x2B, 0x41, 0x60, 0x00, 0, 0, 0, 0], abort::READ_ONLY),
            (&[0x23, 0x40, 0x60, 0x00, 0, 0, 0, 0], abort::LENGTH_MISMATCH),
            (&[0x2F, 0x60, 0x60, 0x00, 8, 0, 0, 0], abort::VALUE_RANGE),
            (&[0x50, 0x40, 0x60, 0x00, 0, 0, 0, 0], abort::UNSUPPORTED_ACCESS),
            (&[0xE0, 0x40, 0x60, 0x00, 0, 0, 0, 0], abort::COMMAND),
        ];
        for (k, &(sdo, code)) in table.iter().enumerate() {
            let r = ask(&mut s, &mut d, (k % 7 + 1) as u8, sdo, 128);
            let mut want = vec![0x00, 0x30, 0x80, sdo[1], sdo[2], sdo[3]];
            want.extend(code.to_le_bytes());
            assert_eq!(body(&r), &want[..], "{sdo:02X?}");
        }
        // Writing the mapping outside PRE-OP.
        let mut reply = [0u8; 64];
        let n =
            s.handle(&mut d, AlState::SafeOp, &request(2, &[0x2F, 0x00, 0x16, 0, 0, 0, 0, 0]), &mut reply);
        assert_eq!(&reply[12..n], &abort::NOT_IN_THIS_STATE.to_le_bytes());
    }

    #[test]
    fn a_string_is_a_normal_upload_or_segments_when_the_mailbox_is_short() {
        let (mut s, mut d) = (CoeServer::new(), od());
        let r = ask(&mut s, &mut d, 1, &[0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0], 128);
        assert_eq!(usize::from(u16::from_le_bytes([r[0], r[1]])), 10 + NAME.len());
        assert_eq!(&body(&r)[..10], &[0x00, 0x30, 0x41, 0x08, 0x10, 0x00, NAME.len() as u8, 0, 0, 0]);
        assert_eq!(&body(&r)[10..], NAME.as_bytes());
        // A 24-byte mailbox: 8 bytes in the first reply, then segments of 15, toggling.
        let r = ask(&mut s, &mut d, 2, &[0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0], 24);
        let mut got = body(&r)[10..].to_vec();
        assert_eq!(got.len(), 8);
        let r = ask(&mut s, &mut d, 3, &[0x60, 0, 0, 0, 0, 0, 0, 0], 24);
        assert_eq!(body(&r)[2], 0x00, "toggle 0, not last, size from the length");
        assert_eq!(r.len(), 24);
        got.extend(&body(&r)[3..]);
        // The toggle must alternate: a repeat of toggle 0 is refused…
        let r = ask(&mut s, &mut d, 4, &[0x60, 0, 0, 0, 0, 0, 0, 0], 24);
        assert_eq!(&body(&r)[2..], &[0x80, 0, 0, 0, 0x00, 0x00, 0x03, 0x05]);
        // …and ends the transfer; start again and read to the end.
        let mut got: Vec<u8> = Vec::new();
        let r = ask(&mut s, &mut d, 5, &[0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0], 24);
        got.extend(&body(&r)[10..]);
        let mut toggle = 0u8;
        loop {
            let r = ask(&mut s, &mut d, 6 + toggle, &[0x60 | (toggle << 4), 0, 0, 0, 0, 0, 0, 0], 24);
            let cmd = body(&r)[2];
            let len = usize::from(u16::from_le_bytes([r[0], r[1]])) - 3;
            let len = if len == 7 { 7 - usize::from((cmd >> 1) & 7) } else { len };
            got.extend(&body(&r)[3..3 + len]);
            assert_eq!((cmd >> 4) & 1, toggle);
            if cmd & 1 == 1 {
                break;
            }
            toggle ^= 1;
        }
        assert_eq!(got, NAME.as_bytes());
    }

    #[test]
    fn a_repeated_counter_gets_the_same_answer_without_doing_it_again() {
        let (mut s, mut d) = (CoeServer::new(), od());
        let first = ask(&mut s, &mut d, 5, &[0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0], 24);
        let again = ask(&mut s, &mut d, 5, &[0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0], 24);
        assert_eq!(first, again, "same bytes, counter included");
        // Not done again: the segmented upload it started is still at its first segment.
        let seg = ask(&mut s, &mut d, 6, &[0x60, 0, 0, 0, 0, 0, 0, 0], 24);
        assert_eq!(&body(&seg)[3..], &NAME.as_bytes()[8..23]);
        // Counter 0 is never a repeat.
        let a = ask(&mut s, &mut d, 0, &[0x40, 0x60, 0x60, 0x00, 0, 0, 0, 0], 64);
        let b = ask(&mut s, &mut d, 0, &[0x40, 0x60, 0x60, 0x00, 0, 0, 0, 0], 64);
        assert_ne!(a[5] >> 4, b[5] >> 4, "two replies, two counters");
    }

    #[test]
    fn segmented_download_of_a_complete_mapping() {
        let (mut s, mut d) = (CoeServer::new(), od());
        // 0x1A00 by complete access: count 2 (16 bits), 0x6041:00/16, 0x6064:00/32 = 10 bytes;
        // 4 of them in the initiate request, the rest in one segment of 6.
        let mut image = vec![2u8, 0];
        image.extend(0x6041_0010u32.to_le_bytes());
        image.extend(0x6064_0020u32.to_le_bytes());
        let mut init = vec![0x21 | 0x10, 0x00, 0x1A, 0x00];
        init.extend(10u32.to_le_bytes());
        init.extend(&image[..4]);
        let r = ask(&mut s, &mut d, 1, &init, 128);
        assert_eq!(body(&r), &[0x00, 0x30, 0x60, 0x00, 0x1A, 0x00, 0, 0, 0, 0]);
        assert_eq!(d.mappings().1.count, 6, "nothing written before the last segment");
        // 6 bytes: unused = 1, last.
        let mut seg = vec![(1 << 1) | 1];
        seg.extend(&image[4..]);
        seg.push(0);
        let r = ask(&mut s, &mut d, 2, &seg, 128);
        assert_eq!(body(&r), &[0x00, 0x30, 0x20, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(d.mappings().1.count, 2);
        assert_eq!(d.layouts().unwrap().1.len(), 6);
        // A segment with no download in progress.
        let r = ask(&mut s, &mut d, 3, &[0x01, 0, 0, 0, 0, 0, 0, 0], 128);
        assert_eq!(&body(&r)[6..], &abort::COMMAND.to_le_bytes());
    }

    #[test]
    fn complete_access_upload_of_the_assignment() {
        let (mut s, mut d) = (CoeServer::new(), od());
        let r = ask(&mut s, &mut d, 1, &[0x50, 0x12, 0x1C, 0x00, 0, 0, 0, 0], 128);
        assert_eq!(body(&r), &[0x00, 0x30, 0x51, 0x12, 0x1C, 0x00, 4, 0, 0, 0, 1, 0, 0x00, 0x16]);
    }

    #[test]
    fn other_services_and_protocols_are_refused_by_rule() {
        let (mut s, mut d) = (CoeServer::new(), od());
        let mut reply = [0u8; 64];
        // SDO information: an SDO Info error response with 0x06010000.
        let info = [8, 0, 0, 0, 0, 0x03, 0x00, 0x80, 0x01, 0, 0, 0, 0, 0];
        let n = s.handle(&mut d, AlState::PreOp, &info, &mut reply);
        assert_eq!(&reply[6..n], &[0x00, 0x80, 0x07, 0, 0, 0, 0x00, 0x00, 0x01, 0x06]);
        // FoE (type 4): mailbox error, unsupported protocol.
        let foe = [2, 0, 0, 0, 0, 0x24, 0, 0];
        let n = s.handle(&mut d, AlState::PreOp, &foe, &mut reply);
        assert_eq!((reply[5] & 0x0F, &reply[6..n]), (TYPE_ERROR, &[1u8, 0, 2, 0][..]));
        // CoE emergency (service 1) from the master: service not supported.
        let emcy = [2, 0, 0, 0, 0, 0x33, 0x00, 0x10];
        let n = s.handle(&mut d, AlState::PreOp, &emcy, &mut reply);
        assert_eq!(&reply[6..n], &[1, 0, 4, 0]);
        // The master's abort: no reply.
        let n = s.handle(&mut d, AlState::PreOp, &request(4, &[0x80, 0, 0, 0, 0, 0, 0, 0]), &mut reply);
        assert_eq!(n, 0);
        // A length beyond the request: syntax.
        let n = s.handle(&mut d, AlState::PreOp, &[40, 0, 0, 0, 0, 0x53, 0, 0x20], &mut reply);
        assert_eq!(&reply[6..n], &[1, 0, 1, 0]);
    }
}
