//! `record.mcap`: the monitor records every state and command of a run; PyPI's `mcap` (not
//! servo-loop's code) opens the record and counts exactly what the report counts; `--record
//! none` writes none; `servo-loop replay` reproduces every recorded command, bit for bit.
//!
//! The Python test needs `SERVO_PYTHON`, a Python with `pip install -r python/requirements.txt`
//! (CI sets it; elsewhere it is skipped, said on stderr).
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use servo_tests::{
    python, python_driver, repo, report, run, temp_dir, unique_prefix, wait_for, Proc, RUN_LIMIT,
};
use std::path::{Path, PathBuf};
use std::process::Command;

/// `servo-loop run` of paper-adaptive for `duration` s, into `dir/name`; returns the folder.
fn run_loop(dir: &Path, name: &str, mode: &str, duration: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let prefix = unique_prefix(name);
    let out_s = out.to_str().unwrap();
    let args = ["run", "--scenario", "paper-adaptive", "--mode", mode, "--duration", duration];
    let args = [&args[..], &["--out", out_s, "--prefix", &prefix], extra].concat();
    let (status, err) = run("servo-loop", &args, dir, RUN_LIMIT);
    assert!(status.success(), "servo-loop {args:?}: {status}\n{err}");
    out
}

#[test]
fn pypi_mcap_counts_exactly_the_states_and_commands_the_report_counts() {
    let dir = temp_dir("record-count");
    let out = run_loop(&dir, "lockstep", "lockstep", "1", &[]);
    let r = report(&out);
    let steps = r["steps"].as_u64().unwrap();
    assert_eq!(steps, 10_000);
    // Every state (the END_OF_RUN one too) and every command; nothing dropped.
    let rec = &r["record"];
    assert_eq!(rec["states"].as_u64(), Some(steps + 1), "{rec}");
    assert_eq!(rec["commands"].as_u64(), Some(steps), "{rec}");
    assert_eq!((rec["dropped_states"].as_u64(), rec["dropped_commands"].as_u64()), (Some(0), Some(0)));
    let bytes = std::fs::metadata(out.join("record.mcap")).unwrap().len();
    assert_eq!(rec["bytes"].as_u64(), Some(bytes));
    let Some(py) = python() else { return };
    let o = Command::new(&py)
        .arg(repo("python/record_summary.py"))
        .arg(out.join("record.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "record_summary.py: {}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(s["counts"]["/servo/x/state"].as_u64(), Some(steps + 1), "{s}");
    assert_eq!(s["counts"]["/servo/x/command"].as_u64(), Some(steps), "{s}");
    assert!(s["counts"]["/servo/x/status"].as_u64().unwrap() >= 2, "the processes' reports: {s}");
    // Decoded through the record's own schema by protobuf's decoder.
    assert_eq!(s["first"]["state"]["seq"], 0);
    assert_eq!(s["last"]["state"]["seq"].as_u64(), Some(steps));
    assert_eq!(s["last"]["command"]["seq"].as_u64(), Some(steps - 1));
    let j_hat = s["last"]["command"]["j_hat"].as_f64().unwrap();
    assert_eq!(j_hat, r["estimates"]["j_hat"].as_f64().unwrap(), "the last command's Ĵ is the report's");
    assert_eq!(s["metadata_names"], serde_json::json!(["record", "report", "scenario"]));
}

#[test]
fn record_none_writes_no_record() {
    let dir = temp_dir("record-none");
    let out = run_loop(&dir, "none", "lockstep", "0.2", &["--record", "none"]);
    assert!(!out.join("record.mcap").exists());
    assert!(report(&out).get("record").is_none());
}

/// `servo-loop replay DIR`: its exit code and standard output.
fn replay(dir: &Path, extra: &[&str]) -> (i32, String) {
    servo_loop("replay", dir, extra)
}

/// `servo-loop whatif DIR`: its exit code and standard output.
fn whatif(dir: &Path, extra: &[&str]) -> (i32, String) {
    servo_loop("whatif", dir, extra)
}

/// `servo-loop COMMAND DIR EXTRA…`: its exit code, standard output and error.
fn servo_loop(command: &str, dir: &Path, extra: &[&str]) -> (i32, String) {
    let o = Command::new(servo_tests::bin("servo-loop")).arg(command).arg(dir).args(extra).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout).into_owned() + &String::from_utf8_lossy(&o.stderr);
    (o.status.code().unwrap_or(-1), out)
}

fn assert_replays(dir: &Path, what: &str) -> String {
    let (code, out) = replay(dir, &[]);
    assert_eq!(code, 0, "{what}: replay failed:\n{out}");
    assert!(out.contains("0 differences"), "{what}: {out}");
    out
}

#[test]
fn replay_of_a_lockstep_run_reproduces_every_command_and_an_altered_one_is_named() {
    let dir = temp_dir("replay-lockstep");
    let out = run_loop(&dir, "lockstep", "lockstep", "1", &[]);
    let text = assert_replays(&out, "lockstep");
    assert!(text.contains("compared 10000 commands"), "{text}");
    // One command altered by one bit of u_v, another's flags: the first is named.
    let mut record = monitor::record::read_record(&out.join("record.mcap")).unwrap();
    let u = &mut record.commands[1234].sample.u_v;
    *u = f64::from_bits(u.to_bits() ^ 1);
    record.commands[5000].sample.flags = common::sample::Flags::ADAPTATION_FROZEN;
    let altered = dir.join("altered");
    std::fs::create_dir_all(&altered).unwrap();
    monitor::record::write_record(&altered.join("record.mcap"), &record).unwrap();
    let (code, text) = replay(&altered, &[]);
    assert_eq!(code, 1, "{text}");
    assert!(text.contains("2 command(s) differ"), "{text}");
    assert!(text.contains("command 1234 (step 1234), field u_v: recorded "), "{text}");
    // Only the two process timestamps are not compared: altering one passes.
    let mut record = monitor::record::read_record(&out.join("record.mcap")).unwrap();
    record.commands[10].sample.t_publish_ns += 1;
    monitor::record::write_record(&altered.join("record.mcap"), &record).unwrap();
    assert_replays(&altered, "a timestamp altered");
}

#[test]
fn replay_of_a_realtime_run_reproduces_every_command() {
    let _turn = take_turn();
    let dir = temp_dir("replay-realtime");
    let out = run_loop(&dir, "realtime", "realtime", "2", &[]);
    let r = report(&out);
    let text = assert_replays(&out, "realtime");
    let commands = r["record"]["commands"].as_u64().unwrap();
    assert!(text.contains(&format!("compared {commands} commands")), "{text}");
}

/// The three processes started by hand, `plant_extra` to plant-sim.
fn start(dir: &Path, mode: &str, duration: &str, plant_extra: &[&str]) -> (PathBuf, String, [Proc; 3]) {
    let out = dir.join("out");
    let prefix = unique_prefix(&dir.file_name().unwrap().to_string_lossy());
    let args = ["--scenario", "paper-adaptive", "--mode", mode, "--duration", duration, "--prefix", &prefix];
    let out_s = out.to_str().unwrap();
    let logs = |tag: &str| {
        let d = dir.join(tag);
        std::fs::create_dir_all(&d).unwrap();
        d
    };
    let monitor = Proc::spawn("monitor", &[&args[..], &["--out", out_s]].concat(), &logs("m"));
    let controller = Proc::spawn("controller", &args, &logs("c"));
    let plant = Proc::spawn("plant-sim", &[&args[..], plant_extra].concat(), &logs("p"));
    (out, prefix, [monitor, controller, plant])
}

#[test]
fn replay_reproduces_the_safe_answers_to_nan_states() {
    let dir = temp_dir("replay-nan");
    let (out, _, mut procs) = start(&dir, "lockstep", "0.5", &["--inject", "nan", "--inject-every", "97"]);
    for p in &mut procs {
        assert!(p.wait(RUN_LIMIT).success(), "{}", p.name);
    }
    let record = monitor::record::read_record(&out.join("record.mcap")).unwrap();
    let nan =
        record.states.iter().filter(|s| !s.sample.theta_rad.is_finite() || !s.sample.omega_rad_s.is_finite());
    assert_eq!(nan.count(), 5_000 / 97, "every NaN state is in the record, as it came");
    let text = assert_replays(&out, "NaN states");
    assert_eq!(report(&out)["counters"]["invalid_state_commands"].as_u64(), Some(5_000 / 97), "{text}");
}

#[test]
fn replay_starts_the_law_afresh_where_the_controller_restarted() {
    let _turn = take_turn();
    let dir = temp_dir("replay-restart");
    let (out, prefix, mut procs) = start(&dir, "realtime", "4", &[]);
    let record = out.join("record.mcap");
    // About a second in (the writer ends a chunk every second): kill the controller, start another.
    assert!(wait_for(RUN_LIMIT, || std::fs::metadata(&record).is_ok_and(|m| m.len() > 1_000_000)));
    procs[1].signal(libc::SIGKILL);
    let _ = procs[1].wait(RUN_LIMIT);
    let args = ["--scenario", "paper-adaptive", "--mode", "realtime", "--duration", "4", "--prefix", &prefix];
    let logs = dir.join("c2");
    std::fs::create_dir_all(&logs).unwrap();
    let mut controller2 = Proc::spawn("controller", &args, &logs);
    assert!(procs[2].wait(RUN_LIMIT).success(), "plant");
    assert!(controller2.wait(RUN_LIMIT).success(), "second controller");
    assert!(procs[0].wait(RUN_LIMIT).success(), "monitor");
    let text = assert_replays(&out, "a controller restart");
    assert!(text.contains("from 2 controller start(s)"), "{text}");
}

#[test]
fn a_sigkilled_monitor_leaves_a_record_that_replays_to_its_last_chunk() {
    let _turn = take_turn();
    let dir = temp_dir("replay-killed");
    let (out, _, mut procs) = start(&dir, "realtime", "3", &[]);
    let record = out.join("record.mcap");
    // The file grows by whole 1 MiB writes and holds ~2 500 states per chunk: past 2 MB at
    // least two chunks are whole, wherever the kill lands in the next write.
    assert!(wait_for(RUN_LIMIT, || std::fs::metadata(&record).is_ok_and(|m| m.len() > 2_000_000)));
    procs[0].signal(libc::SIGKILL);
    let _ = procs[0].wait(RUN_LIMIT);
    assert!(procs[2].wait(RUN_LIMIT).success(), "the loop runs on");
    assert!(procs[1].wait(RUN_LIMIT).success());
    let text = assert_replays(&out, "a killed monitor's record");
    assert!(text.contains("no end-of-run metadata"), "{text}");
    let states: u64 = text.split_whitespace().nth(4).and_then(|n| n.parse().ok()).unwrap_or(0);
    assert!(states > 3_000, "what was written before the kill is read: {text}");
}

#[test]
fn replay_of_the_python_drivers_run_reproduces_every_command() {
    let Some(py) = python() else { return };
    let dir = temp_dir("replay-python");
    let driver = python_driver(&py);
    let out = run_loop(&dir, "python", "lockstep", "0.5", &["--driver", &driver]);
    let text = assert_replays(&out, "the Python driver");
    assert!(text.contains("compared 5000 commands"), "{text}");
}

/// whatif.csv's rows, as numbers by column name.
fn whatif_rows(path: &Path) -> (Vec<String>, Vec<Vec<f64>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(str::to_owned).collect();
    let rows = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    (header, rows)
}

#[test]
fn a_what_if_replay_writes_another_controllers_commands_beside_the_recorded_ones() {
    let dir = temp_dir("replay-whatif");
    let out = run_loop(&dir, "lockstep", "lockstep", "0.5", &[]);
    // The scenario's own λ: the what-if is the recorded run, to the bit.
    let same = dir.join("same");
    let same_s = same.to_str().unwrap();
    let (code, text) = whatif(&out, &["--set", "controller.lambda_per_s=10", "--out", same_s]);
    assert_eq!(code, 0, "{text}");
    assert!(text.contains("open loop"), "says so: {text}");
    assert!(text.contains("max |Δu| 0.000000 V"), "{text}");
    let (header, rows) = whatif_rows(&same.join("whatif.csv"));
    assert_eq!(rows.len(), 5_000);
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let (u_rec, u_what) = (col("u_recorded"), col("u_whatif"));
    assert!(rows.iter().all(|r| r[u_rec].to_bits() == r[u_what].to_bits()));
    // Another λ: other commands, written beside the recorded ones (default folder: DIR).
    let (code, text) = whatif(&out, &["--set", "controller.lambda_per_s=20"]);
    assert_eq!(code, 0, "{text}");
    let (_, rows) = whatif_rows(&out.join("whatif.csv"));
    assert_eq!(rows.len(), 5_000);
    assert!(rows.iter().filter(|r| r[u_rec] != r[u_what]).count() > 4_000, "λ = 20 answers otherwise");
    assert!(std::fs::metadata(out.join("whatif.png")).unwrap().len() > 10_000);
    // A bad key is refused by name, as `sim --set` refuses it.
    let (code, text) = whatif(&out, &["--set", "controller.lambda=20"]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("lambda"), "{text}");
    // A what-if names its controller; replay compares and takes no --set.
    let (code, text) = whatif(&out, &[]);
    assert_eq!(code, 2, "{text}");
    assert!(text.contains("--set"), "{text}");
    let (code, text) = replay(&out, &["--set", "controller.lambda_per_s=20"]);
    assert_eq!(code, 2, "{text}");
}

/// Held by the CPU-hog test and by this file's realtime tests: the hog would starve a realtime
/// run beside it (the tests of one file run side by side) of the periods it counts on.
static HOG_OR_REALTIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Takes [`HOG_OR_REALTIME`] (a test that failed holding it does not poison the others).
fn take_turn() -> std::sync::MutexGuard<'static, ()> {
    HOG_OR_REALTIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// A spinning thread per core until dropped: the CPU hog.
struct Hog(std::sync::Arc<std::sync::atomic::AtomicBool>, Vec<std::thread::JoinHandle<()>>);

impl Hog {
    fn start() -> Self {
        use std::sync::atomic::{AtomicBool, Ordering};
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
        let threads = (0..cores)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        std::hint::spin_loop();
                    }
                })
            })
            .collect();
        Self(stop, threads)
    }
}

impl Drop for Hog {
    fn drop(&mut self) {
        self.0.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.1.drain(..) {
            let _ = t.join();
        }
    }
}

#[test]
fn a_lockstep_record_under_a_cpu_hog_keeps_every_sample_and_replays() {
    let _turn = take_turn();
    // A channel of 512 samples (not 32 768) so that a writer slowed by the hog falls behind
    // within a 1 s run: without back-pressure, 3 runs of 3 dropped thousands of samples.
    let dir = temp_dir("record-lockstep-hog");
    let _hog = Hog::start();
    for run in 0..3 {
        let out = dir.join(format!("run{run}"));
        let prefix = unique_prefix(&format!("hog{run}"));
        let out_s = out.to_str().unwrap();
        let args = ["run", "--scenario", "paper-adaptive", "--mode", "lockstep", "--duration", "1"];
        let args = [&args[..], &["--out", out_s, "--prefix", &prefix]].concat();
        let mut p = Proc::spawn_env("servo-loop", &args, &[("SERVO_RECORD_RING_SLOTS", "512")], &dir);
        let status = p.wait(RUN_LIMIT);
        let err = std::fs::read_to_string(dir.join("servo-loop.err")).unwrap_or_default();
        assert!(status.success(), "run {run}: {status}\n{err}");
        let rec = &report(&out)["record"];
        assert_eq!(
            (rec["dropped_states"].as_u64(), rec["dropped_commands"].as_u64()),
            (Some(0), Some(0)),
            "run {run}: {rec}"
        );
        assert_eq!(
            (rec["states"].as_u64(), rec["commands"].as_u64()),
            (Some(10_001), Some(10_000)),
            "run {run}: {rec}"
        );
        let text = assert_replays(&out, &format!("run {run}"));
        assert!(text.contains("compared 10000 commands"), "{text}");
    }
}

#[test]
fn a_record_rewritten_by_pypi_mcap_with_its_zstd_default_replays() {
    let Some(py) = python() else { return };
    let dir = temp_dir("record-zstd");
    let out = run_loop(&dir, "lockstep", "lockstep", "1", &[]);
    let rewritten = dir.join("rewritten");
    std::fs::create_dir_all(&rewritten).unwrap();
    let o = Command::new(&py)
        .arg(repo("python/rewrite_record.py"))
        .arg(out.join("record.mcap"))
        .arg(rewritten.join("record.mcap"))
        .output()
        .unwrap();
    assert!(o.status.success(), "rewrite_record.py: {}", String::from_utf8_lossy(&o.stderr));
    // It is zstd: every chunk record says so (a search for the bytes "lz4" would also find
    // them, by chance, inside compressed data).
    let bytes = std::fs::read(rewritten.join("record.mcap")).unwrap();
    let compressions = chunk_compressions(&bytes);
    assert!(!compressions.is_empty(), "the rewritten record has chunks");
    assert!(compressions.iter().all(|c| c == "zstd"), "PyPI mcap's default is zstd: {compressions:?}");
    let text = assert_replays(&rewritten, "zstd");
    assert!(text.contains("compared 10000 commands"), "{text}");
    let a = monitor::record::read_record(&out.join("record.mcap")).unwrap();
    let b = monitor::record::read_record(&rewritten.join("record.mcap")).unwrap();
    assert_eq!(b.truncated, None);
    assert_eq!(
        (a.states.len(), a.commands.len(), a.statuses.len()),
        (b.states.len(), b.commands.len(), b.statuses.len())
    );
    assert_eq!(a.metadata, b.metadata);
}

/// The compression string of every chunk record of an MCAP file, walking its records
/// (opcode, u64 length, content) from after the magic. A chunk's content starts with its
/// start and end times, its uncompressed size (u64 each) and CRC (u32), then the compression
/// as a u32-prefixed string.
fn chunk_compressions(bytes: &[u8]) -> Vec<String> {
    const MAGIC: usize = 8;
    let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().unwrap());
    let mut found = Vec::new();
    let mut i = MAGIC;
    while i + 9 <= bytes.len() {
        let (opcode, len) = (bytes[i], u64_at(i + 1) as usize);
        let content = i + 9;
        if opcode == 0x06 {
            let at = content + 28;
            let n = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
            found.push(String::from_utf8_lossy(&bytes[at + 4..at + 4 + n]).into_owned());
        }
        if opcode == 0x02 {
            break; // the footer
        }
        i = content + len;
    }
    found
}
