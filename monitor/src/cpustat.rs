//! The machine's share of a realtime run, per loop core, from `/proc/stat`: how much CPU the
//! hypervisor stole there (time the vCPU was runnable and the host ran something else), how
//! much the loop's own processes used, and how much everything else did — over the run and per
//! second. Beside the tails, it says at once whether a bad run was the loop's or the machine's.
//!
//! `/proc/stat` counts in clock ticks (10 ms here): figures are good to a tick per second.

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
    /// Used by the loop's processes pinned here (ms), from their own CPU time; `None` when one
    /// did not report it.
    pub loop_ms: Option<f64>,
    /// Used by everything else on the core (ms): busy time less the loop's.
    pub others_ms: Option<f64>,
    /// `others_ms` as % of the run.
    pub others_pct: Option<f64>,
    /// Steal per second of the run (ms in each second).
    pub steal_per_s_ms: Vec<f64>,
}

/// Samples `/proc/stat` at the start, once a second and at the end of a run.
#[derive(Debug)]
pub struct CoreSampler {
    cores: Vec<usize>,
    start: Option<(Instant, BTreeMap<usize, CoreTicks>)>,
    last: Option<(Instant, BTreeMap<usize, CoreTicks>)>,
    per_second: Vec<BTreeMap<usize, u64>>,
}

fn read() -> BTreeMap<usize, CoreTicks> {
    std::fs::read_to_string("/proc/stat").map(|t| parse_proc_stat(&t)).unwrap_or_default()
}

impl CoreSampler {
    /// For these cores (the loop's pinned ones); nothing is sampled without any.
    pub fn new(cores: Vec<usize>) -> Self {
        Self { cores, start: None, last: None, per_second: Vec::new() }
    }

    /// Called from the monitor's drain: the first call starts; later ones sample once a second
    /// (a read of /proc/stat, off the loop's path).
    pub fn tick(&mut self) {
        if self.cores.is_empty() {
            return;
        }
        let now = Instant::now();
        match &self.last {
            None => {
                let t = read();
                self.start = Some((now, t.clone()));
                self.last = Some((now, t));
            }
            Some((at, _)) if now.duration_since(*at).as_secs_f64() >= 1.0 => self.sample(now),
            Some(_) => {}
        }
    }

    fn sample(&mut self, now: Instant) {
        let t = read();
        if let Some((_, prev)) = &self.last {
            let steal = self.cores.iter().map(|&c| (c, delta(prev, &t, c).steal)).collect();
            self.per_second.push(steal);
        }
        self.last = Some((now, t));
    }

    /// The run's figures: `processes` maps each core to the loop processes pinned there,
    /// `cpu_us` each process to its CPU time (from its status report).
    pub fn finish(
        mut self,
        processes: &BTreeMap<usize, Vec<String>>,
        cpu_us: &BTreeMap<String, u64>,
    ) -> Vec<CoreUse> {
        let Some((t0, start)) = self.start.take() else { return Vec::new() };
        let now = Instant::now();
        let end = read();
        let wall_s = now.duration_since(t0).as_secs_f64().max(1e-9);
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
                    loop_ms,
                    others_ms,
                    others_pct: others_ms.map(|o| 100.0 * o * 1e-3 / wall_s),
                    steal_per_s_ms: self
                        .per_second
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
    fn a_sampler_without_cores_reports_nothing() {
        let mut s = CoreSampler::new(Vec::new());
        s.tick();
        assert!(s.finish(&BTreeMap::new(), &BTreeMap::new()).is_empty());
    }
}
