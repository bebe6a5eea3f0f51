//! `docs/driver-contract.md` cannot drift from the code: its tables (sample fields with types,
//! offsets and sizes, flag bits, QoS values, service names, the layout version) are parsed and
//! compared with the Rust types and constants, and so are the mirrors in `python/servo_driver.py`.
//!
//! The sample field lists below destructure each type *without* `..`: a field added to a sample
//! and not here is a compile error, and the doc table must then list it too.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report
#![allow(unsafe_code, reason = "ZeroCopySend::type_name is unsafe")]

use common::sample::{
    CommandSample, Flags, MonitorProgress, StateSample, StatusSample, LAYOUT_VERSION, NONE,
};
use common::service::{self, ServiceNames};
use core::any::type_name_of_val;
use core::mem::{offset_of, size_of, size_of_val};
use iceoryx2::prelude::ZeroCopySend;
use std::io::Write;
use std::path::{Path, PathBuf};

fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(repo_file(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// The rows of the first Markdown table after the line starting with `heading`, header and
/// separator dropped, cells trimmed and stripped of backticks.
fn table_after(doc: &str, heading: &str) -> Vec<Vec<String>> {
    let mut lines = doc.lines().skip_while(|l| !l.starts_with(heading));
    assert!(lines.next().is_some(), "docs/driver-contract.md has no heading {heading:?}");
    let rows: Vec<Vec<String>> = lines
        .skip_while(|l| !l.starts_with('|'))
        .take_while(|l| l.starts_with('|'))
        .map(|l| l.trim().trim_matches('|').split('|').map(|c| c.trim().replace('`', "")).collect::<Vec<_>>())
        .collect();
    assert!(rows.len() > 2, "no table after {heading:?}");
    rows[2..].to_vec()
}

/// The heading line itself (for "96 bytes", the type name).
fn heading_line<'a>(doc: &'a str, heading: &str) -> &'a str {
    doc.lines().find(|l| l.starts_with(heading)).unwrap_or_else(|| panic!("no heading {heading:?}"))
}

#[derive(Debug, PartialEq, Eq, Clone)]
struct Field {
    name: String,
    ty: String,
    offset: usize,
    size: usize,
}

/// The type a vendor sees on the wire: [`Flags`] is one `u32` (`#[repr(C)]`, asserted in
/// sample.rs).
fn wire_type(rust: &str) -> String {
    if rust == core::any::type_name::<Flags>() { "u32" } else { rust }.to_owned()
}

macro_rules! fields_of {
    ($ty:ident, $value:expr, [$($field:ident),* $(,)?]) => {{
        // Exhaustive: a new field in the type breaks this line until it is listed.
        let $ty { $($field),* } = $value;
        vec![$(Field {
            name: stringify!($field).to_owned(),
            ty: wire_type(type_name_of_val(&$field)),
            offset: offset_of!($ty, $field),
            size: size_of_val(&$field),
        }),*]
    }};
}

fn state_fields() -> Vec<Field> {
    fields_of!(
        StateSample,
        StateSample::zeroed(),
        [
            seq,
            t_sim_s,
            theta_rad,
            omega_rad_s,
            u_applied_v,
            torque_v,
            cmd_seq_applied,
            t_deadline_ns,
            t_wake_ns,
            t_publish_ns,
            t_cmd_rx_ns,
            theta_true_rad,
            omega_true_rad_s,
            encoder_count,
            counts_per_rev,
            layout_version,
            flags,
            drive_error_code,
            _reserved,
        ]
    )
}

fn command_fields() -> Vec<Field> {
    fields_of!(
        CommandSample,
        CommandSample::zeroed(),
        [
            seq,
            t_sim_s,
            u_v,
            w_v,
            e_rad,
            s_rad_s,
            j_hat,
            b_hat,
            d_plus_hat_v,
            d_minus_hat_v,
            pd_v,
            model_v,
            robust_v,
            precomp_v,
            theta_hat_rad,
            omega_hat_rad_s,
            disturbance_hat_v,
            t_state_rx_ns,
            t_publish_ns,
            layout_version,
            flags,
        ]
    )
}

fn progress_fields() -> Vec<Field> {
    let zero = MonitorProgress { state_seq: 0, layout_version: LAYOUT_VERSION, _reserved: 0 };
    fields_of!(MonitorProgress, zero, [state_seq, layout_version, _reserved])
}

fn documented_fields(doc: &str, heading: &str) -> Vec<Field> {
    table_after(doc, heading)
        .into_iter()
        .map(|row| {
            assert!(row.len() >= 4, "{heading}: short row {row:?}");
            let num = |i: usize| row[i].parse::<usize>().unwrap_or_else(|_| panic!("{heading}: {row:?}"));
            Field { offset: num(0), size: num(1), name: row[2].clone(), ty: row[3].clone() }
        })
        .collect()
}

/// The fields tile the type: no gap, no overlap, nothing after the last.
fn assert_tiles(fields: &[Field], size: usize, what: &str) {
    let mut end = 0;
    for f in fields {
        assert_eq!(f.offset, end, "{what}: {} does not start where the previous field ends", f.name);
        end = f.offset + f.size;
    }
    assert_eq!(end, size, "{what}: fields do not fill the type");
}

fn check_sample(doc: &str, heading: &str, rust: Vec<Field>, size: usize, align: usize, type_name: &str) {
    check_sample_aligned(doc, heading, rust, size, type_name);
    assert_eq!(align, 8, "{heading}: the doc promises alignment 8");
}

fn check_sample_aligned(doc: &str, heading: &str, rust: Vec<Field>, size: usize, type_name: &str) {
    let documented = documented_fields(doc, heading);
    assert_eq!(documented, rust, "{heading}: the doc table differs from the Rust type");
    assert_tiles(&rust, size, heading);
    let line = heading_line(doc, heading);
    assert!(line.contains(&format!("{size} bytes")), "{heading}: heading must say {size} bytes: {line}");
    assert!(line.contains(&format!("`{type_name}`")), "{heading}: heading must name {type_name}: {line}");
}

#[test]
fn sample_tables_match_the_rust_types() {
    let doc = read("docs/driver-contract.md");
    // SAFETY: `type_name` only returns the `#[type_name]` string of the derive.
    let (state_name, command_name, progress_name) =
        unsafe { (StateSample::type_name(), CommandSample::type_name(), MonitorProgress::type_name()) };
    check_sample(
        &doc,
        "### `StateSample`",
        state_fields(),
        size_of::<StateSample>(),
        align_of::<StateSample>(),
        state_name,
    );
    check_sample(
        &doc,
        "### `CommandSample`",
        command_fields(),
        size_of::<CommandSample>(),
        align_of::<CommandSample>(),
        command_name,
    );
    check_sample(
        &doc,
        "### `MonitorProgress`",
        progress_fields(),
        size_of::<MonitorProgress>(),
        align_of::<MonitorProgress>(),
        progress_name,
    );
    // SAFETY: as above.
    let status_name = unsafe { StatusSample::type_name() };
    check_sample_aligned(&doc, "### `StatusSample`", status_fields(), size_of::<StatusSample>(), status_name);
    assert!(heading_line(&doc, "### `StatusSample`")
        .contains(&format!("alignment {}", align_of::<StatusSample>())));
    assert_eq!((state_name, command_name), ("servo.State.v3", "servo.Command.v3"));
}

fn status_fields() -> Vec<Field> {
    let zero = StatusSample::new("").expect("empty fits");
    fields_of!(StatusSample, zero, [layout_version, len, text])
}

/// Every flag the code names, as raw bits: the doc table and the Python copy must match.
fn flags() -> Vec<(&'static str, u32)> {
    Flags::NAMED.iter().map(|&(name, bit)| (name, bit.bits())).collect()
}

#[test]
fn flag_table_matches_the_bits() {
    let doc = read("docs/driver-contract.md");
    let rows = table_after(&doc, "## Flags");
    let documented: Vec<(String, u32)> = rows
        .iter()
        .map(|r| {
            let bit: u32 = r[0].parse().unwrap_or_else(|_| panic!("flag row {r:?}"));
            let value =
                u32::from_str_radix(r[1].trim_start_matches("0x"), 16).unwrap_or_else(|_| panic!("{r:?}"));
            assert_eq!(value, 1 << bit, "flag row {r:?}: value is not 1 << bit");
            (r[2].clone(), value)
        })
        .collect();
    let rust: Vec<(String, u32)> = flags().into_iter().map(|(n, v)| (n.to_owned(), v)).collect();
    assert_eq!(documented, rust);
}

const QOS: [(&str, usize); 17] = [
    ("MAX_PUBLISHERS", service::MAX_PUBLISHERS),
    ("MAX_PROGRESS_PUBLISHERS", service::MAX_PROGRESS_PUBLISHERS),
    ("MAX_STATUS_PUBLISHERS", service::MAX_STATUS_PUBLISHERS),
    ("MAX_SUBSCRIBERS", service::MAX_SUBSCRIBERS),
    ("SUBSCRIBER_MAX_BUFFER_SIZE", service::SUBSCRIBER_MAX_BUFFER_SIZE),
    ("SUBSCRIBER_MAX_BORROWED_SAMPLES", service::SUBSCRIBER_MAX_BORROWED_SAMPLES),
    ("HISTORY_SIZE", service::HISTORY_SIZE),
    ("STATUS_HISTORY_SIZE", service::STATUS_HISTORY_SIZE),
    ("ENABLE_SAFE_OVERFLOW", service::ENABLE_SAFE_OVERFLOW as usize),
    ("MAX_NODES", service::MAX_NODES),
    ("PUBLISHER_MAX_LOANED_SAMPLES", service::PUBLISHER_MAX_LOANED_SAMPLES),
    ("MAX_NOTIFIERS", service::MAX_NOTIFIERS),
    ("MAX_LISTENERS", service::MAX_LISTENERS),
    ("CONTROLLER_BUFFER_SIZE", service::CONTROLLER_BUFFER_SIZE),
    ("MONITOR_BUFFER_SIZE", service::MONITOR_BUFFER_SIZE),
    ("PROGRESS_BUFFER_SIZE", service::PROGRESS_BUFFER_SIZE),
    ("STATUS_BUFFER_SIZE", service::STATUS_BUFFER_SIZE),
];

#[test]
fn qos_table_matches_the_constants() {
    let doc = read("docs/driver-contract.md");
    let rows = table_after(&doc, "Every process opens every service");
    let documented: Vec<(String, usize)> = rows
        .iter()
        .map(|r| {
            let value = r[1].split_whitespace().next().and_then(|v| v.parse().ok());
            (r[2].clone(), value.unwrap_or_else(|| panic!("QoS row {r:?}")))
        })
        .collect();
    let rust: Vec<(String, usize)> = QOS.iter().map(|(n, v)| ((*n).to_owned(), *v)).collect();
    assert_eq!(documented, rust);
}

#[test]
fn service_table_matches_the_names() {
    let doc = read("docs/driver-contract.md");
    let rows = table_after(&doc, "All services live under");
    let names = ServiceNames::new("PREFIX", "AXIS").unwrap();
    let rust = [
        names.state(),
        names.command(),
        names.state_event(),
        names.command_event(),
        names.progress(),
        names.status(),
    ];
    let rust: Vec<String> = rust.iter().map(|n| n.as_str().to_owned()).collect();
    let documented: Vec<String> =
        rows.iter().map(|r| r[0].replace("{prefix}", "PREFIX").replace("{axis}", "AXIS")).collect();
    assert_eq!(documented, rust);
    // SAFETY: as above.
    let (state, command) = unsafe { (StateSample::type_name(), CommandSample::type_name()) };
    assert!(rows[0][2].contains(state) && rows[1][2].contains(command), "{rows:?}");
}

#[test]
fn layout_version_table_matches() {
    let doc = read("docs/driver-contract.md");
    let rows = table_after(&doc, "## Layout version");
    let value = |key: &str| {
        rows.iter()
            .find(|r| r[0].contains(key))
            .map(|r| r[1].clone())
            .unwrap_or_else(|| panic!("layout table has no row {key}"))
    };
    assert_eq!(value("LAYOUT_VERSION"), LAYOUT_VERSION.to_string());
    assert_eq!(value("LAYOUT_VERSION_KEY"), service::LAYOUT_VERSION_KEY);
    assert_eq!(
        value("attribute value").split(',').nth(1).map(str::trim),
        Some(LAYOUT_VERSION.to_string().as_str())
    );
    assert!(value("NONE").starts_with(&NONE.to_string()));
}

/// `NAME = value` at the start of a line of the Python driver, as an integer.
fn python_constant(source: &str, name: &str) -> u64 {
    let prefix = format!("{name} = ");
    let line = source
        .lines()
        .find(|l| l.starts_with(&prefix))
        .unwrap_or_else(|| panic!("python/servo_driver.py defines no {name}"));
    let value = line[prefix.len()..].split('#').next().unwrap_or("").trim();
    match value {
        "True" => 1,
        "False" => 0,
        v if v.starts_with("1 << ") => 1 << v[5..].parse::<u32>().unwrap_or_else(|_| panic!("{line}")),
        v => v.parse().unwrap_or_else(|_| panic!("{line}")),
    }
}

#[test]
fn python_driver_constants_match() {
    let py = read("python/servo_driver.py");
    assert_eq!(python_constant(&py, "LAYOUT_VERSION"), u64::from(LAYOUT_VERSION));
    assert!(py.contains(&format!("LAYOUT_VERSION_KEY = \"{}\"", service::LAYOUT_VERSION_KEY)));
    assert!(py.contains("NONE = 2**64 - 1"), "NONE is u64::MAX");
    use common::timeouts as t;
    for (name, value) in [
        ("LAST_LOOK_DIVISOR", t::LAST_LOOK_DIVISOR),
        ("REALTIME_START_PERIODS", t::REALTIME_START_PERIODS),
        ("MONITOR_LEAD_LIMIT", t::MONITOR_LEAD_LIMIT),
        ("PROGRESS_CHECK_EVERY", t::PROGRESS_CHECK_EVERY),
        ("MONITOR_STALL_LIMIT_S", t::MONITOR_STALL_LIMIT.as_secs()),
        ("LOCKSTEP_ANSWER_TIMEOUT_S", t::LOCKSTEP_ANSWER_TIMEOUT.as_secs()),
        ("DEFAULT_START_TIMEOUT_S", t::DEFAULT_START_TIMEOUT_S as u64),
        ("STATUS_TEXT_BYTES", common::sample::STATUS_TEXT_BYTES as u64),
    ] {
        assert_eq!(python_constant(&py, name), value, "timeout or limit {name}");
    }
    for (name, value) in flags() {
        assert_eq!(python_constant(&py, name), u64::from(value), "flag {name}");
    }
    for (name, value) in QOS.iter().filter(|(n, _)| *n != "MONITOR_BUFFER_SIZE") {
        assert_eq!(python_constant(&py, name), *value as u64, "QoS {name}");
    }
    // SAFETY: as above.
    let names =
        unsafe { [StateSample::type_name(), CommandSample::type_name(), MonitorProgress::type_name()] };
    for name in names {
        assert!(py.contains(&format!("return \"{name}\"")), "python type name {name}");
    }
}

/// A type's name, size, alignment and fields (name, offset, size).
type TypeLayout = (String, usize, usize, Vec<(String, usize, usize)>);

/// The Python interpreter of the venv with `iceoryx2` installed (`.ci/run` sets it).
fn python() -> Option<String> {
    match std::env::var("SERVO_PYTHON") {
        Ok(p) if !p.is_empty() => Some(p),
        _ if std::env::var_os("CI").is_some() => {
            panic!("CI is set but SERVO_PYTHON is not: .ci/run must install the Python driver's venv")
        }
        _ => {
            // Straight to stderr, past the test harness's capture, so the skip is seen.
            let _ = writeln!(
                std::io::stderr(),
                "skipped: SERVO_PYTHON is not set (a python with `pip install -r python/requirements.txt`)"
            );
            None
        }
    }
}

#[test]
fn python_ctypes_mirrors_have_the_rust_layouts() {
    let Some(python) = python() else { return };
    let out = std::process::Command::new(&python)
        .arg(repo_file("python/servo_driver.py"))
        .arg("--print-layout")
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    // `type NAME SIZE ALIGN`, then `field NAME OFFSET SIZE` lines.
    let mut py: Vec<TypeLayout> = Vec::new();
    for line in text.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        let num =
            |i: usize| w.get(i).and_then(|v| v.parse::<usize>().ok()).unwrap_or_else(|| panic!("{line}"));
        match w.first() {
            Some(&"type") => py.push((w[1].to_owned(), num(2), num(3), Vec::new())),
            Some(&"field") => {
                py.last_mut().expect("a type line first").3.push((w[1].to_owned(), num(2), num(3)))
            }
            _ => panic!("unexpected layout line {line:?}"),
        }
    }
    let simple =
        |fields: Vec<Field>| fields.into_iter().map(|f| (f.name, f.offset, f.size)).collect::<Vec<_>>();
    // SAFETY: as above.
    let rust = unsafe {
        vec![
            (StateSample::type_name().to_owned(), size_of::<StateSample>(), 8, simple(state_fields())),
            (CommandSample::type_name().to_owned(), size_of::<CommandSample>(), 8, simple(command_fields())),
            (
                MonitorProgress::type_name().to_owned(),
                size_of::<MonitorProgress>(),
                8,
                simple(progress_fields()),
            ),
        ]
    };
    assert_eq!(py, rust, "python/servo_driver.py's ctypes mirrors differ from the Rust types");
}

#[test]
fn timeouts_table_matches_the_constants() {
    use common::timeouts as t;
    let secs = |d: std::time::Duration| format!("{} s", d.as_secs_f64());
    let rust: Vec<(String, String)> = [
        ("LOCKSTEP_ANSWER_TIMEOUT", secs(t::LOCKSTEP_ANSWER_TIMEOUT)),
        ("LOCKSTEP_STATE_TIMEOUT", secs(t::LOCKSTEP_STATE_TIMEOUT)),
        ("MONITOR_STALL_LIMIT", secs(t::MONITOR_STALL_LIMIT)),
        ("MONITOR_LEAD_LIMIT", t::MONITOR_LEAD_LIMIT.to_string()),
        ("PROGRESS_CHECK_EVERY", t::PROGRESS_CHECK_EVERY.to_string()),
        ("DEFAULT_START_TIMEOUT_S", format!("{} s", t::DEFAULT_START_TIMEOUT_S)),
        ("LAST_LOOK_DIVISOR", t::LAST_LOOK_DIVISOR.to_string()),
        ("REALTIME_START_PERIODS", t::REALTIME_START_PERIODS.to_string()),
        ("MONITOR_STOP_GRACE", secs(t::MONITOR_STOP_GRACE)),
        ("ORPHAN_EXIT_LIMIT", secs(t::ORPHAN_EXIT_LIMIT)),
    ]
    .into_iter()
    .map(|(n, v)| (n.to_owned(), v))
    .collect();
    let doc = read("docs/driver-contract.md");
    let documented: Vec<(String, String)> = table_after(&doc, "## Timeouts and limits")
        .into_iter()
        // The scenario's watchdog row is a key, not a constant.
        .filter(|r| !r[0].contains('.'))
        .map(|r| (r[0].clone(), r[1].clone()))
        .collect();
    assert_eq!(documented, rust);
    let watchdog =
        common::config::Scenario::builtin("paper-adaptive").unwrap().loop_config().watchdog_periods;
    let row =
        table_after(&doc, "## Timeouts and limits").into_iter().find(|r| r[0] == "loop.watchdog_periods");
    assert_eq!(row.map(|r| r[1].clone()), Some(watchdog.to_string()), "the watchdog's default");
}
