//! Reading `record.mcap` back: every state and command in file order, the status reports, the
//! metadata. A record a killed monitor left (no summary, no footer, a chunk cut off) is read up
//! to its last whole chunk and says so ([`Record::truncated`]).

use super::proto::{
    command_of_words, decode, decode_status, state_of_words, DecodeError, RecordedCommand, RecordedState,
    COMMAND_FIELDS, PACKAGE, STATE_FIELDS,
};
use super::METADATA_SCENARIO;
use mcap::read::{ChunkFlattener, Options};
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
    #[error("{path}: its chunks are compressed with {format}; servo-loop reads lz4 or uncompressed records (the monitor writes lz4): rewrite it with one of those")]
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

/// Reads `path`.
pub fn read_record(path: &Path) -> Result<Record, RecordReadError> {
    let bytes =
        std::fs::read(path).map_err(|source| RecordReadError::Io { path: path.to_owned(), source })?;
    let mut out = Record::default();
    let records = ChunkFlattener::new_with_options(&bytes, Options::IgnoreEndMagic.into())
        .map_err(|source| RecordReadError::NotMcap { path: path.to_owned(), source })?;
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, (Kind, String)> = HashMap::new();
    let mut index = 0u64;
    let mut state_words = [0u64; STATE_FIELDS.len()];
    let mut command_words = [0u64; COMMAND_FIELDS.len()];
    for (n, record) in records.enumerate() {
        let record = match record {
            Ok(r) => r,
            Err(e) if n == 0 => return Err(RecordReadError::NotMcap { path: path.to_owned(), source: e }),
            Err(mcap::McapError::UnsupportedCompression(format)) => {
                return Err(RecordReadError::Compression { path: path.to_owned(), format })
            }
            Err(e) => {
                out.truncated = Some(e.to_string());
                break;
            }
        };
        match record {
            McapRecord::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            McapRecord::Channel(c) => {
                let kind = match schemas.get(&c.schema_id).map(String::as_str) {
                    Some(s) if s == format!("{PACKAGE}.State") => Kind::State,
                    Some(s) if s == format!("{PACKAGE}.Command") => Kind::Command,
                    Some(s) if s == format!("{PACKAGE}.Status") => Kind::Status,
                    _ => Kind::Other,
                };
                channels.insert(c.id, (kind, c.topic));
            }
            McapRecord::Message { header, data } => {
                let Some((kind, topic)) = channels.get(&header.channel_id) else { continue };
                let decode_error = |source| RecordReadError::Decode {
                    path: path.to_owned(),
                    index,
                    topic: topic.clone(),
                    source,
                };
                match kind {
                    Kind::State => {
                        decode(&STATE_FIELDS, &data, &mut state_words).map_err(decode_error)?;
                        out.states.push(state_of_words(&state_words));
                    }
                    Kind::Command => {
                        decode(&COMMAND_FIELDS, &data, &mut command_words).map_err(decode_error)?;
                        out.commands.push(command_of_words(&command_words));
                    }
                    Kind::Status => {
                        out.statuses.push((header.log_time, decode_status(&data).map_err(decode_error)?))
                    }
                    Kind::Other => {}
                }
                index += 1;
            }
            McapRecord::Metadata(m) => {
                out.metadata.insert(m.name, m.metadata);
            }
            _ => {}
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::writer::{RecordEnd, RecordInfo, RecordWriter};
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
        let mut w = RecordWriter::start(path, &info()).expect("starts");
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
