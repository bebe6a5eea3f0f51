//! The parts of a bench, in the order they run, each a function of the shared [`Bench`] that
//! returns its rows (a part that fails is a row with an error, never an early exit):
//! 1. the OS baseline ([`calibration`], [`cyclictest`]); 2./3. the ping-pongs ([`ping_pongs`]);
//! 4. the realtime loop ([`realtime_loop`]); 6. the maths alone ([`offline`]).

use super::calibrate::{self, Cyclictest};
use super::machine::{CpuSnap, Noise};
use super::offline::{self, OfflineResult};
use super::peer::{CalibrationWait, PeerResult, RtArgs, Transport};
use super::proc::{MeasureError, Proc};
use super::report::row;
use super::stats::Dist;
use super::{loop_run, Bench, BenchOptions, LoopSummary, Plan, Row};
use monitor::latency::{Metric, METRICS};
use monitor::record::RecordKind;
use monitor::report::RtItem;
use std::path::Path;
use std::time::Duration;

/// 1. The calibration loops: the plant's own clock and wait doing no work, then a plain sleep.
pub(super) fn calibration(bench: &Bench<'_>) -> Vec<Row> {
    let (opts, plan, settings) = (bench.opts, &bench.plan, &bench.settings);
    let mut rows = Vec::new();
    for (wait, id, label, note) in [
        (
            CalibrationWait::Hybrid,
            "calibration_hybrid",
            "calibration: plant's clock + wait",
            "sleep to period/5 before, then spin",
        ),
        (
            CalibrationWait::Sleep,
            "calibration_sleep",
            "calibration: clock_nanosleep only",
            "cyclictest's method",
        ),
    ] {
        eprintln!("bench: {label}, {} s", plan.calibration_s);
        let mut r = row(id, label, "wake-up − absolute deadline");
        r.note = note.into();
        let before = CpuSnap::take();
        match calibrate::calibration(
            &opts.exe,
            &bench.logs,
            &bench.plant(true),
            settings.period_ns,
            plan.calibration_s,
            wait,
        ) {
            Ok(res) => fill(&mut r, res, |res| {
                if res.overrun_periods > 0 {
                    format!("; {} periods overrun", res.overrun_periods)
                } else {
                    String::new()
                }
            }),
            Err(e) => r.error = Some(e.to_string()),
        }
        r.machine_meanwhile = Some(Noise::between(&before, &CpuSnap::take()));
        rows.push(r);
    }
    rows
}

/// 1. `cyclictest` itself, when it is installed (a note, not a failure, when it is not).
pub(super) fn cyclictest(bench: &Bench<'_>) -> Row {
    os_tool(bench, "cyclictest", "rt-tests", calibrate::cyclictest)
}

/// 1. `jitterdebugger`, the second OS baseline, when it is installed.
pub(super) fn jitterdebugger(bench: &Bench<'_>) -> Row {
    os_tool(bench, "jitterdebugger", "jitterdebugger", calibrate::jitterdebugger)
}

/// An OS baseline tool's row: `measure` on the plant's core and priority, for the
/// calibration's length.
fn os_tool(bench: &Bench<'_>, name: &str, package: &str, measure: calibrate::OsTool) -> Row {
    let (plan, settings) = (&bench.plan, &bench.settings);
    let mut r = row(name, name, "wake-up − absolute deadline");
    let before = CpuSnap::take();
    eprintln!("bench: {name}, {} s (if installed)", plan.calibration_s);
    match measure(&bench.logs, &bench.plant(true), settings.period_ns, plan.calibration_s) {
        Ok(Some(Cyclictest { dist, overflows, command, rt })) => {
            r.dist_ns = dist;
            r.rt = rt;
            r.note = format!(
                "{command}{}",
                if overflows > 0 { format!("; {overflows} overflows") } else { String::new() }
            );
            r.machine_meanwhile = Some(Noise::between(&before, &CpuSnap::take()));
        }
        Ok(None) => r.note = format!("not installed (Debian/Ubuntu: apt install {package})"),
        Err(e) => r.error = Some(e.to_string()),
    }
    r
}

/// 2./3. The ping-pongs: iceoryx2 and a Unix domain socket, each busy-polling and sleeping.
pub(super) fn ping_pongs(bench: &Bench<'_>) -> Vec<Row> {
    let (opts, plan, settings) = (bench.opts, &bench.plan, &bench.settings);
    let mut rows = Vec::new();
    for transport in Transport::ALL {
        let (id, label) = match transport {
            Transport::IoxBusy => ("iceoryx2_busy", "iceoryx2 ping-pong, busy-poll"),
            Transport::IoxEvent => ("iceoryx2_event", "iceoryx2 ping-pong, event"),
            Transport::UdsBusy => ("uds_busy", "UDS ping-pong, busy-poll"),
            Transport::UdsBlocking => ("uds_blocking", "UDS ping-pong, blocking"),
        };
        eprintln!("bench: {label}, {} round trips", plan.round_trips);
        let endpoint = match transport {
            Transport::IoxBusy | Transport::IoxEvent => bench.prefix(id),
            Transport::UdsBusy | Transport::UdsBlocking => std::env::temp_dir()
                .join(format!("servo-bench-{}-{id}.sock", bench.tag))
                .display()
                .to_string(),
        };
        let mut r = row(
            id,
            label,
            &format!(
                "round trip, {} B out, {} B back",
                core::mem::size_of::<common::sample::StateSample>(),
                core::mem::size_of::<common::sample::CommandSample>()
            ),
        );
        let before = CpuSnap::take();
        let sleeps = transport.sleeps();
        let (ping_rt, echo_rt) = (bench.plant(sleeps), bench.controller(sleeps));
        match ping_pong(opts, &bench.logs, transport, &endpoint, &ping_rt, &echo_rt, plan) {
            Ok((res, echo_rt)) => {
                fill(&mut r, res, |res| {
                    let mut n = String::new();
                    if res.lost > 0 {
                        n += &format!("; {} lost", res.lost);
                    }
                    n
                });
                r.rt.extend(echo_rt);
                let sched = if sleeps && settings.rt.fifo_priority > 0 {
                    format!("SCHED_FIFO {} (both sides sleep)", settings.rt.fifo_priority)
                } else {
                    "normal scheduling (both sides spin)".to_owned()
                };
                r.note = format!("{sched}{}", r.note);
            }
            Err(e) => r.error = Some(e.to_string()),
        }
        r.machine_meanwhile = Some(Noise::between(&before, &CpuSnap::take()));
        rows.push(r);
    }
    rows
}

/// 4. The loop in `realtime` (`servo-loop run`): one row per latency metric, and its summary.
pub(super) fn realtime_loop(bench: &Bench<'_>) -> (Vec<Row>, Option<LoopSummary>) {
    let (opts, plan) = (bench.opts, &bench.plan);
    eprintln!("bench: the loop, servo-loop run --mode realtime --duration {}", plan.loop_s);
    let before = CpuSnap::take();
    let run = loop_run::run(
        &opts.exe,
        &bench.scenario_file,
        "realtime",
        Some(plan.loop_s),
        &opts.out.join("loop"),
        &bench.prefix("loop"),
        RecordKind::Mcap,
    );
    let noise = Noise::between(&before, &CpuSnap::take());
    let mut rows = Vec::new();
    let loop_summary = match &run {
        Ok(run) => {
            for m in METRICS {
                let mut r = row(
                    &format!("loop_{}", m.name()),
                    &format!("loop {}", m.name()),
                    monitor::table::meaning(m),
                );
                r.dist_ns = run.report.latency_ns.get(m.name()).map(Dist::of_summary);
                if r.dist_ns.is_none() {
                    r.error = Some("not in the loop's report".into());
                }
                r.rt.clone_from(&run.report.rt);
                r.machine_meanwhile = Some(noise);
                if m == Metric::IoLatency {
                    r.note = format!("deadline misses {}", run.report.counters.deadline_misses);
                }
                if m == Metric::WakeLatency {
                    let c = &run.report.counters;
                    r.note = format!(
                        "overruns {}, lost periods {} ({} of them in the first {} periods)",
                        c.overruns,
                        c.lost_samples,
                        c.startup_lost_periods,
                        monitor::recorder::STARTUP_PERIODS
                    );
                }
                rows.push(r);
            }
            Some(LoopSummary {
                steps: run.report.steps,
                counters: run.report.counters,
                cpu: run.cpu.clone(),
                cpu_window_s: run.cpu_window_s,
                out: run.out.display().to_string(),
                period_error_max_us: run.report.period_error_us.as_ref().map(|p| p.max_us),
                kernel_trace: run.report.kernel_trace.clone(),
            })
        }
        Err(e) => {
            for m in METRICS {
                let mut r = row(
                    &format!("loop_{}", m.name()),
                    &format!("loop {}", m.name()),
                    monitor::table::meaning(m),
                );
                r.error = Some(e.to_string());
                rows.push(r);
            }
            None
        }
    };
    (rows, loop_summary)
}

/// The maths alone (part 6), on the controller's core with its settings: the law's step (a
/// row), the offline closed loop and its baseline.
pub(super) fn offline(bench: &Bench<'_>) -> (Row, Option<OfflineResult>) {
    let repeats = if bench.opts.quick { 3 } else { 7 };
    eprintln!("bench: the law's step and the offline loop, {repeats} runs of the whole scenario");
    let mut r = row(
        "offline_law_step",
        "offline: the law's step",
        "Supervisor::on_state, per step of a closed-loop run, timed as compute is",
    );
    let before = CpuSnap::take();
    let result = match offline::measure(
        &bench.opts.exe,
        &bench.logs,
        &bench.controller(false),
        &bench.scenario_file,
        repeats,
    ) {
        Ok(res) => {
            r.dist_ns = res.law_step;
            r.rt.clone_from(&res.rt);
            r.note = "gate, observer, recovery, reference, law: what compute holds but IPC".into();
            Some(res)
        }
        Err(e) => {
            r.error = Some(e.to_string());
            None
        }
    };
    r.machine_meanwhile = Some(Noise::between(&before, &CpuSnap::take()));
    (r, result)
}

/// Puts a peer's result into its row.
fn fill(r: &mut Row, res: PeerResult, note: impl Fn(&PeerResult) -> String) {
    r.note += &note(&res);
    r.dist_ns = res.dist;
    if r.dist_ns.is_none() {
        r.error = Some("no sample".into());
    }
    r.rt = res.rt;
}

/// One ping-pong: the echo on the controller's core, then the ping on the plant's.
pub(super) fn ping_pong(
    opts: &BenchOptions,
    logs: &Path,
    transport: Transport,
    endpoint: &str,
    ping_rt: &RtArgs,
    echo_rt: &RtArgs,
    plan: &Plan,
) -> Result<(PeerResult, Vec<RtItem>), MeasureError> {
    let flag = transport.flag();
    let mut echo_args: Vec<String> = vec!["bench-peer".into(), "echo".into()];
    echo_args.extend(echo_rt.to_args());
    echo_args.extend(["--transport".into(), flag.into(), "--endpoint".into(), endpoint.into()]);
    let mut echo =
        Proc::spawn(&format!("the {flag} echo"), &opts.exe, &echo_args, logs, &format!("echo-{flag}"))?;
    let echo_ready = echo.expect("ready", Duration::from_secs(30))?;
    let echo_items: Vec<RtItem> = serde_json::from_str(&echo_ready).unwrap_or_default();
    let mut ping_args: Vec<String> = vec!["bench-peer".into(), "ping".into()];
    ping_args.extend(ping_rt.to_args());
    ping_args.extend([
        "--transport".into(),
        flag.into(),
        "--endpoint".into(),
        endpoint.into(),
        "--round-trips".into(),
        plan.round_trips.to_string(),
        "--warmup".into(),
        plan.warmup.to_string(),
    ]);
    let what = format!("the {flag} ping");
    let mut ping = Proc::spawn(&what, &opts.exe, &ping_args, logs, &format!("ping-{flag}"))?;
    ping.expect("ready", Duration::from_secs(30))?;
    // At worst every round trip times out at 100 ms until 1000 are lost: ~100 s.
    let limit = Duration::from_secs(150) + Duration::from_micros(plan.round_trips + plan.warmup) * 200;
    let line = ping.expect("result", limit)?;
    ping.finish(Duration::from_secs(10))?;
    echo.finish(Duration::from_secs(10))?;
    let result = serde_json::from_str(&line).map_err(|e| MeasureError::Protocol {
        what,
        line,
        reason: e.to_string(),
    })?;
    Ok((result, echo_items))
}
