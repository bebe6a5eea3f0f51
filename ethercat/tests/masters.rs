//! Masters we did not write, on a real (virtual) Ethernet link: each brings the SubDevice to
//! OP in a lab of its own (`ecat-lab`: a private network namespace, a veth pair) and
//! exchanges process data. Needs root; the Python masters need `SERVO_PYTHON`.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

mod support;

use ethercat::socket::{run_device, summary, DeviceOptions};
use support::{child_iface, lab, lab_available, python, repo, say, Echo, Sim};

/// The stand-in device, when the lab runs this binary as its SubDevice.
#[test]
#[ignore = "the lab's device child, not a test of its own"]
fn child_echo_device() {
    let Some(iface) = child_iface("child_echo_device") else { return };
    // As the emulator's --fifo-priority: SOEM's 2 ms frame timeout on a loaded machine.
    let rt = common::rt::RtSettings { core: None, fifo_priority: Some(40), lock_memory: false };
    let _ = common::rt::apply_rt(&rt);
    let opts = DeviceOptions { iface, tick_ns: 1_000_000, ..DeviceOptions::default() };
    let (stats, esc) = run_device(Echo::default(), &opts).expect("the stand-in serves its interface");
    say(&format!("child_echo_device: {}", summary(&stats, &esc)));
}

fn json_line(out: &std::process::Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let line = stdout.lines().rev().find(|l| l.starts_with('{')).unwrap_or_else(|| {
        panic!("no JSON line; stdout:\n{stdout}\nstderr:\n{}", String::from_utf8_lossy(&out.stderr))
    });
    serde_json::from_str(line).expect("the script prints JSON")
}

#[test]
fn soem_brings_the_stand_in_to_op_and_exchanges_1000_cycles() {
    let test = "soem_brings_the_stand_in_to_op_and_exchanges_1000_cycles";
    let Some(py) = python(test) else { return };
    if !lab_available(test) {
        return;
    }
    let script = repo("python/ecat_pysoem.py");
    let out = lab(
        Sim::Child("child_echo_device"),
        &[
            &py,
            script.to_str().unwrap(),
            "{iface}",
            "--expect",
            "echo",
            "--no-sdo",
            "--cycles",
            "1000",
            "--period",
            "0",
        ],
        &[],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "pysoem against the stand-in failed:\n{stderr}");
    let seen = json_line(&out);
    assert_eq!(seen["reached"], "OP");
    assert_eq!(
        (seen["man"].as_u64(), seen["id"].as_u64(), seen["rev"].as_u64()),
        (Some(0x0E5C), Some(0xEC40), Some(0x0001_0002))
    );
    assert_eq!(seen["name"], "ESC test echo");
    assert_eq!((seen["out_bytes"].as_u64(), seen["in_bytes"].as_u64()), (Some(4), Some(4)));
    assert_eq!(seen["expected_wkc"], 3, "LRW: outputs written (2) and inputs read (1)");
    assert_eq!((seen["bad_wkc"].as_u64(), seen["mismatches"].as_u64()), (Some(0), Some(0)));
    assert!(stderr.contains("child_echo_device: frames received"), "the device's summary:\n{stderr}");
}

/// The lab's arguments for the drive: lockstep (deterministic), the frame loop under
/// SCHED_FIFO so that SOEM's 2 ms frame timeout holds on a loaded 2-core machine.
fn drive_sim_args(capture: &str) -> Vec<&str> {
    vec!["--scenario", "paper-adaptive", "--mode", "lockstep", "--fifo-priority", "40", "--capture", capture]
}

/// tshark's lines for `filter` on `capture` (its "running as root" banner is on stderr).
fn tshark(capture: &std::path::Path, args: &[&str]) -> Vec<String> {
    let out =
        std::process::Command::new("tshark").arg("-r").arg(capture).args(args).output().expect("tshark runs");
    assert!(out.status.success(), "tshark {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).lines().map(str::to_owned).collect()
}

#[test]
fn soem_brings_the_drive_to_op_through_cia402_and_tshark_dissects_the_capture() {
    let test = "soem_brings_the_drive_to_op_through_cia402_and_tshark_dissects_the_capture";
    let Some(py) = python(test) else { return };
    if !lab_available(test) {
        return;
    }
    let dir = support::temp_dir("soem-drive");
    let capture = dir.join("soem.pcapng");
    let script = repo("python/ecat_pysoem.py");
    let out = lab(
        Sim::Drive(&drive_sim_args(capture.to_str().unwrap())),
        &[
            &py,
            script.to_str().unwrap(),
            "{iface}",
            "--expect",
            "drive",
            "--cycles",
            "1000",
            "--period",
            "0",
            "--dump-sii",
            "512",
        ],
        &[(common::alloc_count::REPORT_ENV, "1")],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "pysoem against the drive failed:\n{stderr}");
    // From the first OP to SIGTERM, capture included, the emulator's frame loop allocated nothing.
    assert!(
        stderr.contains("ecat-drive-sim: allocations in the loop: 0,"),
        "the emulator's allocation report:\n{stderr}"
    );
    let seen = json_line(&out);
    // The SII's identity (SOEM's scan) and 0x1018 by SDO agree with the drive's.
    use ethercat::drive;
    assert_eq!(seen["man"].as_u64(), Some(u64::from(drive::VENDOR_ID)));
    assert_eq!(seen["id"].as_u64(), Some(u64::from(drive::PRODUCT_CODE)));
    assert_eq!(seen["rev"].as_u64(), Some(u64::from(drive::REVISION)));
    let ident: Vec<u64> = seen["sdo_1018"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    let d = drive::DESCRIPTION;
    assert_eq!(ident, [d.vendor_id, d.product_code, d.revision, d.serial].map(u64::from));
    assert_eq!(seen["name"], d.name);
    assert_eq!(seen["sdo_1000"].as_u64(), Some(u64::from(ethercat::od::DEVICE_TYPE)));
    // The first KiB of the EEPROM as SOEM reads it (every category) is the image we built.
    let image = ethercat::sii::image(&d, 0);
    let hex: String = image[..1024].iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(seen["sii_hex"].as_str(), Some(hex.as_str()), "the SII as SOEM read it");
    // The default mapping: 5 bytes out, 15 in; LRW's working counter 3.
    assert_eq!((seen["out_bytes"].as_u64(), seen["in_bytes"].as_u64()), (Some(5), Some(15)));
    assert_eq!(seen["expected_wkc"], 3);
    assert_eq!(seen["reached"], "OP");
    let states: Vec<&str> = seen["states"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(states.last(), Some(&"operation enabled"), "{states:?}");
    assert_eq!((seen["bad_wkc"].as_u64(), seen["mismatches"].as_u64()), (Some(0), Some(0)));

    the_plant_model_predicts_every_cycle(&seen, &stderr);

    if support::tool(test, "tshark").is_none() {
        return;
    }
    assert!(tshark(&capture, &["-Y", "_ws.malformed"]).is_empty(), "tshark found malformed frames");
    let ecat = tshark(&capture, &["-Y", "ecat"]).len();
    let all = tshark(&capture, &[]).len();
    assert!(ecat > 2000 && ecat == all, "{ecat} EtherCAT frames of {all}: only EtherCAT crosses the lab");
    // Every process-data frame (LRW) comes back with working counter 3, having left with 0.
    let lrw =
        tshark(&capture, &["-Y", "ecat.cmd == 12", "-T", "fields", "-e", "frame.p2p_dir", "-e", "ecat.cnt"]);
    let (mut sent, mut back) = (0, 0);
    for line in &lrw {
        match line.split('\t').collect::<Vec<_>>()[..] {
            ["1", "0"] => sent += 1,
            ["0", "3"] => back += 1,
            _ => panic!("an LRW with an unexpected direction or working counter: {line:?}"),
        }
    }
    assert!(sent >= 1000 && back == sent, "{sent} LRW in, {back} back with 3");
    // The SII reads: each answered with working counter 1 (one device).
    let sii = tshark(
        &capture,
        &["-Y", "ecat.ado == 0x0508 && frame.p2p_dir == 0", "-T", "fields", "-e", "ecat.cnt"],
    );
    assert!(!sii.is_empty() && sii.iter().all(|w| w == "1"), "SII data reads: {sii:?}");
}

#[test]
fn kickcat_brings_the_drive_to_op_and_enables_it() {
    let test = "kickcat_brings_the_drive_to_op_and_enables_it";
    let Some(py) = python(test) else { return };
    if !lab_available(test) {
        return;
    }
    let dir = support::temp_dir("kickcat-drive");
    let capture = dir.join("kickcat.pcapng");
    let script = repo("python/ecat_kickcat.py");
    let out = lab(
        Sim::Drive(&drive_sim_args(capture.to_str().unwrap())),
        &[&py, script.to_str().unwrap(), "{iface}", "--cycles", "1000"],
        &[],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "kickcat against the drive failed:\n{stderr}");
    let seen = json_line(&out);
    let d = ethercat::drive::DESCRIPTION;
    let ident: Vec<u64> = seen["sdo_1018"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    assert_eq!(ident, [d.vendor_id, d.product_code, d.revision, d.serial].map(u64::from));
    assert_eq!((seen["out_bytes"].as_u64(), seen["in_bytes"].as_u64()), (Some(5), Some(15)));
    assert_eq!(seen["reached"], "OP");
    assert_eq!(seen["errors"], 0, "KickCAT checks every cycle's working counter");
    assert!(seen["enabled_at_cycle"].is_u64(), "operation enabled: {seen}");
    let pos = seen["position_first_last"].as_array().unwrap();
    assert!(pos[1].as_i64() > pos[0].as_i64(), "+torque moves the position up: {pos:?}");
    if support::tool(test, "tshark").is_some() {
        assert!(tshark(&capture, &["-Y", "_ws.malformed"]).is_empty(), "tshark found malformed frames");
    }
}

/// A count in the emulator's summary line: `key N`.
fn summary_count(stderr: &str, key: &str) -> u64 {
    let line =
        stderr.lines().find(|l| l.starts_with("ecat-drive-sim: frames")).expect("the emulator's summary");
    let at = line.find(&format!(" {key} ")).unwrap_or_else(|| panic!("{key} in {line}")) + key.len() + 2;
    line[at..].split(|c: char| !c.is_ascii_digit()).next().unwrap().parse().unwrap()
}

#[test]
fn soem_runs_distributed_clocks_with_sync0_in_realtime() {
    let test = "soem_runs_distributed_clocks_with_sync0_in_realtime";
    let Some(py) = python(test) else { return };
    if !lab_available(test) {
        return;
    }
    let dir = support::temp_dir("soem-dc");
    let capture = dir.join("dc.pcapng");
    let script = repo("python/ecat_pysoem.py");
    let cap = capture.to_str().unwrap();
    let sim =
        ["--scenario", "paper-adaptive", "--mode", "realtime", "--fifo-priority", "40", "--capture", cap];
    let out = lab(
        Sim::Drive(&sim),
        &[
            &py,
            script.to_str().unwrap(),
            "{iface}",
            "--expect",
            "drive",
            "--cycles",
            "600",
            "--period",
            "0.001",
            "--dc",
        ],
        &[(common::alloc_count::REPORT_ENV, "1")],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "pysoem with DC failed:\n{stderr}");
    // Realtime, Sync0 latching, ticks between frames: still no allocation after the first OP.
    assert!(
        stderr.contains("ecat-drive-sim: allocations in the loop: 0,"),
        "the allocation report:\n{stderr}"
    );
    // Sync0 at 1 ms from SOEM's start time on: the run lasts > 600 ms after it. A stalled
    // emulator merges the pulses it missed into one: half of them is the bound.
    let sync0 = summary_count(&stderr, "sync0");
    assert!(sync0 >= 300, "{sync0} Sync0 pulses:\n{stderr}");
    if support::tool(test, "tshark").is_none() {
        return;
    }
    assert!(tshark(&capture, &["-Y", "_ws.malformed"]).is_empty(), "tshark found malformed frames");
    // SOEM's DC set-up reached the device: the latch, offset, Sync0 cycle, start, activation.
    for reg in ["0x0900", "0x0920", "0x09a0", "0x0990", "0x0981"] {
        let back = tshark(
            &capture,
            &["-Y", &format!("ecat.ado == {reg} && frame.p2p_dir == 0"), "-T", "fields", "-e", "ecat.cnt"],
        );
        assert!(!back.is_empty() && back.iter().all(|w| w == "1"), "{reg}: {back:?}");
    }
    // Each cycle's frame: LRW (3) and the reference clock's FRMW of the system time (1).
    let cycles = tshark(
        &capture,
        &[
            "-Y",
            "ecat.sub2.cmd == 0x0e && frame.p2p_dir == 0",
            "-T",
            "fields",
            "-e",
            "ecat.sub1.cnt",
            "-e",
            "ecat.sub2.cnt",
        ],
    );
    assert!(
        cycles.len() >= 600 && cycles.iter().all(|l| l == "3\t1"),
        "{} cycles: {:?}",
        cycles.len(),
        &cycles[..cycles.len().min(3)]
    );
}

/// SOEM (`python/ecat_pysoem.py`, cycles back to back) in a lab against the drive in lockstep
/// with `faults` on the emulator's command line and `script` on the script's; `None` where the
/// test cannot run (said in one line).
fn soem_against_the_faulty_drive(
    test: &str,
    faults: &[&str],
    script: &[&str],
) -> Option<std::process::Output> {
    let py = python(test)?;
    if !lab_available(test) {
        return None;
    }
    let path = repo("python/ecat_pysoem.py");
    let sim = [&["--scenario", "paper-adaptive", "--mode", "lockstep", "--fifo-priority", "40"][..], faults]
        .concat();
    let master = [&[py.as_str(), path.to_str().unwrap(), "{iface}"][..], script, &["--period", "0"]].concat();
    Some(lab(Sim::Drive(&sim), &master, &[]))
}

#[test]
fn injected_drops_and_short_working_counters_reach_soem_counted() {
    let test = "injected_drops_and_short_working_counters_reach_soem_counted";
    let Some(out) = soem_against_the_faulty_drive(
        test,
        &["--drop-every", "50", "--short-wkc-every", "37"],
        &["--expect", "drive", "--cycles", "1000", "--tolerate-wkc"],
    ) else {
        return;
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "pysoem under injected faults failed:\n{stderr}");
    let seen = json_line(&out);
    let (dropped, short) = (summary_count(&stderr, "dropped"), summary_count(&stderr, "short-wkc"));
    // 1 in 50 and 1 in 37 of the ~1000 frames in OP (a frame that is both is dropped).
    assert!((18..=22).contains(&dropped) && (24..=29).contains(&short), "dropped {dropped}, short {short}");
    let bad = seen["bad_wkc"].as_u64().unwrap();
    // Every faulted frame is a cycle SOEM counts as bad, but for the few in OP that were not
    // process data (its state check as OP began).
    assert!(
        bad <= dropped + short && bad + 3 >= dropped + short,
        "SOEM counted {bad}, injected {dropped} + {short}"
    );
    assert_eq!(seen["mismatches"], 0, "the drive stays enabled and moves: {seen}");
}

#[test]
fn a_silent_link_expires_the_sm_watchdog_and_the_drive_faults() {
    let test = "a_silent_link_expires_the_sm_watchdog_and_the_drive_faults";
    // Silent after 500 frames: start-up (~250) and a few hundred cycles, then nothing.
    let Some(out) = soem_against_the_faulty_drive(
        test,
        &["--silent-after", "500"],
        &["--expect", "drive", "--cycles", "400", "--tolerate-wkc", "--watchdog-ms", "20"],
    ) else {
        return;
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(summary_count(&stderr, "silent") > 0, "the link went silent:\n{stderr}");
    assert_eq!(summary_count(&stderr, "expiries"), 1, "one SM watchdog expiry:\n{stderr}");
    let summary = stderr.lines().find(|l| l.starts_with("ecat-drive-sim: frames")).unwrap();
    assert!(summary.contains("state SafeOp code 0x001b"), "OP → SAFE-OP with 0x001B: {summary}");
    assert!(summary.contains("drive Fault"), "the drive's fault reaction: {summary}");
    assert!(summary.contains("held_per_mille: 0"), "torque off: {summary}");
}

#[test]
fn an_injected_drive_fault_shows_its_code_and_a_fault_reset_recovers() {
    let test = "an_injected_drive_fault_shows_its_code_and_a_fault_reset_recovers";
    // 0x5114: a CiA 402 table code chosen unlike the default (0x2310), so the flag is seen to pass.
    let Some(out) = soem_against_the_faulty_drive(
        test,
        &["--fault-at-step", "300", "--fault-code", "0x5114"],
        &["--expect", "fault", "--fault-code", "0x5114", "--cycles", "600"],
    ) else {
        return;
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "pysoem with an injected fault failed:\n{stderr}");
    let seen = json_line(&out);
    let events = seen["events"].as_array().unwrap();
    let fault = events.iter().find(|e| e[1] == "fault").expect("a fault");
    assert_eq!(fault[2].as_u64(), Some(0x5114), "0x603F: {events:?}");
    // Plant step 300 is the 301st write from the first that found the drive enabled (the
    // walk's cycles 0–2 run no period in lockstep): the script sees it near cycle 303.
    assert!((301..=306).contains(&fault[0].as_u64().unwrap()), "{events:?}");
    assert_eq!(events.last().unwrap()[1], "operation enabled", "{events:?}");
}

/// What SOEM got over the bus, cycle by cycle (lockstep), is what the drive model gives for
/// the same outputs in process, without a bus: every input byte (statusword, position,
/// velocity, torque, error code, mode). The drive model itself equals plant-sim's `Emulator`
/// bit for bit (`ethercat/tests/drive_model.rs`).
fn the_plant_model_predicts_every_cycle(seen: &serde_json::Value, stderr: &str) {
    use ethercat::app::{AlState, Application};
    use ethercat::drive::{Drive, Timing};
    let hex = |s: &str| {
        (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect::<Vec<u8>>()
    };
    let cycles = seen["cycle_io"].as_array().unwrap();
    let writes = summary_count_after(stderr, "writes:");
    // SOEM's own process-data frames in OP before the script's first cycle ran with zero outputs.
    let extra = writes - cycles.len() as u64;
    assert!(extra < 10, "{writes} output writes for {} cycles", cycles.len());
    let scenario = common::config::Scenario::builtin("paper-adaptive").unwrap();
    let mut drive = Drive::new(&scenario, ethercat::units::Units::of(&scenario), Timing::Lockstep);
    for (from, to) in
        [(AlState::Init, AlState::PreOp), (AlState::PreOp, AlState::SafeOp), (AlState::SafeOp, AlState::Op)]
    {
        drive.request_state(from, to).unwrap();
    }
    let mut inputs = [0u8; 15];
    for _ in 0..extra {
        drive.write_outputs(&[0; 5], true, 0);
    }
    for (k, c) in cycles.iter().enumerate() {
        drive.write_outputs(&hex(c[0].as_str().unwrap()), true, 0);
        drive.read_inputs(&mut inputs);
        assert_eq!(inputs.to_vec(), hex(c[1].as_str().unwrap()), "cycle {k}: the bus and the model differ");
    }
}

/// The count after `key ` in the emulator's summary (`steps N`, `writes: N`).
fn summary_count_after(stderr: &str, key: &str) -> u64 {
    let line =
        stderr.lines().find(|l| l.starts_with("ecat-drive-sim: frames")).expect("the emulator's summary");
    let at = line.find(&format!("{key} ")).unwrap() + key.len() + 1;
    line[at..].split(|c: char| !c.is_ascii_digit()).next().unwrap().parse().unwrap()
}
