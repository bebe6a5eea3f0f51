//! The record's message encoding: protobuf, written and read by hand from one table of fields
//! per message (docs/record-format.md). Every sample field is one protobuf field of fixed width
//! — `double` and `fixed64`/`sfixed64` (wire type 1), `fixed32` (wire type 5) — so a value
//! crosses bit for bit (a NaN keeps its payload, −0.0 its sign), each message has one size,
//! and the schema ([`file_descriptor_set`]) is generated from the same tables as the encoder:
//! they cannot disagree.

use common::sample::{CommandSample, Flags, StateSample};

/// How a field is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `double` (an `f64`, its bits in the word).
    F64,
    /// `fixed64` (a `u64`).
    U64,
    /// `sfixed64` (an `i64`, two's complement in the word).
    I64,
    /// `fixed32` (a `u32`, in the word's low half).
    U32,
}

impl Kind {
    const fn wire_type(self) -> u8 {
        match self {
            Self::F64 | Self::U64 | Self::I64 => 1,
            Self::U32 => 5,
        }
    }

    /// FieldDescriptorProto.Type.
    const fn proto_type(self) -> u64 {
        match self {
            Self::F64 => 1,
            Self::U64 => 6,
            Self::U32 => 7,
            Self::I64 => 16,
        }
    }

    /// `word` as a person reads it: the number, and its bits where the number hides them
    /// (NaN payloads, −0.0).
    pub fn show(self, word: u64) -> String {
        match self {
            Self::F64 => {
                let v = f64::from_bits(word);
                if v.is_nan() || v == 0.0 {
                    format!("{v:?} (bits {word:#018x})")
                } else {
                    format!("{v:?}")
                }
            }
            Self::U64 if word == u64::MAX => "NONE (u64::MAX)".to_owned(),
            Self::U64 => word.to_string(),
            Self::I64 => (word as i64).to_string(),
            Self::U32 => (word as u32).to_string(),
        }
    }
}

/// One message field: its name (the sample's field name) and kind; its protobuf number is its
/// place in the table plus one.
pub type Field = (&'static str, Kind);

use Kind::{F64, I64, U32, U64};

/// `servo.State`: the [`StateSample`] in its field order, then the publisher, then the
/// sample's `_reserved` (layout 3 split the last word of layout 2, `_reserved: u32`, into
/// `drive_error_code: u16` and `_reserved: u16`; field 18 keeps its number, so a record of
/// layout 2 reads with `drive_error_code` 0, and the new half-word is numbered after the rest).
pub const STATE_FIELDS: [Field; 20] = [
    ("seq", U64),
    ("t_sim_s", F64),
    ("theta_rad", F64),
    ("omega_rad_s", F64),
    ("u_applied_v", F64),
    ("torque_v", F64),
    ("cmd_seq_applied", U64),
    ("t_deadline_ns", U64),
    ("t_wake_ns", U64),
    ("t_publish_ns", U64),
    ("t_cmd_rx_ns", U64),
    ("theta_true_rad", F64),
    ("omega_true_rad_s", F64),
    ("encoder_count", I64),
    ("counts_per_rev", U32),
    ("layout_version", U32),
    ("flags", U32),
    ("drive_error_code", U32),
    ("publisher", U64),
    ("_reserved", U32),
];

/// `servo.Command`: the [`CommandSample`] in its field order, then the publisher.
pub const COMMAND_FIELDS: [Field; 22] = [
    ("seq", U64),
    ("t_sim_s", F64),
    ("u_v", F64),
    ("w_v", F64),
    ("e_rad", F64),
    ("s_rad_s", F64),
    ("j_hat", F64),
    ("b_hat", F64),
    ("d_plus_hat_v", F64),
    ("d_minus_hat_v", F64),
    ("pd_v", F64),
    ("model_v", F64),
    ("robust_v", F64),
    ("precomp_v", F64),
    ("theta_hat_rad", F64),
    ("omega_hat_rad_s", F64),
    ("disturbance_hat_v", F64),
    ("t_state_rx_ns", U64),
    ("t_publish_ns", U64),
    ("layout_version", U32),
    ("flags", U32),
    ("publisher", U64),
];

/// The command fields the controller's process, not its law, fills in (timestamps), and the
/// publisher the record adds: everything else a replay compares bit for bit.
pub const COMMAND_FIELDS_NOT_COMPARED: [&str; 3] = ["t_state_rx_ns", "t_publish_ns", "publisher"];

/// A recorded state: the sample and the iceoryx2 publisher it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedState {
    /// The sample, as it crossed the shared memory.
    pub sample: StateSample,
    /// The publisher ([`publisher_key`] of its iceoryx2 id): a new one is a restarted driver.
    pub publisher: u64,
}

/// A recorded command: the sample and its publisher.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedCommand {
    /// The sample, as it crossed the shared memory.
    pub sample: CommandSample,
    /// The publisher ([`publisher_key`]): a new one is a restarted controller.
    pub publisher: u64,
}

/// An iceoryx2 publisher id (128 bits) folded into 64, for the record.
pub const fn publisher_key(id: u128) -> u64 {
    (id as u64) ^ ((id >> 64) as u64)
}

/// The words of a state, in [`STATE_FIELDS`] order.
pub const fn state_words(r: &RecordedState) -> [u64; 20] {
    let s = &r.sample;
    [
        s.seq,
        s.t_sim_s.to_bits(),
        s.theta_rad.to_bits(),
        s.omega_rad_s.to_bits(),
        s.u_applied_v.to_bits(),
        s.torque_v.to_bits(),
        s.cmd_seq_applied,
        s.t_deadline_ns,
        s.t_wake_ns,
        s.t_publish_ns,
        s.t_cmd_rx_ns,
        s.theta_true_rad.to_bits(),
        s.omega_true_rad_s.to_bits(),
        s.encoder_count as u64,
        s.counts_per_rev as u64,
        s.layout_version as u64,
        s.flags.bits() as u64,
        s.drive_error_code as u64,
        r.publisher,
        s._reserved as u64,
    ]
}

/// The state of these words (the inverse of [`state_words`]).
pub const fn state_of_words(w: &[u64; 20]) -> RecordedState {
    let f = f64::from_bits;
    RecordedState {
        sample: StateSample {
            seq: w[0],
            t_sim_s: f(w[1]),
            theta_rad: f(w[2]),
            omega_rad_s: f(w[3]),
            u_applied_v: f(w[4]),
            torque_v: f(w[5]),
            cmd_seq_applied: w[6],
            t_deadline_ns: w[7],
            t_wake_ns: w[8],
            t_publish_ns: w[9],
            t_cmd_rx_ns: w[10],
            theta_true_rad: f(w[11]),
            omega_true_rad_s: f(w[12]),
            encoder_count: w[13] as i64,
            counts_per_rev: w[14] as u32,
            layout_version: w[15] as u32,
            flags: Flags::from_bits(w[16] as u32),
            drive_error_code: w[17] as u16,
            _reserved: w[19] as u16,
        },
        publisher: w[18],
    }
}

/// The words of a command, in [`COMMAND_FIELDS`] order.
pub const fn command_words(r: &RecordedCommand) -> [u64; 22] {
    let c = &r.sample;
    [
        c.seq,
        c.t_sim_s.to_bits(),
        c.u_v.to_bits(),
        c.w_v.to_bits(),
        c.e_rad.to_bits(),
        c.s_rad_s.to_bits(),
        c.j_hat.to_bits(),
        c.b_hat.to_bits(),
        c.d_plus_hat_v.to_bits(),
        c.d_minus_hat_v.to_bits(),
        c.pd_v.to_bits(),
        c.model_v.to_bits(),
        c.robust_v.to_bits(),
        c.precomp_v.to_bits(),
        c.theta_hat_rad.to_bits(),
        c.omega_hat_rad_s.to_bits(),
        c.disturbance_hat_v.to_bits(),
        c.t_state_rx_ns,
        c.t_publish_ns,
        c.layout_version as u64,
        c.flags.bits() as u64,
        r.publisher,
    ]
}

/// The command of these words (the inverse of [`command_words`]).
pub const fn command_of_words(w: &[u64; 22]) -> RecordedCommand {
    let f = f64::from_bits;
    RecordedCommand {
        sample: CommandSample {
            seq: w[0],
            t_sim_s: f(w[1]),
            u_v: f(w[2]),
            w_v: f(w[3]),
            e_rad: f(w[4]),
            s_rad_s: f(w[5]),
            j_hat: f(w[6]),
            b_hat: f(w[7]),
            d_plus_hat_v: f(w[8]),
            d_minus_hat_v: f(w[9]),
            pd_v: f(w[10]),
            model_v: f(w[11]),
            robust_v: f(w[12]),
            precomp_v: f(w[13]),
            theta_hat_rad: f(w[14]),
            omega_hat_rad_s: f(w[15]),
            disturbance_hat_v: f(w[16]),
            t_state_rx_ns: w[17],
            t_publish_ns: w[18],
            layout_version: w[19] as u32,
            flags: Flags::from_bits(w[20] as u32),
        },
        publisher: w[21],
    }
}

/// Appends a base-128 varint.
fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// Appends field `number`'s tag.
fn put_tag(out: &mut Vec<u8>, number: usize, wire_type: u8) {
    put_varint(out, ((number as u64) << 3) | u64::from(wire_type));
}

/// Encodes `words` as the message of `fields` into `out` (cleared first). With `out`'s capacity
/// reserved once, no allocation.
pub fn encode(fields: &[Field], words: &[u64], out: &mut Vec<u8>) {
    out.clear();
    for (i, (&(_, kind), &word)) in fields.iter().zip(words).enumerate() {
        put_tag(out, i + 1, kind.wire_type());
        match kind {
            U32 => out.extend_from_slice(&(word as u32).to_le_bytes()),
            F64 | U64 | I64 => out.extend_from_slice(&word.to_le_bytes()),
        }
    }
}

/// Why a recorded message could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The bytes end inside a field.
    #[error("the message ends inside a field (byte {0})")]
    Truncated(usize),
    /// A field of an unexpected wire type (another schema).
    #[error("field {number} has wire type {wire_type}, the schema says {expected}")]
    WireType {
        /// Its number.
        number: u64,
        /// Its wire type.
        wire_type: u8,
        /// The schema's.
        expected: u8,
    },
}

fn take<const N: usize>(data: &[u8], at: &mut usize) -> Result<[u8; N], DecodeError> {
    let bytes = data.get(*at..*at + N).ok_or(DecodeError::Truncated(*at))?;
    *at += N;
    let mut out = [0; N];
    out.copy_from_slice(bytes);
    Ok(out)
}

fn varint(data: &[u8], at: &mut usize) -> Result<u64, DecodeError> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let byte = *data.get(*at).ok_or(DecodeError::Truncated(*at))?;
        *at += 1;
        v |= u64::from(byte & 0x7f) << shift;
        if byte < 0x80 {
            return Ok(v);
        }
    }
    Err(DecodeError::Truncated(*at))
}

/// Decodes a message of `fields` into `words`: a field left out is zero (protobuf's default),
/// a field number the table does not know is skipped (a newer writer's).
pub fn decode(fields: &[Field], data: &[u8], words: &mut [u64]) -> Result<(), DecodeError> {
    words.iter_mut().for_each(|w| *w = 0);
    let mut at = 0;
    while at < data.len() {
        let tag = varint(data, &mut at)?;
        let (number, wire_type) = (tag >> 3, (tag & 7) as u8);
        let known = usize::try_from(number).ok().and_then(|n| n.checked_sub(1)).and_then(|i| fields.get(i));
        let word = match wire_type {
            0 => varint(data, &mut at)?,
            1 => u64::from_le_bytes(take::<8>(data, &mut at)?),
            5 => u64::from(u32::from_le_bytes(take::<4>(data, &mut at)?)),
            2 => {
                let len = varint(data, &mut at)? as usize;
                at =
                    at.checked_add(len).filter(|&end| end <= data.len()).ok_or(DecodeError::Truncated(at))?;
                continue;
            }
            _ => return Err(DecodeError::Truncated(at)),
        };
        if let Some(&(_, kind)) = known {
            if kind.wire_type() != wire_type {
                return Err(DecodeError::WireType { number, wire_type, expected: kind.wire_type() });
            }
            words[number as usize - 1] = word;
        }
    }
    Ok(())
}

/// `servo.Status`: one status report's text (JSON lines, docs/driver-contract.md "Status").
pub fn encode_status(text: &str, out: &mut Vec<u8>) {
    out.clear();
    put_tag(out, 1, 2);
    put_varint(out, text.len() as u64);
    out.extend_from_slice(text.as_bytes());
}

/// A length-delimited field.
fn put_bytes(out: &mut Vec<u8>, number: usize, bytes: &[u8]) {
    put_tag(out, number, 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn put_uint(out: &mut Vec<u8>, number: usize, v: u64) {
    put_tag(out, number, 0);
    put_varint(out, v);
}

/// The package of every record message.
pub const PACKAGE: &str = "servo";

/// A DescriptorProto of `name` with `fields`.
fn message_descriptor(name: &str, fields: &[Field]) -> Vec<u8> {
    let mut msg = Vec::new();
    put_bytes(&mut msg, 1, name.as_bytes());
    for (i, &(field, kind)) in fields.iter().enumerate() {
        let mut f = Vec::new();
        put_bytes(&mut f, 1, field.as_bytes());
        put_uint(&mut f, 3, i as u64 + 1);
        put_uint(&mut f, 4, 1); // LABEL_OPTIONAL: proto3's singular field
        put_uint(&mut f, 5, kind.proto_type());
        put_bytes(&mut msg, 2, &f);
    }
    msg
}

/// The schema of one record message: a serialized `google.protobuf.FileDescriptorSet` holding
/// `servo.proto` (proto3, package `servo`) with `State`, `Command` and `Status`, what MCAP's
/// `protobuf` schema encoding asks for.
pub fn file_descriptor_set() -> Vec<u8> {
    let mut file = Vec::new();
    put_bytes(&mut file, 1, b"servo.proto");
    put_bytes(&mut file, 2, PACKAGE.as_bytes());
    put_bytes(&mut file, 4, &message_descriptor("State", &STATE_FIELDS));
    put_bytes(&mut file, 4, &message_descriptor("Command", &COMMAND_FIELDS));
    let mut status = Vec::new();
    put_bytes(&mut status, 1, b"Status");
    let mut text = Vec::new();
    put_bytes(&mut text, 1, b"text");
    put_uint(&mut text, 3, 1);
    put_uint(&mut text, 4, 1);
    put_uint(&mut text, 5, 9); // TYPE_STRING
    put_bytes(&mut status, 2, &text);
    put_bytes(&mut file, 4, &status);
    put_bytes(&mut file, 12, b"proto3");
    let mut set = Vec::new();
    put_bytes(&mut set, 1, &file);
    set
}

/// Decodes a `servo.Status` message's text (lossy UTF-8).
pub fn decode_status(data: &[u8]) -> Result<String, DecodeError> {
    let mut at = 0;
    let mut text = String::new();
    while at < data.len() {
        let tag = varint(data, &mut at)?;
        match (tag >> 3, tag & 7) {
            (1, 2) => {
                let len = varint(data, &mut at)? as usize;
                let bytes = data.get(at..at + len).ok_or(DecodeError::Truncated(at))?;
                text = String::from_utf8_lossy(bytes).into_owned();
                at += len;
            }
            (_, 0) => {
                varint(data, &mut at)?;
            }
            (number, wire_type) => {
                return Err(DecodeError::WireType { number, wire_type: wire_type as u8, expected: 2 })
            }
        }
    }
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_and_a_command_cross_bit_for_bit_nan_payloads_included() {
        let mut s = StateSample::zeroed();
        s.seq = 7;
        s.theta_rad = f64::from_bits(0x7ff8_dead_beef_0001); // a NaN with a payload
        s.omega_rad_s = -0.0;
        s.encoder_count = -12345;
        s.flags = Flags::TRUE_STATE | Flags::DRIVE_FAULT | Flags::from_bits(1 << 30);
        s.drive_error_code = 0x7500;
        s._reserved = 0xabcd;
        let state = RecordedState { sample: s, publisher: 0xfeed };
        let mut buf = Vec::new();
        encode(&STATE_FIELDS, &state_words(&state), &mut buf);
        let mut words = [0; 20];
        decode(&STATE_FIELDS, &buf, &mut words).expect("decodes");
        assert_eq!(words, state_words(&state));
        let back = state_of_words(&words);
        assert_eq!(back.sample.theta_rad.to_bits(), 0x7ff8_dead_beef_0001);
        assert!(back.sample.omega_rad_s.is_sign_negative());
        assert_eq!((back.sample.encoder_count, back.publisher), (-12345, 0xfeed));
        assert_eq!(
            (back.sample.flags, back.sample.drive_error_code, back.sample._reserved),
            (s.flags, 0x7500, 0xabcd)
        );

        let mut c = CommandSample::zeroed();
        c.seq = common::sample::NONE;
        c.u_v = f64::NEG_INFINITY;
        c.flags = Flags::STALE_STATE;
        let cmd = RecordedCommand { sample: c, publisher: 3 };
        encode(&COMMAND_FIELDS, &command_words(&cmd), &mut buf);
        // Fixed width: 15 one-byte tags, 7 two-byte ones (fields 16+), 19·8 + 2·4 value bytes.
        assert_eq!(buf.len(), 15 + 7 * 2 + 20 * 8 + 2 * 4);
        let mut words = [0; 22];
        decode(&COMMAND_FIELDS, &buf, &mut words).expect("decodes");
        assert_eq!(command_of_words(&words).sample.u_v, f64::NEG_INFINITY);
        assert_eq!(words, command_words(&cmd));
    }

    #[test]
    fn a_short_or_foreign_message_is_refused_and_unknown_fields_skipped() {
        let mut buf = Vec::new();
        encode(&STATE_FIELDS, &[1; 20], &mut buf);
        let mut words = [0; 20];
        assert_eq!(
            decode(&STATE_FIELDS, &buf[..buf.len() - 1], &mut words),
            Err(DecodeError::Truncated(buf.len() - 4))
        );
        // Field 2 (t_sim_s, a double) as a varint: another schema.
        assert!(matches!(
            decode(&STATE_FIELDS, &[0x10, 1], &mut words),
            Err(DecodeError::WireType { number: 2, .. })
        ));
        // Field 40, length-delimited: a newer writer's, skipped.
        let mut newer = buf.clone();
        newer.extend_from_slice(&[0xc2, 0x02, 2, b'h', b'i']);
        decode(&STATE_FIELDS, &newer, &mut words).expect("skips it");
        assert_eq!(words, [1u64; 20]);
    }

    #[test]
    fn a_layout_2_state_reads_as_an_enabled_drive() {
        // Layout 2 wrote fields 1–19, field 18 its `_reserved: u32` (always 0).
        let mut old = [3u64; 20];
        old[16] = u64::from(Flags::TRUE_STATE.bits());
        old[17] = 0;
        let mut buf = Vec::new();
        encode(&STATE_FIELDS[..19], &old[..19], &mut buf);
        let mut words = [0; 20];
        decode(&STATE_FIELDS, &buf, &mut words).expect("decodes");
        let back = state_of_words(&words);
        assert_eq!(back.sample.drive_state(), common::sample::DriveState::Enabled);
        assert_eq!((back.sample.drive_error_code, back.sample._reserved, back.publisher), (0, 0, 3));
    }

    #[test]
    fn a_status_text_round_trips_and_the_schema_names_every_field() {
        let mut buf = Vec::new();
        encode_status("{\"process\":\"controller\"}\n", &mut buf);
        assert_eq!(decode_status(&buf).expect("decodes"), "{\"process\":\"controller\"}\n");
        let set = file_descriptor_set();
        for (name, _) in STATE_FIELDS.iter().chain(&COMMAND_FIELDS) {
            assert!(set.windows(name.len()).any(|w| w == name.as_bytes()), "{name}");
        }
    }
}
