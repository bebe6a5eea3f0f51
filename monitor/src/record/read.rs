//! Reading `record.mcap` back: every state and command in file order, the status reports, the
//! metadata. A record a killed monitor left (no summary, no footer, a chunk cut off) is read up
//! to its last whole chunk and says so ([`Record::truncated`]).

use super::proto::{
    command_of_words, decode, decode_status, state_of_words, DecodeError, RecordedCommand, RecordedState,
    COMMAND_FIELDS, PACKAGE, STATE_FIELDS,
};
use super::METADATA_SCENARIO;
use mcap::read::{ChunkReader, LinearReader, Options};
use mcap::records::Record as McapRecord;
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// A record read back.
#[derive(Debug, Clone, Default)]
pub struct Record {
    /// Every state, in the order the monitor received them.
    pub states: Vec<RecordedState>,
    /// Every command, in the order the monitor received them.
    pub commands: Vec<RecordedCommand>,
    /// Status reports: (log time, text).
    pub statuses: Vec<(u64, String)>,
    /// The metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Why reading stopped before the end of the file (a monitor killed mid-chunk), if it did.
    pub truncated: Option<String>,
}

impl Record {
    /// The scenario the run ran, as TOML.
    pub fn scenario_toml(&self) -> Option<&str> {
        self.metadata.get(METADATA_SCENARIO)?.get("scenario.toml").map(String::as_str)
    }

    /// A value of the scenario metadata (`mode`, `axis`, …).
    pub fn info(&self, key: &str) -> Option<&str> {
        self.metadata.get(METADATA_SCENARIO)?.get(key).map(String::as_str)
    }
}

/// Why a record cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordReadError {
    /// The file.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// Not an MCAP file at all.
    #[error("{path} is not an MCAP file: {source}")]
    NotMcap {
        /// The path.
        path: PathBuf,
        /// The library's word.
        source: mcap::McapError,
    },
    /// Chunks compressed with what this build does not read (the monitor writes lz4).
    #[error("{path}: its chunks are compressed with {format}; servo-loop reads lz4, zstd or uncompressed records (the monitor writes lz4): rewrite it with one of those")]
    Compression {
        /// The path.
        path: PathBuf,
        /// The compression.
        format: String,
    },
    /// A message of ours that does not decode.
    #[error("{path}: message {index} on {topic} does not decode: {source}")]
    Decode {
        /// The path.
        path: PathBuf,
        /// Its place among the file's messages.
        index: u64,
        /// Its topic.
        topic: String,
        /// Why.
        source: DecodeError,
    },
}

enum Kind {
    State,
    Command,
    Status,
    Other,
}

/// A chunk larger than this once decompressed is refused, not allocated: the monitor's are
/// about 1 MiB (the mcap crate's default chunk size), other tools' a few MiB.
const CHUNK_LIMIT: u64 = 1 << 30;

/// What reading a record has found so far.
struct Reading<'p> {
    path: &'p Path,
    out: Record,
    schemas: HashMap<u16, String>,
    channels: HashMap<u16, (Kind, String)>,
    index: u64,
    state_words: [u64; STATE_FIELDS.len()],
    command_words: [u64; COMMAND_FIELDS.len()],
}

/// Why reading stopped at a record.
enum Stop {
    /// The file cannot be read as a record at all.
    Fail(RecordReadError),
    /// The file ends here (a killed monitor's cut-off chunk): what came before is kept.
    Truncated(String),
}

/// Reads `path`. Chunks compressed with lz4 (the monitor's), zstd (the MCAP CLI's and PyPI
/// `mcap`'s default) or not at all.
pub fn read_record(path: &Path) -> Result<Record, RecordReadError> {
    let bytes =
        std::fs::read(path).map_err(|source| RecordReadError::Io { path: path.to_owned(), source })?;
    let mut r = Reading {
        path,
        out: Record::default(),
        schemas: HashMap::new(),
        channels: HashMap::new(),
        index: 0,
        state_words: [0; STATE_FIELDS.len()],
        command_words: [0; COMMAND_FIELDS.len()],
    };
    // The file's records with chunks as they are: `ChunkFlattener` would unpack them, but only
    // with the codecs the mcap crate was built with, and its zstd is zstd's C library (a longer
    // build): zstd chunks are unpacked here by ruzstd, in Rust.
    let records = LinearReader::new_with_options(&bytes, Options::IgnoreEndMagic.into())
        .map_err(|source| RecordReadError::NotMcap { path: path.to_owned(), source })?;
    let mut zstd = ruzstd::decoding::FrameDecoder::new();
    let mut unpacked = Vec::new();
    for (n, record) in records.enumerate() {
        let taken = match record {
            Err(e) if n == 0 => {
                Err(Stop::Fail(RecordReadError::NotMcap { path: path.to_owned(), source: e }))
            }
            Err(e) => Err(Stop::Truncated(e.to_string())),
            Ok(McapRecord::Chunk { header, data }) => r.chunk(header, &data, &mut zstd, &mut unpacked),
            Ok(record) => r.take(record).map_err(Stop::Fail),
        };
        match taken {
            Ok(()) => {}
            Err(Stop::Fail(e)) => return Err(e),
            Err(Stop::Truncated(why)) => {
                r.out.truncated = Some(why);
                break;
            }
        }
    }
    Ok(r.out)
}

impl Reading<'_> {
    /// The records of one chunk, unpacked.
    fn chunk(
        &mut self,
        header: mcap::records::ChunkHeader,
        data: &[u8],
        zstd: &mut ruzstd::decoding::FrameDecoder,
        unpacked: &mut Vec<u8>,
    ) -> Result<(), Stop> {
        let path = self.path;
        let truncated = |e: mcap::McapError| match e {
            mcap::McapError::UnsupportedCompression(format) => {
                Stop::Fail(RecordReadError::Compression { path: path.to_owned(), format })
            }
            e => Stop::Truncated(e.to_string()),
        };
        let records: Vec<McapRecord<'_>> = if header.compression == "zstd" {
            if header.uncompressed_size > CHUNK_LIMIT {
                return Err(Stop::Truncated(format!(
                    "a chunk's uncompressed_size is {} bytes, over the {CHUNK_LIMIT} this reader takes",
                    header.uncompressed_size
                )));
            }
            unpacked.clear();
            // Exactly the size the chunk declares: a frame that decodes to more is an error.
            unpacked.reserve_exact(header.uncompressed_size as usize);
            zstd.decode_all_to_vec(data, unpacked)
                .map_err(|e| Stop::Truncated(format!("a zstd chunk does not decode: {e}")))?;
            if unpacked.len() as u64 != header.uncompressed_size {
                return Err(Stop::Truncated(format!(
                    "a zstd chunk decodes to {} bytes, its uncompressed_size says {}",
                    unpacked.len(),
                    header.uncompressed_size
                )));
            }
            LinearReader::sans_magic(unpacked).collect::<Result<_, _>>().map_err(truncated)?
        } else {
            ChunkReader::new(header, data).map_err(truncated)?.collect::<Result<_, _>>().map_err(truncated)?
        };
        for record in records {
            self.take(record).map_err(Stop::Fail)?;
        }
        Ok(())
    }

    /// One record outside a chunk or unpacked from one.
    fn take(&mut self, record: McapRecord<'_>) -> Result<(), RecordReadError> {
        let out = &mut self.out;
        match record {
            McapRecord::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            McapRecord::Channel(c) => {
                let kind = match self.schemas.get(&c.schema_id).map(String::as_str) {
                    Some(s) if s == format!("{PACKAGE}.State") => Kind::State,
                    Some(s) if s == format!("{PACKAGE}.Command") => Kind::Command,
                    Some(s) if s == format!("{PACKAGE}.Status") => Kind::Status,
                    _ => Kind::Other,
                };
                self.channels.insert(c.id, (kind, c.topic));
            }
            McapRecord::Message { header, data } => {
                let Some((kind, topic)) = self.channels.get(&header.channel_id) else { return Ok(()) };
                let decode_error = |source| RecordReadError::Decode {
                    path: self.path.to_owned(),
                    index: self.index,
                    topic: topic.clone(),
                    source,
                };
                match kind {
                    Kind::State => {
                        decode(&STATE_FIELDS, &data, &mut self.state_words).map_err(decode_error)?;
                        out.states.push(state_of_words(&self.state_words));
                    }
                    Kind::Command => {
                        decode(&COMMAND_FIELDS, &data, &mut self.command_words).map_err(decode_error)?;
                        out.commands.push(command_of_words(&self.command_words));
                    }
                    Kind::Status => {
                        out.statuses.push((header.log_time, decode_status(&data).map_err(decode_error)?))
                    }
                    Kind::Other => {}
                }
                self.index += 1;
            }
            McapRecord::Metadata(m) => {
                out.metadata.insert(m.name, m.metadata);
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::writer::{Full, RecordEnd, RecordInfo, RecordWriter};
    use common::sample::{CommandSample, Flags, StateSample};

    fn temp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("servo-record-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        dir.join("record.mcap")
    }

    fn info() -> RecordInfo {
        RecordInfo {
            scenario_toml: "name = \"t\"\n".into(),
            scenario_name: "t".into(),
            mode: "lockstep".into(),
            axis: "x".into(),
            prefix: "p".into(),
        }
    }

    /// `n` states and commands written through the monitor's writer.
    fn write(path: &Path, n: u64) -> Vec<(RecordedState, RecordedCommand)> {
        let mut w = RecordWriter::start(path, &info(), Full::Drop).expect("starts");
        let mut written = Vec::new();
        for k in 0..n {
            let mut s = StateSample { seq: k, t_publish_ns: 1_000 + 10 * k, ..StateSample::zeroed() };
            s.theta_rad = if k == 3 { f64::from_bits(0x7ff0_0000_0000_0001) } else { k as f64 * 1e-3 };
            s.flags = Flags::TRUE_STATE;
            let c = CommandSample {
                seq: k,
                u_v: -(k as f64),
                t_publish_ns: 1_005 + 10 * k,
                ..CommandSample::zeroed()
            };
            let (s, c) =
                (RecordedState { sample: s, publisher: 1 }, RecordedCommand { sample: c, publisher: 2 });
            // Slowly enough that the writer's channel never fills.
            if k % 4_000 == 3_999 {
                std::thread::sleep(std::time::Duration::from_millis(100));
            }
            w.offer_state(s);
            w.offer_command(c);
            written.push((s, c));
        }
        let end = RecordEnd { statuses: vec![(5, "{\"a\":1}\n".into())], ..RecordEnd::default() };
        let counts = w.finish(end).expect("finishes");
        assert_eq!((counts.states, counts.commands, counts.statuses), (n, n, 1));
        assert_eq!((counts.dropped_states, counts.dropped_commands), (0, 0));
        written
    }

    #[test]
    fn what_the_writer_writes_reads_back_bit_for_bit() {
        let path = temp("roundtrip");
        let written = write(&path, 2_000);
        let r = read_record(&path).expect("reads");
        assert_eq!(r.truncated, None);
        assert_eq!(r.states.len(), 2_000);
        for ((s, c), (rs, rc)) in written.iter().zip(r.states.iter().zip(&r.commands)) {
            assert_eq!(crate::record::proto::state_words(s), crate::record::proto::state_words(rs));
            assert_eq!(crate::record::proto::command_words(c), crate::record::proto::command_words(rc));
        }
        assert_eq!(r.statuses, vec![(5, "{\"a\":1}\n".to_owned())]);
        assert_eq!(r.scenario_toml(), Some("name = \"t\"\n"));
        assert_eq!(r.info("mode"), Some("lockstep"));
        assert_eq!(r.metadata["record"]["states"], "2000");
    }

    /// `n` states and commands offered as fast as they come through a channel of 8 slots.
    fn offer_fast(path: &Path, full: Full, n: u64) -> crate::record::RecordCounts {
        let mut w = RecordWriter::start_with(path, &info(), full, 8).expect("starts");
        for k in 0..n {
            let s = StateSample { seq: k, ..StateSample::zeroed() };
            let c = CommandSample { seq: k, ..CommandSample::zeroed() };
            w.offer_state(RecordedState { sample: s, publisher: 1 });
            w.offer_command(RecordedCommand { sample: c, publisher: 2 });
        }
        w.finish(RecordEnd::default()).expect("finishes")
    }

    #[test]
    fn a_waiting_writer_keeps_every_sample_and_a_dropping_one_counts_what_it_drops() {
        let path = temp("wait");
        let counts = offer_fast(&path, Full::Wait, 5_000);
        assert_eq!(
            (counts.states, counts.commands, counts.dropped_states, counts.dropped_commands),
            (5_000, 5_000, 0, 0)
        );
        let r = read_record(&path).expect("reads");
        assert_eq!(r.states.iter().map(|s| s.sample.seq).collect::<Vec<_>>(), (0..5_000).collect::<Vec<_>>());
        let path = temp("drop");
        let counts = offer_fast(&path, Full::Drop, 5_000);
        assert_eq!(counts.states + counts.dropped_states, 5_000, "{counts:?}");
        assert_eq!(counts.commands + counts.dropped_commands, 5_000, "{counts:?}");
        assert_eq!(counts.writer_waits, 0, "realtime never waits");
    }

    #[test]
    fn a_record_cut_off_mid_chunk_reads_up_to_its_last_whole_chunk() {
        let path = temp("cut");
        // Several 1 MiB chunks' worth.
        write(&path, 20_000);
        let bytes = std::fs::read(&path).expect("file");
        let cut = path.with_file_name("cut.mcap");
        std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
        let r = read_record(&cut).expect("reads what is there");
        assert!(r.truncated.is_some(), "says it was cut off");
        assert!(r.states.len() > 5_000 && r.states.len() < 20_000, "{} states", r.states.len());
        assert_eq!(
            r.states.iter().map(|s| s.sample.seq).collect::<Vec<_>>(),
            (0..r.states.len() as u64).collect::<Vec<_>>()
        );
        assert!(r.scenario_toml().is_some(), "the scenario comes first, outside any chunk");
        assert!(!r.metadata.contains_key("record"));
    }
}
