//! What a bench reports: the rows of its table, everything measured ([`BenchReport`], which is
//! `bench.json`) and the table a person reads ([`table`], also `bench.txt`).

use super::machine::{Machine, Noise};
use super::offline::OfflineResult;
use super::plan::{Plan, Settings};
use super::ratios::Ratio;
use super::stats::{us, Dist};
use super::{io_error, loop_run, stress, BenchError, LockstepSummary};
use monitor::report::{Counters, RtItem};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// One line of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Stable key: `calibration_hybrid`, `calibration_sleep`, `cyclictest`, `iceoryx2_busy`,
    /// `iceoryx2_event`, `uds_busy`, `uds_blocking`, `loop_<metric>`, `offline_law_step`.
    pub id: String,
    /// For people.
    pub label: String,
    /// What the values are: `wake latency` or `round trip` or the loop metric's meaning.
    pub measures: String,
    /// The distribution (ns), absent when the part failed or did not run.
    pub dist_ns: Option<Dist>,
    /// Anything worth knowing beside the numbers (lost round trips, overruns, scheduling).
    pub note: String,
    /// Why there are no numbers.
    pub error: Option<String>,
    /// What the real-time settings did in the processes measuring it.
    pub rt: Vec<RtItem>,
    /// Load from outside the bench meanwhile.
    pub machine_meanwhile: Option<Noise>,
}

/// What the realtime loop run reported beside its latencies.
#[derive(Debug, Clone, Serialize)]
pub struct LoopSummary {
    /// Steps recorded.
    pub steps: u64,
    /// Its counters (deadline misses, overruns, lost samples, …).
    pub counters: Counters,
    /// CPU per loop process over the middle of the run.
    pub cpu: Vec<loop_run::CpuUse>,
    /// The CPU window (s).
    pub cpu_window_s: f64,
    /// Its report folder.
    pub out: String,
    /// Its signed period error, latest (µs).
    pub period_error_max_us: Option<f64>,
    /// `--break-us`: what the kernel trace caught (absent when not armed).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub kernel_trace: Option<monitor::ktrace::KernelTrace>,
}

/// Everything one bench measured (`bench.json`).
#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    /// When.
    pub date_utc: String,
    /// The command line.
    pub command: String,
    /// Where.
    pub machine: Machine,
    /// The scenario.
    pub scenario: String,
    /// Its settings: period, cores, priority, memory locking.
    pub settings: Settings,
    /// How long each part ran.
    pub plan: Plan,
    /// `--quick`.
    pub quick: bool,
    /// The `--stress` load, if any.
    pub stress: Option<stress::StressInfo>,
    /// The table.
    pub rows: Vec<Row>,
    /// The ratios and targets.
    pub ratios: Vec<Ratio>,
    /// The realtime loop run.
    pub loop_run: Option<LoopSummary>,
    /// The lockstep runs.
    pub lockstep: Option<LockstepSummary>,
    /// The offline closed loop and its trajectory-only baseline (the law's step is the row
    /// `offline_law_step`).
    pub offline: Option<OfflineResult>,
    /// The raw round trip and the loop, unarmed and armed, in alternated blocks.
    pub blocks: super::blocks::BlockSummary,
    /// `--load`: the idle column, then one per load.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub loads: Vec<super::loads::LoadResult>,
    /// `--bus`: the loop over EtherCAT beside the same loop over shared memory.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bus: Option<super::bus::BusResult>,
    /// Parts that failed (cyclictest not being installed is not a failure).
    pub failures: usize,
    /// The output folder (the peers' logs are in `logs/` there).
    pub out: String,
}

/// A row with no numbers yet.
pub(super) fn row(id: &str, label: &str, measures: &str) -> Row {
    Row {
        id: id.into(),
        label: label.into(),
        measures: measures.into(),
        dist_ns: None,
        note: String::new(),
        error: None,
        rt: Vec::new(),
        machine_meanwhile: None,
    }
}

/// Writes `bench.json` (the report) and `bench.txt` (the table) into `out`.
pub(super) fn write_files(out: &Path, report: &BenchReport) -> Result<(), BenchError> {
    let json = out.join("bench.json");
    let text = serde_json::to_string_pretty(report)
        .map_err(|e| BenchError::Io { path: json.clone(), source: e.into() })?;
    std::fs::write(&json, text + "\n").map_err(io_error(&json))?;
    let txt = out.join("bench.txt");
    std::fs::write(&txt, table(report)).map_err(io_error(&txt))?;
    Ok(())
}

/// The table a person reads (also `bench.txt`).
///
/// Long because it is the table: one block per section, in the order printed.
pub fn table(r: &BenchReport) -> String {
    let mut out = String::new();
    let m = &r.machine;
    let _ = writeln!(
        out,
        "servo-loop bench, {}: {}, {} cores{}, Linux {}",
        r.date_utc,
        m.cpu,
        m.nproc,
        if m.virtual_machine { " (virtual machine)" } else { "" },
        m.kernel
    );
    let s = &r.settings;
    let core = |c: Option<usize>| c.map_or_else(|| "unpinned".to_owned(), |c| format!("core {c}"));
    let _ = writeln!(
        out,
        "scenario {}: period {} µs; plant side {}, controller side {}; SCHED_FIFO {} where a part sleeps; mlockall {}",
        r.scenario,
        s.period_ns as f64 * 1e-3,
        core(s.rt.plant_core),
        core(s.rt.controller_core),
        s.rt.fifo_priority,
        if s.rt.lock_memory { "on" } else { "off" }
    );
    let load =
        r.stress.as_ref().map_or_else(|| "none".to_owned(), |st| format!("{} on {}", st.tool, st.note));
    let _ = writeln!(
        out,
        "command: {}; calibration {} s each, {} round trips per ping-pong, loop {} s; load: {load}\n",
        r.command, r.plan.calibration_s, r.plan.round_trips, r.plan.loop_s
    );
    let _ = writeln!(
        out,
        "{:<37} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}  {:>5} {:>6}  notes",
        "(µs)", "n", "p50", "p90", "p99", "p99.9", "p99.99", "max", "steal", "others"
    );
    for row in &r.rows {
        let (steal, others) = row.machine_meanwhile.map_or_else(
            || (String::new(), String::new()),
            |n| (format!("{:.1}%", n.steal_pct), format!("{:.0}%", n.other_processes_pct)),
        );
        match (&row.dist_ns, &row.error) {
            (Some(d), _) => {
                let c = d.columns();
                let _ = writeln!(
                    out,
                    "{:<37} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}  {steal:>5} {others:>6}  {}",
                    row.label,
                    d.count,
                    us(c[0]),
                    us(c[1]),
                    us(c[2]),
                    us(c[3]),
                    us(c[4]),
                    us(c[5]),
                    row.note
                );
            }
            (None, Some(e)) => {
                let first = e.lines().next().unwrap_or_default();
                let _ = writeln!(out, "{:<37} FAILED: {first}", row.label);
            }
            (None, None) => {
                let _ = writeln!(out, "{:<37} {}", row.label, row.note);
            }
        }
    }
    let _ = writeln!(out, "\n{:<58} {:>7}  {:<7} ", "ratio", "value", "target");
    let ratio_line = |out: &mut String, q: &Ratio| {
        let v = q.value.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.2}"));
        let spread = q
            .spread
            .map_or_else(String::new, |s| format!("  (blocks: {}, min {:.2}, max {:.2})", s.n, s.min, s.max));
        let _ = writeln!(out, "{:<58} {v:>7}  {} {:<4} {}{spread}", q.label, q.op, q.limit, q.verdict());
    };
    for q in &r.ratios {
        ratio_line(&mut out, q);
    }
    if let Some(l) = &r.loop_run {
        let c = &l.counters;
        let _ = writeln!(
            out,
            "\nloop: {} steps, deadline misses {}, overruns {}, lost samples {}, watchdog trips {}, unanswered states {}",
            l.steps, c.deadline_misses, c.overruns, c.lost_samples, c.watchdog_trips, c.unanswered_states
        );
        let _ = writeln!(
            out,
            "loop start-up: {} periods lost in the first {} (a driver that maps its peers after state 0 loses 100+)",
            c.startup_lost_periods,
            monitor::recorder::STARTUP_PERIODS
        );
        if !l.cpu.is_empty() {
            let cpu: Vec<String> =
                l.cpu.iter().map(|c| format!("{} {:.0} %", c.process, c.percent_of_core)).collect();
            let _ =
                writeln!(out, "loop CPU (% of one core, over {:.1} s): {}", l.cpu_window_s, cpu.join(", "));
        }
        if let Some(k) = &l.kernel_trace {
            let _ = writeln!(out, "loop kernel trace (--break-us {}): {}", k.break_us, k.verdict);
        }
        let _ = writeln!(out, "loop report folder: {}", l.out);
    }
    let refused: Vec<String> = r
        .rows
        .iter()
        .flat_map(|row| {
            row.rt
                .iter()
                .filter(|i| !i.applied)
                .map(move |i| format!("{} {}: {}", row.id, i.process, i.detail))
        })
        .collect();
    if !refused.is_empty() {
        let _ = writeln!(out, "real-time settings refused: {}", refused.join("; "));
    }
    if let Some(o) = &r.offline {
        let _ = writeln!(
            out,
            "\noffline, the whole scenario ({} steps), median of {}: closed loop {:.2} ms ({:.1} ns/step), \
             trajectory alone {:.2} ms ({:.1} ns/step)",
            o.steps,
            o.repeats,
            o.closed_loop_s * 1e3,
            o.closed_loop_s / o.steps.max(1) as f64 * 1e9,
            o.trajectory_s * 1e3,
            o.trajectory_s / o.steps.max(1) as f64 * 1e9
        );
    }
    if let Some(l) = &r.lockstep {
        let _ = writeln!(
            out,
            "\nlockstep, {} runs of the whole scenario, without and with record.mcap:",
            l.runs.len()
        );
        for (i, run) in l.runs.iter().enumerate() {
            let _ = writeln!(
                out,
                "  run {} ({}): loop {:.3} s, real-time factor {:.1}, {:.3} µs/step, io_latency p50 {}, monitor CPU {}",
                i + 1,
                if run.record { "record.mcap" } else { "no record" },
                run.loop_s,
                run.real_time_factor,
                run.per_step_us,
                run.io_p50_us.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.2} µs")),
                run.monitor_cpu_s.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.3} s"))
            );
        }
        if let (Some(with), Some(ratio)) =
            (l.median_per_step_with_record_us, l.per_step_with_record_over_raw_mean)
        {
            let _ = writeln!(
                out,
                "  with record.mcap: {with:.3} µs/step, {ratio:.2}× the raw round trip mean (the record's writer \
                 shares the loop's cores)"
            );
        }
        for f in &l.failures {
            let _ = writeln!(out, "  FAILED {f}");
        }
        for q in &l.targets {
            ratio_line(&mut out, q);
        }
    }
    blocks_table(&mut out, &r.blocks);
    loads_table(&mut out, &r.loads);
    if let Some(b) = &r.bus {
        bus_table(&mut out, b);
    }
    let worst_steal =
        r.rows.iter().filter_map(|row| row.machine_meanwhile).map(|n| n.steal_pct).fold(0.0, f64::max);
    let _ = writeln!(
        out,
        "\nsteal: CPU time the hypervisor gave to someone else while a part ran (worst {worst_steal:.1} % of one core); \
         others: CPU other processes used meanwhile (% of one core; a --stress load counts here). A miss under \
         either is the machine's, not the loop's"
    );
    if r.failures > 0 {
        let _ = writeln!(out, "{} part(s) FAILED; see the FAILED lines and {}/logs", r.failures, r.out);
    }
    out
}

/// The alternated blocks: per block the raw round trip and the loop, then the armed runs'
/// p99s against the unarmed ones'.
fn blocks_table(out: &mut String, b: &super::blocks::BlockSummary) {
    let opt = |v: Option<u64>| v.map_or_else(|| "n/a".to_owned(), us);
    let _ = writeln!(
        out,
        "\nalternated blocks ({} round trips, then the loop {} s unarmed and armed, order reversed every other block):",
        b.round_trips, b.loop_s
    );
    let _ = writeln!(
        out,
        "  {:<6} {:>10} {:>10} {:>8} {:>10} {:>10} {:>11} {:>11}",
        "block", "ping p50", "io p50", "ratio", "io p99", "wake p99", "armed io99", "armed wk99"
    );
    for (i, k) in b.blocks.iter().enumerate() {
        let armed = |v: Option<u64>| match k.armed_triggered {
            Some(true) => "fired".to_owned(),
            _ => opt(v),
        };
        let _ = writeln!(
            out,
            "  {:<6} {:>10} {:>10} {:>8} {:>10} {:>10} {:>11} {:>11}",
            i + 1,
            opt(k.ping_p50_ns),
            opt(k.loop_io_p50_ns),
            k.io_over_ping.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.2}")),
            opt(k.loop_io_p99_ns),
            opt(k.loop_wake_p99_ns),
            armed(k.armed_io_p99_ns),
            armed(k.armed_wake_p99_ns)
        );
    }
    match &b.armed {
        Some(a) => {
            let s = |x: &super::blocks::Spread| format!("{:.1} µs ({:.1}–{:.1})", x.median, x.min, x.max);
            let _ = writeln!(
                out,
                "  kernel trace armed, never triggered (rt.break_us = {}): wake p99 {} against unarmed {}; \
                 io p99 {} against {}: {}",
                a.break_us,
                s(&a.armed_wake_p99_us),
                s(&a.unarmed_wake_p99_us),
                s(&a.armed_io_p99_us),
                s(&a.unarmed_io_p99_us),
                if a.within_spread {
                    "within the unarmed runs' spread"
                } else {
                    "OUTSIDE the unarmed runs' spread"
                }
            );
        }
        None => {
            let _ = writeln!(out, "  {}", b.armed_note);
        }
    }
    for f in &b.failures {
        let _ = writeln!(out, "  FAILED {f}");
    }
}

/// `--load`: one line per load, cyclictest and the loop side by side.
fn loads_table(out: &mut String, loads: &[super::loads::LoadResult]) {
    if loads.is_empty() {
        return;
    }
    let _ = writeln!(out, "\nunder load (one at a time, on the core --stress would take; µs):");
    let _ = writeln!(
        out,
        "  {:<5} {:>25} {:>25} {:>25} {:>9} {:>7} {:>6}  load",
        "load",
        "cyclictest p50/p99/max",
        "loop wake p50/p99/max",
        "loop io p50/p99/max",
        "period+",
        "misses",
        "steal"
    );
    let three = |d: &Option<Dist>| {
        d.as_ref().map_or_else(|| "n/a".to_owned(), |d| format!("{}/{}/{}", us(d.p50), us(d.p99), us(d.max)))
    };
    for l in loads {
        let _ = writeln!(
            out,
            "  {:<5} {:>25} {:>25} {:>25} {:>9} {:>7} {:>6}  {}",
            l.load,
            three(&l.cyclictest_ns),
            three(&l.loop_wake_ns),
            three(&l.loop_io_ns),
            l.loop_period_error_max_us.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.0}")),
            l.loop_deadline_misses.map_or_else(|| "n/a".to_owned(), |v| v.to_string()),
            l.machine_meanwhile.map_or_else(String::new, |n| format!("{:.1}%", n.steal_pct)),
            l.command.as_deref().unwrap_or("none")
        );
        for e in &l.errors {
            let _ = writeln!(out, "        FAILED {e}");
        }
    }
}

fn bus_table(out: &mut String, b: &super::bus::BusResult) {
    let _ = writeln!(out, "\nthe loop over EtherCAT (ecat-driver ↔ ecat-drive-sim, lab) beside shared memory, paper-pd at {} µs (µs):", b.dt_us);
    let three = |d: &Option<Dist>| {
        d.as_ref().map_or_else(|| "n/a".to_owned(), |d| format!("{}/{}/{}", us(d.p50), us(d.p99), us(d.max)))
    };
    let _ = writeln!(
        out,
        "  {:<9} {:>25} {:>25} {:>7} {:>10}",
        "transport", "io p50/p99/max", "wake p50/p99/max", "misses", "late max|e|"
    );
    for (name, t) in [("bus", &b.bus), ("shm", &b.shm)] {
        let _ = writeln!(
            out,
            "  {:<9} {:>25} {:>25} {:>7} {:>10}",
            name,
            three(&t.io_ns),
            three(&t.wake_ns),
            t.deadline_misses.map_or_else(|| "n/a".to_owned(), |v| v.to_string()),
            t.late_max_abs_e_rad.map_or_else(|| "n/a".to_owned(), |v| format!("{v:.3e}")),
        );
    }
    if let Some(f) = &b.bus_figures {
        let dc = f
            .dc_sync_offset_us
            .map_or_else(|| "no DC".to_owned(), |d| format!("{:.0}/{:.0}/{:.0}", d[0], d[1], d[2]));
        let _ = writeln!(
            out,
            "  frames {} (lost {}), lost periods {}, drive faults {}; frame round trip p50/p99/max {:.0}/{:.0}/{:.0}; DC offset p50/p99/max {dc}",
            f.frames, f.lost_frames, f.lost_periods, f.drive_faults, f.round_trip_us[0], f.round_trip_us[1], f.round_trip_us[2]
        );
    }
    if let Some(r) = b.io_p50_bus_over_shm {
        let _ = writeln!(out, "  io_latency p50, bus over shared memory: {r:.2}");
    }
    for e in &b.errors {
        let _ = writeln!(out, "  FAILED {e}");
    }
}
