//! ethercrab 0.7 (crates.io), the MainDevice the next issue's driver is built on, brings the
//! emulated drive to OP on the peer end of the lab's veth pair: identity from the SII and
//! 0x1018 by SDO, the CiA 402 walk to "operation enabled" (its master side: the drive crate's
//! table-tested `master_controlword`), 1000 cycles with working counter 3 and torque moving
//! the position. The master runs as this test binary's child inside the lab's namespace.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

mod support;

use std::time::Duration;

use ethercat::cia402::{master_controlword, state_of, State};
use ethercat::drive;
use ethercrab::std::{ethercat_now, tx_rx_task};
use ethercrab::subdevice_group::{CycleInfo, DcConfiguration, TxRxResponse};
use ethercrab::{DcSync, MainDevice, MainDeviceConfig, PduStorage, Timeouts};
use support::{child_iface, lab, lab_available, Sim};

const MAX_SUBDEVICES: usize = 2;
const MAX_PDU_DATA: usize = PduStorage::element_size(1100);
const MAX_FRAMES: usize = 16;
const PDI_LEN: usize = 64;
static PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();
/// The DC child's own storage (each child process splits one once; the two are separate
/// processes, the statics separate per test for clarity).
static DC_PDU_STORAGE: PduStorage<MAX_FRAMES, MAX_PDU_DATA> = PduStorage::new();
/// Sync0 period of the DC run.
const DC_PERIOD: Duration = Duration::from_millis(1);

/// How long ethercrab waits for a frame or an EEPROM read to come back.
const PDU_TIMEOUT: Duration = Duration::from_millis(200);

/// The marker of the child's result line on stdout.
const MARK: &str = "ETHERCRAB-RESULT ";

/// A MainDevice with this VM's timeouts: ethercrab's 30 ms for a frame and 10 ms for an EEPROM
/// read suit a real-time host; this VM stops its vCPUs for tens of ms at times (as SOEM's and
/// KickCAT's tests, the emulator answers every frame it gets: its summary counts them).
fn main_device(pdu_loop: ethercrab::PduLoop<'static>, config: MainDeviceConfig) -> MainDevice<'static> {
    let timeouts = Timeouts {
        wait_loop_delay: Duration::from_millis(1),
        mailbox_response: Duration::from_millis(1000),
        pdu: PDU_TIMEOUT,
        eeprom: PDU_TIMEOUT,
        ..Default::default()
    };
    MainDevice::new(pdu_loop, timeouts, config)
}

/// What the child master saw, one `key=value` per field.
async fn master(iface: &str) -> Result<String, String> {
    let (tx, rx, pdu_loop) = PDU_STORAGE.try_split().map_err(|()| "PDU storage split twice")?;
    let maindevice = main_device(pdu_loop, MainDeviceConfig::default());
    smol::spawn(tx_rx_task(iface, tx, rx).map_err(|e| format!("tx/rx task on {iface}: {e}"))?).detach();
    let group = maindevice
        .init_single_group::<MAX_SUBDEVICES, PDI_LEN>(ethercat_now)
        .await
        .map_err(|e| format!("init: {e}"))?;
    let mut fields = vec![format!("subdevices={}", group.len())];
    for sub in group.iter(&maindevice) {
        let id = sub.identity();
        let sdo: u32 = sub.sdo_read(0x1018, 1).await.map_err(|e| format!("SDO 0x1018:01: {e}"))?;
        let serial: u32 = sub.sdo_read(0x1018, 4).await.map_err(|e| format!("SDO 0x1018:04: {e}"))?;
        // ethercrab's name is the SII's order string; its description the name string.
        let description = sub.description().await.map_err(|e| format!("description: {e}"))?;
        fields.push(format!("name={}", sub.name()));
        fields.push(format!("description={}", description.as_deref().unwrap_or("").replace(' ', "_")));
        fields.push(format!(
            "vendor={:#x} product={:#x} revision={:#x}",
            id.vendor_id, id.product_id, id.revision
        ));
        fields.push(format!("sdo_vendor={sdo:#x} sdo_serial={serial:#x}"));
    }
    let group = group.into_op(&maindevice).await.map_err(|e| format!("into OP: {e}"))?;
    fields.push("reached=OP".into());
    let (mut control, mut enabled_at, mut bad_wkc) = (0u16, None, 0u32);
    let (mut first, mut last) = (None, 0i32);
    let mut sizes = (0, 0);
    for cycle in 0..1000u32 {
        let response = group.tx_rx(&maindevice).await.map_err(|e| format!("tx_rx: {e}"))?;
        if response.working_counter != 3 {
            bad_wkc += 1;
        }
        let sub = group.subdevice(&maindevice, 0).map_err(|e| format!("subdevice 0: {e}"))?;
        // One guard for both halves: separate input and output guards would take the PDI's
        // lock twice.
        let mut io = sub.io_raw_mut();
        let inputs = io.inputs();
        let status = u16::from_le_bytes([inputs[0], inputs[1]]);
        let position = i32::from_le_bytes([inputs[2], inputs[3], inputs[4], inputs[5]]);
        let in_len = inputs.len();
        if enabled_at.is_none() && state_of(status) == State::OperationEnabled {
            enabled_at = Some(cycle);
            first = Some(position);
        }
        last = position;
        control = master_controlword(status, control);
        // CST, +20 % of rated torque once enabled.
        let torque: i16 = if enabled_at.is_some() { 200 } else { 0 };
        let outputs = io.outputs();
        sizes = (outputs.len(), in_len);
        outputs[0..2].copy_from_slice(&control.to_le_bytes());
        outputs[2] = 10;
        outputs[3..5].copy_from_slice(&torque.to_le_bytes());
        drop(io);
        smol::Timer::after(Duration::from_micros(200)).await;
    }
    fields.push(format!("out_bytes={} in_bytes={}", sizes.0, sizes.1));
    fields.push(format!(
        "bad_wkc={bad_wkc} enabled_at={enabled_at:?} position_first={first:?} position_last={last}"
    ));
    let group = group.into_safe_op(&maindevice).await.map_err(|e| format!("into SAFE-OP: {e}"))?;
    let group = group.into_pre_op(&maindevice).await.map_err(|e| format!("into PRE-OP: {e}"))?;
    group.into_init(&maindevice).await.map_err(|e| format!("into INIT: {e}"))?;
    fields.push("back=INIT".into());
    Ok(fields.join(" "))
}

/// The child's end: its result line on stdout after [`MARK`], or its error and exit code 1.
fn report(result: Result<String, String>, what: &str) {
    match result {
        Ok(line) => println!("\n{MARK}{line}"),
        Err(e) => {
            eprintln!("{what}: {e}");
            std::process::exit(1);
        }
    }
}

/// Runs this test binary's ignored `child` as the master in a lab, the drive in `mode`:
/// the child's result line and the lab's standard error (the emulator's summary is there).
fn in_lab(mode: &str, child: &str) -> (String, String) {
    let me = std::env::current_exe().unwrap();
    let out = lab(
        Sim::Drive(&["--scenario", "paper-adaptive", "--mode", mode, "--fifo-priority", "40"]),
        &[me.to_str().unwrap(), "--exact", child, "--ignored", "--nocapture", "--test-threads=1"],
        &[("ECAT_CHILD", child)],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{child} failed:\n{stdout}\n{stderr}");
    let line = stdout
        .lines()
        .find_map(|l| l.split_once(MARK).map(|(_, r)| r.to_owned()))
        .expect("the child's result line");
    (line, stderr)
}

#[test]
#[ignore = "the lab's master child, not a test of its own"]
fn child_ethercrab_master() {
    let Some(iface) = child_iface("child_ethercrab_master") else { return };
    report(smol::block_on(master(&iface)), "ethercrab master");
}

#[test]
fn ethercrab_brings_the_drive_to_op_and_enables_it() {
    let test = "ethercrab_brings_the_drive_to_op_and_enables_it";
    if !lab_available(test) {
        return;
    }
    let (line, _) = in_lab("lockstep", "child_ethercrab_master");
    let d = drive::DESCRIPTION;
    for want in [
        "subdevices=1".to_owned(),
        format!("name={}", d.order),
        format!("description={}", d.name.replace(' ', "_")),
        format!("vendor={:#x} product={:#x} revision={:#x}", d.vendor_id, d.product_code, d.revision),
        format!("sdo_vendor={:#x} sdo_serial={:#x}", d.vendor_id, d.serial),
        "reached=OP".to_owned(),
        "out_bytes=5 in_bytes=15".to_owned(),
        "bad_wkc=0".to_owned(),
        "back=INIT".to_owned(),
    ] {
        assert!(line.contains(&want), "{want:?} not in {line:?}");
    }
    let field = |k: &str| {
        line.split(' ').find_map(|f| f.strip_prefix(k)).unwrap_or_else(|| panic!("{k} in {line}")).to_owned()
    };
    assert!(field("enabled_at=").starts_with("Some("), "operation enabled never reached: {line}");
    let first: i32 =
        field("position_first=").trim_start_matches("Some(").trim_end_matches(')').parse().unwrap();
    let last: i32 = field("position_last=").parse().unwrap();
    assert!(last > first, "+torque must move the position up: {first} → {last}");
}

/// ethercrab with distributed clocks: static drift compensation, Sync0 at [`DC_PERIOD`] from
/// 100 ms after configuration, OP, then 500 cycles paced by ethercrab's `next_cycle_wait`.
async fn dc_master(iface: &str) -> Result<String, String> {
    let (tx, rx, pdu_loop) = DC_PDU_STORAGE.try_split().map_err(|()| "PDU storage split twice")?;
    let maindevice =
        main_device(pdu_loop, MainDeviceConfig { dc_static_sync_iterations: 1000, ..Default::default() });
    smol::spawn(tx_rx_task(iface, tx, rx).map_err(|e| format!("tx/rx task on {iface}: {e}"))?).detach();
    let mut group = maindevice
        .init_single_group::<MAX_SUBDEVICES, PDI_LEN>(ethercat_now)
        .await
        .map_err(|e| format!("init: {e}"))?;
    for mut sub in group.iter_mut(&maindevice) {
        sub.set_dc_sync(DcSync::Sync0);
    }
    let group = group.into_pre_op_pdi(&maindevice).await.map_err(|e| format!("PRE-OP PDI: {e}"))?;
    let group = group
        .configure_dc_sync(
            &maindevice,
            DcConfiguration {
                start_delay: Duration::from_millis(100),
                sync0_period: DC_PERIOD,
                sync0_shift: DC_PERIOD / 2,
            },
        )
        .await
        .map_err(|e| format!("configure DC: {e}"))?;
    let group = group.into_safe_op(&maindevice).await.map_err(|e| format!("into SAFE-OP: {e}"))?;
    let group = group.request_into_op(&maindevice).await.map_err(|e| format!("request OP: {e}"))?;
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    loop {
        let now = std::time::Instant::now();
        let response @ TxRxResponse { extra: CycleInfo { next_cycle_wait, .. }, .. } =
            group.tx_rx_dc(&maindevice).await.map_err(|e| format!("tx_rx_dc: {e}"))?;
        if response.all_op() {
            break;
        }
        if now > deadline {
            return Err("not OP within 10 s".into());
        }
        smol::Timer::at(now + next_cycle_wait).await;
    }
    let (mut bad_wkc, mut backwards, mut last_time) = (0u32, 0u32, 0u64);
    for _ in 0..500 {
        let now = std::time::Instant::now();
        let TxRxResponse {
            working_counter, extra: CycleInfo { dc_system_time, next_cycle_wait, .. }, ..
        } = group.tx_rx_dc(&maindevice).await.map_err(|e| format!("tx_rx_dc: {e}"))?;
        bad_wkc += u32::from(working_counter != 3);
        backwards += u32::from(dc_system_time <= last_time);
        last_time = dc_system_time;
        smol::Timer::at(now + next_cycle_wait).await;
    }
    let group = group.into_safe_op(&maindevice).await.map_err(|e| format!("into SAFE-OP: {e}"))?;
    let group = group.into_pre_op(&maindevice).await.map_err(|e| format!("into PRE-OP: {e}"))?;
    group.into_init(&maindevice).await.map_err(|e| format!("into INIT: {e}"))?;
    Ok(format!("reached=OP dc_cycles=500 bad_wkc={bad_wkc} time_not_increasing={backwards} back=INIT"))
}

#[test]
#[ignore = "the lab's master child, not a test of its own"]
fn child_ethercrab_dc_master() {
    let Some(iface) = child_iface("child_ethercrab_dc_master") else { return };
    report(smol::block_on(dc_master(&iface)), "ethercrab DC master");
}

#[test]
fn ethercrab_runs_distributed_clocks_with_sync0() {
    let test = "ethercrab_runs_distributed_clocks_with_sync0";
    if !lab_available(test) {
        return;
    }
    let (line, stderr) = in_lab("realtime", "child_ethercrab_dc_master");
    assert_eq!(line, "reached=OP dc_cycles=500 bad_wkc=0 time_not_increasing=0 back=INIT");
    // Sync0 at 1 ms from 100 ms after configuration (the start delay) to the end of the 500
    // cycles: ~400 pulses (measured 417 and 426). A stalled emulator merges the pulses it
    // missed into one, so a loaded machine counts fewer: half of them is the bound.
    let summary =
        stderr.lines().find(|l| l.starts_with("ecat-drive-sim: frames")).expect("the emulator's summary");
    let sync0: u64 =
        summary.split(" sync0 ").nth(1).and_then(|r| r.split(' ').next()).unwrap().parse().unwrap();
    assert!(sync0 >= 200, "{sync0} Sync0 pulses: {summary}");
}
