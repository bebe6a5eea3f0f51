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
