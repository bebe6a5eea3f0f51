//! The OS baseline: how late an absolute-deadline sleep wakes on this machine, on the plant's
//! core at the plant's priority, doing no work — measured by our own calibration loop (the
//! plant's clock and wait), and by `cyclictest` (Debian: `rt-tests`) and `jitterdebugger` when
//! they are installed.

use super::peer::{CalibrationWait, PeerResult, RtArgs};
use super::proc::{MeasureError, Proc};
use super::stats::{histogram, Dist};
use crate::child::{Child, Group};
use monitor::report::RtItem;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

/// Runs the calibration loop as `servo-loop bench-peer calibrate` and returns what it measured.
pub fn calibration(
    exe: &Path,
    log_dir: &Path,
    rt: &RtArgs,
    period_ns: u64,
    duration_s: f64,
    wait: CalibrationWait,
) -> Result<PeerResult, MeasureError> {
    let wait_flag = match wait {
        CalibrationWait::Hybrid => "hybrid",
        CalibrationWait::Sleep => "sleep",
    };
    let mut args: Vec<String> = vec!["bench-peer".into(), "calibrate".into()];
    args.extend(rt.to_args());
    args.extend([
        "--period-ns".into(),
        period_ns.to_string(),
        "--duration-s".into(),
        duration_s.to_string(),
        "--wait".into(),
        wait_flag.into(),
    ]);
    let what = format!("the calibration loop ({wait_flag})");
    let mut p = Proc::spawn(&what, exe, &args, log_dir, &format!("calibrate-{wait_flag}"))?;
    p.expect("ready", Duration::from_secs(30))?;
    let line = p.expect("result", Duration::from_secs_f64(duration_s * 3.0 + 30.0))?;
    p.finish(Duration::from_secs(10))?;
    serde_json::from_str(&line).map_err(|e| MeasureError::Protocol { what, line, reason: e.to_string() })
}

/// What `cyclictest` measured.
#[derive(Debug, Clone, PartialEq)]
pub struct Cyclictest {
    /// Its wake-up latencies (ns; cyclictest resolves µs).
    pub dist: Option<Dist>,
    /// Latencies above its histogram's range (counted at the max).
    pub overflows: u64,
    /// The command that ran.
    pub command: String,
    /// The real-time settings it ran with.
    pub rt: Vec<RtItem>,
}

/// An OS baseline tool run on the plant's core: (logs, settings, period ns, duration s) →
/// what it measured, `None` when it is not installed.
pub type OsTool = fn(&Path, &RtArgs, u64, f64) -> Result<Option<Cyclictest>, MeasureError>;

/// Histogram range given to cyclictest (µs): beyond it, samples count as overflows.
const CYCLICTEST_HISTOGRAM_US: u64 = 20_000;

/// How long past its `--duration` cyclictest may take to print its histogram and exit.
const CYCLICTEST_GRACE: Duration = Duration::from_secs(10);

/// Runs `cyclictest` (one thread, the period, the core and priority given, mlockall) for
/// `duration_s`, if installed; `Ok(None)` when it is not. Its output goes to
/// `log_dir/cyclictest.{out,err}`.
pub fn cyclictest(
    log_dir: &Path,
    rt: &RtArgs,
    period_ns: u64,
    duration_s: f64,
) -> Result<Option<Cyclictest>, MeasureError> {
    let Some(program) = super::machine::find_in_path("cyclictest") else {
        return Ok(None);
    };
    let interval_us = (period_ns / 1000).max(1);
    let mut args: Vec<String> = vec![
        "--quiet".into(),
        "--threads=1".into(),
        format!("--interval={interval_us}"),
        format!("--duration={}", duration_s.ceil().max(1.0) as u64),
        format!("--histogram={CYCLICTEST_HISTOGRAM_US}"),
        format!("--priority={}", rt.priority.max(0)),
    ];
    if rt.priority > 0 {
        args.push("--policy=fifo".into());
    }
    if let Some(core) = rt.core {
        args.push(format!("--affinity={core}"));
    }
    if rt.lock_memory {
        args.push("--mlockall".into());
    }
    let command = format!("cyclictest {}", args.join(" "));
    let stdout = run_tool("cyclictest", &program, &args, &command, log_dir, duration_s)?;
    let (dist, overflows) = parse_cyclictest(&stdout);
    Ok(Some(Cyclictest { dist, overflows, command, rt: cyclictest_rt(rt) }))
}

/// Runs an OS baseline tool that ends by itself after `duration_s`, its output in
/// `log_dir/NAME.{out,err}`; returns its standard output. One that does not end is killed.
fn run_tool(
    name: &str,
    program: &Path,
    args: &[String],
    command: &str,
    log_dir: &Path,
    duration_s: f64,
) -> Result<String, MeasureError> {
    let [out_path, err_path] = ["out", "err"].map(|ext| log_dir.join(format!("{name}.{ext}")));
    let file = |path: &Path| {
        std::fs::File::create(path).map_err(|source| MeasureError::Io { path: path.to_owned(), source })
    };
    let mut cmd = Command::new(program);
    cmd.args(args).stdin(Stdio::null()).stdout(file(&out_path)?).stderr(file(&err_path)?);
    let mut child = Child::spawn(name, &mut cmd, Group::Inherit)
        .map_err(|source| MeasureError::Spawn { what: command.to_owned(), source })?;
    let limit = Duration::from_secs_f64(duration_s.ceil().max(1.0)) + CYCLICTEST_GRACE;
    let status = match child.wait_timeout(limit) {
        Ok(Some(status)) => status,
        Ok(None) => {
            child.kill();
            let stderr = super::proc::tail(&err_path);
            return Err(MeasureError::Timeout {
                what: command.to_owned(),
                expected: "end".into(),
                limit,
                stderr,
            });
        }
        Err(source) => return Err(MeasureError::Spawn { what: command.to_owned(), source }),
    };
    if !status.success() {
        let stderr = super::proc::tail(&err_path);
        return Err(MeasureError::Failed {
            what: command.to_owned(),
            status: crate::child::describe(status),
            stderr,
        });
    }
    std::fs::read_to_string(&out_path).map_err(|source| MeasureError::Io { path: out_path, source })
}

/// Runs `jitterdebugger` (Debian's; one sampling thread on the plant's core, the period as its
/// interval, the plant's priority) for `duration_s`, if installed: the second OS baseline, a
/// tool with its own code path to the same absolute-deadline sleep. `Ok(None)` when it is not
/// installed. Its files go to `log_dir/jitterdebugger/` (its `results.json` is what is read).
pub fn jitterdebugger(
    log_dir: &Path,
    rt: &RtArgs,
    period_ns: u64,
    duration_s: f64,
) -> Result<Option<Cyclictest>, MeasureError> {
    let Some(program) = super::machine::find_in_path("jitterdebugger") else {
        return Ok(None);
    };
    let dir = log_dir.join("jitterdebugger");
    let secs = duration_s.ceil().max(1.0) as u64;
    let mut args: Vec<String> = vec![
        "-D".into(),
        format!("{secs}s"),
        "-i".into(),
        (period_ns / 1000).max(1).to_string(),
        "-o".into(),
        dir.display().to_string(),
    ];
    if rt.priority > 0 {
        args.extend(["-p".into(), rt.priority.to_string()]);
    }
    if let Some(core) = rt.core {
        args.extend(["-a".into(), core.to_string()]);
    }
    let command = format!("jitterdebugger {}", args.join(" "));
    run_tool("jitterdebugger", &program, &args, &command, log_dir, duration_s)?;
    let path = dir.join("results.json");
    let text =
        std::fs::read_to_string(&path).map_err(|source| MeasureError::Io { path: path.clone(), source })?;
    let dist = parse_jitterdebugger(&text).map_err(|reason| MeasureError::Protocol {
        what: command.clone(),
        line: path.display().to_string(),
        reason,
    })?;
    let mut rt_items = cyclictest_rt(rt);
    for item in &mut rt_items {
        item.process = "jitterdebugger".into();
        if item.setting == "mlockall" {
            item.detail = "its own (it locks its memory at start)".into();
        }
    }
    Ok(Some(Cyclictest { dist, overflows: 0, command, rt: rt_items }))
}

/// Parses jitterdebugger's `results.json` (version 3): every CPU's µs histogram into one
/// distribution, its `max` as the worst case.
pub fn parse_jitterdebugger(text: &str) -> Result<Option<Dist>, String> {
    let json: serde_json::Value = serde_json::from_str(text).map_err(|e| e.to_string())?;
    let cpus = json["cpu"].as_object().ok_or("no \"cpu\" object")?;
    let mut h = histogram();
    let mut max_us: Option<u64> = None;
    for cpu in cpus.values() {
        let bins = cpu["histogram"].as_object().ok_or("a cpu without \"histogram\"")?;
        for (us, count) in bins {
            let us: u64 = us.parse().map_err(|_| format!("histogram key {us:?} is not a µs count"))?;
            let count = count.as_u64().ok_or("a histogram count is not a number")?;
            h.saturating_record_n((us * 1000).clamp(1, super::stats::MAX_TRACKABLE_NS), count);
        }
        max_us = max_us.max(cpu["max"].as_u64());
    }
    Ok(Dist::of(&h, max_us.map(|us| us * 1000)))
}

/// The real-time settings cyclictest was told to apply. It applies them itself and exits
/// non-zero when one is refused (`--affinity`, `--policy=fifo`, `--mlockall` fail loudly), so a
/// run that succeeded had every one of them.
fn cyclictest_rt(rt: &RtArgs) -> Vec<RtItem> {
    let item = |setting: &str, detail: String| RtItem {
        process: "cyclictest".to_owned(),
        setting: setting.to_owned(),
        applied: true,
        detail,
    };
    let mut items = Vec::new();
    if let Some(core) = rt.core {
        items.push(item("core", format!("--affinity={core}")));
    }
    items.push(if rt.priority > 0 {
        item("sched_fifo", format!("--policy=fifo --priority={}", rt.priority))
    } else {
        RtItem {
            applied: false,
            ..item("sched_fifo", "not asked: --priority=0, normal scheduling".to_owned())
        }
    });
    if rt.lock_memory {
        items.push(item("mlockall", "--mlockall".to_owned()));
    }
    items
}

/// Parses cyclictest's `--histogram` output: `NNNNNN count` lines per µs, `# Max Latencies:`,
/// `# Histogram Overflows:`.
pub fn parse_cyclictest(text: &str) -> (Option<Dist>, u64) {
    let mut h = histogram();
    let (mut max_us, mut overflows) = (None, 0u64);
    let field =
        |line: &str| line.split(':').nth(1).and_then(|v| v.split_whitespace().next()?.parse::<u64>().ok());
    for line in text.lines() {
        if line.starts_with("# Max Latencies") {
            max_us = field(line);
        } else if line.starts_with("# Histogram Overflows") {
            overflows = field(line).unwrap_or(0);
        } else if !line.starts_with('#') {
            let mut it = line.split_whitespace().map(str::parse::<u64>);
            if let (Some(Ok(us)), Some(Ok(count))) = (it.next(), it.next()) {
                if count > 0 {
                    h.saturating_record_n((us * 1000).clamp(1, super::stats::MAX_TRACKABLE_NS), count);
                }
            }
        }
    }
    let max_ns = max_us.map(|us| us * 1000);
    if let Some(max) = max_ns {
        if overflows > 0 {
            h.saturating_record_n(max.clamp(1, super::stats::MAX_TRACKABLE_NS), overflows);
        }
    }
    (Dist::of(&h, max_ns), overflows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jitterdebugger_results_parse() {
        let text = r#"{"version": 3, "cpu": {"1": {"histogram": {"13": 3, "20": 96, "250": 1},
                       "count": 100, "min": 13, "max": 260, "avg": 21.5}}}"#;
        let d = parse_jitterdebugger(text).unwrap().unwrap();
        assert_eq!((d.count, d.p50 / 1000, d.max), (100, 20, 260_000), "µs bins, 3 significant digits");
        assert!(parse_jitterdebugger("{}").is_err());
        assert!(parse_jitterdebugger(r#"{"cpu": {"0": {"histogram": {"x": 1}}}}"#).is_err());
    }

    #[test]
    fn cyclictest_histograms_parse() {
        let text = "# /dev/cpu_dma_latency set to 0us\n\
                    # Histogram\n\
                    000000 000000\n\
                    000001 000050\n\
                    000002 000040\n\
                    000003 000009\n\
                    000004 000000\n\
                    # Total: 000000099\n\
                    # Min Latencies: 00001\n\
                    # Avg Latencies: 00001\n\
                    # Max Latencies: 00045\n\
                    # Histogram Overflows: 00001\n\
                    # Histogram Overflow at cycle number:\n\
                    # Thread 0: 00017\n";
        let (dist, overflows) = parse_cyclictest(text);
        let d = dist.unwrap();
        assert_eq!((d.count, overflows), (100, 1));
        assert_eq!(d.p50, 1000);
        assert_eq!(d.p90, 2000);
        assert_eq!(d.max, 45_000);
        assert_eq!(parse_cyclictest("").0, None);
    }
}
