//! The latency files of real runs: `latency.hlog` reads back with hdrhistogram's own log reader
//! and holds every sample `report.json` counts; `latency.txt`, `latency.png`, `timeline.png`.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use base64::Engine as _;
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;
use servo_tests::{report, run, temp_dir, unique_prefix, RUN_LIMIT};
use std::collections::BTreeMap;
use std::path::Path;

/// Per tag: (samples, intervals, interval start times in s).
///
/// Deliberately not `monitor::hlog::read`: this crate checks the file from outside, as a user's
/// HdrHistogram tooling would read it (and depends only on `common`), so a bug shared by the
/// monitor's writer and its reader cannot pass here unseen.
fn read_hlog(path: &Path) -> BTreeMap<String, (u64, usize, Vec<f64>)> {
    let bytes = std::fs::read(path).expect("latency.hlog");
    let mut tags = BTreeMap::new();
    for entry in IntervalLogIterator::new(&bytes) {
        if let LogEntry::Interval(ilh) = entry.expect("a well-formed log") {
            let raw =
                base64::engine::general_purpose::STANDARD.decode(ilh.encoded_histogram()).expect("base64");
            let h: Histogram<u64> = Deserializer::new().deserialize(&mut &raw[..]).expect("a V2 histogram");
            let tag = ilh.tag().expect("tagged").as_str().to_owned();
            let e = tags.entry(tag).or_insert((0, 0, Vec::new()));
            e.0 += h.len();
            e.1 += 1;
            e.2.push(ilh.start_timestamp().as_secs_f64());
        }
    }
    tags
}

fn run_loop(mode: &str, duration: &str, dir: &Path) -> std::path::PathBuf {
    let out = dir.join(mode);
    let prefix = unique_prefix(&format!("latency-{mode}"));
    let args = [
        "run",
        "--scenario",
        "paper-adaptive",
        "--mode",
        mode,
        "--duration",
        duration,
        "--out",
        out.to_str().unwrap(),
        "--prefix",
        &prefix,
    ];
    let (status, err) = run("servo-loop", &args, dir, RUN_LIMIT);
    assert!(status.success(), "{mode}: {status}\n{err}");
    out
}

fn check_files(out: &Path, metrics: &[&str], intervals: usize) {
    let r = report(out);
    let tags = read_hlog(&out.join("latency.hlog"));
    let names: Vec<&str> = tags.keys().map(String::as_str).collect();
    let mut expected = metrics.to_vec();
    expected.sort_unstable();
    assert_eq!(names, expected, "one tag per recorded metric");
    for m in metrics {
        let (count, n, starts) = &tags[*m];
        assert_eq!(*count, r["latency_ns"][m]["count"].as_u64().unwrap(), "{m}: the log holds every sample");
        assert_eq!(*n, intervals, "{m}: one interval per second of sim time");
        let expect: Vec<f64> = (0..intervals).map(|k| k as f64).collect();
        assert_eq!(*starts, expect, "{m}: interval starts in sim time");
    }
    let txt = std::fs::read_to_string(out.join("latency.txt")).expect("latency.txt");
    for m in metrics {
        assert!(txt.lines().any(|l| l.starts_with(m) && l.contains("step ")), "{m} in latency.txt:\n{txt}");
        assert!(txt.contains(&format!("# {m} (µs)")), "{m}: its distribution");
    }
    for png in ["latency.png", "timeline.png"] {
        let bytes = std::fs::read(out.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000, "{png}");
    }
}

#[test]
fn lockstep_and_realtime_runs_write_an_interval_log_that_reads_back_with_the_same_counts() {
    let dir = temp_dir("latency-files");
    // 2.5 s of lockstep: intervals at 0, 1, 2 s; no period, so no wake_latency nor period_jitter.
    let out = run_loop("lockstep", "2.5", &dir);
    check_files(&out, &["ctrl_latency", "compute", "io_latency"], 3);
    let txt = std::fs::read_to_string(out.join("latency.txt")).unwrap();
    assert!(txt.contains("not recorded: lockstep has no period"), "{txt}");

    let out = run_loop("realtime", "1.5", &dir);
    check_files(&out, &["wake_latency", "period_jitter", "ctrl_latency", "compute", "io_latency"], 2);
}

#[test]
fn offline_runs_write_no_latency_files() {
    let dir = temp_dir("latency-sim");
    let out = dir.join("sim");
    let (status, err) = run(
        "servo-loop",
        &["sim", "--scenario", "paper-pd", "--out", out.to_str().unwrap()],
        &dir,
        RUN_LIMIT,
    );
    assert!(status.success(), "{err}");
    for file in ["latency.hlog", "latency.txt", "latency.png", "timeline.png"] {
        assert!(!out.join(file).exists(), "{file}");
    }
}
