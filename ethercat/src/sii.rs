//! The SII EEPROM image (ETG.1000.6 §5.4, ETG.2010): what a master reads through 0x0500–0x050F
//! before it knows anything of the device — its identity, mailbox layout, strings, and the
//! FMMU, SyncManager and PDO categories — built once from the drive's [`DeviceDescription`].

use crate::app::{DeviceDescription, Pdo};

/// Word address of the vendor ID (then product code, revision, serial: u32 each).
pub const WORD_VENDOR: usize = 0x0008;
/// Word address of the standard receive mailbox (SM0: offset, size; then SM1's).
pub const WORD_MAILBOX: usize = 0x0018;
/// Word address of the supported mailbox protocols.
pub const WORD_PROTOCOLS: usize = 0x001C;
/// Word address of the first category.
pub const WORD_CATEGORIES: usize = 0x0040;

/// Category types (ETG.2010 Table 2).
pub mod category {
    /// Strings.
    pub const STRINGS: u16 = 10;
    /// General.
    pub const GENERAL: u16 = 30;
    /// FMMU usage.
    pub const FMMU: u16 = 40;
    /// SyncManagers.
    pub const SYNC_M: u16 = 41;
    /// TxPDOs (inputs).
    pub const TXPDO: u16 = 50;
    /// RxPDOs (outputs).
    pub const RXPDO: u16 = 51;
    /// End of the category list.
    pub const END: u16 = 0xFFFF;
}

/// PDI control (0x0140) as the image loads it: an SPI-attached application, as most drives'
/// ESCs have (the value is reported, it changes nothing here).
pub const PDI_CONTROL: u16 = 0x0C05;
/// Mailbox protocols: CoE only.
pub const PROTOCOL_COE: u16 = 0x0004;
/// The EEPROM's size: 16 Kbit (2 KiB), of which the image uses a few hundred bytes.
pub const EEPROM_BYTES: usize = 2048;
/// SyncManager control bytes (0x0804 + 8n) the image proposes: mailbox write with the ECAT
/// event, mailbox read, buffered write with the watchdog, buffered read.
pub const SM_CONTROL: [u8; 4] = [0x26, 0x22, 0x64, 0x20];

/// The SII checksum (word 7): CRC-8, polynomial x⁸+x²+x+1, initial 0xFF, over words 0–6.
pub fn crc8(bytes: &[u8]) -> u8 {
    let mut crc: u8 = 0xFF;
    for &b in bytes {
        crc ^= b;
        for _ in 0..8 {
            crc = if crc & 0x80 != 0 { (crc << 1) ^ 0x07 } else { crc << 1 };
        }
    }
    crc
}

/// Bytes of the default process data of some PDOs (whole bytes; bit entries are summed).
pub fn pdo_bytes(pdos: &[Pdo]) -> u16 {
    let bits: u32 = pdos.iter().flat_map(|p| p.entries.iter()).map(|e| u32::from(e.bits)).sum();
    bits.div_ceil(8) as u16
}

/// Strings of the strings category, 1-based as the categories index them.
#[derive(Debug, Default)]
struct Strings(Vec<&'static str>);

impl Strings {
    fn index(&mut self, s: &'static str) -> u8 {
        if s.is_empty() {
            return 0;
        }
        let i = match self.0.iter().position(|t| *t == s) {
            Some(i) => i,
            None => {
                self.0.push(s);
                self.0.len() - 1
            }
        };
        // At most a few dozen strings (device, group, order, PDO and entry names).
        (i + 1).min(255) as u8
    }
}

/// The CoE data type of an entry of `bits` (the description has no signedness; masters use
/// the length only).
fn data_type(bits: u8) -> u8 {
    match bits {
        1 => 0x01,
        8 => 0x05,
        16 => 0x06,
        32 => 0x07,
        _ => 0x00,
    }
}

fn put_category(image: &mut Vec<u8>, kind: u16, mut data: Vec<u8>) {
    if data.len() % 2 == 1 {
        data.push(0);
    }
    image.extend_from_slice(&kind.to_le_bytes());
    image.extend_from_slice(&((data.len() / 2) as u16).to_le_bytes());
    image.extend_from_slice(&data);
}

fn pdo_category(pdos: &[Pdo], strings: &mut Strings) -> Vec<u8> {
    let mut d = Vec::new();
    for pdo in pdos {
        d.extend_from_slice(&pdo.index.to_le_bytes());
        d.push(pdo.entries.len() as u8);
        d.push(pdo.sync_manager);
        d.push(0); // synchronisation: none beyond the SyncManager's
        d.push(strings.index(pdo.name));
        d.extend_from_slice(&0u16.to_le_bytes()); // flags: none (mandatory, not fixed)
        for e in pdo.entries {
            d.extend_from_slice(&e.index.to_le_bytes());
            d.push(e.subindex);
            d.push(strings.index(e.name));
            d.push(data_type(e.bits));
            d.push(e.bits);
            d.extend_from_slice(&0u16.to_le_bytes());
        }
    }
    d
}

/// The EEPROM image of a device: [`EEPROM_BYTES`] bytes, little-endian words, unused words
/// 0xFFFF as in an erased EEPROM.
pub fn image(desc: &DeviceDescription, alias: u16) -> Vec<u8> {
    let mut w = vec![0u8; WORD_CATEGORIES * 2];
    let put16 =
        |w: &mut Vec<u8>, word: usize, v: u16| w[word * 2..word * 2 + 2].copy_from_slice(&v.to_le_bytes());
    put16(&mut w, 0x0000, PDI_CONTROL);
    put16(&mut w, 0x0004, alias);
    let crc = crc8(&w[0..14]);
    put16(&mut w, 0x0007, u16::from(crc));
    for (i, v) in [desc.vendor_id, desc.product_code, desc.revision, desc.serial].into_iter().enumerate() {
        put16(&mut w, WORD_VENDOR + 2 * i, v as u16);
        put16(&mut w, WORD_VENDOR + 2 * i + 1, (v >> 16) as u16);
    }
    // No bootstrap mailbox (BOOT is refused); the standard mailbox as SM0/SM1.
    put16(&mut w, WORD_MAILBOX, desc.mailbox_out.0);
    put16(&mut w, WORD_MAILBOX + 1, desc.mailbox_out.1);
    put16(&mut w, WORD_MAILBOX + 2, desc.mailbox_in.0);
    put16(&mut w, WORD_MAILBOX + 3, desc.mailbox_in.1);
    put16(&mut w, WORD_PROTOCOLS, PROTOCOL_COE);
    put16(&mut w, 0x003E, (EEPROM_BYTES * 8 / 1024 - 1) as u16);
    put16(&mut w, 0x003F, 1);

    let mut strings = Strings::default();
    // The name first: SOEM takes string 1 as the device's name, whatever NameIdx says.
    let name = strings.index(desc.name);
    let group = strings.index(desc.group);
    let order = strings.index(desc.order);
    let rx = pdo_category(desc.rx_pdos, &mut strings);
    let tx = pdo_category(desc.tx_pdos, &mut strings);

    let mut general = vec![0u8; 32];
    general[0] = group;
    general[1] = order; // image name: the order code
    general[2] = order;
    general[3] = name;
    // CoE: SDO, SDO info off, PDO assign and PDO configuration (0x1C12/0x1C13, 0x1600/0x1A00).
    general[5] = 0x01 | 0x04 | 0x08;
    general[9] = 1; // one CiA 402 axis
    general[14] = group;
    general[16..18].copy_from_slice(&0x0001u16.to_le_bytes()); // port 0: MII
    let mut strings_data = vec![strings.0.len() as u8];
    for s in &strings.0 {
        strings_data.push(s.len().min(255) as u8);
        strings_data.extend_from_slice(&s.as_bytes()[..s.len().min(255)]);
    }
    // FMMU0 outputs, FMMU1 inputs, FMMU2 mailbox status, as masters expect.
    let fmmu = vec![1u8, 2, 3, 0];
    let mut syncm = Vec::new();
    let sms = [
        (desc.mailbox_out.0, desc.mailbox_out.1, 1u8),
        (desc.mailbox_in.0, desc.mailbox_in.1, 2),
        (desc.outputs_start, pdo_bytes(desc.rx_pdos), 3),
        (desc.inputs_start, pdo_bytes(desc.tx_pdos), 4),
    ];
    for (i, (start, len, kind)) in sms.into_iter().enumerate() {
        syncm.extend_from_slice(&start.to_le_bytes());
        syncm.extend_from_slice(&len.to_le_bytes());
        syncm.push(SM_CONTROL[i]);
        syncm.push(0);
        syncm.push(u8::from(len > 0));
        syncm.push(kind);
    }

    put_category(&mut w, category::STRINGS, strings_data);
    put_category(&mut w, category::GENERAL, general);
    put_category(&mut w, category::FMMU, fmmu);
    put_category(&mut w, category::SYNC_M, syncm);
    put_category(&mut w, category::TXPDO, tx);
    put_category(&mut w, category::RXPDO, rx);
    w.extend_from_slice(&category::END.to_le_bytes());
    w.resize(EEPROM_BYTES.max(w.len()), 0xFF);
    w
}

/// One word of an image (0xFFFF past its end, as an erased EEPROM reads).
pub fn word(image: &[u8], at: usize) -> u16 {
    match image.get(at * 2..at * 2 + 2) {
        Some(b) => u16::from_le_bytes([b[0], b[1]]),
        None => 0xFFFF,
    }
}

/// The categories of an image, as a master walks them: (type, data). For tests and tools.
pub fn categories(image: &[u8]) -> Vec<(u16, &[u8])> {
    let mut out = Vec::new();
    let mut at = WORD_CATEGORIES;
    loop {
        let kind = word(image, at);
        if kind == category::END || at * 2 + 4 > image.len() {
            return out;
        }
        let words = usize::from(word(image, at + 1));
        let data = &image[(at + 2) * 2..((at + 2 + words) * 2).min(image.len())];
        out.push((kind, data));
        at += 2 + words;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::app::PdoEntry;

    const RX: &[PdoEntry] = &[
        PdoEntry { index: 0x6040, subindex: 0, bits: 16, name: "Controlword" },
        PdoEntry { index: 0x6071, subindex: 0, bits: 16, name: "Target torque" },
    ];
    const TX: &[PdoEntry] = &[PdoEntry { index: 0x6041, subindex: 0, bits: 16, name: "Statusword" }];
    const DESC: DeviceDescription = DeviceDescription {
        vendor_id: 0x0000_0ABC,
        product_code: 0x1234_5678,
        revision: 3,
        serial: 42,
        name: "Test drive",
        group: "Drives",
        order: "TD-1",
        mailbox_out: (0x1000, 128),
        mailbox_in: (0x1080, 128),
        outputs_start: 0x1100,
        inputs_start: 0x1180,
        rx_pdos: &[Pdo { index: 0x1600, sync_manager: 2, entries: RX, name: "RxPDO" }],
        tx_pdos: &[Pdo { index: 0x1A00, sync_manager: 3, entries: TX, name: "TxPDO" }],
    };

    #[test]
    fn crc8_matches_the_etg_example() {
        // ETG.2010's check value for this polynomial and start value: CRC of "123456789".
        assert_eq!(crc8(b"123456789"), 0xFB);
    }

    #[test]
    fn header_words_carry_identity_and_mailbox() {
        let img = image(&DESC, 7);
        assert_eq!(img.len(), EEPROM_BYTES);
        assert_eq!(word(&img, 4), 7);
        assert_eq!(u16::from(crc8(&img[0..14])), word(&img, 7));
        assert_eq!(word(&img, 0x08), 0x0ABC);
        assert_eq!(word(&img, 0x0A), 0x5678);
        assert_eq!(word(&img, 0x0B), 0x1234);
        assert_eq!(word(&img, 0x0C), 3);
        assert_eq!(word(&img, 0x0E), 42);
        assert_eq!(
            [word(&img, 0x18), word(&img, 0x19), word(&img, 0x1A), word(&img, 0x1B)],
            [0x1000, 128, 0x1080, 128]
        );
        assert_eq!(word(&img, 0x1C), PROTOCOL_COE);
        assert_eq!(word(&img, 5000), 0xFFFF);
    }

    #[test]
    fn categories_carry_strings_sync_managers_and_pdos() {
        let img = image(&DESC, 0);
        let cats = categories(&img);
        let kinds: Vec<u16> = cats.iter().map(|c| c.0).collect();
        assert_eq!(kinds, [10, 30, 40, 41, 50, 51]);
        let strings = cats[0].1;
        let mut names = Vec::new();
        let mut at = 1;
        for _ in 0..strings[0] {
            let n = usize::from(strings[at]);
            names.push(std::str::from_utf8(&strings[at + 1..at + 1 + n]).expect("ASCII names"));
            at += 1 + n;
        }
        let general = cats[1].1;
        assert_eq!(names[usize::from(general[3]) - 1], "Test drive");
        assert_eq!(names[usize::from(general[0]) - 1], "Drives");
        let sm = cats[3].1;
        assert_eq!(sm.len(), 32);
        // SM2: outputs at 0x1100, 4 bytes (two 16-bit entries), type 3.
        assert_eq!(&sm[16..24], &[0x00, 0x11, 4, 0, 0x64, 0, 1, 3]);
        assert_eq!(&sm[24..32], &[0x80, 0x11, 2, 0, 0x20, 0, 1, 4]);
        let rx = cats[5].1;
        assert_eq!(u16::from_le_bytes([rx[0], rx[1]]), 0x1600);
        assert_eq!((rx[2], rx[3]), (2, 2));
        assert_eq!(u16::from_le_bytes([rx[8], rx[9]]), 0x6040);
        assert_eq!(rx[13], 16);
        assert_eq!(names[usize::from(rx[11]) - 1], "Controlword");
    }
}
