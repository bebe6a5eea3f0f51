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
    /// What is wrong with the END_OF_RUN state's seq, if anything. The contract makes it one
    /// past the last state published: exactly that in lockstep, where every period is
    /// published; in realtime an overrun over the run's end makes it `N`, past the last state
    /// published, so there it must only come after every state seen. A state already seen with
    /// that seq breaks both (a monitor would record the period twice).
    pub fn end_seq_fault(&self, lockstep: bool) -> Option<String> {
        let end = self.end_of_run?.state.seq;
        let last = self.states.iter().map(|s| s.state.seq).max()?;
        if lockstep && end != last + 1 {
            Some(format!(
                "the END_OF_RUN state has seq {end} after state {last}: in lockstep it must be one past the last state, {}",
                last + 1
            ))
        } else if end <= last {
            Some(format!("the END_OF_RUN state has seq {end}, but state {last} was published: it must come after every state"))
        } else {
            None
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use common::sample::Flags;

    fn record(seqs: &[u64], end: u64) -> Record {
        let seen = |seq, flags| Seen { state: StateSample { seq, flags, ..StateSample::zeroed() }, rx_ns: 0 };
        Record {
            states: seqs.iter().map(|&s| seen(s, Flags::EMPTY)).collect(),
            end_of_run: Some(seen(end, Flags::END_OF_RUN)),
            ..Record::default()
        }
    }

    /// Lockstep: exactly one past the last state. Realtime: after every state (an overrun over
    /// the end makes it N, with periods before it never published).
    #[test]
    fn the_end_of_run_seq_is_one_past_the_last_state_in_lockstep_and_after_it_in_realtime() {
        assert_eq!(record(&[0, 1, 2], 3).end_seq_fault(true), None);
        assert!(record(&[0, 1, 2], 2).end_seq_fault(true).is_some(), "a seq given twice");
        assert!(record(&[0, 1, 2], 4).end_seq_fault(true).is_some(), "a period never published");
        assert_eq!(record(&[0, 1, 2], 3).end_seq_fault(false), None);
        assert_eq!(record(&[0, 1, 2], 9).end_seq_fault(false), None, "an overrun over the end");
        assert!(record(&[0, 1, 2], 2).end_seq_fault(false).is_some());
        assert_eq!(record(&[], 0).end_seq_fault(true), None, "no state: nothing to repeat");
    }
}
