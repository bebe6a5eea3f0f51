//! The OS baseline: how late an absolute-deadline sleep wakes on this machine, on the plant's
//! core at the plant's priority, doing no work — measured by our own calibration loop (the
//! plant's clock and wait) and by `cyclictest` when it is installed (Debian: `rt-tests`).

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
    let [out_path, err_path] = ["out", "err"].map(|ext| log_dir.join(format!("cyclictest.{ext}")));
    let file = |path: &Path| {
        std::fs::File::create(path).map_err(|source| MeasureError::Io { path: path.to_owned(), source })
    };
    let mut cmd = Command::new(&program);
    cmd.args(&args).stdin(Stdio::null()).stdout(file(&out_path)?).stderr(file(&err_path)?);
    let mut child = Child::spawn("cyclictest", &mut cmd, Group::Inherit)
        .map_err(|source| MeasureError::Spawn { what: command.clone(), source })?;
    // It ends by itself after --duration; a cyclictest that does not is killed, not waited on.
    let limit = Duration::from_secs_f64(duration_s.ceil().max(1.0)) + CYCLICTEST_GRACE;
    let status = match child.wait_timeout(limit) {
        Ok(Some(status)) => status,
        Ok(None) => {
            child.kill();
            let stderr = super::proc::tail(&err_path);
            return Err(MeasureError::Timeout { what: command, expected: "end".into(), limit, stderr });
        }
        Err(source) => return Err(MeasureError::Spawn { what: command, source }),
    };
    if !status.success() {
        let stderr = super::proc::tail(&err_path);
        return Err(MeasureError::Failed { what: command, status: crate::child::describe(status), stderr });
    }
    let stdout =
        std::fs::read_to_string(&out_path).map_err(|source| MeasureError::Io { path: out_path, source })?;
    let (dist, overflows) = parse_cyclictest(&stdout);
    Ok(Some(Cyclictest { dist, overflows, command, rt: cyclictest_rt(rt) }))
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
