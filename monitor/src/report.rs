//! `report.json` (**contract**, docs/design.md "Output folder") and the short human summary.

use crate::latency::LatencySummary;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Tracking figures over every step (not the decimated trace). `None` (JSON null) where there is
/// nothing to compute (no step, no late step, never settled).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Tracking {
    /// max |e| (rad).
    pub max_abs_e: Option<f64>,
    /// RMS e (rad).
    pub rms_e: Option<f64>,
    /// max |e| over the second half of the run (rad).
    pub max_abs_e_late: Option<f64>,
    /// RMS e over the second half (rad).
    pub rms_e_late: Option<f64>,
    /// Where the second half starts (s).
    pub late_from_s: f64,
    /// The settle band (rad).
    pub settle_band: f64,
    /// The first time after which |e| < band holds to the end (s); null if never.
    pub settle_time_s: Option<f64>,
}

/// How far the driver's measurement and the controller's estimate were from the plant's true
/// state, over the second half of the run (rad, rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensingReport {
    /// The encoder's counts per revolution (0 = no encoder).
    pub counts_per_rev: u32,
    /// Whether the driver measured θ̇.
    pub velocity_measured: bool,
    /// max |θ_measured − θ|.
    pub max_abs_theta_meas_err_late: f64,
    /// max |θ̇_measured − θ̇|; null when not measured.
    pub max_abs_omega_meas_err_late: Option<f64>,
    /// RMS (θ̇_measured − θ̇); null when not measured.
    pub rms_omega_meas_err_late: Option<f64>,
    /// max |θ̂ − θ| of what the law used.
    pub max_abs_theta_hat_err_late: f64,
    /// RMS (θ̂ − θ).
    pub rms_theta_hat_err_late: f64,
    /// max |θ̇̂ − θ̇| of what the law used.
    pub max_abs_omega_hat_err_late: f64,
    /// RMS (θ̇̂ − θ̇).
    pub rms_omega_hat_err_late: f64,
}

/// The plant's true parameters, as the emulator knows them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// J.
    pub j: f64,
    /// B.
    pub b: f64,
    /// d₊ (V).
    pub d_plus: f64,
    /// d₋ (V).
    pub d_minus: f64,
}

/// The estimates used at the last recorded step, against the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EstimatesReport {
    /// Ĵ.
    pub j_hat: f64,
    /// B̂.
    pub b_hat: f64,
    /// d̂₊ (V).
    pub d_plus_hat: f64,
    /// d̂₋ (V).
    pub d_minus_hat: f64,
    /// The emulator's true values.
    pub truth: Option<Truth>,
}

/// The voltage the amplifier applied.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InputReport {
    /// max |u| (V).
    pub max_abs_u: Option<f64>,
    /// RMS u (V).
    pub rms_u: Option<f64>,
}

/// Fault and timing counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counters {
    /// Commands that reached the plant more than one period after their state (or never).
    pub deadline_misses: u64,
    /// Samples missing from the stream (gaps in `seq`).
    pub lost_samples: u64,
    /// Samples rejected by the monitor (non-increasing `seq`, wrong layout, non-finite).
    pub rejected_samples: u64,
    /// Driver watchdog trips: spells of states flagged `stale_command`.
    pub watchdog_trips: u64,
    /// The longest a trip took: periods from the last command's arrival to the first state
    /// showing zero volts (the contract: at most `watchdog_periods + 1`); 0 if none.
    pub worst_time_to_safe_periods: u64,
    /// States flagged `stale_command` whose output was not zero volts (must stay 0).
    pub stale_states_with_output: u64,
    /// Times the driver restarted (its `seq` began again at 0).
    pub driver_restarts: u64,
    /// States flagged `stale_command` (the driver output zero volts).
    pub stale_command_states: u64,
    /// Commands flagged `stale_state` (the controller went safe).
    pub stale_state_commands: u64,
    /// Commands flagged `invalid_state` (the controller rejected the state).
    pub invalid_state_commands: u64,
    /// States flagged `invalid_command`: the driver rejected the command before (non-finite,
    /// beyond `limits.u_max_cmd_v`, wrong layout) and put out zero volts instead.
    #[serde(default)]
    pub invalid_command_states: u64,
    /// Commands with `LAW_RESET`: the law diverged and its estimates started over.
    #[serde(default)]
    pub law_resets: u64,
    /// Driver periods that woke after their next deadline.
    pub overruns: u64,
    /// Periods lost (gaps in `seq`) among the first [`crate::recorder::STARTUP_PERIODS`] of a
    /// driver's run: what start-up costs (a driver that maps its peers' segments after state 0
    /// stalls 100+ periods here).
    #[serde(default)]
    pub startup_lost_periods: u64,
    /// States no command answered before the next state.
    pub unanswered_states: u64,
    /// Commands that answered no state the recorder saw.
    pub unmatched_commands: u64,
    /// Status reports (`common::status`) not used: beyond the monitor's room, of another
    /// layout, or a line it does not understand.
    #[serde(default)]
    pub status_reports_dropped: u64,
}

/// Wall time of the loop alone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// The loop's wall time, without start-up or file output (s).
    pub loop_s: f64,
    /// Simulated time / `loop_s`.
    pub real_time_factor: f64,
}

/// What one real-time setting did in one process.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RtItem {
    /// `plant`, `controller`, `monitor`.
    pub process: String,
    /// `core`, `sched_fifo`, `mlockall`, `timer_slack`.
    pub setting: String,
    /// Whether it took effect.
    pub applied: bool,
    /// What was asked for, and why it was refused if it was.
    pub detail: String,
}

/// One change of the drive's state (`report.json` `drive_state.first`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DriveTransition {
    /// The first state's `seq` in the new drive state.
    pub step: u64,
    /// The drive state before (`enabled`, `disabled`, `quick_stop`, `fault`).
    pub from: String,
    /// The drive state from `step` on.
    pub to: String,
    /// The new state's `drive_error_code` (CiA 402 0x603F; 0 but into `fault`).
    pub error_code: u16,
}

/// Transitions into each drive state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DriveStateCounts {
    /// Into "operation enabled" (a drive enabled again).
    pub enabled: u64,
    /// Into disabled.
    pub disabled: u64,
    /// Into quick stop.
    pub quick_stop: u64,
    /// Into fault (a changed error code while in fault counts as one too).
    pub fault: u64,
}

/// What the drive's state did over the run (`report.json` `drive_state`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DriveStateReport {
    /// The first recorded state's drive state.
    pub initial: String,
    /// How many times it changed.
    pub transitions: u64,
    /// Of those, into each state.
    pub into: DriveStateCounts,
    /// States recorded with the drive not enabled.
    pub states_not_enabled: u64,
    /// The first transitions (at most `DRIVE_TRANSITIONS_KEPT`), in order.
    pub first: Vec<DriveTransition>,
}

/// `report.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Scenario name.
    pub scenario: String,
    /// `sim`, `lockstep` or `realtime`.
    pub mode: String,
    /// Steps recorded.
    pub steps: u64,
    /// The period (s).
    pub dt_s: f64,
    /// Tracking figures.
    pub tracking: Tracking,
    /// Final estimates (null for a run that recorded no command).
    pub estimates: Option<EstimatesReport>,
    /// Applied voltage figures.
    pub input: InputReport,
    /// The sensor's and the observer's errors against the plant's true state (late half), when
    /// an emulator gave it; `null` with a real driver.
    #[serde(default)]
    pub sensing: Option<SensingReport>,
    /// Latency percentiles per metric (empty for `sim`).
    pub latency_ns: BTreeMap<String, LatencySummary>,
    /// Counters.
    pub counters: Counters,
    /// The drive's state: its transitions, step by step (null when no state was recorded).
    #[serde(default)]
    pub drive_state: Option<DriveStateReport>,
    /// Wall time.
    pub wall: Wall,
    /// Real-time settings per process, from their status reports (empty for `sim`).
    pub rt: Vec<RtItem>,
    /// The end-of-run counters each loop process reported, by process name (empty for `sim`,
    /// and for a driver that sends no status).
    #[serde(default)]
    pub processes: BTreeMap<String, BTreeMap<String, u64>>,
    /// What `record.mcap` holds (absent without a record: `sim`, `--record none`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub record: Option<crate::record::RecordCounts>,
    /// The Foxglove live server's per-topic counts (`--foxglove`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub foxglove: Option<crate::foxglove::FoxgloveCounts>,
    /// The monitor process's CPU time (s, every thread's) from its start until its loop and
    /// record were done, before the report files and plots: what monitoring the run cost
    /// (absent for `sim`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub monitor_cpu_s: Option<f64>,
    /// `[rt] break_us` armed a kernel trace: whether a period breached it, and what held the
    /// loop's core before (absent when not armed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kernel_trace: Option<crate::ktrace::KernelTrace>,
    /// Realtime: per loop core, the hypervisor's steal and everyone else's CPU there, over the
    /// run and per second (empty otherwise).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cores: Vec<crate::cpustat::CoreUse>,
    /// Realtime: the signed period error (publication spacing − period), early and late, from
    /// its 1 µs histogram (`period_error.hist`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub period_error_us: Option<crate::jitterhist::SignedSummary>,
}

impl Report {
    /// Writes `report.json` (pretty, stable key order).
    pub fn write_json(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text + "\n")
    }

    /// Reads a `report.json` written by [`Self::write_json`].
    pub fn read_json(path: &Path) -> std::io::Result<Self> {
        let text = std::fs::read_to_string(path)?;
        serde_json::from_str(&text).map_err(std::io::Error::other)
    }

    /// A few lines for a person.
    pub fn summary(&self) -> String {
        let f = |v: Option<f64>| v.map_or_else(|| "-".to_owned(), |x| format!("{x:.3e}"));
        let mut out = format!(
            "{} ({}): {} steps, max|e| {} rad, late max|e| {} rad, rms e {} rad, settle {}\n",
            self.scenario,
            self.mode,
            self.steps,
            f(self.tracking.max_abs_e),
            f(self.tracking.max_abs_e_late),
            f(self.tracking.rms_e),
            self.tracking.settle_time_s.map_or_else(|| "never".to_owned(), |t| format!("{t:.4} s")),
        );
        if let Some(e) = &self.estimates {
            out += &format!(
                "  estimates: J^ {:.4e} B^ {:.4e} d+^ {:.4} d-^ {:.4}",
                e.j_hat, e.b_hat, e.d_plus_hat, e.d_minus_hat
            );
            if let Some(t) = &e.truth {
                out += &format!(" (truth {:.4e} {:.4e} {:.4} {:.4})", t.j, t.b, t.d_plus, t.d_minus);
            }
            out += "\n";
        }
        out += &format!(
            "  loop {:.3} s wall, real-time factor {:.1}\n",
            self.wall.loop_s, self.wall.real_time_factor
        );
        for (name, s) in &self.latency_ns {
            out += &format!(
                "  {name:<14} p50 {:>8} p99 {:>8} p99.9 {:>8} max {:>9} ns (step {})\n",
                s.p50, s.p99, s.p999, s.max, s.max_at_step
            );
        }
        let c = &self.counters;
        if self.mode != "sim" {
            out += &format!(
                "  deadline misses {}, lost {}, rejected {}, stale-command states {}, stale-state commands {}, overruns {}\n",
                c.deadline_misses, c.lost_samples, c.rejected_samples, c.stale_command_states, c.stale_state_commands, c.overruns
            );
        }
        if let Some(d) = self.drive_state.as_ref().filter(|d| d.transitions > 0) {
            out += &format!(
                "  drive state: {} transitions (into fault {}, disabled {}, quick stop {}, enabled {}), {} states not enabled",
                d.transitions, d.into.fault, d.into.disabled, d.into.quick_stop, d.into.enabled, d.states_not_enabled
            );
            if let Some(t) = d.first.first() {
                out += &format!(
                    "; first at step {}: {} -> {} (error code {:#06x})",
                    t.step, t.from, t.to, t.error_code
                );
            }
            out += "\n";
        }
        for c in &self.cores {
            let others = c.others_ms.zip(c.others_pct).map_or_else(
                || "others not known".to_owned(),
                |(ms, pct)| format!("others {ms:.0} ms ({pct:.1} %)"),
            );
            out += &format!(
                "  core {} ({}): steal {:.0} ms ({:.1} %, worst second {:.0} ms), {others}\n",
                c.core,
                if c.processes.is_empty() { "-".to_owned() } else { c.processes.join(", ") },
                c.steal_ms,
                c.steal_pct,
                c.steal_per_s_ms.iter().copied().fold(0.0, f64::max)
            );
        }
        if let Some(k) = &self.kernel_trace {
            match (k.step, &k.metric, k.value_us) {
                (Some(step), Some(metric), Some(v)) => {
                    out += &format!(
                        "  kernel trace: step {step}, {metric} {v:.0} µs > {} µs: {}\n",
                        k.break_us, k.verdict
                    );
                }
                _ => out += &format!("  kernel trace: armed at {} µs, {}\n", k.break_us, k.verdict),
            }
        }
        out
    }
}
