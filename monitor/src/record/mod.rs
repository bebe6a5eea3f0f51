//! `record.mcap`: every state and every command of a run, exactly as they crossed the shared
//! memory, with the scenario and the monitor's counters (docs/record-format.md). The monitor
//! writes it on a thread of its own ([`writer`]); `servo-loop replay` reads it back ([`read`])
//! and drives the controller's own code with it.

pub mod proto;
pub mod read;
pub mod writer;

pub use proto::{RecordedCommand, RecordedState};
pub use read::{read_record, Record, RecordReadError};
pub use writer::{write_record, Full, RecordEnd, RecordFile, RecordInfo, RecordWriteError, RecordWriter};

/// The record's file name in a run's output folder.
pub const RECORD_FILE: &str = "record.mcap";
/// The metadata record written first: the scenario (TOML) and the run's mode, axis, prefix.
pub const METADATA_SCENARIO: &str = "scenario";
/// The metadata record written last: what the record holds, and what it dropped.
pub const METADATA_RECORD: &str = "record";
/// The metadata record written last: `report.json`, the monitor's counters among it.
pub const METADATA_REPORT: &str = "report";

/// The record's channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `servo.State` messages, log time the state's `t_publish_ns`.
    State,
    /// `servo.Command` messages, log time the command's `t_publish_ns`.
    Command,
    /// `servo.Status` messages (each process's start-up and end reports), log time when the
    /// monitor received them.
    Status,
}

/// The topic of `which` on `axis`: `/servo/{axis}/state`, `/servo/{axis}/command`,
/// `/servo/{axis}/status`.
pub fn topic(axis: &str, which: Topic) -> String {
    let leaf = match which {
        Topic::State => "state",
        Topic::Command => "command",
        Topic::Status => "status",
    };
    format!("/servo/{axis}/{leaf}")
}

/// Whether the monitor writes `record.mcap` (`--record`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum RecordKind {
    /// `record.mcap`, every state and command (the default).
    #[default]
    Mcap,
    /// No record.
    None,
}

impl RecordKind {
    /// The name on the command line.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Mcap => "mcap",
            Self::None => "none",
        }
    }
}

/// What a record holds (`report.json`'s `record`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct RecordCounts {
    /// States written, every one the monitor received (invalid ones too).
    pub states: u64,
    /// Commands written, every one the monitor received.
    pub commands: u64,
    /// Status reports written.
    pub statuses: u64,
    /// States not in the record: the writer was behind and its channel full.
    pub dropped_states: u64,
    /// Commands not in the record, for the same reason.
    pub dropped_commands: u64,
    /// Lockstep only: how often the drain found the writer's channel full and waited for it
    /// (the back-pressure that keeps every sample; 0 in realtime, which drops instead).
    #[serde(default)]
    pub writer_waits: u64,
    /// The file's size (bytes).
    pub bytes: u64,
}
