//! The live view on a real (pseudo-)terminal: `servo-loop run --live` draws the monitor's page,
//! gives the terminal back, leaves the last page on it with the same figures as report.json,
//! and a `--live` without a terminal is refused by name.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use servo_tests::{report, run, temp_dir, unique_prefix, Pty, RUN_LIMIT};

/// The alternate screen, entered and left (xterm's private mode 1049).
const ENTER: &str = "\x1b[?1049h";
const LEAVE: &str = "\x1b[?1049l";

#[test]
fn run_live_draws_the_page_and_leaves_the_last_one_with_the_reports_figures() {
    let dir = temp_dir("live-run");
    let out = dir.join("out");
    let prefix = unique_prefix("live-run");
    let args = [
        "run",
        "--live",
        "--scenario",
        "paper-adaptive",
        "--mode",
        "lockstep",
        "--duration",
        "1",
        "--prefix",
        &prefix,
        "--out",
        out.to_str().unwrap(),
    ];
    let (mut proc, reader) = Pty::open(130, 40).spawn("servo-loop", &args);
    let status = proc.wait(RUN_LIMIT);
    let text = String::from_utf8_lossy(&reader.join().unwrap()).into_owned();
    assert!(status.success(), "servo-loop run --live: {status}\n{text}");
    let (Some(enter), Some(leave)) = (text.find(ENTER), text.rfind(LEAVE)) else {
        panic!("the view never took or gave back the terminal:\n{text}")
    };
    assert!(enter < leave, "{text}");
    // After the view: its last page as plain text, then the summary.
    let after = &text[leave + LEAVE.len()..];
    let r = report(&out);
    let steps = r["steps"].as_u64().unwrap();
    assert_eq!(steps, 10_000, "{after}");
    let title = after.lines().find(|l| l.starts_with("servo-loop · ")).unwrap_or_else(|| panic!("{after}"));
    assert!(title.contains("paper-adaptive · lockstep · ended · t 1.00 / 1.00 s · step 10000"), "{title}");
    let io = &r["latency_ns"]["io_latency"];
    let io_line = after
        .lines()
        .find(|l| l.contains("io_latency ") && l.starts_with('│'))
        .unwrap_or_else(|| panic!("{after}"));
    let cells: Vec<&str> =
        io_line.split(|c: char| c.is_whitespace() || c == '│').filter(|c| !c.is_empty()).collect();
    assert_eq!(cells[1], io["count"].as_u64().unwrap().to_string(), "{io_line}");
    assert_eq!(cells[8], io["max_at_step"].as_u64().unwrap().to_string(), "{io_line}");
    for label in ["deadline misses", "watchdog trips", "Ĵ", "B̂", "d̂₊ (V)", "d̂₋ (V)", "settled"] {
        assert!(after.contains(label), "{label:?} missing:\n{after}");
    }
    // The estimates the page shows are report.json's.
    let j_hat = r["estimates"]["j_hat"].as_f64().unwrap();
    assert!(
        after.lines().any(|l| l.contains("Ĵ") && l.contains(&format!("{j_hat:.3e}"))),
        "{j_hat}\n{after}"
    );
    assert!(
        after.contains("paper-adaptive (lockstep): 10000 steps"),
        "the summary follows the page:\n{after}"
    );
    // Under --live, plant-sim's and controller's output went to logs/ (here it may be empty:
    // they print only when something went wrong) and was printed after the view.
    for name in ["plant-sim", "controller"] {
        let log = std::fs::read_to_string(out.join("logs").join(format!("{name}.log"))).unwrap();
        assert!(after.contains(log.trim_end()), "{name}'s log was not printed after the run:\n{after}");
    }
}

#[test]
fn live_without_a_terminal_is_refused_by_name() {
    let dir = temp_dir("live-refused");
    let out = dir.join("out");
    let prefix = unique_prefix("live-refused");
    let out_s = out.to_str().unwrap();
    for (bin, args) in [
        ("monitor", vec!["--live", "--scenario", "paper-pd", "--prefix", &prefix, "--out", out_s]),
        ("servo-loop", vec!["run", "--live", "--scenario", "paper-pd", "--prefix", &prefix, "--out", out_s]),
    ] {
        let (status, err) = run(bin, &args, &dir, RUN_LIMIT);
        assert_eq!(status.code(), Some(2), "{bin}: {err}");
        assert!(err.contains("--live needs a terminal on standard output"), "{bin}: {err}");
        assert_eq!(err.lines().count(), 1, "{bin}: one line: {err}");
    }
}
