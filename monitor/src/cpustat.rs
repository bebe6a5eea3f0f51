//! The machine's share of a realtime run, per loop core, from `/proc/stat`: how much CPU the
//! hypervisor stole there (time the vCPU was runnable and the host ran something else), how
//! much the loop's own processes used, and how much everything else did — over the run and per
//! second. Beside the tails, it says at once whether a bad run was the loop's or the machine's.
//!
//! `/proc/stat` counts in clock ticks (10 ms here): figures are good to a tick per second. The
//! readings are taken on a thread of their own, off the monitor's drain.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;

/// One core's counters (ticks): busy (user, nice, system, irq, softirq) and steal.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CoreTicks {
    /// user + nice + system + irq + softirq.
    pub busy: u64,
    /// steal.
    pub steal: u64,
}

/// The `cpuN` lines of `/proc/stat`'s text, by core.
pub fn parse_proc_stat(text: &str) -> BTreeMap<usize, CoreTicks> {
    text.lines()
        .filter_map(|line| {
            let mut fields = line.split_whitespace();
            let core = fields.next()?.strip_prefix("cpu")?.parse().ok()?;
            let v: Vec<u64> = fields.filter_map(|f| f.parse().ok()).collect();
            let f = |i: usize| v.get(i).copied().unwrap_or(0);
            // user nice system idle iowait irq softirq steal …
            Some((core, CoreTicks { busy: f(0) + f(1) + f(2) + f(5) + f(6), steal: f(7) }))
        })
        .collect()
}

/// Clock ticks per second (`_SC_CLK_TCK`; Linux has used 100 on every architecture since 2.6).
const TICKS_PER_S: f64 = 100.0;

/// What a run cost each loop core (report.json's `cores`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoreUse {
    /// The core.
    pub core: usize,
    /// The loop processes pinned to it.
    pub processes: Vec<String>,
    /// Stolen by the hypervisor (ms, and % of the run's wall time).
    pub steal_ms: f64,
    /// `steal_ms` as % of the run.
    pub steal_pct: f64,
    /// Everything that ran on the core over the run (ms): user, nice, system, irq, softirq.
    pub busy_ms: f64,
    /// Used by the loop's processes pinned here (ms): their whole CPU time, start-up included
    /// (before the pinning and this count began), so `others_ms` is a lower bound; `None`
    /// when one did not report it.
    pub loop_ms: Option<f64>,
    /// Used by everything else on the core (ms): busy time less the loop's, at least 0.
    pub others_ms: Option<f64>,
    /// `others_ms` as % of the run.
    pub others_pct: Option<f64>,
    /// Steal per second of the run (ms in each second).
    pub steal_per_s_ms: Vec<f64>,
}

/// Samples `/proc/stat` at the start, once a second and at the end of a run, on a thread of
/// its own: reading and parsing the file allocates, which the monitor's drain must not.
#[derive(Debug)]
pub struct CoreSampler {
    cores: Vec<usize>,
    thread: Option<(std::sync::mpsc::Sender<()>, std::thread::JoinHandle<Samples>)>,
}

/// What the sampling thread saw: the first reading and when, and the steal per second.
type Samples = Option<(Instant, BTreeMap<usize, CoreTicks>, Vec<BTreeMap<usize, u64>>)>;

fn read() -> BTreeMap<usize, CoreTicks> {
    std::fs::read_to_string("/proc/stat").map(|t| parse_proc_stat(&t)).unwrap_or_default()
}

impl CoreSampler {
    /// Starts sampling these cores (the loop's pinned ones); nothing runs without any.
    pub fn start(cores: Vec<usize>) -> Self {
        if cores.is_empty() {
            return Self { cores, thread: None };
        }
        let (stop, stopped) = std::sync::mpsc::channel::<()>();
        let watched = cores.clone();
        let thread = std::thread::Builder::new().name("cpustat".into()).spawn(move || -> Samples {
            // Not the loop's thread: its readings allocate, and are not counted as the loop's.
            common::alloc_count::exempt_this_thread();
            let start = (Instant::now(), read());
            let mut prev = start.1.clone();
            let mut per_second = Vec::new();
            // A second between readings, or the stop (sent, or the sender dropped).
            while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) =
                stopped.recv_timeout(std::time::Duration::from_secs(1))
            {
                let now = read();
                per_second.push(watched.iter().map(|&c| (c, delta(&prev, &now, c).steal)).collect());
                prev = now;
            }
            Some((start.0, start.1, per_second))
        });
        Self { cores, thread: thread.ok().map(|t| (stop, t)) }
    }

    /// Stops the sampling and returns the run's figures: `processes` maps each core to the loop
    /// processes pinned there, `cpu_us` each process to its CPU time (its status report's).
    pub fn finish(
        &mut self,
        processes: &BTreeMap<usize, Vec<String>>,
        cpu_us: &BTreeMap<String, u64>,
    ) -> Vec<CoreUse> {
        let Some((stop, thread)) = self.thread.take() else { return Vec::new() };
        let _ = stop.send(());
        let Ok(Some((t0, start, per_second))) = thread.join() else { return Vec::new() };
        let end = read();
        let wall_s = t0.elapsed().as_secs_f64().max(1e-9);
        let ms = |ticks: u64| ticks as f64 * 1e3 / TICKS_PER_S;
        self.cores
            .iter()
            .map(|&core| {
                let d = delta(&start, &end, core);
                let names = processes.get(&core).cloned().unwrap_or_default();
                let loop_ms: Option<f64> =
                    names.iter().map(|n| cpu_us.get(n).map(|us| *us as f64 * 1e-3)).sum();
                let others_ms = loop_ms.map(|l| (ms(d.busy) - l).max(0.0));
                CoreUse {
                    core,
                    processes: names,
                    steal_ms: ms(d.steal),
                    steal_pct: 100.0 * ms(d.steal) * 1e-3 / wall_s,
                    busy_ms: ms(d.busy),
                    loop_ms,
                    others_ms,
                    others_pct: others_ms.map(|o| 100.0 * o * 1e-3 / wall_s),
                    steal_per_s_ms: per_second
                        .iter()
                        .map(|s| ms(s.get(&core).copied().unwrap_or(0)))
                        .collect(),
                }
            })
            .collect()
    }
}

fn delta(a: &BTreeMap<usize, CoreTicks>, b: &BTreeMap<usize, CoreTicks>, core: usize) -> CoreTicks {
    let (x, y) = (a.get(&core).copied().unwrap_or_default(), b.get(&core).copied().unwrap_or_default());
    CoreTicks { busy: y.busy.saturating_sub(x.busy), steal: y.steal.saturating_sub(x.steal) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn proc_stat_per_core_lines_parse_into_busy_and_steal() {
        let text = "cpu  10 0 0 0 0 0 0 9 0 0\ncpu0 1 2 3 100 5 6 7 8 0 0\ncpu1 0 0 0 0 0 0 0 1\nintr 5 0\n";
        let t = parse_proc_stat(text);
        assert_eq!(t.len(), 2, "the all-CPU line and others are not cores");
        assert_eq!(t[&0], CoreTicks { busy: 1 + 2 + 3 + 6 + 7, steal: 8 });
        assert_eq!(t[&1].steal, 1);
    }

    #[test]
    fn a_sampler_without_cores_reports_nothing_and_one_with_a_core_reports_it() {
        assert!(CoreSampler::start(Vec::new()).finish(&BTreeMap::new(), &BTreeMap::new()).is_empty());
        let names = BTreeMap::from([(0, vec!["p".to_owned()])]);
        let use_ = CoreSampler::start(vec![0]).finish(&names, &BTreeMap::from([("p".to_owned(), 5)]));
        assert_eq!(use_.len(), 1);
        assert_eq!((use_[0].core, use_[0].loop_ms), (0, Some(0.005)));
        assert!(use_[0].others_ms.unwrap() <= use_[0].busy_ms);
    }
}
