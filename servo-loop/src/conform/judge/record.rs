//! What a conform run recorded, for the judge: every state as conform saw it, every command it
//! sent (valid or not by the contract's rule), the END_OF_RUN state and why the run was cut
//! short. The launcher fills it while driving; [`super::realtime`] and [`super::lockstep`] read it.

use super::profile::Profile;
use common::sample::StateSample;

/// A state as conform saw it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seen {
    /// The state.
    pub state: StateSample,
    /// When conform took it out of its buffer (CLOCK_MONOTONIC ns).
    pub rx_ns: u64,
}

/// A command conform sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sent {
    /// The `seq` it answers.
    pub seq: u64,
    /// Its `u_v`.
    pub u_v: f64,
    /// Whether the contract calls it valid.
    pub valid: bool,
    /// It answers a state of a drive not enabled: 0 V, whatever the profile says.
    pub drive_not_enabled: bool,
}

/// What a run recorded, for the analysis.
#[derive(Debug, Clone, Default)]
pub struct Record {
    /// Every state, in arrival order (END_OF_RUN excluded).
    pub states: Vec<Seen>,
    /// Every command sent, in order.
    pub sent: Vec<Sent>,
    /// The END_OF_RUN state, if one came.
    pub end_of_run: Option<Seen>,
    /// Why the run ended before the profile did, if it did.
    pub cut_short: Option<String>,
}

impl Record {
    /// What is wrong with the END_OF_RUN state's seq, if anything: the contract makes it one
    /// past the last state published, so a state already seen with that seq (or a later one)
    /// breaks the rule (a monitor would record period k twice).
    pub fn end_seq_fault(&self) -> Option<String> {
        let end = self.end_of_run?.state.seq;
        let last = self.states.iter().map(|s| s.state.seq).max()?;
        (last >= end).then(|| {
            format!("the END_OF_RUN state has seq {end}, but state {last} was published: it must be one past the last state")
        })
    }

    /// An empty record with room for a run of `profile`.
    pub fn for_profile(profile: &Profile) -> Self {
        Self {
            states: Vec::with_capacity(profile.total_periods() as usize * 2 + 64),
            sent: Vec::with_capacity(profile.total_periods() as usize + 64),
            ..Self::default()
        }
    }
}
