//! EtherCAT frames and datagrams (ETG.1000.4 §5): parsing in place, the commands, and the two
//! rules every SubDevice applies to a datagram passing through it — which device a datagram
//! addresses (with the auto-increment of its address) and how much it adds to the working
//! counter. Both rules are pure functions, table-tested below.
//!
//! A frame is handled in the receive buffer itself: the ESC reads and writes datagram data and
//! working counters where they lie, as a real ESC does on the wire, so nothing is copied or
//! allocated per frame.

/// EtherType of EtherCAT frames.
pub const ETHERTYPE: u16 = 0x88A4;
/// Bytes of the Ethernet header (destination, source, EtherType; no VLAN tag).
pub const ETH_HEADER: usize = 14;
/// Bytes of the EtherCAT header (length, reserved bit, type).
pub const ECAT_HEADER: usize = 2;
/// Bytes of a datagram header (command, index, address, length/flags, IRQ).
pub const DATAGRAM_HEADER: usize = 10;
/// Bytes of a datagram's working counter.
pub const WKC_LEN: usize = 2;
/// EtherCAT header type of a frame carrying datagrams (ETG.1000.4 Table 2).
pub const TYPE_DATAGRAMS: u8 = 1;

/// The datagram commands (ETG.1000.4 Table 8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Command {
    /// No operation: every device ignores it.
    Nop = 0,
    /// Auto-increment physical read.
    Aprd = 1,
    /// Auto-increment physical write.
    Apwr = 2,
    /// Auto-increment physical read-write.
    Aprw = 3,
    /// Configured-address physical read.
    Fprd = 4,
    /// Configured-address physical write.
    Fpwr = 5,
    /// Configured-address physical read-write.
    Fprw = 6,
    /// Broadcast read (the data is ORed with each device's).
    Brd = 7,
    /// Broadcast write.
    Bwr = 8,
    /// Broadcast read-write.
    Brw = 9,
    /// Logical read (through the FMMUs).
    Lrd = 10,
    /// Logical write.
    Lwr = 11,
    /// Logical read-write.
    Lrw = 12,
    /// Auto-increment read, multiple write: the addressed device reads, every other writes.
    Armw = 13,
    /// Configured-address read, multiple write.
    Frmw = 14,
}

impl Command {
    /// The command a datagram's first byte names, if it is one.
    pub fn from_u8(b: u8) -> Option<Self> {
        use Command::*;
        Some(match b {
            0 => Nop,
            1 => Aprd,
            2 => Apwr,
            3 => Aprw,
            4 => Fprd,
            5 => Fpwr,
            6 => Fprw,
            7 => Brd,
            8 => Bwr,
            9 => Brw,
            10 => Lrd,
            11 => Lwr,
            12 => Lrw,
            13 => Armw,
            14 => Frmw,
            _ => return None,
        })
    }

    /// How the command addresses devices.
    pub fn addressing(self) -> Addressing {
        use Command::*;
        match self {
            Nop => Addressing::None,
            Aprd | Apwr | Aprw | Armw => Addressing::AutoIncrement,
            Fprd | Fpwr | Fprw | Frmw => Addressing::Configured,
            Brd | Bwr | Brw => Addressing::Broadcast,
            Lrd | Lwr | Lrw => Addressing::Logical,
        }
    }
}

/// How a command selects the devices it acts on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Addressing {
    /// NOP: none.
    None,
    /// ADP is a position: the device that sees 0 is addressed; every device increments it.
    AutoIncrement,
    /// ADP is a configured station address (0x0010) or alias (0x0012).
    Configured,
    /// Every device; each increments ADP.
    Broadcast,
    /// A 32-bit logical address, mapped by each device's FMMUs.
    Logical,
}

/// What one device does with a physical datagram, from its command and address alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Role {
    /// The device reads its memory into the datagram.
    pub read: bool,
    /// The device writes the datagram's data into its memory.
    pub write: bool,
    /// The ADP the datagram leaves the device with.
    pub adp_out: u16,
}

/// The addressing rule: what this device (configured station address `station`, station
/// alias `alias` when the alias is enabled in DL control) does with a physical or broadcast
/// datagram of `cmd` arriving with `adp`. Logical commands are the FMMUs' ([`Role`] says
/// read/write as the command would; the FMMUs decide what is mapped).
pub fn role(cmd: Command, adp: u16, station: u16, alias: Option<u16>) -> Role {
    use Command::*;
    let auto_hit = adp == 0;
    let fixed_hit = adp == station || alias == Some(adp);
    let (read, write) = match cmd {
        Nop => (false, false),
        Aprd => (auto_hit, false),
        Apwr => (false, auto_hit),
        Aprw => (auto_hit, auto_hit),
        Fprd => (fixed_hit, false),
        Fpwr => (false, fixed_hit),
        Fprw => (fixed_hit, fixed_hit),
        Brd => (true, false),
        Bwr => (false, true),
        Brw => (true, true),
        Lrd => (true, false),
        Lwr => (false, true),
        Lrw => (true, true),
        // The addressed device reads; every other device writes what it read.
        Armw => (auto_hit, !auto_hit),
        Frmw => (fixed_hit, !fixed_hit),
    };
    let adp_out = match cmd.addressing() {
        Addressing::AutoIncrement | Addressing::Broadcast => adp.wrapping_add(1),
        _ => adp,
    };
    Role { read, write, adp_out }
}

/// The working-counter rule (ETG.1000.4 §5.4.3): what one device adds after acting on a
/// datagram of `cmd`, where `read`/`write` say whether it actually read/wrote (a physical
/// access always does when addressed; a logical one when an FMMU of the right direction
/// mapped at least one byte; a SyncManager may refuse it). A read adds 1, a write adds 1 —
/// but in a read-write command (xRW, LRW) the write adds 2, so the master can tell the two
/// apart. ARMW/FRMW count 1 for the read or for a write.
pub fn wkc_increment(cmd: Command, read: bool, write: bool) -> u16 {
    use Command::*;
    match cmd {
        Nop => 0,
        Aprw | Fprw | Brw | Lrw => u16::from(read) + 2 * u16::from(write),
        Armw | Frmw => u16::from(read || write),
        _ => u16::from(read) + u16::from(write),
    }
}

/// A frame that is not EtherCAT or not whole: the ESC forwards nothing of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// Shorter than the Ethernet and EtherCAT headers.
    #[error("frame shorter than its headers")]
    Short,
    /// EtherType is not 0x88A4.
    #[error("EtherType is not 0x88A4")]
    NotEthercat,
    /// EtherCAT header type is not 1 (datagrams).
    #[error("EtherCAT header type is not 1 (datagrams)")]
    NotDatagrams,
    /// A datagram runs past the frame, or past the EtherCAT header's length.
    #[error("a datagram runs past the end of the frame")]
    Truncated,
}

/// Where the datagrams of a frame lie: `frame[start..end]`.
pub fn datagrams_span(frame: &[u8]) -> Result<(usize, usize), FrameError> {
    if frame.len() < ETH_HEADER + ECAT_HEADER {
        return Err(FrameError::Short);
    }
    if u16::from_be_bytes([frame[12], frame[13]]) != ETHERTYPE {
        return Err(FrameError::NotEthercat);
    }
    let header = u16::from_le_bytes([frame[14], frame[15]]);
    if (header >> 12) as u8 != TYPE_DATAGRAMS {
        return Err(FrameError::NotDatagrams);
    }
    let len = usize::from(header & 0x07FF);
    let start = ETH_HEADER + ECAT_HEADER;
    if start + len > frame.len() {
        return Err(FrameError::Truncated);
    }
    Ok((start, start + len))
}

/// One datagram's header fields, as parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// The command byte (unknown commands are passed on untouched).
    pub cmd: u8,
    /// The master's index.
    pub index: u8,
    /// ADP (position or station address), or the low half of a logical address.
    pub adp: u16,
    /// ADO (register offset), or the high half of a logical address.
    pub ado: u16,
    /// Data length in bytes.
    pub len: usize,
    /// The circulating bit (the frame went round once already).
    pub circulating: bool,
    /// More datagrams follow.
    pub more: bool,
}

impl Header {
    /// The logical address of a logical command.
    pub fn logical(&self) -> u32 {
        u32::from(self.adp) | (u32::from(self.ado) << 16)
    }
}

/// Parses the datagram header at `buf[at..]`, checking that data and working counter fit
/// before `end`.
pub fn parse_header(buf: &[u8], at: usize, end: usize) -> Result<Header, FrameError> {
    if at + DATAGRAM_HEADER > end {
        return Err(FrameError::Truncated);
    }
    let h = &buf[at..at + DATAGRAM_HEADER];
    let lenf = u16::from_le_bytes([h[6], h[7]]);
    let header = Header {
        cmd: h[0],
        index: h[1],
        adp: u16::from_le_bytes([h[2], h[3]]),
        ado: u16::from_le_bytes([h[4], h[5]]),
        len: usize::from(lenf & 0x07FF),
        circulating: lenf & 0x4000 != 0,
        more: lenf & 0x8000 != 0,
    };
    if at + DATAGRAM_HEADER + header.len + WKC_LEN > end {
        return Err(FrameError::Truncated);
    }
    Ok(header)
}

/// Writes a datagram (header, `data`, working counter 0) at `buf[at..]` and returns the
/// offset after it. For tests and tools that build frames; the ESC never builds one.
pub fn put_datagram(
    buf: &mut [u8],
    at: usize,
    cmd: Command,
    index: u8,
    address: u32,
    data: &[u8],
    more: bool,
) -> usize {
    let lenf = (data.len() as u16 & 0x07FF) | if more { 0x8000 } else { 0 };
    buf[at] = cmd as u8;
    buf[at + 1] = index;
    buf[at + 2..at + 6].copy_from_slice(&address.to_le_bytes());
    buf[at + 6..at + 8].copy_from_slice(&lenf.to_le_bytes());
    buf[at + 8..at + 10].copy_from_slice(&[0, 0]);
    let d = at + DATAGRAM_HEADER;
    buf[d..d + data.len()].copy_from_slice(data);
    buf[d + data.len()..d + data.len() + WKC_LEN].copy_from_slice(&[0, 0]);
    d + data.len() + WKC_LEN
}

/// Writes Ethernet and EtherCAT headers for `datagrams_len` bytes of datagrams into
/// `buf[..16]` (broadcast destination, `src` source) and returns the frame's length, padded
/// to Ethernet's minimum of 60 bytes (the padding is zeroed).
pub fn put_headers(buf: &mut [u8], src: [u8; 6], datagrams_len: usize) -> usize {
    buf[0..6].copy_from_slice(&[0xFF; 6]);
    buf[6..12].copy_from_slice(&src);
    buf[12..14].copy_from_slice(&ETHERTYPE.to_be_bytes());
    let header = (datagrams_len as u16 & 0x07FF) | (u16::from(TYPE_DATAGRAMS) << 12);
    buf[14..16].copy_from_slice(&header.to_le_bytes());
    let len = ETH_HEADER + ECAT_HEADER + datagrams_len;
    let padded = len.max(60);
    buf[len..padded].fill(0);
    padded
}

#[cfg(test)]
mod tests {
    use super::*;
    use Command::*;

    /// Every command's working-counter rule: (command, read, write) → increment.
    #[test]
    fn working_counter_rule_of_each_command() {
        let table: &[(Command, bool, bool, u16)] = &[
            (Nop, false, false, 0),
            (Aprd, true, false, 1),
            (Aprd, false, false, 0),
            (Apwr, false, true, 1),
            (Apwr, false, false, 0),
            (Aprw, true, true, 3),
            (Aprw, true, false, 1),
            (Aprw, false, true, 2),
            (Aprw, false, false, 0),
            (Fprd, true, false, 1),
            (Fpwr, false, true, 1),
            (Fprw, true, true, 3),
            (Fprw, false, false, 0),
            (Brd, true, false, 1),
            (Bwr, false, true, 1),
            (Brw, true, true, 3),
            (Lrd, true, false, 1),
            (Lrd, false, false, 0),
            (Lwr, false, true, 1),
            (Lrw, true, true, 3),
            (Lrw, true, false, 1),
            (Lrw, false, true, 2),
            (Armw, true, false, 1),
            (Armw, false, true, 1),
            (Frmw, true, false, 1),
            (Frmw, false, true, 1),
        ];
        for &(cmd, read, write, expected) in table {
            assert_eq!(wkc_increment(cmd, read, write), expected, "{cmd:?} read={read} write={write}");
        }
    }

    /// Addressing and auto-increment: (command, ADP in, station, alias) → (read, write, ADP out).
    #[test]
    fn addressing_and_auto_increment_of_each_command() {
        type Row = (Command, u16, u16, Option<u16>, bool, bool, u16);
        let table: &[Row] = &[
            (Aprd, 0, 0x1001, None, true, false, 1),
            (Aprd, 0xFFFF, 0x1001, None, false, false, 0),
            (Apwr, 0, 0x1001, None, false, true, 1),
            (Apwr, 0xFFFE, 0x1001, None, false, false, 0xFFFF),
            (Aprw, 0, 0, None, true, true, 1),
            (Fprd, 0x1001, 0x1001, None, true, false, 0x1001),
            (Fprd, 0x1002, 0x1001, None, false, false, 0x1002),
            (Fprd, 0x0007, 0x1001, Some(7), true, false, 0x0007),
            (Fprd, 0x0007, 0x1001, None, false, false, 0x0007),
            (Fpwr, 0x1001, 0x1001, None, false, true, 0x1001),
            (Fprw, 0x1001, 0x1001, None, true, true, 0x1001),
            (Brd, 0, 0x1001, None, true, false, 1),
            (Brd, 5, 0x1001, None, true, false, 6),
            (Bwr, 0, 0, None, false, true, 1),
            (Brw, 0, 0, None, true, true, 1),
            (Armw, 0, 0x1001, None, true, false, 1),
            (Armw, 0xFFFF, 0x1001, None, false, true, 0),
            (Frmw, 0x1001, 0x1001, None, true, false, 0x1001),
            (Frmw, 0x1002, 0x1001, None, false, true, 0x1002),
            (Nop, 0, 0, None, false, false, 0),
            (Lrw, 0x1234, 0, None, true, true, 0x1234),
        ];
        for &(cmd, adp, station, alias, read, write, adp_out) in table {
            assert_eq!(role(cmd, adp, station, alias), Role { read, write, adp_out }, "{cmd:?} adp={adp:#x}");
        }
    }

    #[test]
    fn command_bytes_round_trip() {
        for b in 0..=14u8 {
            let cmd = Command::from_u8(b).expect("0..=14 are commands");
            assert_eq!(cmd as u8, b);
        }
        assert_eq!(Command::from_u8(15), None);
    }

    #[test]
    fn a_built_frame_parses_back() {
        let mut buf = [0u8; 128];
        let mut at = ETH_HEADER + ECAT_HEADER;
        at = put_datagram(&mut buf, at, Fprd, 7, 0x0130_1001, &[0; 2], true);
        at = put_datagram(&mut buf, at, Lrw, 8, 0x0001_0000, &[1, 2, 3, 4], false);
        buf[at - 2] = 5;
        let n = put_headers(&mut buf, [2, 0, 0, 0, 0, 1], at - ETH_HEADER - ECAT_HEADER);
        assert_eq!(n, 60);
        let (start, end) = datagrams_span(&buf[..n]).expect("a frame we built");
        let a = parse_header(&buf, start, end).expect("first datagram");
        assert_eq!((a.cmd, a.index, a.adp, a.ado, a.len, a.more), (4, 7, 0x1001, 0x0130, 2, true));
        let b = parse_header(&buf, start + DATAGRAM_HEADER + 2 + WKC_LEN, end).expect("second datagram");
        assert_eq!((b.cmd, b.logical(), b.len, b.more), (12, 0x0001_0000, 4, false));
        assert_eq!(u16::from_le_bytes([buf[end - 2], buf[end - 1]]), 5);
    }

    #[test]
    fn malformed_frames_are_refused() {
        assert_eq!(datagrams_span(&[0; 10]), Err(FrameError::Short));
        let mut buf = [0u8; 60];
        assert_eq!(datagrams_span(&buf), Err(FrameError::NotEthercat));
        buf[12..14].copy_from_slice(&ETHERTYPE.to_be_bytes());
        assert_eq!(datagrams_span(&buf), Err(FrameError::NotDatagrams));
        buf[14..16].copy_from_slice(&(0x1000u16 | 100).to_le_bytes());
        assert_eq!(datagrams_span(&buf), Err(FrameError::Truncated));
        buf[14..16].copy_from_slice(&(0x1000u16 | 20).to_le_bytes());
        let (start, end) = datagrams_span(&buf).expect("20 bytes fit in 60");
        // A datagram claiming 100 bytes of data in a 20-byte span.
        buf[start + 6] = 100;
        assert_eq!(parse_header(&buf, start, end), Err(FrameError::Truncated));
    }
}
