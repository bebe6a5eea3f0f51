//! The contract's per-sample rules as pure state machines (**contract**): what a driver does
//! with each command, and what a controller does with each state. No IPC, no clock, no
//! allocation: the callers feed them samples and period numbers, and do what they answer.
//!
//! - [`CommandGate`] (driver side): which command is fresh, which is valid, when the watchdog
//!   zeroes the output, and which flags the next state carries. Used by
//!   [`crate::driver::run_driver`] in both modes, the launcher's offline delayed loop and the
//!   broken-driver fixture (for every rule it does not break on purpose).
//! - [`StateGate`] (controller side): which state is answered by the law, which by a safe
//!   command, which is ignored, when a driver restarted, and when silence is stale. Used by
//!   the controller process.
//!
//! Each is unit-tested here in simulated periods; docs/driver-contract.md states the same
//! rules in words.

use crate::config::LimitsConfig;
use crate::sample::{CommandSample, Flags, StateSample};
use crate::validate::{check_state, is_valid_command, StateFault};

/// How a driver pairs commands with periods.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GateMode {
    /// Only the answer to the current state counts; there is no watchdog (the driver waits,
    /// up to [`crate::timeouts::LOCKSTEP_ANSWER_TIMEOUT`]).
    Lockstep,
    /// Any newer command up to the current state counts; with none for more than
    /// `watchdog_periods` periods the output goes to zero volts.
    Realtime {
        /// The watchdog limit, `loop.watchdog_periods`.
        watchdog_periods: u32,
    },
}

/// What a driver does with one received command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandVerdict {
    /// Not fresh (an old or repeated `seq`, or one from the future): dropped, counted as
    /// rejected, nothing changes.
    Stale,
    /// Fresh but invalid (non-finite, beyond the amplifier's limit, wrong layout): the output
    /// goes to zero volts now, the next state is flagged `INVALID_COMMAND | SAFE_OUTPUT`, the
    /// watchdog is not fed. Counted as rejected.
    Invalid {
        /// It answers the current state: stop waiting, no other will come for it.
        answers: bool,
    },
    /// Apply `u_v` now; the watchdog is fed.
    Apply {
        /// It answers the current state.
        answers: bool,
    },
}

impl CommandVerdict {
    /// Whether this command answers the current state (the driver stops waiting for it).
    pub const fn answers(self) -> bool {
        matches!(self, Self::Invalid { answers: true } | Self::Apply { answers: true })
    }
}

/// The watchdog's word at the start of a period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PeriodStart {
    /// No fresh command for more than the watchdog limit: this state is flagged
    /// `STALE_COMMAND | SAFE_OUTPUT`.
    pub stale: bool,
    /// The output was live and must go to zero volts now (a trip, counted once per stale spell):
    /// the driver calls `go_safe` and reads the state again.
    pub trip: bool,
}

/// The watchdog rule: the first period whose state is stale (output 0 V, `STALE_COMMAND`) when
/// the last valid command arrived in period `fed` (`None`: none yet). No valid command for more
/// than `watchdog_periods` periods: from `fed + watchdog_periods + 1` on, or from
/// `watchdog_periods` on before any.
pub const fn first_stale_period(fed: Option<u64>, watchdog_periods: u32) -> u64 {
    let limit = watchdog_periods as u64;
    match fed {
        None => limit,
        Some(p) => p + limit + 1,
    }
}

/// The driver side of the contract, one period at a time. See the module docs.
#[derive(Debug, Clone)]
pub struct CommandGate {
    mode: GateMode,
    u_limit_v: f64,
    last_cmd_seq: Option<u64>,
    /// The period in which the last valid command arrived (the watchdog's reference).
    last_fed_period: Option<u64>,
    /// The output is zero volts (at start-up, after a trip or an invalid command).
    safe: bool,
    /// Flags earned during the last period, carried by the next state.
    pending: Flags,
}

impl CommandGate {
    /// A gate for a driver whose amplifier accepts |u| ≤ `u_limit_v`. The output starts safe.
    pub fn new(mode: GateMode, u_limit_v: f64) -> Self {
        Self { mode, u_limit_v, last_cmd_seq: None, last_fed_period: None, safe: true, pending: Flags::EMPTY }
    }

    /// The watchdog at the read of period `k`: call once per period, before publishing state k.
    /// Lockstep has no watchdog. In realtime, with no valid command yet, period `k` is stale
    /// from `k = watchdog_periods` on; after one fed in period `p`, once `k − p > watchdog_periods`.
    #[inline]
    pub fn start_period(&mut self, k: u64) -> PeriodStart {
        let GateMode::Realtime { watchdog_periods } = self.mode else {
            return PeriodStart { stale: false, trip: false };
        };
        let stale = k >= first_stale_period(self.last_fed_period, watchdog_periods);
        let trip = stale && !self.safe;
        if trip {
            self.safe = true;
        }
        PeriodStart { stale, trip }
    }

    /// The flags state k carries: what the last period earned (an invalid command), and the
    /// watchdog's. Clears the carried flags.
    #[inline]
    pub fn state_flags(&mut self, start: PeriodStart) -> Flags {
        let mut f = core::mem::take(&mut self.pending);
        if start.stale {
            f |= Flags::STALE_COMMAND | Flags::SAFE_OUTPUT;
        }
        f
    }

    /// Judges a command received while state `k` is current.
    #[inline]
    pub fn on_command(&mut self, cmd: &CommandSample, k: u64) -> CommandVerdict {
        let fresh = match self.mode {
            GateMode::Lockstep => cmd.seq == k,
            GateMode::Realtime { .. } => self.last_cmd_seq.is_none_or(|s| cmd.seq > s) && cmd.seq <= k,
        };
        if !fresh {
            return CommandVerdict::Stale;
        }
        let answers = cmd.seq == k;
        self.last_cmd_seq = Some(cmd.seq);
        if !is_valid_command(cmd, self.u_limit_v) {
            self.safe = true;
            self.pending |= Flags::INVALID_COMMAND | Flags::SAFE_OUTPUT;
            return CommandVerdict::Invalid { answers };
        }
        self.safe = false;
        self.last_fed_period = Some(k);
        CommandVerdict::Apply { answers }
    }

    /// Whether the output is zero volts by the gate's doing (start-up, a trip, an invalid
    /// command) rather than a command's.
    pub const fn is_safe(&self) -> bool {
        self.safe
    }
}

/// What a controller does with one received state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StateVerdict {
    /// The driver's last state: finish.
    EndOfRun,
    /// Valid and new: step the law and answer.
    Answer,
    /// Valid, with a `seq` lower than the last after a stale spell: the driver restarted.
    /// Answer it as a first state.
    Restarted {
        /// The last `seq` of the driver's previous run.
        previous_seq: u64,
    },
    /// Invalid (non-finite, out of range, wrong layout) with a new `seq`: answer it with zero
    /// volts flagged `INVALID_STATE`, so the driver is not left waiting; no learning.
    AnswerSafe(StateFault),
    /// A `seq` not above the last (a replay): not answered. Counted as rejected.
    Ignore,
}

/// The contract's restart rule, in one place (the controller's [`StateGate`] and the monitor's
/// recorder both judge by it): a state whose `seq` is not above the last one's is a restarted
/// driver, numbering its states from 0 again, when it comes after a spell of silence (no state
/// for the stale limit: `loop.watchdog_periods` periods in realtime,
/// [`crate::timeouts::LOCKSTEP_STATE_TIMEOUT`] in lockstep); without the silence it is a replay.
#[inline]
pub const fn is_restart(last_seq: u64, seq: u64, after_silence: bool) -> bool {
    seq <= last_seq && after_silence
}

/// The controller side of the contract. See the module docs.
#[derive(Debug, Clone)]
pub struct StateGate {
    limits: LimitsConfig,
    last_seq: Option<u64>,
    last_t_sim_s: f64,
    stale: bool,
}

impl StateGate {
    /// A gate that accepts states within `limits`.
    pub fn new(limits: LimitsConfig) -> Self {
        Self { limits, last_seq: None, last_t_sim_s: 0.0, stale: false }
    }

    /// Judges `state`, the newest received.
    #[inline]
    pub fn on_state(&mut self, state: &StateSample) -> StateVerdict {
        if state.is_end_of_run() {
            return StateVerdict::EndOfRun;
        }
        let was_stale = core::mem::replace(&mut self.stale, false);
        match check_state(state, self.last_seq, &self.limits) {
            None => {
                self.accept(state);
                StateVerdict::Answer
            }
            Some(StateFault::SeqNotIncreasing)
                if is_restart(self.last_seq.unwrap_or(0), state.seq, was_stale) =>
            {
                // `check_state` tests the seq last: the state is otherwise valid.
                let previous_seq = self.last_seq.unwrap_or(0);
                self.accept(state);
                StateVerdict::Restarted { previous_seq }
            }
            Some(StateFault::SeqNotIncreasing) => StateVerdict::Ignore,
            Some(fault) => {
                // Its seq is new: answered (safely), and no replay of it is answered again.
                self.last_seq = Some(state.seq);
                StateVerdict::AnswerSafe(fault)
            }
        }
    }

    /// Whether `older`, received before a newer state in the same drain and so skipped, was
    /// invalid anyway (counted as rejected rather than skipped).
    #[inline]
    pub fn is_invalid(&self, older: &StateSample) -> bool {
        check_state(older, self.last_seq, &self.limits).is_some()
    }

    /// No state within the stale limit. Returns `true` once per stale spell, and only after a
    /// first state (before it the driver may still be starting): the controller then says so
    /// with one safe command flagged `STALE_STATE`, `seq` NONE.
    #[inline]
    pub fn on_silence(&mut self) -> bool {
        if self.stale || self.last_seq.is_none() {
            return false;
        }
        self.stale = true;
        true
    }

    /// Whether the states have stopped (between [`Self::on_silence`] and the next state).
    pub const fn is_stale(&self) -> bool {
        self.stale
    }

    /// The sim time of the last state accepted (0 before any): a safe command answering no
    /// state carries it.
    pub const fn last_t_sim_s(&self) -> f64 {
        self.last_t_sim_s
    }

    fn accept(&mut self, state: &StateSample) {
        self.last_seq = Some(state.seq);
        self.last_t_sim_s = state.t_sim_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Scenario;
    use crate::sample::NONE;

    fn cmd(seq: u64, u_v: f64) -> CommandSample {
        CommandSample { seq, u_v, ..CommandSample::zeroed() }
    }

    fn realtime(watchdog_periods: u32) -> CommandGate {
        CommandGate::new(GateMode::Realtime { watchdog_periods }, 10.0)
    }

    #[test]
    fn realtime_takes_any_newer_command_up_to_the_current_state() {
        let mut g = realtime(3);
        assert_eq!(g.on_command(&cmd(0, 1.0), 0), CommandVerdict::Apply { answers: true });
        assert_eq!(g.on_command(&cmd(0, 1.0), 1), CommandVerdict::Stale, "a repeat");
        assert_eq!(g.on_command(&cmd(5, 1.0), 1), CommandVerdict::Stale, "from the future");
        assert_eq!(g.on_command(&cmd(1, 1.0), 2), CommandVerdict::Apply { answers: false }, "late");
        assert_eq!(g.on_command(&cmd(2, 1.0), 2), CommandVerdict::Apply { answers: true });
        assert_eq!(g.on_command(&cmd(NONE, 0.0), 3), CommandVerdict::Stale, "a controller's stale notice");
    }

    #[test]
    fn the_watchdog_trips_once_per_silence_longer_than_its_limit() {
        let mut g = realtime(3);
        // Before any command: safe already, stale once the limit has passed, no trip.
        for k in 0..3 {
            assert_eq!(g.start_period(k), PeriodStart { stale: false, trip: false }, "k {k}");
        }
        assert_eq!(g.start_period(3), PeriodStart { stale: true, trip: false });
        g.on_command(&cmd(3, 1.0), 3);
        // Fed at 3: periods 4..=6 are within the limit, 7 trips, 8 stays stale without a trip.
        for k in 4..=6 {
            let s = g.start_period(k);
            assert!(!s.stale, "k {k}");
            assert_eq!(g.state_flags(s), Flags::EMPTY);
        }
        let trip = g.start_period(7);
        assert_eq!(trip, PeriodStart { stale: true, trip: true });
        assert_eq!(g.state_flags(trip), Flags::STALE_COMMAND | Flags::SAFE_OUTPUT);
        assert_eq!(g.start_period(8), PeriodStart { stale: true, trip: false });
        // A command ends the spell; the next silence trips again.
        assert!(g.on_command(&cmd(8, 1.0), 8).answers());
        assert!(!g.start_period(9).stale);
        assert!(g.start_period(12).trip);
    }

    #[test]
    fn the_watchdog_rule_counts_from_the_last_fed_period() {
        assert_eq!(first_stale_period(None, 3), 3);
        assert_eq!(first_stale_period(Some(10), 3), 14);
        assert_eq!(first_stale_period(Some(0), 0), 1);
    }

    #[test]
    fn an_invalid_command_zeroes_the_output_and_flags_the_next_state_only() {
        let mut g = realtime(10);
        g.on_command(&cmd(0, 1.0), 0);
        assert!(!g.is_safe());
        assert_eq!(g.on_command(&cmd(1, f64::NAN), 1), CommandVerdict::Invalid { answers: true });
        assert!(g.is_safe());
        assert_eq!(g.on_command(&cmd(2, 11.0), 3), CommandVerdict::Invalid { answers: false });
        let mut wrong_layout = cmd(3, 1.0);
        wrong_layout.layout_version += 1;
        assert_eq!(g.on_command(&wrong_layout, 3), CommandVerdict::Invalid { answers: true });
        assert_eq!(g.on_command(&cmd(3, 1.0), 3), CommandVerdict::Stale, "seq 3 was taken");
        let s = g.start_period(4);
        assert!(!s.stale && !s.trip, "an invalid command does not trip the watchdog: already safe");
        assert_eq!(g.state_flags(s), Flags::INVALID_COMMAND | Flags::SAFE_OUTPUT);
        let s = g.start_period(4);
        assert_eq!(g.state_flags(s), Flags::EMPTY, "carried once");
        // Not fed by invalid commands: fed at 0, stale after period 10, and no trip (the output
        // is already zero).
        assert_eq!(g.start_period(11), PeriodStart { stale: true, trip: false });
    }

    #[test]
    fn lockstep_takes_only_the_answer_and_has_no_watchdog() {
        let mut g = CommandGate::new(GateMode::Lockstep, 10.0);
        assert_eq!(g.start_period(1_000_000), PeriodStart { stale: false, trip: false });
        assert_eq!(g.on_command(&cmd(4, 1.0), 5), CommandVerdict::Stale);
        assert_eq!(g.on_command(&cmd(5, f64::INFINITY), 5), CommandVerdict::Invalid { answers: true });
        let s = g.start_period(6);
        assert_eq!(g.state_flags(s), Flags::INVALID_COMMAND | Flags::SAFE_OUTPUT);
        assert_eq!(g.on_command(&cmd(6, 1.0), 6), CommandVerdict::Apply { answers: true });
    }

    fn state(seq: u64) -> StateSample {
        StateSample { seq, t_sim_s: seq as f64 * 1e-4, ..StateSample::zeroed() }
    }

    fn state_gate() -> StateGate {
        StateGate::new(*Scenario::builtin("paper-adaptive").expect("a built-in").limits())
    }

    #[test]
    fn the_controller_answers_new_states_and_ignores_replays() {
        let mut g = state_gate();
        assert!(!g.on_silence(), "no stale notice before the first state");
        assert_eq!(g.on_state(&state(0)), StateVerdict::Answer);
        assert_eq!(g.on_state(&state(1)), StateVerdict::Answer);
        assert_eq!(g.on_state(&state(1)), StateVerdict::Ignore);
        assert_eq!(g.on_state(&state(0)), StateVerdict::Ignore, "lower without a stale spell: a replay");
        let mut bad = state(2);
        bad.theta_rad = f64::NAN;
        assert_eq!(g.on_state(&bad), StateVerdict::AnswerSafe(StateFault::NonFinite));
        assert_eq!(g.on_state(&state(2)), StateVerdict::Ignore, "its seq was answered");
        assert!((g.last_t_sim_s() - 1e-4).abs() < 1e-15, "the last good state's time");
        let mut end = state(3);
        end.flags = Flags::END_OF_RUN;
        assert_eq!(g.on_state(&end), StateVerdict::EndOfRun);
    }

    #[test]
    fn silence_is_reported_once_and_a_lower_seq_after_it_is_a_restart() {
        let mut g = state_gate();
        g.on_state(&state(0));
        g.on_state(&state(9));
        assert!(g.on_silence());
        assert!(!g.on_silence(), "once per spell");
        assert!(g.is_stale());
        assert_eq!(g.on_state(&state(0)), StateVerdict::Restarted { previous_seq: 9 });
        assert!(!g.is_stale());
        assert_eq!(g.on_state(&state(1)), StateVerdict::Answer);
        // After a spell, a state that simply goes on is answered as usual.
        assert!(g.on_silence());
        assert_eq!(g.on_state(&state(2)), StateVerdict::Answer);
    }

    #[test]
    fn a_skipped_state_is_judged_against_the_last_answered() {
        let mut g = state_gate();
        g.on_state(&state(5));
        assert!(g.is_invalid(&state(5)) && !g.is_invalid(&state(6)));
    }
}
