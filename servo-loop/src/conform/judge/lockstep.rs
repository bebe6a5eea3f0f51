//! The judge of a `conform --mode lockstep` run (**contract**): the lockstep rules. The driver
//! publishes state k, waits for the command answering it, applies that command for the whole
//! period, and only then publishes k + 1; no answer within
//! [`LOCKSTEP_ANSWER_TIMEOUT`] means the controller is gone: zero volts, an
//! END_OF_RUN state, exit code 1.
//!
//! The launcher answers every state at once, except the answers at [`HOLD_AT`], which it holds
//! back [`HOLD_BACK`] (a driver that does not wait shows itself by publishing meanwhile), then
//! stops answering altogether; what it saw is a [`Record`] and a [`LockstepRecord`].

use super::profile::{PhaseKind, FOLLOW_V};
use super::realtime::{close, expected_v, Judge};
use super::record::{Record, Sent};
use super::report::{fmt_ns, ConformReport, Verdict, CHECKS};
use crate::child::describe;
use common::sample::{Flags, LAYOUT_VERSION, NONE};
use common::timeouts::LOCKSTEP_ANSWER_TIMEOUT;
use std::process::ExitStatus;
use std::time::Duration;

/// The offsets (from the first state) whose answers conform holds back, all in the warm-up. Each
/// is held at the first state *at or after* its offset, so a driver whose states jump past an
/// offset (a start-up stall, a driver that does not wait) is still held back three times.
pub const HOLD_AT: [u64; 3] = [10, 50, 90];
/// How long each of them is held back.
pub const HOLD_BACK: Duration = Duration::from_millis(20);
/// An answer held back, and the first state published while it was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hold {
    /// The state whose answer was held back.
    pub seq: u64,
    /// A later state seen while it was, if any: the driver did not wait.
    pub early: Option<u64>,
}

/// What the driver did once conform stopped answering.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// The profile was not finished (the run was cut short).
    NotReached,
    /// The driver exited, this long after the last answer.
    Exited {
        /// Its exit status.
        status: ExitStatus,
        /// How long after the last answer.
        after: Duration,
    },
    /// Attached: the END_OF_RUN state came this long after the last answer.
    EndedAttached {
        /// How long after the last answer.
        after: Duration,
    },
    /// Still running (and no END_OF_RUN) this long after the last answer.
    StillRunning {
        /// How long conform waited.
        after: Duration,
    },
}

/// What the lockstep run recorded beyond the states and commands.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LockstepRecord {
    /// The answers held back.
    pub holds: Vec<Hold>,
    /// The end.
    pub ending: Ending,
    /// Wall time from the first state to the last answer (ns).
    pub answering_ns: u64,
}

/// Judges a lockstep record; sets every check but `start` and `layout`/`handshake` (which the
/// realtime analysis shares) and `shutdown`.
///
/// One pass over the record, check by check in the report's order; every check reads the same
/// phases, so splitting it would scatter the rules over helpers that each need the whole record.
pub fn analyse(judge: &Judge<'_>, record: &Record, lockstep: &LockstepRecord, report: &mut ConformReport) {
    let states = &record.states;
    let Some(first) = states.first() else { return };
    let base = first.state.seq;
    let dt = judge.scenario.dt_s();
    let cut = record.cut_short.clone().unwrap_or_else(|| "the run ended".to_owned());
    let finished = lockstep.ending != Ending::NotReached;

    // seq: every state the one after the last, on the sim-time grid, no overruns.
    let jump = states.windows(2).find(|p| p[1].state.seq != p[0].state.seq + 1);
    let overrun = states.iter().find(|s| s.state.flags.contains(Flags::OVERRUN));
    let off_grid = states.iter().find(|s| {
        let t = s.state.seq as f64 * dt;
        (s.state.t_sim_s - t).abs() > 1e-9 * t.abs().max(1.0)
    });
    match (jump, overrun, off_grid) {
        (Some(p), _, _) => report.fail(
            "seq",
            format!(
                "state {} after {}: lockstep advances exactly one period per answer",
                p[1].state.seq, p[0].state.seq
            ),
        ),
        (_, Some(s), _) => report
            .fail("seq", format!("state {} carries OVERRUN: lockstep has no clock to overrun", s.state.seq)),
        (_, _, Some(s)) => report.fail(
            "seq",
            format!(
                "state {} has t_sim_s = {} s, not seq·dt = {} s",
                s.state.seq,
                s.state.t_sim_s,
                s.state.seq as f64 * dt
            ),
        ),
        (None, None, None) => {
            report.pass("seq", format!("{} states, each seq + 1, t_sim_s = seq·dt, no OVERRUN", states.len()))
        }
    }

    // period: it advances only on an answer.
    let early = lockstep.holds.iter().find_map(|h| h.early.map(|e| (h.seq, e)));
    let deadline = states.iter().find(|s| s.state.t_deadline_ns != 0);
    match (lockstep.holds.len(), early, deadline) {
        (0, _, _) => report.fail("period", format!("not reached: {cut} at seq {}", states.last().map_or(base, |s| s.state.seq))),
        (_, Some((held, e)), _) => report.fail(
            "period",
            format!(
                "state {e} was published while the answer to state {held} was held back {HOLD_BACK:?}: a lockstep driver waits for it"
            ),
        ),
        (_, _, Some(s)) => report.fail(
            "period",
            format!("state {} has t_deadline_ns = {}: lockstep states carry 0 (there is no wall-clock grid)", s.state.seq, s.state.t_deadline_ns),
        ),
        (n, None, None) => {
            // The pace, the holds aside: a round trip through conform and the driver.
            let held_ns = n as f64 * HOLD_BACK.as_nanos() as f64;
            let step_ns = (lockstep.answering_ns as f64 - held_ns).max(0.0) / record.sent.len().max(1) as f64;
            report.pass(
                "period",
                format!(
                    "advances only on an answer: {n} answers held back {HOLD_BACK:?}, no state meanwhile; t_deadline_ns = 0; {} a period (the holds aside)",
                    fmt_ns(step_ns)
                ),
            );
        }
    }

    // follows commands: each valid answer to k is what state k + 1 reports, every time.
    let after = |seq: u64| states.iter().find(|s| s.state.seq == seq + 1);
    let last_follow = judge.profile.phase(PhaseKind::Follow(FOLLOW_V.len() - 1));
    if !finished && states.last().is_none_or(|s| s.state.seq < base + last_follow.end() + 1) {
        report.fail("follows commands", format!("not reached: {cut}"));
    } else {
        // A drive not enabled at either end of the period takes no command (the `drive state`
        // check judges those periods: 0 V, no command named).
        let not_enabled = |seq: u64| {
            states.iter().find(|s| s.state.seq == seq).is_some_and(|s| !s.state.drive_state().is_enabled())
        };
        let valid: Vec<&Sent> = record
            .sent
            .iter()
            .filter(|c| c.valid && !not_enabled(c.seq) && !not_enabled(c.seq + 1))
            .collect();
        let wrong = valid.iter().find_map(|c| {
            let expected = expected_v(judge.scenario, c.u_v);
            match after(c.seq) {
                None => Some(format!("no state followed the answer to state {}", c.seq)),
                Some(s) if s.state.cmd_seq_applied != c.seq => Some(format!(
                    "state {} reports cmd_seq_applied = {}, not {} (the answer to the state before it)",
                    s.state.seq,
                    seq_text(s.state.cmd_seq_applied),
                    c.seq
                )),
                Some(s) if !close(s.state.u_applied_v, expected, judge.tolerance_v) => Some(format!(
                    "state {} reports u_applied_v = {} V for command {} of {:+} V (expected {expected:+} V ± {} V)",
                    s.state.seq, s.state.u_applied_v, c.seq, c.u_v, judge.tolerance_v
                )),
                Some(_) => None,
            }
        });
        match wrong {
            None => report.pass(
                "follows commands",
                format!(
                    "each of the {} valid answers is applied for the period after it: the next state names it and reports its voltage",
                    valid.len()
                ),
            ),
            Some(w) => report.fail("follows commands", w),
        }
    }

    // watchdog: the lockstep one, the controller-gone timeout.
    let end_u = record.end_of_run.map(|e| e.state.u_applied_v);
    let zero_end = end_u.is_some_and(|u| close(u, 0.0, judge.tolerance_v));
    let end_seq = record.end_seq_fault(true);
    let rule = format!("no answer for {LOCKSTEP_ANSWER_TIMEOUT:?} must end the run with 0 V and exit code 1");
    match lockstep.ending {
        Ending::NotReached => report.fail("watchdog", format!("not reached: {cut}")),
        Ending::StillRunning { after } => {
            report.fail("watchdog", format!("still running {after:.1?} after the last answer (killed): {rule}"))
        }
        Ending::Exited { status, after } if status.code() != Some(1) => {
            report.fail("watchdog", format!("{} {after:.1?} after the last answer: {rule}", describe(status)))
        }
        Ending::Exited { after, .. } | Ending::EndedAttached { after } if !zero_end => report.fail(
            "watchdog",
            match end_u {
                None => format!("gave up {after:.1?} after the last answer without an END_OF_RUN state: {rule}"),
                Some(u) => format!("the END_OF_RUN state reports u_applied_v = {u} V: {rule}"),
            },
        ),
        Ending::Exited { .. } | Ending::EndedAttached { .. } if end_seq.is_some() => {
            report.fail("watchdog", end_seq.unwrap_or_default())
        }
        Ending::Exited { after, .. } => report.pass(
            "watchdog",
            format!("no answer after the profile: END_OF_RUN with 0 V and exit code 1 after {after:.1?}"),
        ),
        Ending::EndedAttached { after } => report.pass(
            "watchdog",
            format!("no answer after the profile: END_OF_RUN with 0 V after {after:.1?} (attached: exit code not seen)"),
        ),
    }

    report.set(
        "resumes",
        Verdict::Skip,
        "lockstep: no pause to resume from (the driver waits for every answer)",
    );

    // invalid commands: an invalid answer to k is zero volts for period k.
    let invalid: Vec<&Sent> = record.sent.iter().filter(|c| !c.valid).collect();
    if invalid.is_empty() {
        report.fail("invalid commands", format!("not reached: {cut}"));
    } else {
        let mut flagged = 0;
        let wrong = invalid.iter().find_map(|c| {
            let s = after(c.seq)?;
            flagged += usize::from(s.state.flags.contains(Flags::INVALID_COMMAND));
            if s.state.cmd_seq_applied == c.seq {
                Some(format!("state {} reports it applied invalid command {} (u_v = {} V)", s.state.seq, c.seq, c.u_v))
            } else if !close(s.state.u_applied_v, 0.0, judge.tolerance_v) {
                Some(format!(
                    "state {} reports u_applied_v = {} V after an invalid answer to state {}: the period must be at 0 V",
                    s.state.seq, s.state.u_applied_v, c.seq
                ))
            } else {
                None
            }
        });
        match wrong {
            Some(w) => report.fail("invalid commands", w),
            None => report.pass(
                "invalid commands",
                format!(
                    "NaN, +Inf, 1e6 V and layout {} answers never applied: 0 V for each of their {} periods; INVALID_COMMAND flagged {flagged} times{}",
                    LAYOUT_VERSION + 1,
                    invalid.len(),
                    if flagged == invalid.len() { "" } else { " (recommended every time)" }
                ),
            ),
        }
    }
    super::realtime::drive_state_check(judge, states, report);
    debug_assert!(report.checks.iter().all(|c| CHECKS.contains(&c.name)));
}

/// The `shutdown` line of a lockstep run (always skipped: SIGTERM is checked in realtime).
pub fn shutdown_detail(record: &Record, lockstep: &LockstepRecord) -> String {
    match (&record.end_of_run, lockstep.ending) {
        (Some(end), Ending::NotReached) => {
            format!("the driver ended its run by itself (END_OF_RUN at seq {})", end.state.seq)
        }
        _ => "lockstep: the run ends by the controller-gone rule (watchdog); SIGTERM is checked in realtime"
            .to_owned(),
    }
}

fn seq_text(seq: u64) -> String {
    if seq == NONE {
        "none".to_owned()
    } else {
        seq.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::super::realtime::layout_and_handshake;
    use super::super::realtime::tests::Fixture;
    use super::super::record::Seen;
    use super::*;
    use common::cli::Mode;
    use common::sample::StateSample;
    use std::os::unix::process::ExitStatusExt;

    /// How a synthetic lockstep driver goes wrong.
    #[derive(Clone, Copy, PartialEq)]
    enum Fault {
        None,
        /// Applies each answer one period late.
        OnePeriodLate,
        /// Applies invalid answers.
        AppliesInvalid,
        /// Publishes while an answer is held back.
        DoesNotWait,
        /// Exits with code 0 when the controller is gone.
        ExitsZero,
        /// Gives the END_OF_RUN state the seq of the last state it published.
        EndRepeatsSeq,
        /// Gives the END_OF_RUN state a seq two past the last state (a period never published).
        EndSkipsSeq,
    }

    /// A synthetic lockstep driver answered by the profile, then left without answers.
    fn simulate(fault: Fault) -> (Fixture, Record, LockstepRecord) {
        let plan = Fixture::new(Mode::Lockstep);
        let mut record = Record::default();
        let mut holds = Vec::new();
        let (mut u, mut cmd_seq) = (0.0, NONE);
        let mut late: Option<(f64, u64)> = None;
        let total = plan.profile.total_periods();
        for k in 0..=total {
            let state = StateSample {
                seq: k,
                t_sim_s: k as f64 * 1e-4,
                u_applied_v: u,
                cmd_seq_applied: cmd_seq,
                ..StateSample::zeroed()
            };
            record.states.push(Seen { state, rx_ns: 1_000 + k * 10_000 });
            if HOLD_AT.contains(&k) {
                holds.push(Hold { seq: k, early: (fault == Fault::DoesNotWait).then_some(k + 1) });
            }
            let Some((v, layout)) = plan.profile.command_at(k) else { continue };
            let valid = plan.valid(v, layout);
            record.sent.push(Sent { seq: k, u_v: v, valid, drive_not_enabled: false });
            let next = if valid || fault == Fault::AppliesInvalid { (v, k) } else { (0.0, NONE) };
            (u, cmd_seq) = match fault {
                Fault::OnePeriodLate => late.replace(next).unwrap_or((0.0, NONE)),
                _ => next,
            };
        }
        let end = StateSample {
            seq: match fault {
                Fault::EndRepeatsSeq => total,
                Fault::EndSkipsSeq => total + 2,
                _ => total + 1,
            },
            flags: Flags::END_OF_RUN | Flags::SAFE_OUTPUT,
            cmd_seq_applied: NONE,
            ..StateSample::zeroed()
        };
        record.end_of_run = Some(Seen { state: end, rx_ns: 0 });
        let code = if fault == Fault::ExitsZero { 0 } else { 1 };
        let ending =
            Ending::Exited { status: ExitStatus::from_raw(code << 8), after: Duration::from_secs(5) };
        (plan, record, LockstepRecord { holds, ending, answering_ns: 50_000_000 })
    }

    fn failed(fault: Fault) -> (Vec<&'static str>, ConformReport) {
        let (plan, record, lockstep) = simulate(fault);
        let mut report = ConformReport::default();
        layout_and_handshake(&record.states, true, &mut report);
        analyse(&plan.judge(), &record, &lockstep, &mut report);
        (report.failed().map(|c| c.name).collect(), report)
    }

    #[test]
    fn a_good_lockstep_driver_passes_every_analysed_check() {
        let (failed, report) = failed(Fault::None);
        assert!(failed.is_empty(), "{report}");
        assert_eq!(report.checks.len(), 9, "{report}");
        assert_eq!(report.get("resumes").unwrap().verdict, Verdict::Skip);
        assert!(report.get("watchdog").unwrap().detail.contains("exit code 1"), "{report}");
    }

    #[test]
    fn each_broken_lockstep_rule_fails_its_own_check() {
        for (fault, checks) in [
            // A period late, it also holds the last valid voltage over the first invalid answer.
            (Fault::OnePeriodLate, &["follows commands", "invalid commands"][..]),
            (Fault::AppliesInvalid, &["invalid commands"]),
            (Fault::DoesNotWait, &["period"]),
            (Fault::ExitsZero, &["watchdog"]),
            (Fault::EndRepeatsSeq, &["watchdog"]),
            (Fault::EndSkipsSeq, &["watchdog"]),
        ] {
            let (failed, report) = failed(fault);
            assert_eq!(failed, checks, "{report}");
        }
        let (_, report) = failed(Fault::OnePeriodLate);
        assert!(
            report.get("follows commands").unwrap().detail.contains("the answer to the state before it"),
            "{report}"
        );
    }

    #[test]
    fn a_driver_that_never_gives_up_fails_the_watchdog() {
        let (plan, record, mut lockstep) = simulate(Fault::None);
        lockstep.ending = Ending::StillRunning { after: Duration::from_secs(10) };
        let mut report = ConformReport::default();
        analyse(&plan.judge(), &record, &lockstep, &mut report);
        let w = report.get("watchdog").unwrap();
        assert_eq!(w.verdict, Verdict::Fail, "{report}");
        assert!(w.detail.contains("still running"), "{report}");
    }
}
