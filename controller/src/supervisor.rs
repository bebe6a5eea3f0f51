//! Everything the controller decides per state, without IPC or a clock: the contract's
//! controller-side rules ([`common::gate::StateGate`]: replays, invalid states, a restarted
//! driver, silence), the law, the divergence check and reset, and the recovery after it.
//!
//! The process ([`crate::process`]) only waits, receives, stamps the times and publishes what
//! [`Supervisor`] answers; anything that replays recorded states through it gets the same
//! commands, bit for bit.

use crate::recovery::Recovery;
use crate::{diverged, respond, ControlLaw, Law, Observer};
use common::config::Scenario;
use common::gate::{StateGate, StateVerdict};
use common::sample::{CommandSample, Flags, StateSample, NONE};
use common::trajectory::Trajectory;

/// What the controller counts over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ControllerCounters {
    /// States answered with a command.
    pub answered: u64,
    /// States skipped because a newer one was already waiting (the controller fell behind).
    pub skipped: u64,
    /// States rejected (wrong layout, non-finite, out of range, `seq` not increasing), each
    /// answered by a safe command when its `seq` is new.
    pub rejected: u64,
    /// Times no state came within the watchdog limit (a safe command was published).
    pub stale_trips: u64,
    /// Times the driver restarted (`seq` started again after a stale spell).
    pub driver_restarts: u64,
    /// Times the law diverged and was reset (each such state answered with zero volts).
    pub law_resets: u64,
}

/// What to do with one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reply {
    /// Publish this command (its two timestamps are the caller's to fill in).
    Send(CommandSample),
    /// Publish nothing: a replayed state.
    Nothing,
    /// The driver's end of run: finish.
    Finish,
}

/// The controller's decisions, state by state. See the module docs.
#[derive(Debug, Clone)]
pub struct Supervisor<L = Law> {
    gate: StateGate,
    law: L,
    observer: Observer,
    recovery: Recovery,
    trajectory: Trajectory,
    /// θd at the last state the law was stepped on, `None` if the last answer was not the
    /// law's (an invalid state): an offline recorder takes it instead of evaluating it again.
    theta_d_rad: Option<f64>,
    counters: ControllerCounters,
}

impl Supervisor {
    /// The scenario's law, with a fresh gate and recovery.
    pub fn new(scenario: &Scenario) -> Self {
        Self::with_law(scenario, Law::new(scenario.controller(), scenario.dt_s()))
    }
}

impl<L: ControlLaw> Supervisor<L> {
    /// Another law (the gate, limits and recovery of `scenario`).
    pub fn with_law(scenario: &Scenario, law: L) -> Self {
        Self {
            gate: StateGate::new(*scenario.limits()),
            law,
            observer: Observer::of(scenario),
            recovery: Recovery::new(scenario.controller(), scenario.dt_s()),
            trajectory: *scenario.reference(),
            theta_d_rad: None,
            counters: ControllerCounters::default(),
        }
    }

    /// The answer to `state`, the newest received. No allocation, no system call.
    #[inline]
    pub fn on_state(&mut self, state: &StateSample) -> Reply {
        self.theta_d_rad = None;
        let verdict = self.gate.on_state(state);
        match verdict {
            StateVerdict::EndOfRun => return Reply::Finish,
            StateVerdict::Ignore => {
                self.counters.rejected += 1;
                return Reply::Nothing;
            }
            StateVerdict::AnswerSafe(_) => {
                // Answered, so the driver is not left waiting, with zero volts and no learning.
                self.counters.rejected += 1;
                // Zero volts is zero torque: what the observer's model is driven by from here.
                self.observer.on_output(state.seq, 0.0);
                return Reply::Send(safe_command(state.seq, self.gate.last_t_sim_s(), Flags::INVALID_STATE));
            }
            StateVerdict::Restarted { .. } => self.counters.driver_restarts += 1,
            StateVerdict::Answer => {}
        }
        self.counters.answered += 1;
        let estimate = self.observer.update(state, &self.law.estimates());
        let adapt = self.recovery.adapt(&self.trajectory, state.t_sim_s, &estimate);
        let reference = self.trajectory.at(state.t_sim_s);
        self.theta_d_rad = Some(reference.theta_rad);
        let mut cmd = respond(&mut self.law, &mut self.observer, &reference, state, &estimate, adapt);
        if diverged(cmd.u_v, &self.law.estimates()) {
            // Neither send nor keep what a diverged law computed: zero volts for this state,
            // and the estimates start over — frozen until the error is back where the law is
            // stable, or it would diverge again at once.
            self.law.reset();
            self.recovery.on_reset();
            self.counters.law_resets += 1;
            self.observer.on_output(state.seq, 0.0);
            return Reply::Send(safe_command(state.seq, state.t_sim_s, Flags::LAW_RESET));
        }
        cmd.flags.remove(Flags::SAFE_OUTPUT);
        Reply::Send(cmd)
    }

    /// `older` was received in the same drain as a newer state, and is skipped.
    #[inline]
    pub fn on_skipped(&mut self, older: &StateSample) {
        if self.gate.is_invalid(older) {
            self.counters.rejected += 1;
        } else {
            self.counters.skipped += 1;
        }
    }

    /// No state within the stale limit: once per spell, after a first state, the safe command
    /// that says so (`seq` NONE, which no driver takes as fresh; the driver's own watchdog
    /// makes its output safe, and the monitor counts it).
    #[inline]
    pub fn on_silence(&mut self) -> Option<CommandSample> {
        if !self.gate.on_silence() {
            return None;
        }
        self.counters.stale_trips += 1;
        Some(safe_command(NONE, self.gate.last_t_sim_s(), Flags::STALE_STATE))
    }

    /// Whether the states have stopped (after [`Self::on_silence`], until the next state).
    pub const fn is_stale(&self) -> bool {
        self.gate.is_stale()
    }

    /// θd (rad) at the last state's sim time, when [`Self::on_state`] stepped the law on it:
    /// bit for bit what `Trajectory::theta_at` gives a recorder for the same state.
    pub const fn theta_d_rad(&self) -> Option<f64> {
        self.theta_d_rad
    }

    /// What was counted so far.
    pub const fn counters(&self) -> &ControllerCounters {
        &self.counters
    }

    /// The law, as stepped so far.
    pub const fn law(&self) -> &L {
        &self.law
    }
}

/// A zero-volt command flagged `SAFE_OUTPUT | ADAPTATION_FROZEN | why`, timestamps 0.
pub const fn safe_command(seq: u64, t_sim_s: f64, why: Flags) -> CommandSample {
    CommandSample {
        seq,
        t_sim_s,
        flags: why.union(Flags::SAFE_OUTPUT).union(Flags::ADAPTATION_FROZEN),
        ..CommandSample::zeroed()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        Scenario::builtin("paper-adaptive").expect("a built-in")
    }

    fn state_at(scenario: &Scenario, seq: u64) -> StateSample {
        StateSample { seq, t_sim_s: scenario.t_of_step(seq), ..StateSample::zeroed() }
    }

    fn sent(reply: Reply) -> CommandSample {
        match reply {
            Reply::Send(c) => c,
            other => panic!("expected a command, got {other:?}"),
        }
    }

    #[test]
    fn a_valid_state_gets_the_laws_command() {
        let sc = scenario();
        let mut sup = Supervisor::new(&sc);
        let mut law = Law::new(sc.controller(), sc.dt_s());
        let mut observer = Observer::of(&sc);
        let s = state_at(&sc, 0);
        let estimate = observer.update(&s, &law.estimates());
        let reference = sc.reference().at(s.t_sim_s);
        let want = respond(&mut law, &mut observer, &reference, &s, &estimate, true);
        assert_eq!(sent(sup.on_state(&s)), want);
        assert_eq!(sup.counters().answered, 1);
        assert_eq!(sup.theta_d_rad(), Some(reference.theta_rad));
    }

    #[test]
    fn replays_invalid_states_and_silence_follow_the_gate() {
        let sc = scenario();
        let mut sup = Supervisor::new(&sc);
        assert_eq!(sup.on_silence(), None, "nothing to hold before the first state");
        sent(sup.on_state(&state_at(&sc, 0)));
        assert_eq!(sup.on_state(&state_at(&sc, 0)), Reply::Nothing);
        let mut bad = state_at(&sc, 1);
        bad.omega_rad_s = f64::INFINITY;
        let c = sent(sup.on_state(&bad));
        assert_eq!((c.seq, c.u_v), (1, 0.0));
        assert!(c.flags.contains(Flags::INVALID_STATE | Flags::SAFE_OUTPUT | Flags::ADAPTATION_FROZEN));
        let stale = sup.on_silence().expect("a stale notice");
        assert_eq!((stale.seq, stale.flags.contains(Flags::STALE_STATE)), (NONE, true));
        assert_eq!(sup.on_silence(), None, "once per spell");
        sent(sup.on_state(&state_at(&sc, 0)));
        let mut end = state_at(&sc, 1);
        end.flags = Flags::END_OF_RUN;
        assert_eq!(sup.on_state(&end), Reply::Finish);
        let n = *sup.counters();
        assert_eq!((n.answered, n.rejected, n.stale_trips, n.driver_restarts), (2, 2, 1, 1));
    }

    /// A law whose output is NaN until reset, then 1 V.
    #[derive(Debug, Default)]
    struct Diverging {
        resets: u32,
    }

    impl ControlLaw for Diverging {
        fn step(&mut self, _: &crate::LawInput, _: bool) -> crate::LawOutput {
            let u_v = if self.resets == 0 { f64::NAN } else { 1.0 };
            let used = crate::Estimates::default();
            crate::LawOutput {
                u_v,
                w_v: u_v,
                e_rad: 0.0,
                s_rad_s: 0.0,
                pd_v: 0.0,
                model_v: 0.0,
                robust_v: 0.0,
                used,
            }
        }
        fn estimates(&self) -> crate::Estimates {
            crate::Estimates::default()
        }
        fn reset(&mut self) {
            self.resets += 1;
        }
    }

    #[test]
    fn a_diverged_law_is_answered_with_zero_volts_and_reset() {
        let sc = scenario();
        let mut sup = Supervisor::with_law(&sc, Diverging::default());
        let c = sent(sup.on_state(&state_at(&sc, 0)));
        assert!(c.flags.contains(Flags::LAW_RESET | Flags::SAFE_OUTPUT) && c.u_v == 0.0, "{c:?}");
        assert_eq!((sup.law().resets, sup.counters().law_resets), (1, 1));
        let c = sent(sup.on_state(&state_at(&sc, 1)));
        assert!(c.u_v == 1.0 && !c.flags.intersects(Flags::LAW_RESET | Flags::SAFE_OUTPUT), "{c:?}");
    }
}
