//! `monitor --foxglove` (as `servo-loop run --foxglove` starts it): a headless Foxglove WebSocket client (python/foxglove_client.py,
//! PyPI `websockets`, the protocol's framing written there) subscribes to the state and command
//! topics of a 10 s realtime run, decodes every message with the schema the server advertised,
//! and receives at least 99.9 % of the decimated samples, each equal to record.mcap's sample of
//! the same seq; report.json counts what was sent and dropped per topic.
//!
//! Needs `SERVO_PYTHON` (a Python with `pip install -r python/requirements.txt`).
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use monitor::record::proto::{command_words, state_words, Kind, COMMAND_FIELDS, STATE_FIELDS};
use servo_tests::{python, repo, report, temp_dir, unique_prefix, Proc, RUN_LIMIT};
use std::collections::HashMap;
use std::process::{Command, Stdio};

/// A port free now (the kernel's pick for port 0), for the server to bind next.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A decoded field as the record's word for it: a double by its bits (`f64_bits`), exact.
fn word(kind: Kind, line: &serde_json::Value, name: &str) -> u64 {
    let v = &line["fields"][name];
    match kind {
        Kind::F64 => line["f64_bits"][name].as_u64().unwrap(),
        Kind::U64 | Kind::U32 => v.as_u64().unwrap(),
        Kind::I64 => v.as_i64().unwrap() as u64,
    }
}

#[test]
fn a_foxglove_client_receives_the_decimated_state_and_command_streams_equal_to_the_record() {
    let Some(py) = python() else { return };
    let dir = temp_dir("foxglove");
    let out = dir.join("out");
    let port = free_port().to_string();
    let url = format!("ws://127.0.0.1:{port}");
    let client_out = std::fs::File::create(dir.join("client.jsonl")).unwrap();
    let mut client = Command::new(&py)
        .arg(repo("python/foxglove_client.py"))
        .args([&url, "/servo/x/state", "/servo/x/command", "--seconds", "90", "--connect-for", "60"])
        .stdout(client_out)
        .stderr(std::fs::File::create(dir.join("client.err")).unwrap())
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    // The three processes by hand: the driver starts only once the client has subscribed, so
    // that every decimated sample of the run is there to be received (a viewer that connects
    // later misses what came before, as it should).
    let prefix = unique_prefix("foxglove");
    let common =
        ["--scenario", "paper-adaptive", "--mode", "realtime", "--duration", "10", "--prefix", &prefix];
    let mut monitor = Proc::spawn(
        "monitor",
        &[&common[..], &["--out", out.to_str().unwrap(), "--foxglove", &port]].concat(),
        &dir,
    );
    let mut controller = Proc::spawn("controller", &common, &dir);
    let subscribed = servo_tests::wait_for(std::time::Duration::from_secs(60), || {
        std::fs::read_to_string(dir.join("client.jsonl")).is_ok_and(|t| t.contains("\"subscribed\""))
    });
    assert!(
        subscribed,
        "the client did not subscribe: {}",
        std::fs::read_to_string(dir.join("client.err")).unwrap_or_default()
    );
    let mut plant = Proc::spawn("plant-sim", &common, &dir);
    let mut status = plant.wait(RUN_LIMIT);
    for p in [&mut controller, &mut monitor] {
        let s = p.wait(RUN_LIMIT);
        status = if status.success() { s } else { status };
    }
    let err = std::fs::read_to_string(dir.join("monitor.err")).unwrap_or_default();
    // The server closes when the monitor ends: the client's receive loop ends with it.
    let ended =
        servo_tests::wait_for(std::time::Duration::from_secs(30), || client.try_wait().unwrap().is_some());
    if !ended {
        let _ = client.kill();
    }
    let _ = client.wait();
    assert!(status.success(), "the run: {status}\n{err}");
    assert!(err.contains("Foxglove live view on ws://127.0.0.1:") && err.contains("loopback"), "{err}");

    let r = report(&out);
    let fox = &r["foxglove"];
    let every = fox["every"].as_u64().unwrap();
    assert_eq!(every, 10, "10 kHz decimated to 1 kHz by default: {fox}");
    let record = monitor::record::read_record(&out.join("record.mcap")).unwrap();
    let states: HashMap<u64, _> = record.states.iter().map(|s| (s.sample.seq, state_words(s))).collect();
    let commands: HashMap<u64, _> =
        record.commands.iter().map(|c| (c.sample.seq, command_words(c))).collect();
    let expected_states = states.keys().filter(|&&k| k % every == 0).count();
    let expected_commands = commands.keys().filter(|&&k| k % every == 0).count();

    let text = std::fs::read_to_string(dir.join("client.jsonl")).unwrap();
    let (mut got_states, mut got_commands) =
        (std::collections::HashSet::new(), std::collections::HashSet::new());
    let mut parameters = None;
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        if let Some(p) = v.get("parameters") {
            parameters = Some(p.clone());
        }
        let Some(topic) = v["topic"].as_str() else { continue };
        let f = &v["fields"];
        let seq = f["seq"].as_u64().unwrap();
        assert_eq!(seq % every, 0, "only every {every}th: {line}");
        let (fields, recorded, got): (&[(&str, Kind)], _, _) = match topic {
            "/servo/x/state" => (&STATE_FIELDS, states.get(&seq).map(|w| &w[..]), &mut got_states),
            "/servo/x/command" => (&COMMAND_FIELDS, commands.get(&seq).map(|w| &w[..]), &mut got_commands),
            _ => continue,
        };
        let recorded = recorded.unwrap_or_else(|| panic!("{topic} seq {seq} is not in the record"));
        for (i, (name, kind)) in fields.iter().enumerate() {
            assert_eq!(word(*kind, &v, name), recorded[i], "{topic} seq {seq} field {name}: {line}");
        }
        got.insert(seq);
    }
    let share = |got: usize, of: usize| got as f64 / of as f64;
    let (s, c) = (share(got_states.len(), expected_states), share(got_commands.len(), expected_commands));
    eprintln!(
        "received {} of {expected_states} states ({:.4} %), {} of {expected_commands} commands ({:.4} %); {fox}",
        got_states.len(),
        100.0 * s,
        got_commands.len(),
        100.0 * c
    );
    assert!(s >= 0.999 && c >= 0.999, "states {s}, commands {c}: {fox}");
    assert!(fox["sent"]["state"].as_u64().unwrap() >= got_states.len() as u64, "{fox}");
    assert!(fox["sent"]["command"].as_u64().unwrap() >= got_commands.len() as u64, "{fox}");
    assert!(fox["sent"]["latency"].as_u64().unwrap() >= 5, "once a second: {fox}");
    // The scenario, as read-only parameters.
    let parameters = parameters.expect("the server answered getParameters");
    let dt = parameters.as_array().unwrap().iter().find(|p| p["name"] == "run.dt_s");
    assert_eq!(dt.map(|p| p["value"].as_f64()), Some(Some(1e-4)), "{parameters}");
}
