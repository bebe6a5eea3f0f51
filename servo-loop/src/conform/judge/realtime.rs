//! The judge of the realtime run (**contract**): pure functions of the [`Record`], one per
//! check, each resting on what the states report (`cmd_seq_applied`, `u_applied_v`, `flags`).
//! Where a check rests on a contract rule it asks the rule's one definition: the watchdog
//! deadline is [`first_stale_period`], the [`CommandGate`]'s rule, command validity was decided by
//! [`common::validate::is_valid_command`] when the command was sent ([`Sent::valid`]).
//!
//! [`CommandGate`]: common::gate::CommandGate

use super::profile::{Phase, PhaseKind, Profile, FOLLOW_V, RESUME_V};
use super::record::{Record, Seen, Sent};
use super::report::{fmt_ns, ordinal, ConformReport, Verdict};
use common::config::Scenario;
use common::gate::first_stale_period;
use common::sample::{DriveState, Flags, LAYOUT_VERSION, NONE};

/// What the judge knows of a run besides its [`Record`]: the scenario the driver ran, the
/// profile it was driven through and how close a reported voltage must be.
#[derive(Debug, Clone, Copy)]
pub struct Judge<'a> {
    /// The scenario the driver runs.
    pub scenario: &'a Scenario,
    /// The profile conform drove.
    pub profile: &'a Profile,
    /// The tolerance on `u_applied_v` (V; at least 2 % of the expected voltage is allowed too).
    pub tolerance_v: f64,
}

/// The voltage an amplifier reports for a command of `u_v`: the scenario's saturation.
pub fn expected_v(scenario: &Scenario, u_v: f64) -> f64 {
    common::deadzone::saturate(u_v, scenario.amplifier().u_max_v)
}

/// Whether a reported voltage is the expected one: within the tolerance, or 2 % of it.
pub fn close(reported: f64, expected: f64, tolerance_v: f64) -> bool {
    (reported - expected).abs() <= tolerance_v.max(0.02 * expected.abs())
}

/// Judges the record; sets every check but `start` and `shutdown`.
///
/// One pass over the record, check by check in the report's order (see the lockstep
/// `analyse`: the same reason).
pub fn analyse(judge: &Judge<'_>, record: &Record, started_by_us: bool, report: &mut ConformReport) {
    let states = &record.states;
    let Some(first) = states.first() else {
        report.fail_rest("layout", "no state to check");
        return;
    };
    let base = first.state.seq;
    let reached = states.last().map_or(0, |s| s.state.seq - base.min(s.state.seq));
    let dt = judge.scenario.dt_s();
    let tol = judge.tolerance_v;
    let cut = record.cut_short.clone().unwrap_or_else(|| "the run ended".to_owned());

    layout_and_handshake(states, started_by_us, report);

    // seq
    let mut repeats = 0usize;
    let mut first_bad: Option<String> = None;
    let (mut gaps, mut unflagged, mut overruns) = (0u64, 0u64, 0usize);
    for pair in states.windows(2) {
        let (a, b) = (pair[0].state, pair[1].state);
        if b.seq <= a.seq {
            repeats += 1;
            first_bad.get_or_insert_with(|| format!("seq {} after {}", b.seq, a.seq));
            continue;
        }
        gaps += b.seq - a.seq - 1;
        if b.flags.contains(Flags::OVERRUN) {
            overruns += 1;
        } else {
            unflagged += b.seq - a.seq - 1;
        }
    }
    let unflagged = if unflagged > 0 {
        format!(", {unflagged} of them not flagged (lost in delivery, or overruns without OVERRUN)")
    } else {
        String::new()
    };
    let off_grid = states.iter().find(|s| {
        let t = s.state.seq as f64 * dt;
        (s.state.t_sim_s - t).abs() > 1e-9 * t.abs().max(1.0)
    });
    match (repeats, off_grid) {
        (0, None) => report.pass(
            "seq",
            format!(
                "{} states, strictly increasing, t_sim_s = seq·dt; {gaps} periods skipped in {overruns} overruns{unflagged}",
                states.len()
            ),
        ),
        (n, _) if n > 0 => report.fail("seq", format!("{n} states do not increase seq: first {}", first_bad.unwrap_or_default())),
        (_, Some(s)) => report.fail(
            "seq",
            format!("state {} has t_sim_s = {} s, not seq·dt = {} s", s.state.seq, s.state.t_sim_s, s.state.seq as f64 * dt),
        ),
        _ => {}
    }

    // period
    period_check(judge, states, report);

    // follows commands
    let sent_at = |seq: u64| record.sent.binary_search_by_key(&seq, |c| c.seq).ok().map(|i| record.sent[i]);
    let profile = judge.profile;
    let need = |kind| profile.phase(kind).end() + 1;
    let not_reached = format!("not reached: {cut} at seq {}", base + reached);
    if reached < need(PhaseKind::Follow(FOLLOW_V.len() - 1)) {
        report.fail("follows commands", not_reached.as_str());
    } else {
        let mut detail = Vec::new();
        let mut failure: Option<String> = None;
        for (i, &u) in FOLLOW_V.iter().enumerate() {
            let phase = profile.phase(PhaseKind::Follow(i));
            let r = follow_segment(states, &sent_at, base, phase, expected_v(judge.scenario, u), tol);
            detail.push(format!("{u:+} V: {:.0} %", 100.0 * r.coverage));
            if failure.is_none() {
                failure = r.failure;
            }
        }
        match failure {
            None => report.pass(
                "follows commands",
                format!(
                    "u_applied_v matches every applied command; share of answered states reporting their segment's command: {}",
                    detail.join(", ")
                ),
            ),
            Some(f) => report.fail("follows commands", f),
        }
    }

    // watchdog
    let pause = profile.phase(PhaseKind::Pause);
    if reached < pause.end() + 1 {
        report.fail("watchdog", not_reached.as_str());
    } else {
        match zero_after_last_command(judge, states, &record.sent, base, pause) {
            Ok(detail) => report.pass("watchdog", detail),
            Err(detail) => report.fail("watchdog", detail),
        }
    }

    // resumes
    let resume = profile.phase(PhaseKind::Resume);
    if reached < resume.end() + 1 {
        report.fail("resumes", not_reached.as_str());
    } else {
        let r = follow_segment(states, &sent_at, base, resume, expected_v(judge.scenario, RESUME_V), tol);
        let first = states.iter().find(|s| {
            s.state.seq > base + resume.start
                && sent_at(s.state.cmd_seq_applied).is_some_and(|c| c.u_v == RESUME_V)
        });
        match (r.failure, first) {
            (None, Some(f)) => report.pass(
                "resumes",
                format!(
                    "{RESUME_V:+} V in the {} state after commands came back; {:.0} % of the answered states report it",
                    ordinal(f.state.seq - (base + resume.start)),
                    100.0 * r.coverage
                ),
            ),
            (Some(f), _) => report.fail("resumes", f),
            (None, None) => report.fail("resumes", "no state reports a command sent after the pause"),
        }
    }

    // invalid commands
    let invalid = profile.phase(PhaseKind::Invalid);
    if reached < invalid.end() + 1 {
        report.fail("invalid commands", not_reached.as_str());
    } else {
        match invalid_check(judge, states, &record.sent, base, invalid) {
            Ok(detail) => report.pass("invalid commands", detail),
            Err(detail) => report.fail("invalid commands", detail),
        }
    }

    drive_state_check(judge, states, report);
}

/// The `drive state` check, both modes: what the states say of the drive is consistent (at
/// most one drive bit; `drive_error_code` not 0 with `DRIVE_FAULT`, 0 without; `_reserved` 0),
/// and a drive that is not enabled puts out nothing (`u_applied_v` 0, no command named). A
/// driver without a drive state machine passes by setting no drive bit ("enabled"). conform,
/// playing the controller, answered every state of a drive not enabled with 0 V.
pub fn drive_state_check(judge: &Judge<'_>, states: &[Seen], report: &mut ConformReport) {
    let mut counts = [0u64; 4];
    let mut codes: Vec<u16> = Vec::new();
    let mut failure: Option<String> = None;
    for s in states {
        let st = &s.state;
        let bits = st.flags.intersection(Flags::DRIVE_NOT_ENABLED).bits().count_ones();
        let drive = st.drive_state();
        counts[drive.index()] += 1;
        if let DriveState::Fault { error_code } = drive {
            if !codes.contains(&error_code) {
                codes.push(error_code);
            }
        }
        let puts_out_nothing = close(st.u_applied_v, 0.0, judge.tolerance_v) && st.cmd_seq_applied == NONE;
        let wrong = if bits > 1 {
            Some(format!(
                "{:?}: more than one drive state at once",
                st.flags.intersection(Flags::DRIVE_NOT_ENABLED)
            ))
        } else if matches!(drive, DriveState::Fault { error_code: 0 }) {
            Some(
                "DRIVE_FAULT with drive_error_code 0 (a fault always has a code; 0x1000 for a generic one)"
                    .to_owned(),
            )
        } else if !matches!(drive, DriveState::Fault { .. }) && st.drive_error_code != 0 {
            Some(format!("drive_error_code {:#06x} without DRIVE_FAULT", st.drive_error_code))
        } else if st._reserved != 0 {
            Some(format!("_reserved = {} (must be 0)", st._reserved))
        } else if !drive.is_enabled() && !puts_out_nothing {
            Some(format!(
                "drive {} but u_applied_v = {} V, cmd_seq_applied = {} (a drive not enabled puts out nothing)",
                drive.name(),
                st.u_applied_v,
                st.cmd_seq_applied
            ))
        } else {
            None
        };
        if let Some(why) = wrong {
            failure.get_or_insert_with(|| format!("state {}: {why}", st.seq));
        }
    }
    if let Some(f) = failure {
        report.fail("drive state", f);
        return;
    }
    let [enabled, disabled, quick_stop, fault] = counts;
    if enabled as usize == states.len() {
        report.pass("drive state", format!("enabled in all {} states (no drive bit set)", states.len()));
        return;
    }
    let codes: Vec<String> = codes.iter().map(|c| format!("{c:#06x}")).collect();
    report.pass(
        "drive state",
        format!(
            "enabled in {enabled}, disabled in {disabled}, quick stop in {quick_stop}, fault in {fault} states{}; \
             every state not enabled reports 0 V and was answered with 0 V",
            if codes.is_empty() { String::new() } else { format!(" (error codes {})", codes.join(", ")) }
        ),
    );
}

/// The checks both modes share: the layout version in every state, and the first state's seq.
pub fn layout_and_handshake(states: &[Seen], started_by_us: bool, report: &mut ConformReport) {
    let Some(first) = states.first() else { return };
    let base = first.state.seq;
    // layout
    let wrong = states.iter().filter(|s| s.state.layout_version != LAYOUT_VERSION).count();
    if wrong == 0 {
        report.pass(
            "layout",
            format!(
                "servo.layout_version = {LAYOUT_VERSION} on the services and in all {} states{}",
                states.len(),
                sensing_note(states)
            ),
        );
    } else {
        report.fail("layout", format!("{wrong} of {} states carry another layout_version", states.len()));
    }

    // handshake
    if !started_by_us {
        report.set("handshake", Verdict::Skip, "attached: the driver was already running");
    } else if base == 0 {
        report.pass("handshake", "the first state published has seq 0");
    } else {
        report.fail(
            "handshake",
            format!("the first state seen has seq {base}: states were published before conform's ports were counted"),
        );
    }
}

/// What the states say the drive measures, for the layout line: a note, never a verdict (a
/// position-only drive is as conformant as any; no check reads `omega_rad_s`).
fn sensing_note(states: &[Seen]) -> String {
    let mut note = String::new();
    if let Some(s) = states.iter().find(|s| s.state.counts_per_rev != 0) {
        note += &format!("; θ from a {}-count encoder", s.state.counts_per_rev);
    }
    let no_velocity = states.iter().filter(|s| s.state.flags.contains(Flags::VELOCITY_NOT_MEASURED)).count();
    if no_velocity == states.len() {
        note += "; position only (VELOCITY_NOT_MEASURED)";
    } else if no_velocity > 0 {
        note += &format!("; VELOCITY_NOT_MEASURED in {no_velocity} of {} states", states.len());
    }
    note
}

fn period_check(judge: &Judge<'_>, states: &[Seen], report: &mut ConformReport) {
    let period_ns = judge.scenario.dt_s() * 1e9;
    let (Some(a), Some(b)) = (states.first(), states.last()) else { return };
    let span_seq = b.state.seq.saturating_sub(a.state.seq);
    if span_seq < 10 {
        report.fail("period", format!("too few states to measure ({})", states.len()));
        return;
    }
    if a.state.t_publish_ns == 0 || b.state.t_publish_ns == 0 {
        report.fail("period", "t_publish_ns is not filled in (0)");
        return;
    }
    let mean_ns = b.state.t_publish_ns.saturating_sub(a.state.t_publish_ns) as f64 / span_seq as f64;
    let mut jitter: Vec<u64> = states
        .windows(2)
        .filter(|p| p[1].state.seq == p[0].state.seq + 1)
        .map(|p| {
            let d = p[1].state.t_publish_ns as f64 - p[0].state.t_publish_ns as f64;
            (d - period_ns).abs() as u64
        })
        .collect();
    jitter.sort_unstable();
    let pct =
        |q: f64| jitter.get(((jitter.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or(0) as f64;
    let error = mean_ns / period_ns - 1.0;
    let lost = (span_seq + 1).saturating_sub(states.len() as u64);
    let detail = format!(
        "mean {} ({:+.3} % of dt = {}), {:.1} states/s; jitter p50 {} p99 {} max {}; {lost} of {} periods not seen",
        fmt_ns(mean_ns),
        100.0 * error,
        fmt_ns(period_ns),
        1e9 / mean_ns,
        fmt_ns(pct(0.5)),
        fmt_ns(pct(0.99)),
        fmt_ns(pct(1.0)),
        span_seq + 1
    );
    if error.abs() <= 0.01 {
        report.pass("period", detail);
    } else {
        report.fail("period", format!("{detail}: more than 1 % off"));
    }
}

struct Segment {
    coverage: f64,
    failure: Option<String>,
}

/// The states of a segment that name one of its commands must report its voltage, and at
/// least half of the segment's states must name one.
fn follow_segment(
    states: &[Seen],
    sent_at: &dyn Fn(u64) -> Option<Sent>,
    base: u64,
    phase: Phase,
    expected: f64,
    tol: f64,
) -> Segment {
    let (from, to) = (base + phase.start, base + phase.end());
    let mut failure = None;
    // Every state that names a command of this segment, wherever it is.
    for s in states {
        let c = s.state.cmd_seq_applied;
        if c < from || c >= to || c == NONE {
            continue;
        }
        if let Some(cmd) = sent_at(c) {
            // A command answering a drive that was not enabled is 0 V, whatever the segment's
            // voltage: conform sent 0 V, and that is what must be reported.
            let expected = if cmd.drive_not_enabled { 0.0 } else { expected };
            let u = s.state.u_applied_v;
            if failure.is_none() && !close(u, expected, tol) {
                failure = Some(format!(
                    "state {} reports u_applied_v = {u} V for command {c} of {:+} V (expected {expected:+} V ± {tol} V)",
                    s.state.seq, cmd.u_v
                ));
            }
        }
    }
    // Coverage: a state right after a state that conform answered, with no period skipped in
    // between, must report a command of the segment (the one just sent, or a later one that
    // came late). States after a driver's overrun or a stall of conform's are left out: there
    // the watchdog may rightly have zeroed the output. So are the periods of a drive not
    // enabled at either end (it takes no command: the `drive state` check judges them).
    let judged: Vec<&Seen> = states
        .windows(2)
        .filter(|p| p[1].state.seq == p[0].state.seq + 1 && p[1].state.seq > from && p[1].state.seq <= to)
        .filter(|p| sent_at(p[0].state.seq).is_some())
        .filter(|p| p.iter().all(|s| s.state.drive_state().is_enabled()))
        .map(|p| &p[1])
        .collect();
    let naming = judged.iter().filter(|s| (from..to).contains(&s.state.cmd_seq_applied)).count();
    let coverage = if judged.is_empty() { 0.0 } else { naming as f64 / judged.len() as f64 };
    if failure.is_none() && judged.len() < 10 {
        failure = Some(format!(
            "only {} states of the {expected:+} V segment follow an answered state without a gap: too few to judge",
            judged.len()
        ));
    } else if failure.is_none() && coverage < 0.5 {
        failure = Some(format!(
            "only {naming} of {} states of the {expected:+} V segment that follow an answered state report one of its commands in cmd_seq_applied",
            judged.len()
        ));
    }
    Segment { coverage, failure }
}

/// The first period whose state must report 0 V when the last valid command took effect in
/// period `f`: the contract's watchdog rule, the one [`CommandGate`](common::gate::CommandGate) applies
/// ([`first_stale_period`]). The judge cannot see when the driver received the command, so it
/// grants the latest: fed in period `f`.
pub fn watchdog_zero_from(judge: &Judge<'_>, f: u64) -> u64 {
    first_stale_period(Some(f), judge.scenario.loop_config().watchdog_periods)
}

/// The watchdog rule after the last valid command before `phase` (which sends none).
fn zero_after_last_command(
    judge: &Judge<'_>,
    states: &[Seen],
    sent: &[Sent],
    base: u64,
    phase: Phase,
) -> Result<String, String> {
    let (from, to) = (base + phase.start, base + phase.end());
    let last = sent
        .iter()
        .rev()
        .find(|c| c.seq < from && c.valid)
        .ok_or("no valid command was sent before the pause")?;
    // F: the first state that reports the last command; without one, the period after it.
    let f = states.iter().find(|s| s.state.cmd_seq_applied == last.seq).map_or(last.seq + 1, |s| s.state.seq);
    let zero_from = watchdog_zero_from(judge, f);
    let allowed = zero_from - f;
    let window: Vec<&Seen> =
        states.iter().filter(|s| s.state.seq >= zero_from && s.state.seq <= to).collect();
    if window.is_empty() {
        return Err(format!("no state between seq {zero_from} and {to} to check"));
    }
    if let Some(s) = window.iter().find(|s| !close(s.state.u_applied_v, 0.0, judge.tolerance_v)) {
        return Err(format!(
            "state {} reports u_applied_v = {} V {} periods after the last command ({} V, seq {}) took effect: the output must be 0 V after {} periods at most",
            s.state.seq,
            s.state.u_applied_v,
            s.state.seq - f,
            last.u_v,
            last.seq,
            allowed
        ));
    }
    let stale = states
        .iter()
        .any(|s| s.state.seq >= from && s.state.seq <= to && s.state.flags.contains(Flags::STALE_COMMAND));
    if !stale {
        return Err("the output went to 0 V but no state carries STALE_COMMAND".to_owned());
    }
    let first_zero = states
        .iter()
        .find(|s| s.state.seq >= f && close(s.state.u_applied_v, 0.0, judge.tolerance_v))
        .map_or(0, |s| s.state.seq - f);
    Ok(format!(
        "0 V {first_zero} periods after the last command took effect (at most {allowed} allowed), held for {} states, STALE_COMMAND set",
        window.len()
    ))
}

fn invalid_check(
    judge: &Judge<'_>,
    states: &[Seen],
    sent: &[Sent],
    base: u64,
    phase: Phase,
) -> Result<String, String> {
    let (from, to) = (base + phase.start, base + phase.end());
    let tol = judge.tolerance_v;
    let invalid_seq =
        |seq: u64| sent.binary_search_by_key(&seq, |c| c.seq).ok().is_some_and(|i| !sent[i].valid);
    if let Some(s) = states.iter().find(|s| invalid_seq(s.state.cmd_seq_applied)) {
        let u = sent.iter().find(|c| c.seq == s.state.cmd_seq_applied).map_or(f64::NAN, |c| c.u_v);
        return Err(format!(
            "state {} reports it applied invalid command {} (u_v = {u} V), u_applied_v = {} V",
            s.state.seq, s.state.cmd_seq_applied, s.state.u_applied_v
        ));
    }
    if let Some(s) = states.iter().find(|s| !s.state.u_applied_v.is_finite()) {
        return Err(format!("state {} reports u_applied_v = {} V", s.state.seq, s.state.u_applied_v));
    }
    let held = expected_v(judge.scenario, RESUME_V);
    if let Some(s) = states
        .iter()
        .filter(|s| s.state.seq > from && s.state.seq <= to)
        .find(|s| !close(s.state.u_applied_v, 0.0, tol) && !close(s.state.u_applied_v, held, tol))
    {
        return Err(format!(
            "state {} reports u_applied_v = {} V while only invalid commands came: neither 0 V nor the last valid {held} V",
            s.state.seq, s.state.u_applied_v
        ));
    }
    // Invalid commands are no commands: the watchdog zeroes the output at the latest.
    zero_after_last_command(judge, states, sent, base, phase)
        .map_err(|e| format!("after invalid commands only: {e}"))?;
    let flagged = states.iter().any(|s| {
        s.state.seq > from && s.state.seq <= to + 1 && s.state.flags.contains(Flags::INVALID_COMMAND)
    });
    let first_zero = states
        .iter()
        .find(|s| s.state.seq > from && close(s.state.u_applied_v, 0.0, tol))
        .map_or(0, |s| s.state.seq - from);
    Ok(format!(
        "NaN, +Inf, 1e6 V and layout {} commands never applied; 0 V in the {} state after the first; {}",
        LAYOUT_VERSION + 1,
        ordinal(first_zero),
        if flagged { "INVALID_COMMAND flagged" } else { "INVALID_COMMAND not flagged (recommended)" }
    ))
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use common::cli::Mode;
    use common::sample::{CommandSample, StateSample};
    use common::validate::is_valid_command;

    /// A run as `servo-loop conform --driver drv` plans it: the default scenario
    /// (paper-adaptive), its watchdog limit, the default tolerance (0.01 V).
    pub(in crate::conform) struct Fixture {
        pub(in crate::conform) scenario: Scenario,
        pub(in crate::conform) profile: Profile,
    }

    impl Fixture {
        pub(in crate::conform) fn new(mode: Mode) -> Self {
            let scenario = Scenario::builtin("paper-adaptive").expect("a built-in");
            let profile = Profile::new(mode, scenario.dt_s(), scenario.loop_config().watchdog_periods);
            Self { scenario, profile }
        }

        pub(in crate::conform) fn judge(&self) -> Judge<'_> {
            Judge { scenario: &self.scenario, profile: &self.profile, tolerance_v: 0.01 }
        }

        /// Whether the contract calls the command (u_v, layout_version) valid in this scenario.
        pub(in crate::conform) fn valid(&self, u_v: f64, layout_version: u32) -> bool {
            let cmd = CommandSample { u_v, layout_version, ..CommandSample::zeroed() };
            is_valid_command(&cmd, self.scenario.limits().u_max_cmd_v)
        }
    }

    /// A synthetic driver: applies a command one period after it is sent, with a watchdog
    /// (or without), and invalid commands zero the output.
    fn simulate(watchdog: bool, apply_invalid: bool) -> (Fixture, Record) {
        let plan = Fixture::new(Mode::Realtime);
        let w = plan.profile.watchdog_periods;
        let mut record = Record::default();
        let (mut u, mut cmd_seq, mut last_cmd_period) = (0.0, NONE, None::<u64>);
        for k in 0..plan.profile.total_periods() + 5 {
            let stale = last_cmd_period.is_some_and(|p| k - p > w);
            if stale && watchdog {
                (u, cmd_seq) = (0.0, NONE);
            }
            let mut state = StateSample {
                seq: k,
                t_sim_s: k as f64 * 1e-4,
                u_applied_v: u,
                cmd_seq_applied: cmd_seq,
                t_publish_ns: 1_000_000 + k * 100_000,
                ..StateSample::zeroed()
            };
            if stale {
                state.flags |= Flags::STALE_COMMAND;
            }
            record.states.push(Seen { state, rx_ns: state.t_publish_ns + 1000 });
            if let Some((v, layout)) = plan.profile.command_at(k) {
                let valid = plan.valid(v, layout);
                record.sent.push(Sent { seq: k, u_v: v, valid, drive_not_enabled: false });
                if valid || apply_invalid {
                    (u, cmd_seq, last_cmd_period) = (v, k, Some(k));
                } else {
                    (u, cmd_seq) = (0.0, NONE);
                }
            }
        }
        (plan, record)
    }

    fn verdicts(plan: &Fixture, record: &Record) -> ConformReport {
        let mut report = ConformReport::default();
        analyse(&plan.judge(), record, true, &mut report);
        report
    }

    #[test]
    fn a_good_driver_passes_every_analysed_check() {
        let (plan, record) = simulate(true, false);
        let report = verdicts(&plan, &record);
        assert!(report.passed(), "{report}");
        assert_eq!(report.checks.len(), 9, "{report}");
        assert!(report.get("drive state").unwrap().detail.starts_with("enabled in all"), "{report}");
    }

    #[test]
    fn the_drive_state_check_passes_a_consistent_fault_and_fails_each_inconsistency() {
        let (plan, mut record) = simulate(true, false);
        // A fault over states 100..200 of the warm phase (0 V commands): 0 V, no command named.
        for s in &mut record.states[100..200] {
            s.state.flags |= Flags::DRIVE_FAULT;
            (s.state.drive_error_code, s.state.u_applied_v, s.state.cmd_seq_applied) = (0x7500, 0.0, NONE);
        }
        let report = verdicts(&plan, &record);
        let line = report.get("drive state").unwrap();
        assert_eq!(line.verdict, Verdict::Pass, "{report}");
        assert!(line.detail.contains("fault in 100 states (error codes 0x7500)"), "{line:?}");
        let broken: [fn(&mut StateSample); 4] = [
            |s| s.drive_error_code = 0,
            |s| s.flags |= Flags::DRIVE_DISABLED,
            |s| s.u_applied_v = 0.5,
            |s| (s.flags, s.drive_error_code) = (Flags::EMPTY, 0x7500),
        ];
        for (i, breaks) in broken.into_iter().enumerate() {
            let mut bad = record.clone();
            breaks(&mut bad.states[150].state);
            let report = verdicts(&plan, &bad);
            let line = report.get("drive state").unwrap();
            assert_eq!(line.verdict, Verdict::Fail, "case {i}: {report}");
            assert!(line.detail.starts_with("state 150:"), "case {i}: {line:?}");
        }
    }

    /// A drive disabled for one state of a follow segment: conform answers it with 0 V, and
    /// the next state, enabled again, must report those 0 V — not the segment's voltage.
    #[test]
    fn a_command_answering_a_disabled_drive_must_be_reported_as_0_v() {
        let (plan, mut record) = simulate(true, false);
        let phase = plan.profile.phase(super::super::profile::PhaseKind::Follow(0));
        let k = (phase.start + phase.end()) / 2;
        let at = record.states.iter().position(|s| s.state.seq == k).unwrap();
        let s = &mut record.states[at].state;
        s.flags |= Flags::DRIVE_DISABLED;
        (s.u_applied_v, s.cmd_seq_applied) = (0.0, NONE);
        let sent = record.sent.iter_mut().find(|c| c.seq == k).unwrap();
        (sent.u_v, sent.drive_not_enabled) = (0.0, true);
        record.states[at + 1].state.u_applied_v = 0.0;
        let report = verdicts(&plan, &record);
        assert!(report.passed(), "{report}");
        // Reporting the segment's voltage for the 0 V answer is a failure.
        record.states[at + 1].state.u_applied_v = plan.profile.command_at(k - 1).unwrap().0;
        let report = verdicts(&plan, &record);
        let line = report.get("follows commands").unwrap();
        assert_eq!(line.verdict, Verdict::Fail, "{report}");
        assert!(line.detail.contains(&format!("for command {k} of +0 V (expected +0 V")), "{line:?}");
    }

    #[test]
    fn a_position_only_drive_passes_and_its_layout_line_says_so() {
        let (plan, mut record) = simulate(true, false);
        for s in &mut record.states {
            // No check may read θ̇: with the flag it means nothing, whatever it holds.
            s.state.flags |= Flags::VELOCITY_NOT_MEASURED;
            (s.state.omega_rad_s, s.state.counts_per_rev) = (f64::NAN, 16384);
        }
        let report = verdicts(&plan, &record);
        assert!(report.passed(), "{report}");
        let layout = &report.get("layout").unwrap().detail;
        assert!(
            layout.ends_with("; θ from a 16384-count encoder; position only (VELOCITY_NOT_MEASURED)"),
            "{layout}"
        );
    }

    #[test]
    fn a_driver_without_watchdog_fails_the_watchdog_check() {
        let (plan, record) = simulate(false, false);
        let report = verdicts(&plan, &record);
        let failed: Vec<&str> = report.failed().map(|c| c.name).collect();
        assert!(failed.contains(&"watchdog"), "{report}");
        assert!(report.get("watchdog").unwrap().detail.contains("u_applied_v = -0.25"), "{report}");
    }

    #[test]
    fn a_driver_applying_nan_fails_the_invalid_check() {
        let (plan, record) = simulate(true, true);
        let report = verdicts(&plan, &record);
        let failed: Vec<&str> = report.failed().map(|c| c.name).collect();
        assert_eq!(failed, ["invalid commands"], "{report}");
    }

    #[test]
    fn a_late_first_state_fails_the_handshake_and_a_slow_clock_the_period() {
        let (plan, mut record) = simulate(true, false);
        record.states.remove(0);
        for s in &mut record.states {
            s.state.t_publish_ns = s.state.t_publish_ns * 21 / 20;
        }
        let report = verdicts(&plan, &record);
        assert_eq!(report.get("handshake").unwrap().verdict, Verdict::Fail, "{report}");
        assert_eq!(report.get("period").unwrap().verdict, Verdict::Fail, "{report}");
    }

    #[test]
    fn a_run_cut_short_fails_what_it_did_not_reach() {
        let (plan, mut record) = simulate(true, false);
        let pause = plan.profile.phase(PhaseKind::Pause).start;
        record.states.truncate(pause as usize + 2);
        record.cut_short = Some("the driver exited with code 1".into());
        let report = verdicts(&plan, &record);
        let w = report.get("watchdog").unwrap();
        assert_eq!(w.verdict, Verdict::Fail);
        assert!(w.detail.contains("not reached: the driver exited with code 1"), "{}", w.detail);
        assert_eq!(report.get("follows commands").unwrap().verdict, Verdict::Pass, "{report}");
    }

    #[test]
    fn the_watchdog_deadline_is_the_gates_one_period_after_its_limit() {
        let plan = Fixture::new(Mode::Realtime);
        let w = plan.profile.watchdog_periods;
        for f in [0, 1, 500, 10_000] {
            assert_eq!(watchdog_zero_from(&plan.judge(), f), f + w + 1, "fed at {f}");
        }
    }
}
