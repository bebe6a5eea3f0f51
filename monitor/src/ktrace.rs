//! Why was that period late? Reads the kernel trace the driver stopped on a breach
//! (`[rt] break_us`, docs/jitter.md) and names what held the loop's core in the window before
//! it: the tasks that ran there and for how long, the interrupts, or an idle core (then the
//! time went to the hypervisor, or to a timer that fired late).
//!
//! Pure functions of the trace's text (ftrace's `trace` file, `trace_clock` = mono), apart
//! from [`read_instance`].

use common::ktrace::parse_marker;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// One line of the trace.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Event<'a> {
    /// The task that was current (its comm).
    pub comm: &'a str,
    /// Its pid.
    pub pid: i64,
    /// The CPU.
    pub cpu: usize,
    /// The time (ns, the trace's clock).
    pub t_ns: u64,
    /// The event's name (`sched_switch`, `irq_handler_entry`, `tracing_mark_write`, …).
    pub name: &'a str,
    /// Its fields.
    pub payload: &'a str,
}

/// Parses `  comm-pid  [cpu] flags  secs.frac: event: payload`; `None` for a comment or a
/// line of another shape.
pub fn parse_line(line: &str) -> Option<Event<'_>> {
    if line.trim_start().starts_with('#') {
        return None;
    }
    let open = line.find(" [")?;
    let close = open + line[open..].find(']')?;
    let task = line[..open].trim();
    let (comm, pid) = task.rsplit_once('-')?;
    let cpu = line[open + 2..close].trim().parse().ok()?;
    let rest = &line[close + 1..];
    // Flags, then the timestamp ending in ':', then the event name ending in ':'.
    let mut fields = rest.trim_start().splitn(2, ' ');
    let _flags = fields.next()?;
    let rest = fields.next()?.trim_start();
    let (stamp, rest) = rest.split_once(": ")?;
    let (name, payload) = rest.split_once(": ").unwrap_or((rest.trim_end_matches(':'), ""));
    Some(Event { comm, pid: pid.parse().ok()?, cpu, t_ns: stamp_ns(stamp)?, name, payload })
}

/// `secs.frac` → ns (any number of fraction digits up to 9).
fn stamp_ns(stamp: &str) -> Option<u64> {
    let (s, frac) = stamp.trim().split_once('.')?;
    if frac.is_empty() || frac.len() > 9 {
        return None;
    }
    let scale = 10u64.pow(9 - frac.len() as u32);
    Some(s.parse::<u64>().ok()? * 1_000_000_000 + frac.parse::<u64>().ok()? * scale)
}

/// `key=value` from a payload (values end at a space).
fn field<'a>(payload: &'a str, key: &str) -> Option<&'a str> {
    payload.split_whitespace().find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
}

/// A task as `sched_switch` names it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Task {
    /// Its comm.
    pub comm: String,
    /// Its pid (0: the idle task).
    pub pid: i64,
    /// The kernel's priority (0–99 real-time, 100–139 normal).
    pub prio: i64,
}

impl Task {
    /// How a user says its scheduling: `SCHED_FIFO/RR 90`, `normal (nice 0)`, `idle`.
    pub fn policy(&self) -> String {
        match (self.pid, self.prio) {
            (0, _) => "idle".into(),
            (_, p) if p < 100 => format!("real-time {}", 99 - p),
            (_, p) => format!("normal (nice {})", p - 120),
        }
    }
}

/// How long a task ran on the loop's core in the window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskTime {
    /// The task.
    #[serde(flatten)]
    pub task: Task,
    /// `real-time N`, `normal (nice N)` or `idle`.
    pub policy: String,
    /// The core.
    pub cpu: usize,
    /// Time on the core in the window (µs).
    pub run_us: f64,
    /// Of that, time while one of the loop's tasks was runnable and waited for this core (µs):
    /// what it took from the loop.
    pub held_us: f64,
    /// One of the loop's own processes: the driver (the task that wrote the marker) or the
    /// controller.
    pub is_loop: bool,
}

/// Interrupts of one kind on the loop's core in the window.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IrqTime {
    /// `irq 36 virtio1-req.0`, `softirq TIMER`, …
    pub name: String,
    /// How many.
    pub count: u64,
    /// Their total time (µs).
    pub us: f64,
}

/// The explanation of a captured breach (report.json's `kernel_trace`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KernelTrace {
    /// Armed for this threshold (µs).
    pub break_us: u32,
    /// A period breached it and the trace was stopped there.
    pub triggered: bool,
    /// The step that breached.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<u64>,
    /// `wake_latency` or `io_latency` (as the driver measures it: from its wake-up).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metric: Option<String>,
    /// Its value (µs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub value_us: Option<f64>,
    /// The loop's core (the marker's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<usize>,
    /// The window explained, up to the marker (µs): for a late wake-up, from the end of the
    /// driver's sleep (a fifth of a period before its deadline) on its core; for a late
    /// answer, from the state's publication, on every traced core.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_us: Option<f64>,
    /// Who ran on the loop's cores in the window, longest first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub tasks: Vec<TaskTime>,
    /// The longest stretch of the window in which the marker's core traced no event at all,
    /// not even a timer tick (µs): long, it hints at a vCPU the hypervisor did not run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub silent_us: Option<f64>,
    /// The interrupts there, longest first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub irqs: Vec<IrqTime>,
    /// One sentence: what held the core.
    pub verdict: String,
    /// The saved ring, in the run folder (`trace.txt`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
}

impl KernelTrace {
    /// Armed, never triggered.
    pub fn not_triggered(break_us: u32) -> Self {
        Self {
            break_us,
            triggered: false,
            step: None,
            metric: None,
            value_us: None,
            cpu: None,
            window_us: None,
            silent_us: None,
            tasks: Vec::new(),
            irqs: Vec::new(),
            verdict: format!("no period breached {break_us} µs"),
            file: None,
        }
    }
}

/// Explains the last breach marker of `text`; `None` when it has none. `period_ns`: the loop's.
pub fn explain(text: &str, period_ns: u64, break_us: u32) -> Option<KernelTrace> {
    let events: Vec<Event<'_>> = text.lines().filter_map(parse_line).collect();
    let (marker, fields) = events.iter().rev().find_map(|e| {
        (e.name == "tracing_mark_write").then(|| parse_marker(e.payload).map(|f| (e, f))).flatten()
    })?;
    let (step, metric, value_ns, _limit) = fields;
    let end = marker.t_ns;
    let cpu = marker.cpu;
    // A late wake-up: from when the driver's sleep should have ended (a fifth of a period
    // before its deadline, the spin margin) to the marker, on its core. A late answer: from
    // the state's publication to the marker, on every traced core (the controller's too).
    let (start, cpus): (u64, Vec<usize>) = if metric == "wake_latency" {
        (end.saturating_sub(value_ns + period_ns / 5), vec![cpu])
    } else {
        let mut cpus: Vec<usize> = events.iter().map(|e| e.cpu).collect();
        cpus.sort_unstable();
        cpus.dedup();
        (end.saturating_sub(value_ns), cpus)
    };
    let timeline = Timeline::of(&events, end, marker.pid);
    let mut tasks: Vec<TaskTime> = cpus.iter().flat_map(|&c| timeline.run_times(c, start, end)).collect();
    tasks.sort_by(|a, b| b.run_us.total_cmp(&a.run_us));
    let mut irqs: Vec<IrqTime> = cpus.iter().flat_map(|&c| irq_times(&events, c, start, end)).collect();
    irqs.sort_by(|a, b| b.us.total_cmp(&a.us));
    let window_us = (end - start) as f64 * 1e-3;
    let silent_us = longest_silence(&events, cpu, start, end) as f64 * 1e-3;
    let mut verdict = verdict(&tasks, &irqs, window_us, value_ns as f64 * 1e-3, cpu);
    // A busy core takes a timer tick every tick period: silent for longer than one and a half,
    // it was not running at all. (Shorter silences say nothing: a spinning task makes none.)
    let tick_us = tick_period(&events, cpu).map(|ns| ns as f64 * 1e-3);
    if tick_us.is_some_and(|tick| silent_us > 1.5 * tick) && silent_us >= 0.5 * value_ns as f64 * 1e-3 {
        verdict += &format!(
            "; the core traced nothing at all for {silent_us:.0} µs of it, not even a timer tick: likely the \
             hypervisor did not run this vCPU (steal)"
        );
    }
    Some(KernelTrace {
        break_us,
        triggered: true,
        step: Some(step),
        metric: Some(metric),
        value_us: Some(value_ns as f64 * 1e-3),
        cpu: Some(cpu),
        window_us: Some(window_us),
        silent_us: Some(silent_us),
        tasks,
        irqs,
        verdict,
        file: None,
    })
}

/// Who ran on each core when, and when each of the loop's tasks was runnable but not running
/// (woken or preempted, not yet switched in), from `sched_switch` and `sched_wakeup`.
struct Timeline {
    /// (cpu, task, from, to): the core ran the task.
    running: Vec<(usize, Task, u64, u64)>,
    /// (cpu, from, to): the driver or the controller waited for that core (disjoint, sorted).
    waiting: Vec<(usize, u64, u64)>,
    /// The loop's pids.
    loop_pids: Vec<i64>,
}

impl Timeline {
    fn of(events: &[Event<'_>], end: u64, driver_pid: i64) -> Self {
        let task = |payload: &str, side: &str| -> Option<Task> {
            Some(Task {
                comm: field(payload, &format!("{side}comm"))?.to_owned(),
                pid: field(payload, &format!("{side}pid"))?.parse().ok()?,
                prio: field(payload, &format!("{side}prio"))?.parse().ok()?,
            })
        };
        // The tasks whose wait is the loop's latency: the driver and the controller (the
        // monitor only listens; its waits delay nobody).
        let is_loop = |t: &Task| t.pid == driver_pid || t.comm == "controller";
        let mut current: BTreeMap<usize, (Task, u64)> = BTreeMap::new();
        let mut runnable: BTreeMap<i64, (usize, u64)> = BTreeMap::new();
        let mut out = Self { running: Vec::new(), waiting: Vec::new(), loop_pids: vec![driver_pid] };
        let mut sorted: Vec<&Event<'_>> = events.iter().filter(|e| e.t_ns <= end).collect();
        sorted.sort_by_key(|e| e.t_ns);
        for e in sorted {
            match e.name {
                "sched_wakeup" => {
                    let (Some(t), Some(target)) = (task(e.payload, ""), field(e.payload, "target_cpu"))
                    else {
                        continue;
                    };
                    if is_loop(&t) {
                        out.loop_pids.push(t.pid);
                        let cpu = target.parse().unwrap_or(e.cpu);
                        runnable.entry(t.pid).or_insert((cpu, e.t_ns));
                    }
                }
                "sched_switch" => {
                    let (Some(prev), Some(next)) = (task(e.payload, "prev_"), task(e.payload, "next_"))
                    else {
                        continue;
                    };
                    let (held, since) = current.remove(&e.cpu).unwrap_or((prev.clone(), 0));
                    out.running.push((e.cpu, held, since, e.t_ns));
                    // Preempted while runnable (`R`, `R+`): it waits for the core again.
                    let state = field(e.payload, "prev_state").unwrap_or("");
                    if is_loop(&prev) && state.starts_with('R') {
                        out.loop_pids.push(prev.pid);
                        runnable.insert(prev.pid, (e.cpu, e.t_ns));
                    }
                    if let Some((cpu, from)) = runnable.remove(&next.pid) {
                        out.waiting.push((cpu, from, e.t_ns));
                    }
                    current.insert(e.cpu, (next, e.t_ns));
                }
                _ => {}
            }
        }
        for (cpu, (t, since)) in current {
            out.running.push((cpu, t, since, end));
        }
        for (_, (cpu, from)) in runnable {
            out.waiting.push((cpu, from, end));
        }
        out.loop_pids.sort_unstable();
        out.loop_pids.dedup();
        // One union per core: two loop tasks waiting at once take the core from the loop once.
        out.waiting.sort_unstable();
        let mut merged: Vec<(usize, u64, u64)> = Vec::with_capacity(out.waiting.len());
        for w in out.waiting.drain(..) {
            match merged.last_mut() {
                Some(last) if last.0 == w.0 && w.1 <= last.2 => last.2 = last.2.max(w.2),
                _ => merged.push(w),
            }
        }
        out.waiting = merged;
        out
    }

    /// Per task on `cpu` within [start, end]: how long it ran, and how much of that while one
    /// of the loop's tasks waited for the core.
    fn run_times(&self, cpu: usize, start: u64, end: u64) -> Vec<TaskTime> {
        let overlap = |a: u64, b: u64, c: u64, d: u64| b.min(d).saturating_sub(a.max(c));
        let mut times: BTreeMap<Task, (u64, u64)> = BTreeMap::new();
        for (c, task, from, to) in &self.running {
            let ran = overlap(*from, *to, start, end);
            if *c != cpu || ran == 0 {
                continue;
            }
            let held: u64 = self
                .waiting
                .iter()
                .filter(|(wc, ..)| *wc == cpu)
                .map(|(_, wf, wt)| overlap((*from).max(start), (*to).min(end), *wf, *wt))
                .sum();
            let slot = times.entry(task.clone()).or_default();
            slot.0 += ran;
            slot.1 += held;
        }
        times
            .into_iter()
            .map(|(task, (ran, held))| TaskTime {
                policy: task.policy(),
                is_loop: self.loop_pids.contains(&task.pid) || LOOP_COMMS.contains(&task.comm.as_str()),
                task,
                cpu,
                run_us: ran as f64 * 1e-3,
                held_us: held as f64 * 1e-3,
            })
            .collect()
    }
}

/// The kernel's tick period on `cpu` (ns): the median interval between its consecutive tick
/// timers (`tick_nohz_handler`, `tick_sched_timer`), or `None` without two of them.
fn tick_period(events: &[Event<'_>], cpu: usize) -> Option<u64> {
    let ticks: Vec<u64> = events
        .iter()
        .filter(|e| e.cpu == cpu && e.name == "hrtimer_expire_entry")
        .filter(|e| e.payload.contains("function=tick_"))
        .map(|e| e.t_ns)
        .collect();
    let mut gaps: Vec<u64> = ticks.windows(2).map(|w| w[1].saturating_sub(w[0])).filter(|&g| g > 0).collect();
    gaps.sort_unstable();
    gaps.get(gaps.len() / 2).copied()
}

/// The longest gap between two consecutive events on `cpu` within [start, end] (ns).
fn longest_silence(events: &[Event<'_>], cpu: usize, start: u64, end: u64) -> u64 {
    let mut times: Vec<u64> =
        events.iter().filter(|e| e.cpu == cpu && e.t_ns >= start && e.t_ns <= end).map(|e| e.t_ns).collect();
    times.sort_unstable();
    times.windows(2).map(|w| w[1] - w[0]).max().unwrap_or(0)
}

/// The loop's own processes, by the names `servo-loop run` starts them with. Not the monitor:
/// it only listens, and when it takes the loop's core it is as much a culprit as anyone.
const LOOP_COMMS: [&str; 2] = ["plant-sim", "controller"];

/// Hard and soft interrupts on `cpu` within [start, end], from their entry/exit pairs.
fn irq_times(events: &[Event<'_>], cpu: usize, start: u64, end: u64) -> Vec<IrqTime> {
    let mut open: BTreeMap<String, u64> = BTreeMap::new();
    let mut names: BTreeMap<String, String> = BTreeMap::new();
    let mut out: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    for e in events.iter().filter(|e| e.cpu == cpu && e.t_ns <= end) {
        let (key, entry) = match e.name {
            "irq_handler_entry" | "irq_handler_exit" => {
                let irq = field(e.payload, "irq").unwrap_or("?");
                if let Some(name) = field(e.payload, "name") {
                    names.insert(format!("irq {irq}"), format!("irq {irq} {name}"));
                }
                (format!("irq {irq}"), e.name == "irq_handler_entry")
            }
            "softirq_entry" | "softirq_exit" => {
                let action = field(e.payload, "[action").map_or("?", |a| a.trim_end_matches(']'));
                (format!("softirq {action}"), e.name == "softirq_entry")
            }
            _ => continue,
        };
        if entry {
            open.insert(key, e.t_ns);
        } else if let Some(from) = open.remove(&key) {
            if from <= end && e.t_ns >= start {
                let slot = out.entry(key).or_default();
                slot.0 += 1;
                slot.1 += e.t_ns.min(end).saturating_sub(from.max(start));
            }
        }
    }
    out.into_iter()
        .map(|(key, (count, ns))| IrqTime {
            name: names.get(&key).cloned().unwrap_or(key),
            count,
            us: ns as f64 * 1e-3,
        })
        .collect()
}

/// The sentence. First, a task that ran while one of the loop's tasks waited for its core
/// (held it for a fifth of the breach or more); then an idle core (the wake-up itself came
/// late); then interrupts; then the loop's own time.
fn verdict(tasks: &[TaskTime], irqs: &[IrqTime], window_us: f64, value_us: f64, cpu: usize) -> String {
    let holder = tasks
        .iter()
        .filter(|t| !t.is_loop && t.task.pid != 0)
        .max_by(|a, b| a.held_us.total_cmp(&b.held_us))
        .filter(|t| t.held_us >= 0.2 * value_us);
    if let Some(t) = holder {
        return format!(
            "{} (pid {}, {}) held core {} for {:.0} µs while the loop waited to run ({:.0} µs window)",
            t.task.comm, t.task.pid, t.policy, t.cpu, t.held_us, window_us
        );
    }
    // Idle on the driver's core only: another core idles while the loop runs fine here, and
    // the driver's own sleep to its last look is idle time of a late answer's window.
    let idle: f64 = tasks.iter().filter(|t| t.task.pid == 0 && t.cpu == cpu).map(|t| t.run_us).sum();
    if idle >= 0.5 * value_us {
        return format!(
            "nothing ran: the core was idle for {idle:.0} µs of the {window_us:.0} µs and the loop's wake-up \
             came late (the hypervisor took the CPU, or the timer fired late)"
        );
    }
    let irq_us: f64 = irqs.iter().map(|i| i.us).sum();
    if irq_us >= 0.2 * value_us {
        let first = irqs.first().map_or("", |i| i.name.as_str());
        return format!(
            "interrupts held the core for {irq_us:.0} µs of the {window_us:.0} µs (most: {first})"
        );
    }
    let other =
        tasks.iter().filter(|t| !t.is_loop && t.task.pid != 0).max_by(|a, b| a.run_us.total_cmp(&b.run_us));
    if let Some(t) = other.filter(|t| t.run_us >= 0.5 * value_us) {
        return format!(
            "the loop's wake-up came late while {} (pid {}, {}) ran on core {} ({:.0} µs): interrupts off, or \
             the vCPU was not running",
            t.task.comm, t.task.pid, t.policy, t.cpu, t.run_us
        );
    }
    let own: f64 = tasks.iter().filter(|t| t.is_loop).map(|t| t.run_us).sum();
    format!(
        "the loop's own processes were running ({own:.0} µs of core time in the {window_us:.0} µs): the late time is \
         the loop's own"
    )
}

/// Reads the instance `dir` at the end of a run: its `tracing_on` still 1 means no breach (the
/// ring is not read); else its `trace`, which is saved to `out/trace.txt` and explained.
pub fn read_instance(dir: &Path, out: &Path, period_ns: u64, break_us: u32) -> Result<KernelTrace, String> {
    let on =
        std::fs::read_to_string(dir.join("tracing_on")).map_err(|e| format!("{}: {e}", dir.display()))?;
    if on.trim() == "1" {
        return Ok(KernelTrace::not_triggered(break_us));
    }
    let text =
        std::fs::read_to_string(dir.join("trace")).map_err(|e| format!("{}/trace: {e}", dir.display()))?;
    let path = out.join("trace.txt");
    std::fs::write(&path, &text).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut explained = explain(&text, period_ns, break_us).unwrap_or_else(|| KernelTrace {
        verdict: "the tracer was stopped, but not by this loop's marker".into(),
        ..KernelTrace::not_triggered(break_us)
    });
    explained.file = Some("trace.txt".into());
    Ok(explained)
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD: u64 = 100_000;

    /// A breach of 2 ms wake latency on CPU 1 at t = 10.005000 s: `hog` (FIFO 90) ran from
    /// 10.002900 to 10.004990, the driver's timer woke it at 10.003000, and it ran only after
    /// the hog.
    const HOG: &str = "\
# tracer: nop
       plant-sim-100   [001] d..2.    10.002800: sched_switch: prev_comm=plant-sim prev_pid=100 prev_prio=19 prev_state=S ==> next_comm=swapper/1 next_pid=0 next_prio=120
          <idle>-0     [001] d..2.    10.002900: sched_switch: prev_comm=swapper/1 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=servo-hog next_pid=7 next_prio=9
       servo-hog-7     [001] d.h..    10.003000: sched_wakeup: comm=plant-sim pid=100 prio=19 target_cpu=001
       servo-hog-7     [001] d.h..    10.003000: irq_handler_entry: irq=36 name=virtio1-req.0
       servo-hog-7     [001] d.h..    10.003010: irq_handler_exit: irq=36 ret=handled
       servo-hog-7     [001] d..2.    10.004990: sched_switch: prev_comm=servo-hog prev_pid=7 prev_prio=9 prev_state=S ==> next_comm=plant-sim next_pid=100 next_prio=19
       controller-200  [000] d..2.    10.004000: sched_switch: prev_comm=controller prev_pid=200 prev_prio=19 prev_state=S ==> next_comm=swapper/0 next_pid=0 next_prio=120
       plant-sim-100   [001] ...1.    10.005000: tracing_mark_write: servo-loop break: step=42 metric=wake_latency value_ns=2000000 limit_ns=500000
";

    #[test]
    fn a_line_parses_into_its_parts() {
        let e = parse_line(HOG.lines().nth(4).unwrap()).unwrap();
        assert_eq!(
            (e.comm, e.pid, e.cpu, e.t_ns, e.name),
            ("servo-hog", 7, 1, 10_003_000_000, "irq_handler_entry")
        );
        assert_eq!(field(e.payload, "name"), Some("virtio1-req.0"));
        assert_eq!(parse_line("# tracer: nop"), None);
        assert_eq!(stamp_ns("1.5"), Some(1_500_000_000));
    }

    #[test]
    fn the_hog_that_held_the_core_is_named_with_its_pid_and_priority() {
        let k = explain(HOG, PERIOD, 500).unwrap();
        assert_eq!((k.step, k.metric.as_deref(), k.cpu), (Some(42), Some("wake_latency"), Some(1)));
        // The window: the breach (2 ms) and the spin margin (a fifth of the period) before it.
        assert_eq!(k.window_us, Some(2020.0));
        let hog = &k.tasks[0];
        assert_eq!(
            (hog.task.comm.as_str(), hog.task.pid, hog.policy.as_str()),
            ("servo-hog", 7, "real-time 90")
        );
        assert!((hog.run_us - 2010.0).abs() < 1e-6, "{}", hog.run_us);
        assert!((hog.held_us - 1990.0).abs() < 1e-6, "from the driver's wake-up on: {}", hog.held_us);
        assert!(
            k.verdict.starts_with("servo-hog (pid 7, real-time 90) held core 1 for 1990 µs"),
            "{}",
            k.verdict
        );
        assert!(!k.tasks.iter().any(|t| t.task.comm == "controller"), "another core's tasks are not counted");
        assert_eq!(k.irqs.len(), 1);
        assert_eq!((k.irqs[0].name.as_str(), k.irqs[0].count), ("irq 36 virtio1-req.0", 1));
    }

    #[test]
    fn an_idle_core_while_late_is_said_to_be_the_machines() {
        let idle = "\
       plant-sim-100   [001] d..2.    10.002800: sched_switch: prev_comm=plant-sim prev_pid=100 prev_prio=19 prev_state=S ==> next_comm=swapper/1 next_pid=0 next_prio=120
          <idle>-0     [001] d..2.    10.004990: sched_switch: prev_comm=swapper/1 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=plant-sim next_pid=100 next_prio=19
       plant-sim-100   [001] ...1.    10.005000: tracing_mark_write: servo-loop break: step=1 metric=wake_latency value_ns=2000000 limit_ns=500000
";
        let k = explain(idle, PERIOD, 500).unwrap();
        assert!(k.verdict.starts_with("nothing ran"), "{}", k.verdict);
        assert_eq!(explain("# nothing\n", PERIOD, 500), None);
    }
}
