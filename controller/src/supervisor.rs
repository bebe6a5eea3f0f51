//! Everything the controller decides per state, without IPC or a clock: the contract's
//! controller-side rules ([`common::gate::StateGate`]: replays, invalid states, a restarted
//! driver, silence), the law, the divergence check and reset, and the recovery after it.
//!
//! The process ([`crate::process`]) only waits, receives, stamps the times and publishes what
//! [`Supervisor`] answers; anything that replays recorded states through it gets the same
//! commands, bit for bit.
//!
//! **A drive that is not enabled** (a state with a drive bit, `Flags::DRIVE_NOT_ENABLED`:
//! disabled, quick stop, fault) is answered with 0 V, flagged `SAFE_OUTPUT |
//! ADAPTATION_FROZEN` and the state's own drive bits (why it is 0 V). The law is stepped with
//! adaptation off, only for the record of what it sees (e, s, θ̂, the estimates it holds): the
//! estimates do not move — adapting against an amplifier that puts out nothing would wind
//! them up, as the paper's gradient laws integrate s_Δ — and the observer is told the drive
//! put out nothing. When the drive is enabled again the law **resumes**: the estimates are
//! the ones it held, the reference is the scenario's at the state's own time (not re-planned
//! from where the motor stopped: the record's e is against the same θd), and there is no
//! history to kick — the PD and robust terms are of the present error only (ė from the
//! observer, which ran through the window), and no integrator was left running. Adaptation
//! itself resumes as after a law reset ([`Recovery`]): at once if the error metric is inside
//! the range where the forward-Euler d̂ law is stable, else once the PD, model and robust
//! terms have brought it back there — the motor coasted while θd moved on, and a large
//! error on the first enabled step would otherwise make the d̂ law diverge.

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
    /// States of a drive that was not enabled (each answered with zero volts, no adaptation).
    pub drive_not_enabled: u64,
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
        if state.flags.intersects(Flags::DRIVE_NOT_ENABLED) {
            return Reply::Send(self.drive_not_enabled(state));
        }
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

    /// The answer to a valid state of a drive that is not enabled: see the module docs.
    #[inline]
    fn drive_not_enabled(&mut self, state: &StateSample) -> CommandSample {
        self.counters.drive_not_enabled += 1;
        let estimate = self.observer.update(state, &self.law.estimates());
        let reference = self.trajectory.at(state.t_sim_s);
        self.theta_d_rad = Some(reference.theta_rad);
        // Stepped frozen, for the record only (e, s, the estimates it holds); its output is
        // not sent, and the observer is told the drive put out nothing.
        let seen = respond(&mut self.law, &mut self.observer, &reference, state, &estimate, false);
        self.observer.on_output(state.seq, 0.0);
        // Enabled again, adaptation waits for the error to be where the d̂ law is stable.
        self.recovery.on_reset();
        let why = state.flags.intersection(Flags::DRIVE_NOT_ENABLED);
        CommandSample {
            e_rad: seen.e_rad,
            s_rad_s: seen.s_rad_s,
            j_hat: seen.j_hat,
            b_hat: seen.b_hat,
            d_plus_hat_v: seen.d_plus_hat_v,
            d_minus_hat_v: seen.d_minus_hat_v,
            theta_hat_rad: seen.theta_hat_rad,
            omega_hat_rad_s: seen.omega_hat_rad_s,
            disturbance_hat_v: seen.disturbance_hat_v,
            ..safe_command(state.seq, state.t_sim_s, why)
        }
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

    /// A state 0.1 rad behind the reference, moving with it: the law adapts on it.
    fn lagging(scenario: &Scenario, seq: u64, drive: common::sample::DriveState) -> StateSample {
        let t = scenario.t_of_step(seq);
        let r = scenario.reference().at(t);
        StateSample {
            seq,
            t_sim_s: t,
            theta_rad: r.theta_rad - 0.1,
            omega_rad_s: r.omega_rad_s,
            flags: drive.flags(),
            drive_error_code: drive.error_code(),
            ..StateSample::zeroed()
        }
    }

    #[test]
    fn a_drive_not_enabled_gets_zero_volts_frozen_estimates_and_the_law_resumes() {
        use common::sample::DriveState;
        let sc = scenario();
        let mut sup = Supervisor::new(&sc);
        for k in 0..100 {
            let c = sent(sup.on_state(&lagging(&sc, k, DriveState::Enabled)));
            assert!(c.u_v != 0.0 && c.flags.is_empty(), "{c:?}");
        }
        let mut held = sup.law().estimates();
        assert_ne!(held, Law::new(sc.controller(), sc.dt_s()).estimates(), "it adapted before");
        let windows = [
            (DriveState::Fault { error_code: 0x7500 }, Flags::DRIVE_FAULT),
            (DriveState::Disabled, Flags::DRIVE_DISABLED),
            (DriveState::QuickStop, Flags::DRIVE_QUICK_STOP),
        ];
        for (i, (drive, bit)) in windows.into_iter().enumerate() {
            let from = 100 + 100 * i as u64;
            for k in from..from + 50 {
                let c = sent(sup.on_state(&lagging(&sc, k, drive)));
                assert_eq!((c.seq, c.u_v, c.w_v), (k, 0.0, 0.0));
                assert_eq!(c.flags, bit | Flags::SAFE_OUTPUT | Flags::ADAPTATION_FROZEN, "says why: {c:?}");
                // Bit for bit: what it holds, and what the record shows it holds.
                assert_eq!(sup.law().estimates(), held);
                assert_eq!(
                    (c.j_hat, c.b_hat, c.d_plus_hat_v, c.d_minus_hat_v),
                    (held.j_hat, held.b_hat, held.d_plus_hat_v, held.d_minus_hat_v)
                );
                assert!((c.e_rad - 0.1).abs() < 1e-12, "the error it sees is recorded: {c:?}");
            }
            // Enabled again: the law's own answer at once, from the estimates it held, and
            // (the error being small) adaptation at once.
            let k = from + 50;
            let c = sent(sup.on_state(&lagging(&sc, k, DriveState::Enabled)));
            assert!(c.u_v != 0.0 && c.flags.is_empty(), "resumed: {c:?}");
            assert_eq!((c.j_hat, c.b_hat, c.d_plus_hat_v), (held.j_hat, held.b_hat, held.d_plus_hat_v));
            assert_ne!(sup.law().estimates(), held, "adapting again");
            for k in k + 1..from + 100 {
                sent(sup.on_state(&lagging(&sc, k, DriveState::Enabled)));
            }
            held = sup.law().estimates();
        }
        assert_eq!(sup.counters().drive_not_enabled, 150);
    }

    /// After a long window the motor is far off the reference: the law's output resumes at once,
    /// adaptation only once the error metric is back where the d̂ law is stable (or it would
    /// diverge), with the estimates it held.
    #[test]
    fn far_off_after_a_window_adaptation_waits_until_the_error_is_back_in_range() {
        use common::sample::DriveState;
        let sc = scenario();
        let mut sup = Supervisor::new(&sc);
        for k in 0..100 {
            sent(sup.on_state(&lagging(&sc, k, DriveState::Enabled)));
        }
        sent(sup.on_state(&lagging(&sc, 100, DriveState::Disabled)));
        let held = sup.law().estimates();
        // 6 rad behind: s = 60 rad/s, beyond the Euler limit of 40 (resumes below 20).
        let mut far = lagging(&sc, 101, DriveState::Enabled);
        far.theta_rad -= 5.9;
        let c = sent(sup.on_state(&far));
        assert!(c.u_v != 0.0 && c.flags == Flags::ADAPTATION_FROZEN, "the law acts, frozen: {c:?}");
        assert_eq!(sup.law().estimates(), held);
        let c = sent(sup.on_state(&lagging(&sc, 102, DriveState::Enabled)));
        assert!(c.flags.is_empty(), "back in range: adapting: {c:?}");
        assert_ne!(sup.law().estimates(), held);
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
