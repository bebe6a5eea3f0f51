//! `servo-loop replay DIR`: feeds every state of `DIR/record.mcap`, in order, to the very
//! [`Supervisor`] the controller process runs (gate, law, observer, recovery), and compares each
//! command it computes with the recorded one, field by field, bit for bit. Only the two
//! timestamps the process stamps (`t_state_rx_ns`, `t_publish_ns`) are not compared: they are
//! the clock's, not the law's.
//!
//! What the controller did with each recorded state is read off the record itself:
//! - a command answers the state of its `seq`; recorded states before it that no command
//!   answered were skipped (the controller found a newer one waiting, [`Supervisor::on_skipped`]);
//! - a command of `seq` NONE is the controller's stale notice ([`Supervisor::on_silence`]);
//! - a command from another iceoryx2 publisher than the one before is a restarted controller:
//!   the replay starts a fresh [`Supervisor`] there, as the new process did.
//!
//! `servo-loop whatif DIR --set …` ([`whatif`]) runs the same walk with another scenario's
//! controller on the recorded states — open loop — and writes what it would have sent beside
//! what was sent.

pub mod whatif;

use common::config::{Scenario, ScenarioFile};
use common::sample::{CommandSample, NONE};
use controller::supervisor::{Reply, Supervisor};
use monitor::record::proto::{command_words, RecordedCommand, COMMAND_FIELDS, COMMAND_FIELDS_NOT_COMPARED};
use monitor::record::{read_record, Record, RecordReadError, METADATA_RECORD, RECORD_FILE};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Why a replay or a what-if failed: it could not run at all, or (replay) a recorded command
/// was not reproduced.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// No record, or not one.
    #[error(transparent)]
    Read(#[from] RecordReadError),
    /// The record carries no scenario.
    #[error("{0}: no scenario metadata (not a servo-loop record?)")]
    NoScenario(PathBuf),
    /// Its scenario does not load.
    #[error("{path}: its scenario does not load: {message}")]
    Scenario {
        /// The record.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// A `--set` the scenario refuses.
    #[error("--set: {0}")]
    Set(String),
    /// The what-if output could not be written.
    #[error("cannot write {path}: {message}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// The replay found a difference (its first is in the printed report).
    #[error("replay: {differing} of {commands} recorded commands not reproduced")]
    NotReproduced {
        /// Commands that differ.
        differing: usize,
        /// Recorded commands.
        commands: usize,
    },
}

impl common::exit::Fault for ReplayError {
    /// A problem of the user's input (exit 2) rather than of the run (exit 1).
    fn is_input(&self) -> bool {
        !matches!(self, Self::Write { .. } | Self::NotReproduced { .. })
    }
}

/// `servo-loop replay`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// A run's output folder (or the record.mcap itself).
    pub dir: PathBuf,
}

/// `servo-loop replay DIR`: replays the record, prints the report; fails (exit 1) on a
/// difference.
pub fn main(args: &ReplayArgs) -> Result<(), ReplayError> {
    let (path, record, scenario) = load(&args.dir, &[])?;
    let outcome = replay(&record, &scenario);
    print!("{}", outcome.text(&path, &scenario, record.info("mode").unwrap_or("?")));
    if !outcome.passed() {
        return Err(ReplayError::NotReproduced { differing: outcome.differing, commands: outcome.commands });
    }
    Ok(())
}

/// The first field of a replayed command that differs from the recorded one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Difference {
    /// Its place among the record's commands (from 0).
    pub command_index: usize,
    /// The step (`seq`) it answers, or `None` for a stale notice.
    pub step: Option<u64>,
    /// The field.
    pub field: &'static str,
    /// The recorded value.
    pub recorded: String,
    /// The replayed value.
    pub replayed: String,
}

/// What the replay did, and the first thing it could not reproduce.
#[derive(Debug, Clone, Default)]
pub(crate) struct ReplayOutcome {
    /// States in the record.
    pub states: usize,
    /// Commands in the record.
    pub commands: usize,
    /// Commands replayed and compared.
    pub compared: usize,
    /// Commands with at least one field different.
    pub differing: usize,
    /// The first difference.
    pub first: Option<Difference>,
    /// States no command answered (skipped by the controller, or after its last command).
    pub unanswered_states: usize,
    /// Controller starts seen in the record (a new command publisher).
    pub controller_starts: usize,
    /// What the record says about itself that limits the replay (a cut-off file, dropped samples).
    pub notes: Vec<String>,
}

impl ReplayOutcome {
    /// Whether every recorded command was reproduced.
    pub(crate) const fn passed(&self) -> bool {
        self.first.is_none() && self.differing == 0 && self.compared > 0
    }

    /// The lines `servo-loop replay` prints.
    pub(crate) fn text(&self, path: &Path, scenario: &Scenario, mode: &str) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "replay {} ({}, {mode})", path.display(), scenario.name());
        let _ = writeln!(
            out,
            "  {} states, {} commands from {} controller start(s); {} states answered by no command",
            self.states, self.commands, self.controller_starts, self.unanswered_states
        );
        for note in &self.notes {
            let _ = writeln!(out, "  note: {note}");
        }
        let _ = writeln!(
            out,
            "  compared {} commands field by field, bit for bit (all but t_state_rx_ns, t_publish_ns: the process's clock)",
            self.compared
        );
        match &self.first {
            None if self.compared == 0 => {
                let _ = writeln!(out, "  FAILED: the record holds no command: nothing was reproduced");
            }
            None => {
                let _ =
                    writeln!(out, "  0 differences: the controller's code reproduces every recorded command");
            }
            Some(d) => {
                let step = d.step.map_or("a stale notice".to_owned(), |s| format!("step {s}"));
                let _ = writeln!(
                    out,
                    "  FAILED: {} command(s) differ; the first is command {} ({step}), field {}: recorded {}, replayed {}",
                    self.differing, d.command_index, d.field, d.recorded, d.replayed
                );
            }
        }
        out
    }
}

/// The scenario a record ran, with `set` applied.
pub(crate) fn scenario_of(
    record: &Record,
    path: &Path,
    set: &[(&str, &str)],
) -> Result<Scenario, ReplayError> {
    let toml = record.scenario_toml().ok_or_else(|| ReplayError::NoScenario(path.to_owned()))?;
    let bad = |message: String| ReplayError::Scenario { path: path.to_owned(), message };
    let file = ScenarioFile::from_toml(toml, &path.display().to_string()).map_err(|e| bad(e.to_string()))?;
    let scenario = Scenario::validate(file).map_err(|e| bad(e.to_string()))?;
    scenario.with_overrides(set).map_err(|e| ReplayError::Set(e.to_string()))
}

/// `DIR/record.mcap`, or the file itself if `dir` is one.
pub(crate) fn record_path(dir: &Path) -> PathBuf {
    if dir.is_file() {
        dir.to_owned()
    } else {
        dir.join(RECORD_FILE)
    }
}

/// Reads the record of `dir` and its scenario (with `set`).
pub(crate) fn load(dir: &Path, set: &[(&str, &str)]) -> Result<(PathBuf, Record, Scenario), ReplayError> {
    let path = record_path(dir);
    let record = read_record(&path)?;
    let scenario = scenario_of(&record, &path, set)?;
    Ok((path, record, scenario))
}

/// One step of the walk: a recorded command and what the supervisor answered in its place.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Step<'a> {
    /// The recorded command.
    pub recorded: &'a RecordedCommand,
    /// The supervisor's answer: `None` where it would have sent nothing.
    pub replayed: Option<CommandSample>,
    /// Its place among the record's commands.
    pub index: usize,
}

/// Walks the record as the controller did (see the module docs), calling `each` with every
/// recorded command and the supervisor's answer to the same input. Returns the states no
/// command answered, the controller starts, and the index of a command whose state is not in
/// the record (the walk stops there).
pub(crate) fn walk(
    record: &Record,
    scenario: &Scenario,
    mut each: impl FnMut(Step<'_>),
) -> (usize, usize, Option<usize>) {
    let states = &record.states;
    let mut supervisor: Option<Supervisor> = None;
    let mut publisher = None;
    let mut starts = 0;
    let mut next = 0usize;
    let mut answered = 0usize;
    for (index, recorded) in record.commands.iter().enumerate() {
        if publisher != Some(recorded.publisher) {
            publisher = Some(recorded.publisher);
            supervisor = None;
        }
        let sup = supervisor.get_or_insert_with(|| {
            starts += 1;
            Supervisor::new(scenario)
        });
        let c = &recorded.sample;
        let replayed = if c.seq == NONE {
            sup.on_silence()
        } else {
            // The state it answers: the next recorded one of its seq that had been published
            // when the controller received it (a restarted driver repeats seqs).
            let found = states[next..]
                .iter()
                .position(|s| s.sample.seq == c.seq && s.sample.t_publish_ns <= c.t_state_rx_ns);
            let Some(offset) = found else {
                return (states.len() - answered, starts, Some(index));
            };
            for older in &states[next..next + offset] {
                sup.on_skipped(&older.sample);
            }
            let state = &states[next + offset].sample;
            next += offset + 1;
            answered += 1;
            match sup.on_state(state) {
                Reply::Send(cmd) => Some(cmd),
                Reply::Nothing | Reply::Finish => None,
            }
        };
        each(Step { recorded, replayed, index });
    }
    (states.len() - answered, starts, None)
}

/// The first field where `replayed` differs from `recorded` (bits), timestamps excepted.
pub(crate) fn first_difference(
    recorded: &RecordedCommand,
    replayed: &CommandSample,
) -> Option<(&'static str, String, String)> {
    let replayed = RecordedCommand { sample: *replayed, publisher: recorded.publisher };
    let (a, b) = (command_words(recorded), command_words(&replayed));
    COMMAND_FIELDS.iter().zip(a.iter().zip(&b)).find_map(|(&(name, kind), (&x, &y))| {
        (x != y && !COMMAND_FIELDS_NOT_COMPARED.contains(&name)).then(|| (name, kind.show(x), kind.show(y)))
    })
}

/// Replays `record` on `scenario`'s controller and compares every command.
pub(crate) fn replay(record: &Record, scenario: &Scenario) -> ReplayOutcome {
    let mut out =
        ReplayOutcome { states: record.states.len(), commands: record.commands.len(), ..Default::default() };
    if let Some(why) = &record.truncated {
        out.notes.push(format!("the record ends early ({why}): replayed up to its last whole chunk"));
    }
    if let Some(meta) = record.metadata.get(METADATA_RECORD) {
        let dropped = |k: &str| meta.get(k).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
        let (s, c) = (dropped("dropped_states"), dropped("dropped_commands"));
        if s + c > 0 {
            out.notes
                .push(format!("the monitor's writer dropped {s} states and {c} commands from the record"));
        }
    } else {
        out.notes.push("no end-of-run metadata: the monitor did not finish the record (killed?)".to_owned());
    }
    let (unanswered, starts, missing) = walk(record, scenario, |step| {
        out.compared += 1;
        let diff = match &step.replayed {
            Some(cmd) => first_difference(step.recorded, cmd),
            None => Some((
                "(the whole command)",
                "sent".to_owned(),
                "nothing: the supervisor would send none".to_owned(),
            )),
        };
        if let Some((field, recorded, replayed)) = diff {
            out.differing += 1;
            if out.first.is_none() {
                let seq = step.recorded.sample.seq;
                out.first = Some(Difference {
                    command_index: step.index,
                    step: (seq != NONE).then_some(seq),
                    field,
                    recorded,
                    replayed,
                });
            }
        }
    });
    out.unanswered_states = unanswered;
    out.controller_starts = starts;
    if let Some(index) = missing {
        let seq = record.commands[index].sample.seq;
        out.first.get_or_insert(Difference {
            command_index: index,
            step: Some(seq),
            field: "(its state)",
            recorded: "a command".to_owned(),
            replayed: "no recorded state to answer (the monitor lost it): cannot replay further".to_owned(),
        });
        out.differing += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::sample::StateSample;
    use monitor::record::RecordedState;

    fn scenario() -> Scenario {
        Scenario::builtin("paper-adaptive").expect("a built-in")
    }

    fn state(sc: &Scenario, seq: u64, theta: f64) -> RecordedState {
        let sample = StateSample {
            seq,
            t_sim_s: sc.t_of_step(seq),
            theta_rad: theta,
            t_publish_ns: 1_000 * (seq + 1),
            ..StateSample::zeroed()
        };
        RecordedState { sample, publisher: 1 }
    }

    fn sent(reply: Reply, publisher: u64, rx_ns: u64) -> RecordedCommand {
        match reply {
            Reply::Send(mut sample) => {
                sample.t_state_rx_ns = rx_ns;
                RecordedCommand { sample, publisher }
            }
            other => panic!("expected a command, got {other:?}"),
        }
    }

    /// A record made by two controllers in turn: the first skips state 2, goes stale after 3;
    /// the second (another publisher) starts afresh at 5. States 4 and 7 got no command.
    fn record(sc: &Scenario) -> Record {
        let states: Vec<RecordedState> = (0..8).map(|k| state(sc, k, 0.01 * k as f64)).collect();
        let mut first = Supervisor::new(sc);
        let mut commands = Vec::new();
        for k in [0, 1, 3] {
            if k == 3 {
                first.on_skipped(&states[2].sample);
            }
            commands.push(sent(first.on_state(&states[k].sample), 7, 1_000 * (k as u64 + 1)));
        }
        let stale = first.on_silence().expect("a stale notice");
        commands.push(RecordedCommand { sample: stale, publisher: 7 });
        let mut second = Supervisor::new(sc);
        for k in [5, 6] {
            commands.push(sent(second.on_state(&states[k].sample), 8, 1_000 * (k as u64 + 1)));
        }
        Record { states, commands, ..Record::default() }
    }

    #[test]
    fn skips_silence_and_a_restarted_controller_are_read_off_the_record() {
        let sc = scenario();
        let out = replay(&record(&sc), &sc);
        assert!(out.passed(), "{out:?}");
        assert_eq!((out.compared, out.unanswered_states, out.controller_starts), (6, 3, 2), "{out:?}");
    }

    #[test]
    fn a_changed_bit_is_named_by_step_and_field_and_an_empty_record_fails() {
        let sc = scenario();
        let mut r = record(&sc);
        r.commands[2].sample.j_hat = f64::from_bits(r.commands[2].sample.j_hat.to_bits() + 1);
        let out = replay(&r, &sc);
        let first = out.first.clone().expect("a difference");
        assert_eq!((first.command_index, first.step, first.field), (2, Some(3), "j_hat"), "{out:?}");
        assert_eq!(out.differing, 1);
        // The same record, read as one controller throughout, is not the controller's either.
        let mut one = record(&sc);
        one.commands.iter_mut().for_each(|c| c.publisher = 7);
        assert!(!replay(&one, &sc).passed());
        assert!(!replay(&Record::default(), &sc).passed(), "nothing compared is no pass");
    }
}
