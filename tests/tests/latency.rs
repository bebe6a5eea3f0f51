//! The latency files of real runs: `latency.hlog` reads back with hdrhistogram's own log reader
//! and holds every sample `report.json` counts; `latency.txt`, `latency.png`, `timeline.png`.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use base64::Engine as _;
use hdrhistogram::serialization::interval_log::{IntervalLogIterator, LogEntry};
use hdrhistogram::serialization::Deserializer;
use hdrhistogram::Histogram;
use servo_tests::{report, run, say, temp_dir, unique_prefix, RUN_LIMIT};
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
    check_files(&out, &["ctrl_latency", "compute", "cmd_latency", "io_latency"], 3);
    let txt = std::fs::read_to_string(out.join("latency.txt")).unwrap();
    assert!(txt.contains("not recorded: lockstep has no period"), "{txt}");

    let out = run_loop("realtime", "1.5", &dir);
    check_files(
        &out,
        &["wake_latency", "period_jitter", "ctrl_latency", "compute", "cmd_latency", "io_latency"],
        2,
    );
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

/// The `# Key:` words of a cyclictest histfile, in order, and whether every other line is a
/// `%06d %06lu` bin.
fn histfile_shape(text: &str) -> (Vec<String>, bool) {
    let keys =
        text.lines().filter_map(|l| l.strip_prefix("# ")).map(|l| l.split(':').next().unwrap().to_owned());
    let bins_ok = text.lines().filter(|l| !l.starts_with('#') && !l.is_empty()).all(|l| {
        let (a, b) = l.split_once(' ').unwrap_or(("", ""));
        a.len() >= 6 && a.parse::<i64>().is_ok() && b.len() >= 6 && b.parse::<u64>().is_ok()
    });
    (keys.collect(), bins_ok)
}

/// The key paths of a JSON document (objects only, `cpu.0.histogram`'s bins left out).
fn key_paths(v: &serde_json::Value, at: &str, out: &mut Vec<String>) {
    if let serde_json::Value::Object(map) = v {
        for (k, child) in map {
            let path = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
            out.push(path.clone());
            if !path.ends_with("histogram") {
                key_paths(child, &path, out);
            }
        }
    }
    out.sort();
}

/// A realtime run writes its wake latency as cyclictest's `--histfile` and jitterdebugger's
/// `results.json` would, and the signed period error beside it. Checked against the files the
/// tools themselves write on this machine, where Debian's rt-tests and jitterdebugger are
/// installed (each missing tool is said in one line, and its check skipped).
#[test]
fn realtime_writes_the_histograms_in_cyclictests_and_jitterdebuggers_layouts() {
    let dir = temp_dir("latency-formats");
    let out = dir.join("out");
    let prefix = unique_prefix("latency-formats");
    let args =
        ["run", "--scenario", "paper-adaptive", "--mode", "realtime", "--duration", "1", "--prefix", &prefix];
    let (status, err) =
        run("servo-loop", &[&args[..], &["--out", out.to_str().unwrap()]].concat(), &dir, RUN_LIMIT);
    assert!(status.success(), "{status}\n{err}");
    let r = report(&out);
    let wake_count = r["latency_ns"]["wake_latency"]["count"].as_u64().unwrap();
    let ours = std::fs::read_to_string(out.join("wake_latency.hist")).unwrap();
    let (keys, bins_ok) = histfile_shape(&ours);
    assert!(bins_ok, "every bin line is `%06d %06lu`");
    let total: u64 = ours.lines().find_map(|l| l.strip_prefix("# Total: ")).unwrap().parse().unwrap();
    let overflows: u64 =
        ours.lines().find_map(|l| l.strip_prefix("# Histogram Overflows: ")).unwrap().parse().unwrap();
    assert_eq!(total + overflows, wake_count, "every wake-up of report.json is in the file");
    assert!(out.join("latency-hist.png").is_file(), "the OSADL-style plot");
    let signed = std::fs::read_to_string(out.join("period_error.hist")).unwrap();
    assert!(histfile_shape(&signed).1 && signed.contains("\n-00001 "), "signed bins, early ones too");
    let pe = &r["period_error_us"];
    let parts = ["early", "late", "within_1us"].map(|k| pe[k].as_u64().unwrap());
    assert_eq!(parts.iter().sum::<u64>(), pe["count"].as_u64().unwrap(), "{pe}");
    let jd: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("jitterdebugger.json")).unwrap()).unwrap();
    let bins: u64 =
        jd["cpu"]["0"]["histogram"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
    assert_eq!(jd["cpu"]["0"]["count"].as_u64(), Some(wake_count));
    assert!(bins <= wake_count, "only the in-range bins are listed");

    let tool =
        |name: &str, args: &[&str]| std::process::Command::new(name).args(args).current_dir(&dir).output();
    let hist = dir.join("cyclictest.hist");
    let ct_args = ["--quiet", "--threads=1", "--interval=1000", "--duration=1", "--histogram=100"];
    match tool("cyclictest", &[&ct_args[..], &[&format!("--histfile={}", hist.display())]].concat()) {
        Ok(o) if o.status.success() => {
            let (theirs, their_bins_ok) = histfile_shape(&std::fs::read_to_string(&hist).unwrap());
            assert!(their_bins_ok);
            assert_eq!(keys, theirs, "the same `# Key:` lines in the same order as cyclictest's own");
        }
        other => say(&format!("skipped the comparison with cyclictest's histfile: {other:?}")),
    }
    let jd_dir = dir.join("jitterdebugger");
    match tool("jitterdebugger", &["-D", "1s", "-o", jd_dir.to_str().unwrap()]) {
        Ok(o) if o.status.success() => {
            let theirs: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(jd_dir.join("results.json")).unwrap()).unwrap();
            let (mut a, mut b) = (Vec::new(), Vec::new());
            key_paths(&jd, "", &mut a);
            // Their file has a thread per CPU; ours, the driver's one.
            let theirs_one = serde_json::json!({
                "version": theirs["version"], "sysinfo": theirs["sysinfo"], "cpu": {"0": theirs["cpu"]["0"]}
            });
            key_paths(&theirs_one, "", &mut b);
            assert_eq!(a, b, "the same keys as jitterdebugger's own results.json");
            assert_eq!(jd["version"], theirs["version"]);
        }
        other => say(&format!("skipped the comparison with jitterdebugger's results.json: {other:?}")),
    }
}
