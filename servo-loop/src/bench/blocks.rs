//! Ratios that hold on a noisy machine: the raw iceoryx2 round trip and the realtime loop,
//! alternated in short blocks, and the loop with its kernel trace armed but never triggered,
//! beside them in the same blocks.
//!
//! On a shared VM the raw round trip itself moves 3× between two runs a minute apart, so a
//! ratio against one baseline measured once says more of the minute than of the loop. Each
//! block measures both sides within a few seconds; the ratio is the median of the per-block
//! ratios, with its spread (min, max). The order within a block alternates (ping, loop, armed;
//! then armed, loop, ping), so a drift across the bench weighs on both sides alike.
//!
//! The armed runs carry `rt.break_us` = [`NEVER_US`]: the tracer runs on the loop's cores the
//! whole time, the loop checks each period against the threshold, and nothing fires. Their
//! p99s are set against the spread of the unarmed runs of the same blocks.

use super::peer::Transport;
use super::stats::{median, Dist};
use super::{loop_run, Bench, Plan};
use monitor::record::RecordKind;
use serde::Serialize;
use std::path::Path;

/// The armed runs' threshold (µs): 10 s, which no period of a run that ends reaches.
pub const NEVER_US: u32 = 10_000_000;

/// Median, min and max of a few values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Values.
    pub n: usize,
    /// Their median.
    pub median: f64,
    /// The smallest.
    pub min: f64,
    /// The largest.
    pub max: f64,
}

impl Spread {
    /// The spread of `values`, absent when there are none.
    pub fn of(values: &[f64]) -> Option<Self> {
        let median = median(values.to_vec())?;
        let min = values.iter().copied().fold(f64::INFINITY, f64::min);
        let max = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        Some(Self { n: values.len(), median, min, max })
    }

    /// Whether `v` lies within `[min, max]`.
    pub fn holds(&self, v: f64) -> bool {
        self.min <= v && v <= self.max
    }
}

/// One block.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Block {
    /// The raw iceoryx2 busy round trip p50 (ns).
    pub ping_p50_ns: Option<u64>,
    /// The loop's `io_latency` p50 (ns).
    pub loop_io_p50_ns: Option<u64>,
    /// The loop's `io_latency` p99 (ns).
    pub loop_io_p99_ns: Option<u64>,
    /// The loop's `wake_latency` p99 (ns).
    pub loop_wake_p99_ns: Option<u64>,
    /// The armed loop's `io_latency` p99 (ns).
    pub armed_io_p99_ns: Option<u64>,
    /// The armed loop's `wake_latency` p99 (ns).
    pub armed_wake_p99_ns: Option<u64>,
    /// Whether the armed run's trace fired after all (its figures then are not counted).
    pub armed_triggered: Option<bool>,
    /// `loop_io_p50_ns / ping_p50_ns`.
    pub io_over_ping: Option<f64>,
}

/// The loop with its trace armed, never triggered, against the unarmed runs of the same blocks.
#[derive(Debug, Clone, Serialize)]
pub struct ArmedCost {
    /// The armed runs' threshold (µs).
    pub break_us: u32,
    /// The unarmed runs' `wake_latency` p99 (µs).
    pub unarmed_wake_p99_us: Spread,
    /// The armed runs' `wake_latency` p99 (µs).
    pub armed_wake_p99_us: Spread,
    /// The unarmed runs' `io_latency` p99 (µs).
    pub unarmed_io_p99_us: Spread,
    /// The armed runs' `io_latency` p99 (µs).
    pub armed_io_p99_us: Spread,
    /// The armed median within the unarmed runs' spread, for `wake_latency` and `io_latency`.
    pub within_spread: bool,
}

/// The blocks and what they say.
#[derive(Debug, Clone, Serialize)]
pub struct BlockSummary {
    /// Each block, in order.
    pub blocks: Vec<Block>,
    /// Round trips per block's ping-pong.
    pub round_trips: u64,
    /// Each loop run (s).
    pub loop_s: f64,
    /// Loop `io_latency` p50 over the raw round trip p50, per block.
    pub io_over_ping: Option<Spread>,
    /// The armed loop's cost, when the trace could be armed here.
    pub armed: Option<ArmedCost>,
    /// Why there is no armed comparison, if there is none.
    pub armed_note: String,
    /// What failed.
    pub failures: Vec<String>,
}

/// Blocks per bench (`--quick`: 3).
pub fn count(quick: bool) -> usize {
    if quick {
        3
    } else {
        10
    }
}

/// Runs the blocks.
pub(super) fn alternated(bench: &Bench<'_>) -> BlockSummary {
    let (opts, plan) = (bench.opts, &bench.plan);
    let n = count(opts.quick);
    let round_trips = (plan.round_trips / n as u64).max(1_000);
    let loop_s = if opts.quick { 0.5 } else { 1.0 };
    let block_plan = Plan { round_trips, warmup: round_trips / 10, ..*plan };
    let mut blocks = Vec::new();
    let mut failures = Vec::new();
    // Cleared when the first armed run shows the trace cannot be armed here.
    let mut arm = Some(bench.armed_file.as_path());
    let mut armed_note = String::new();
    for i in 0..n {
        eprintln!(
            "bench: block {} of {n} (ping-pong {round_trips} round trips, the loop {loop_s} s, armed too)",
            i + 1
        );
        let mut b = Block::default();
        let steps: [u8; 3] = if i % 2 == 0 { [0, 1, 2] } else { [2, 1, 0] };
        for step in steps {
            match step {
                0 => {
                    let endpoint = bench.prefix(&format!("block-{i}-ping"));
                    let (ping, echo) = (bench.plant(false), bench.controller(false));
                    match super::parts::ping_pong(
                        opts,
                        &bench.logs,
                        Transport::IoxBusy,
                        &endpoint,
                        &ping,
                        &echo,
                        &block_plan,
                    ) {
                        Ok((res, _)) => b.ping_p50_ns = res.dist.map(|d| d.p50),
                        Err(e) => failures.push(format!("block {} ping-pong: {e}", i + 1)),
                    }
                }
                1 => match run_loop(bench, &bench.unarmed_file, &format!("block-{i}"), loop_s) {
                    Ok((wake, io, _)) => {
                        b.loop_wake_p99_ns = wake.map(|d| d.p99);
                        b.loop_io_p99_ns = io.as_ref().map(|d| d.p99);
                        b.loop_io_p50_ns = io.map(|d| d.p50);
                    }
                    Err(e) => failures.push(format!("block {} loop: {e}", i + 1)),
                },
                _ => {
                    let Some(file) = arm else { continue };
                    match run_loop(bench, file, &format!("block-{i}-armed"), loop_s) {
                        Ok((_, _, None)) => {
                            armed_note = format!(
                                "no armed runs: the kernel trace could not be armed here (the reason is in {})",
                                opts.out.join(format!("block-{i}-armed.log")).display()
                            );
                            arm = None;
                        }
                        Ok((wake, io, Some(triggered))) => {
                            b.armed_triggered = Some(triggered);
                            if !triggered {
                                b.armed_wake_p99_ns = wake.map(|d| d.p99);
                                b.armed_io_p99_ns = io.map(|d| d.p99);
                            }
                        }
                        Err(e) => failures.push(format!("block {} armed loop: {e}", i + 1)),
                    }
                }
            }
        }
        b.io_over_ping = match (b.loop_io_p50_ns, b.ping_p50_ns) {
            (Some(io), Some(ping)) if ping > 0 => Some(io as f64 / ping as f64),
            _ => None,
        };
        blocks.push(b);
    }
    let us = |f: fn(&Block) -> Option<u64>| -> Vec<f64> {
        blocks.iter().filter_map(f).map(|ns| ns as f64 * 1e-3).collect()
    };
    let spreads = (
        Spread::of(&us(|b| b.loop_wake_p99_ns)),
        Spread::of(&us(|b| b.armed_wake_p99_ns)),
        Spread::of(&us(|b| b.loop_io_p99_ns)),
        Spread::of(&us(|b| b.armed_io_p99_ns)),
    );
    let armed = match spreads {
        (Some(uw), Some(aw), Some(ui), Some(ai)) => Some(ArmedCost {
            break_us: NEVER_US,
            within_spread: uw.holds(aw.median) && ui.holds(ai.median),
            unarmed_wake_p99_us: uw,
            armed_wake_p99_us: aw,
            unarmed_io_p99_us: ui,
            armed_io_p99_us: ai,
        }),
        _ => {
            if armed_note.is_empty() {
                armed_note = "no armed run completed untriggered".into();
            }
            None
        }
    };
    let ratios: Vec<f64> = blocks.iter().filter_map(|b| b.io_over_ping).collect();
    BlockSummary {
        io_over_ping: Spread::of(&ratios),
        blocks,
        round_trips,
        loop_s,
        armed,
        armed_note,
        failures,
    }
}

/// A loop run's `wake_latency` and `io_latency`, and whether its trace was armed and fired.
type LoopFigures = (Option<Dist>, Option<Dist>, Option<bool>);

/// One realtime loop run without a record: its wake and io distributions, and whether its
/// kernel trace was armed (`Some`) and fired (`Some(true)`).
fn run_loop(
    bench: &Bench<'_>,
    scenario_file: &Path,
    name: &str,
    loop_s: f64,
) -> Result<LoopFigures, super::proc::MeasureError> {
    let run = loop_run::run(
        &bench.opts.exe,
        scenario_file,
        "realtime",
        Some(loop_s),
        &bench.opts.out.join(name),
        &bench.prefix(name),
        RecordKind::None,
    )?;
    let r = &run.report;
    Ok((
        r.latency_ns.get("wake_latency").map(Dist::of_summary),
        r.latency_ns.get("io_latency").map(Dist::of_summary),
        r.kernel_trace.as_ref().map(|k| k.triggered),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spread_is_the_median_and_the_extremes() {
        let s = Spread::of(&[3.0, 1.0, 2.0, 10.0]).unwrap();
        assert_eq!((s.n, s.median, s.min, s.max), (4, 2.5, 1.0, 10.0));
        assert!(s.holds(1.0) && s.holds(10.0) && !s.holds(10.5));
        assert!(Spread::of(&[]).is_none());
    }
}
