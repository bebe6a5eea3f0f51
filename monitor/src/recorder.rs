//! The [`Recorder`]: turns the stream of (state, command) samples into tracking statistics over
//! every step, the decimated trace, the final estimates, fault counters and latency histograms.
//!
//! Both paths feed it the same way — the offline runner in process, the monitor from iceoryx2 —
//! so both produce the same files. Feed it in stream order: state k, command k, state k+1, …;
//! row k is complete when state k+1 arrives, because that state carries what the amplifier
//! applied over `[t_k, t_k+1)`.

use crate::jitterhist::JitterHists;
use crate::latency::{LatencySet, Metric};
use crate::report::{Counters, EstimatesReport, InputReport, Report, SensingReport, Tracking, Truth, Wall};
use crate::trace::TraceRow;
use common::config::Scenario;
use common::gate::is_restart;
use common::sample::{CommandSample, DriveState, Flags, StateSample, NONE};
use common::timeouts::LOCKSTEP_STATE_TIMEOUT;
use common::trajectory::Trajectory;
use std::collections::BTreeMap;

/// The periods from a driver's state 0 over which [`Counters::startup_lost_periods`] counts.
pub const STARTUP_PERIODS: u64 = 100;

/// Running tracking statistics.
#[derive(Debug, Clone, Copy, Default)]
struct Stats {
    rows: u64,
    max_abs_e: f64,
    sum_e2: f64,
    late_rows: u64,
    max_abs_e_late: f64,
    sum_e2_late: f64,
    last_outside_band: Option<u64>,
    last_step: u64,
    max_abs_u: f64,
    sum_u2: f64,
    sensing: SensingStats,
}

/// Over the late rows with the plant's true state known: how far the measurement and the
/// observer's estimate were from it.
#[derive(Debug, Clone, Copy, Default)]
struct SensingStats {
    rows: u64,
    max_abs_theta_meas_err: f64,
    max_abs_theta_hat_err: f64,
    sum_theta_hat_err2: f64,
    omega_meas_rows: u64,
    max_abs_omega_meas_err: f64,
    sum_omega_meas_err2: f64,
    max_abs_omega_hat_err: f64,
    sum_omega_hat_err2: f64,
}

/// `max` that keeps a NaN: `f64::max` drops it, which would report a diverged run's max |e|
/// as the last finite value (or 0).
#[inline]
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// The rows: tracking statistics over every one, the decimated trace, the newest row.
#[derive(Debug)]
struct Rows {
    trajectory: Trajectory,
    late_from_step: u64,
    settle_band_rad: f64,
    trace_every: u64,
    counts_per_rev: u32,
    velocity_measured: bool,
    true_state_seen: bool,
    stats: Stats,
    kept: Vec<TraceRow>,
    last: Option<TraceRow>,
}

/// How many drive-state transitions `report.json` lists (`drive_state.first`); all are counted.
pub const DRIVE_TRANSITIONS_KEPT: usize = 32;

/// The drive's state over the run, state by state.
#[derive(Debug)]
struct DriveLog {
    /// The first state's, and the last state's.
    initial: Option<DriveState>,
    now: DriveState,
    transitions: u64,
    into: [u64; 4],
    states_not_enabled: u64,
    /// (step, from, to), reserved for [`DRIVE_TRANSITIONS_KEPT`]: no allocation while recording.
    first: Vec<(u64, DriveState, DriveState)>,
}

impl DriveLog {
    fn new() -> Self {
        Self {
            initial: None,
            now: DriveState::Enabled,
            transitions: 0,
            into: [0; 4],
            states_not_enabled: 0,
            first: Vec::with_capacity(DRIVE_TRANSITIONS_KEPT),
        }
    }

    #[inline]
    fn on_state(&mut self, s: &StateSample) {
        let d = s.drive_state();
        if !d.is_enabled() {
            self.states_not_enabled += 1;
        }
        if self.initial.is_none() {
            self.initial = Some(d);
        } else if d != self.now {
            self.transitions += 1;
            self.into[d.index()] += 1;
            if self.first.len() < DRIVE_TRANSITIONS_KEPT {
                self.first.push((s.seq, self.now, d));
            }
        }
        self.now = d;
    }

    fn report(&self) -> Option<crate::report::DriveStateReport> {
        let initial = self.initial?;
        let [enabled, disabled, quick_stop, fault] = self.into;
        Some(crate::report::DriveStateReport {
            initial: initial.name().to_owned(),
            transitions: self.transitions,
            into: crate::report::DriveStateCounts { enabled, disabled, quick_stop, fault },
            states_not_enabled: self.states_not_enabled,
            first: self
                .first
                .iter()
                .map(|&(step, from, to)| crate::report::DriveTransition {
                    step,
                    from: from.name().to_owned(),
                    to: to.name().to_owned(),
                    error_code: to.error_code(),
                })
                .collect(),
        })
    }
}

/// See the module docs.
#[derive(Debug)]
pub struct Recorder {
    scenario_name: String,
    dt_s: f64,
    period_ns: u64,
    scenario_steps: u64,
    truth: Truth,
    /// The last state taken. Kept once: what waits on it (its answer, its row) is a flag.
    prev_state: Option<StateSample>,
    /// `prev_state` waits for its command.
    awaiting_answer: bool,
    /// `prev_state` was answered by `last_cmd`, and its row waits for the next state (which
    /// carries what the amplifier applied): θd at its time when the feeder gave it.
    row_pending: Option<Option<f64>>,
    last_cmd: Option<CommandSample>,
    rows: Rows,
    counters: Counters,
    latency: LatencySet,
    end_of_run: bool,
    realtime: bool,
    /// `loop.watchdog_periods` periods (ns): the realtime stale limit.
    watchdog_ns: u64,
    periods_since_command: Option<u64>,
    in_safe_spell: bool,
    /// Realtime: the 1 µs histograms of wake latency and signed period error.
    jitter: Option<Box<JitterHists>>,
    /// The drive's state transitions.
    drive: DriveLog,
}

impl Rows {
    /// Row `s.seq`: `s` answered by `c`, and what the amplifier applied over its period.
    #[inline]
    fn record(&mut self, s: &StateSample, c: &CommandSample, theta_d: Option<f64>, u_v: f64, torque_v: f64) {
        let k = s.seq;
        let theta_d = theta_d.unwrap_or_else(|| self.trajectory.theta_at(s.t_sim_s));
        // The tracking error is the plant's, not the sensor's: where an emulator gives the
        // true state the figures are of it, and the measurement's own error is apart.
        let (theta, omega) = s.true_state().unwrap_or((s.theta_rad, s.measured_omega().unwrap_or(f64::NAN)));
        let measured_omega = s.measured_omega();
        self.counts_per_rev = s.counts_per_rev;
        self.velocity_measured = measured_omega.is_some();
        let e = theta_d - theta;
        let st = &mut self.stats;
        st.rows += 1;
        let abs_e = e.abs();
        st.max_abs_e = nan_max(st.max_abs_e, abs_e);
        st.sum_e2 += e * e;
        if k >= self.late_from_step {
            st.late_rows += 1;
            st.max_abs_e_late = nan_max(st.max_abs_e_late, abs_e);
            st.sum_e2_late += e * e;
            // Only a command of the law that answers this very state says what the law used
            // for it (an unanswered state's row carries the command the driver held; a safe
            // answer was not the law's).
            if s.true_state().is_some() && c.seq == s.seq && !c.flags.contains(Flags::SAFE_OUTPUT) {
                self.true_state_seen = true;
                let se = &mut st.sensing;
                se.rows += 1;
                se.max_abs_theta_meas_err = nan_max(se.max_abs_theta_meas_err, (s.theta_rad - theta).abs());
                let theta_hat_err = c.theta_hat_rad - theta;
                se.max_abs_theta_hat_err = nan_max(se.max_abs_theta_hat_err, theta_hat_err.abs());
                se.sum_theta_hat_err2 += theta_hat_err * theta_hat_err;
                let omega_hat_err = c.omega_hat_rad_s - omega;
                se.max_abs_omega_hat_err = nan_max(se.max_abs_omega_hat_err, omega_hat_err.abs());
                se.sum_omega_hat_err2 += omega_hat_err * omega_hat_err;
                if let Some(measured) = measured_omega {
                    let err = measured - omega;
                    se.omega_meas_rows += 1;
                    se.max_abs_omega_meas_err = nan_max(se.max_abs_omega_meas_err, err.abs());
                    se.sum_omega_meas_err2 += err * err;
                }
            }
        }
        if abs_e >= self.settle_band_rad || abs_e.is_nan() {
            st.last_outside_band = Some(k);
        }
        st.last_step = k;
        if u_v.is_finite() {
            st.max_abs_u = st.max_abs_u.max(u_v.abs());
            st.sum_u2 += u_v * u_v;
        }
        let row = TraceRow {
            step: k,
            t_s: s.t_sim_s,
            theta_rad: theta,
            theta_d_rad: theta_d,
            e_rad: e,
            s_rad_s: c.s_rad_s,
            w_v: c.w_v,
            u_v,
            torque_v,
            j_hat: c.j_hat,
            b_hat: c.b_hat,
            d_plus_hat_v: c.d_plus_hat_v,
            d_minus_hat_v: c.d_minus_hat_v,
            theta_meas_rad: s.theta_rad,
            theta_hat_rad: c.theta_hat_rad,
            omega_rad_s: omega,
            omega_meas_rad_s: measured_omega.unwrap_or(f64::NAN),
            omega_hat_rad_s: c.omega_hat_rad_s,
            disturbance_hat_v: c.disturbance_hat_v,
        };
        self.last = Some(row);
        if k.is_multiple_of(self.trace_every) {
            self.kept.push(row);
        }
    }
}

impl Recorder {
    /// A recorder for `scenario`, keeping every `trace_every`-th row (≥ 1). Reserves the trace
    /// for the scenario's length, so recording a run of that length does not allocate.
    pub fn new(scenario: &Scenario, trace_every: u64) -> Self {
        Self::with_latency(scenario, trace_every, LatencySet::for_run(scenario.dt_s(), scenario.steps()))
    }

    /// A recorder for a loop whose samples carry no timestamps (the offline runner): as
    /// [`Self::new`], but its latency histograms start small ([`LatencySet::untimed`]) since
    /// nothing will be recorded in them.
    pub fn untimed(scenario: &Scenario, trace_every: u64) -> Self {
        Self::with_latency(scenario, trace_every, LatencySet::untimed(scenario.dt_s(), scenario.steps()))
    }

    fn with_latency(scenario: &Scenario, trace_every: u64, latency: LatencySet) -> Self {
        let trace_every = trace_every.max(1);
        let steps = scenario.steps();
        // Beyond this (a run longer than its scenario) the trace grows as a Vec does.
        let rows = (steps / trace_every + 1).min(50_000_000) as usize;
        Self {
            scenario_name: scenario.name().to_owned(),
            dt_s: scenario.dt_s(),
            period_ns: scenario.period_ns(),
            scenario_steps: steps,
            truth: Truth {
                j: scenario.plant().j,
                b: scenario.plant().b,
                d_plus: scenario.amplifier().d_plus_v,
                d_minus: scenario.amplifier().d_minus_v,
            },
            prev_state: None,
            awaiting_answer: false,
            row_pending: None,
            last_cmd: None,
            rows: Rows {
                trajectory: *scenario.reference(),
                late_from_step: steps / 2,
                settle_band_rad: scenario.report().settle_band_rad,
                trace_every,
                counts_per_rev: 0,
                velocity_measured: true,
                true_state_seen: false,
                stats: Stats::default(),
                kept: Vec::with_capacity(rows),
                last: None,
            },
            counters: Counters::default(),
            latency,
            end_of_run: false,
            realtime: false,
            watchdog_ns: u64::from(scenario.loop_config().watchdog_periods) * scenario.period_ns(),
            periods_since_command: None,
            in_safe_spell: false,
            jitter: None,
            drive: DriveLog::new(),
        }
    }

    /// Records the periodic metrics too (period jitter, deadline misses): only a free-running
    /// loop has a period to miss. Lockstep and offline runs leave this off.
    /// It also picks the stale limit of the restart rule: the controller's, for the mode.
    pub fn set_realtime(&mut self, realtime: bool) {
        self.realtime = realtime;
        // Reserved now, before the loop: recording into them does not allocate.
        self.jitter = realtime.then(Box::default);
    }

    /// Realtime: the 1 µs histograms of wake latency and signed period error.
    pub fn jitter(&self) -> Option<&JitterHists> {
        self.jitter.as_deref()
    }

    /// The silence after which a lower `seq` is a restarted driver ([`is_restart`]): the
    /// controller's stale limit in this mode.
    #[inline]
    fn stale_after_ns(&self) -> u64 {
        if self.realtime {
            self.watchdog_ns
        } else {
            LOCKSTEP_STATE_TIMEOUT.as_nanos() as u64
        }
    }

    /// A state sample from the driver.
    #[inline]
    pub fn on_state(&mut self, state: &StateSample) {
        if let Some(prev) = &self.prev_state {
            let silence_ns = match (prev.t_publish_ns, state.t_publish_ns) {
                (0, _) | (_, 0) => 0,
                (before, now) => now.saturating_sub(before),
            };
            if is_restart(prev.seq, state.seq, silence_ns >= self.stale_after_ns()) {
                // A restarted driver (the gate's rule, judged on the driver's own publication
                // times): close what was open, record on.
                self.counters.driver_restarts += 1;
                self.finish();
                self.awaiting_answer = false;
                self.prev_state = None;
                self.periods_since_command = None;
            } else if state.seq <= prev.seq {
                self.counters.rejected_samples += 1;
                return;
            } else {
                self.counters.lost_samples += state.seq - prev.seq - 1;
                if prev.seq < STARTUP_PERIODS {
                    self.counters.startup_lost_periods += state.seq.min(STARTUP_PERIODS) - prev.seq - 1;
                }
            }
        }
        // Every 1 s of sim time: the interval log's snapshot (no allocation).
        self.latency.roll_interval(state.seq);
        // What the amplifier put out over [t_k, t_k+1) — or across a gap of lost periods, in
        // which the driver did not run and so held its output — is what it reports now, before
        // this period applies anything.
        if let Some(prev) = &self.prev_state {
            if std::mem::take(&mut self.awaiting_answer) {
                // The previous state never got its command: the plant held the last one.
                self.counters.unanswered_states += 1;
                // Before any command, the driver held zero volts.
                let held = self.last_cmd.unwrap_or(CommandSample {
                    seq: prev.seq,
                    t_sim_s: prev.t_sim_s,
                    ..CommandSample::zeroed()
                });
                self.rows.record(prev, &held, None, state.u_applied_v, state.torque_v);
            } else if let (Some(theta_d), Some(cmd)) = (self.row_pending.take(), &self.last_cmd) {
                self.rows.record(prev, cmd, theta_d, state.u_applied_v, state.torque_v);
            }
        }
        self.record_state_timing(state);
        self.record_time_to_safe(state);
        if state.flags.contains(Flags::OVERRUN) {
            self.counters.overruns += 1;
        }
        if state.flags.contains(Flags::INVALID_COMMAND) {
            self.counters.invalid_command_states += 1;
        }
        self.drive.on_state(state);
        self.prev_state = Some(*state);
        if state.is_end_of_run() {
            self.end_of_run = true;
        } else {
            self.awaiting_answer = true;
        }
    }

    /// A command sample from the controller.
    #[inline]
    pub fn on_command(&mut self, cmd: &CommandSample) {
        self.on_answer(cmd, None);
    }

    /// [`Self::on_command`] from a loop that evaluated the reference at the state's time
    /// already (the offline runner, whose law did): `theta_d_rad` must be
    /// `trajectory.at(state.t_sim_s).theta_rad` of the scenario's trajectory, which the
    /// recorder would otherwise evaluate again for the row. The monitor evaluates its own.
    #[inline]
    pub fn on_command_with_reference(&mut self, cmd: &CommandSample, theta_d_rad: f64) {
        self.on_answer(cmd, Some(theta_d_rad));
    }

    #[inline]
    fn on_answer(&mut self, cmd: &CommandSample, theta_d_rad: Option<f64>) {
        if cmd.flags.contains(Flags::STALE_STATE) {
            self.counters.stale_state_commands += 1;
        }
        if cmd.flags.contains(Flags::INVALID_STATE) {
            self.counters.invalid_state_commands += 1;
        }
        if cmd.flags.contains(Flags::LAW_RESET) {
            self.counters.law_resets += 1;
        }
        match &self.prev_state {
            Some(state) if self.awaiting_answer && state.seq == cmd.seq => {
                self.awaiting_answer = false;
                if cmd.t_state_rx_ns != 0 && state.t_publish_ns != 0 && cmd.seq != 0 {
                    let rx = cmd.t_state_rx_ns;
                    self.latency.record(Metric::CtrlLatency, rx.saturating_sub(state.t_publish_ns), cmd.seq);
                    self.latency.record(Metric::Compute, cmd.t_publish_ns.saturating_sub(rx), cmd.seq);
                }
                self.last_cmd = Some(*cmd);
                self.row_pending = Some(theta_d_rad);
            }
            // Answers no state by definition (counted above by its flag).
            _ if cmd.seq == NONE => {}
            // A command for a state this recorder never saw (or a duplicate): not a row.
            _ => self.counters.unmatched_commands += 1,
        }
    }

    /// The driver watchdog's figures: how many periods after the last command arrived the
    /// output went to zero, and whether every stale-flagged state really shows zero volts.
    /// Periods are those the driver ran (states it published): a period lost to an overrun is
    /// one in which nothing was put out at all.
    fn record_time_to_safe(&mut self, s: &StateSample) {
        let prev_cmd = self.prev_state.as_ref().map(|p| p.cmd_seq_applied);
        if s.cmd_seq_applied != NONE && prev_cmd != Some(s.cmd_seq_applied) {
            // A new command arrived during the period before this state: count from here.
            self.periods_since_command = Some(0);
        }
        if let Some(n) = self.periods_since_command.as_mut() {
            *n += 1;
        }
        if !s.flags.contains(Flags::STALE_COMMAND) {
            self.in_safe_spell = false;
            return;
        }
        self.counters.stale_command_states += 1;
        if s.u_applied_v != 0.0 {
            self.counters.stale_states_with_output += 1;
        }
        if !self.in_safe_spell {
            self.in_safe_spell = true;
            self.counters.watchdog_trips += 1;
            if let Some(periods) = self.periods_since_command {
                self.counters.worst_time_to_safe_periods =
                    self.counters.worst_time_to_safe_periods.max(periods);
            }
        }
    }

    fn record_state_timing(&mut self, s: &StateSample) {
        if s.t_deadline_ns != 0 && s.t_wake_ns != 0 {
            self.latency.record(Metric::WakeLatency, s.t_wake_ns.saturating_sub(s.t_deadline_ns), s.seq);
            if let Some(j) = &mut self.jitter {
                j.wake.record(s.t_wake_ns.saturating_sub(s.t_deadline_ns) as i64, s.seq);
            }
        }
        let Some(prev) = &self.prev_state else { return };
        if self.realtime && s.t_publish_ns != 0 && prev.t_publish_ns != 0 && s.seq == prev.seq + 1 {
            let gap = s.t_publish_ns.saturating_sub(prev.t_publish_ns);
            self.latency.record(Metric::PeriodJitter, gap.abs_diff(self.period_ns), s.seq);
            if let Some(j) = &mut self.jitter {
                j.period_error.record(gap as i64 - self.period_ns as i64, s.seq);
            }
        }
        // Step 0 is start-up (first touch of every page and cache line of the IPC path): its
        // round trip says nothing about the loop.
        if prev.t_publish_ns == 0 || prev.seq == 0 {
            return;
        }
        if s.t_cmd_rx_ns != NONE && s.cmd_seq_applied == prev.seq {
            let io = s.t_cmd_rx_ns.saturating_sub(prev.t_publish_ns);
            self.latency.record(Metric::IoLatency, io, prev.seq);
            // The third leg, in the same sample: the command answering `prev` came before this
            // state (the monitor feeds state k, command k, state k+1).
            if let Some(cmd) = self.last_cmd.as_ref().filter(|c| c.seq == prev.seq && c.t_publish_ns != 0) {
                self.latency.record(
                    Metric::CmdLatency,
                    s.t_cmd_rx_ns.saturating_sub(cmd.t_publish_ns),
                    prev.seq,
                );
            }
            if self.realtime && io > self.period_ns {
                self.counters.deadline_misses += 1;
            }
        } else if self.realtime && !s.is_end_of_run() {
            // The previous state's command did not reach the plant within its period.
            self.counters.deadline_misses += 1;
        }
    }

    /// Completes a row left waiting for its next state (the run stopped early) with the
    /// commanded voltage, since the applied one never arrived.
    pub fn finish(&mut self) {
        if let (Some(theta_d), Some(ps), Some(pc)) =
            (self.row_pending.take(), &self.prev_state, &self.last_cmd)
        {
            self.rows.record(ps, pc, theta_d, pc.u_v, f64::NAN);
        }
    }

    /// Whether the driver's end-of-run state has arrived.
    pub fn is_end_of_run(&self) -> bool {
        self.end_of_run
    }

    /// Rows recorded so far.
    pub fn rows(&self) -> &[TraceRow] {
        &self.rows.kept
    }

    /// The newest row, whether or not the trace kept it (the live view's "now").
    pub fn last_row(&self) -> Option<&TraceRow> {
        self.rows.last.as_ref()
    }

    /// The run's length in sim time as its scenario sets it (s).
    pub fn scenario_duration_s(&self) -> f64 {
        self.scenario_steps as f64 * self.dt_s
    }

    /// Steps recorded so far.
    pub fn steps(&self) -> u64 {
        self.rows.stats.rows
    }

    /// The latency histograms.
    pub fn latency(&self) -> &LatencySet {
        &self.latency
    }

    /// Counters so far (mutable: the monitor adds its own, e.g. rejected samples).
    pub fn counters_mut(&mut self) -> &mut Counters {
        &mut self.counters
    }

    /// The sensing figures, when the true state was known over the late rows.
    fn sensing_report(&self) -> Option<SensingReport> {
        let rows = &self.rows;
        let se = &rows.stats.sensing;
        if !rows.true_state_seen || se.rows == 0 {
            return None;
        }
        let rms = |sum: f64, n: u64| (n > 0).then(|| (sum / n as f64).sqrt());
        Some(SensingReport {
            counts_per_rev: rows.counts_per_rev,
            velocity_measured: rows.velocity_measured,
            max_abs_theta_meas_err_late: se.max_abs_theta_meas_err,
            max_abs_omega_meas_err_late: (se.omega_meas_rows > 0).then_some(se.max_abs_omega_meas_err),
            rms_omega_meas_err_late: rms(se.sum_omega_meas_err2, se.omega_meas_rows),
            max_abs_theta_hat_err_late: se.max_abs_theta_hat_err,
            rms_theta_hat_err_late: rms(se.sum_theta_hat_err2, se.rows).unwrap_or(0.0),
            max_abs_omega_hat_err_late: se.max_abs_omega_hat_err,
            rms_omega_hat_err_late: rms(se.sum_omega_hat_err2, se.rows).unwrap_or(0.0),
        })
    }

    /// The report of what was recorded. `mode` is `sim`, `lockstep` or `realtime`.
    pub fn report(&self, mode: &str, loop_s: f64) -> Report {
        let st = &self.rows.stats;
        let rms = |sum: f64, n: u64| if n == 0 { None } else { Some((sum / n as f64).sqrt()) };
        let settle_time_s = match st.last_outside_band {
            None if st.rows > 0 => Some(0.0),
            None => None,
            Some(k) if k == st.last_step => None,
            Some(k) => Some((k + 1) as f64 * self.dt_s),
        };
        let est = self.last_cmd.map(|c| EstimatesReport {
            j_hat: c.j_hat,
            b_hat: c.b_hat,
            d_plus_hat: c.d_plus_hat_v,
            d_minus_hat: c.d_minus_hat_v,
            truth: Some(self.truth),
        });
        let latency_ns = if mode == "sim" {
            Default::default()
        } else {
            crate::latency::METRICS
                .iter()
                .filter_map(|&m| self.latency.summary(m).map(|s| (m.name().to_owned(), s)))
                .collect()
        };
        let sim_s = st.rows as f64 * self.dt_s;
        Report {
            scenario: self.scenario_name.clone(),
            mode: mode.to_owned(),
            steps: st.rows,
            dt_s: self.dt_s,
            tracking: Tracking {
                max_abs_e: (st.rows > 0).then_some(st.max_abs_e),
                rms_e: rms(st.sum_e2, st.rows),
                max_abs_e_late: (st.late_rows > 0).then_some(st.max_abs_e_late),
                rms_e_late: rms(st.sum_e2_late, st.late_rows),
                late_from_s: self.rows.late_from_step as f64 * self.dt_s,
                settle_band: self.rows.settle_band_rad,
                settle_time_s,
            },
            estimates: est,
            input: InputReport {
                max_abs_u: (st.rows > 0).then_some(st.max_abs_u),
                rms_u: rms(st.sum_u2, st.rows),
            },
            sensing: self.sensing_report(),
            latency_ns,
            counters: self.counters,
            drive_state: self.drive.report(),
            wall: Wall { loop_s, real_time_factor: if loop_s > 0.0 { sim_s / loop_s } else { 0.0 } },
            rt: Vec::new(),
            processes: BTreeMap::new(),
            record: None,
            foxglove: None,
            monitor_cpu_s: None,
            kernel_trace: None,
            period_error_us: self.jitter.as_ref().map(|j| j.period_error.signed_summary()),
            cores: Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scenario() -> Scenario {
        Scenario::builtin("paper-adaptive").expect("a built-in").with_duration(0.01).expect("0.01 s")
    }

    /// State `seq` of a driver whose periods start at `t0_ns` (0: untimed).
    fn state(s: &Scenario, seq: u64, t0_ns: u64) -> StateSample {
        let t_publish_ns = if t0_ns == 0 { 0 } else { t0_ns + seq * s.period_ns() };
        StateSample { seq, t_sim_s: s.t_of_step(seq), t_publish_ns, ..StateSample::zeroed() }
    }

    fn answer(s: &StateSample, u_v: f64) -> CommandSample {
        CommandSample { seq: s.seq, t_sim_s: s.t_sim_s, u_v, ..CommandSample::zeroed() }
    }

    fn feed(r: &mut Recorder, s: &StateSample) {
        r.on_state(s);
        r.on_command(&answer(s, 0.5));
    }

    #[test]
    fn each_row_is_complete_when_the_next_state_brings_what_was_applied() {
        let sc = scenario();
        let mut r = Recorder::untimed(&sc, 1);
        for k in 0..3 {
            feed(&mut r, &state(&sc, k, 0));
        }
        assert_eq!(r.rows().len(), 2, "row 2 waits for state 3");
        assert_eq!(r.steps(), 2);
        assert_eq!(r.counters_mut().lost_samples, 0);
    }

    #[test]
    fn gaps_replays_and_unanswered_states_are_counted() {
        let sc = scenario();
        let mut r = Recorder::untimed(&sc, 1);
        feed(&mut r, &state(&sc, 0, 0));
        feed(&mut r, &state(&sc, 3, 0));
        r.on_state(&state(&sc, 3, 0));
        r.on_state(&state(&sc, 4, 0));
        r.on_state(&state(&sc, 5, 0));
        let c = *r.counters_mut();
        assert_eq!((c.lost_samples, c.rejected_samples, c.unanswered_states), (2, 1, 1), "{c:?}");
    }

    #[test]
    fn a_restart_is_the_gates_rule_a_lower_seq_after_the_stale_limit() {
        let sc = scenario();
        let t0 = 1_000_000_000;
        let mut r = Recorder::new(&sc, 1);
        r.set_realtime(true);
        for k in 0..5 {
            feed(&mut r, &state(&sc, k, t0));
        }
        // Without the silence, a lower seq is a replay.
        feed(&mut r, &state(&sc, 0, t0 + 5 * sc.period_ns()));
        assert_eq!(r.counters_mut().driver_restarts, 0);
        assert_eq!(r.counters_mut().rejected_samples, 1);
        // After more than watchdog_periods of silence, it is a new driver's first state.
        let silence = u64::from(sc.loop_config().watchdog_periods + 1) * sc.period_ns();
        feed(&mut r, &state(&sc, 0, t0 + 4 * sc.period_ns() + silence));
        assert_eq!(r.counters_mut().driver_restarts, 1);
        // Lockstep's stale limit is the controller's too: the same gap is no restart there.
        let mut r = Recorder::new(&sc, 1);
        for k in 0..5 {
            feed(&mut r, &state(&sc, k, t0));
        }
        feed(&mut r, &state(&sc, 0, t0 + 4 * sc.period_ns() + silence));
        assert_eq!(r.counters_mut().driver_restarts, 0);
        // And a loop without timestamps never restarts.
        let mut r = Recorder::untimed(&sc, 1);
        feed(&mut r, &state(&sc, 4, 0));
        feed(&mut r, &state(&sc, 0, 0));
        assert_eq!(r.counters_mut().driver_restarts, 0);
    }

    #[test]
    fn flagged_states_and_commands_are_counted() {
        let sc = scenario();
        let mut r = Recorder::untimed(&sc, 1);
        feed(&mut r, &state(&sc, 0, 0));
        let mut s = state(&sc, 1, 0);
        s.flags = Flags::INVALID_COMMAND | Flags::SAFE_OUTPUT;
        r.on_state(&s);
        let mut c = answer(&s, 0.0);
        c.flags = Flags::LAW_RESET | Flags::SAFE_OUTPUT;
        r.on_command(&c);
        let n = *r.counters_mut();
        assert_eq!((n.invalid_command_states, n.law_resets), (1, 1), "{n:?}");
    }
}
