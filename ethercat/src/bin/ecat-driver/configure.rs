//! Start-up in PRE-OP: the drive's identity and profile checked, the CST mapping written over
//! CoE, the SM watchdog set.

use std::time::Duration;

use common::cli::Mode;
use common::config::Scenario;
use ethercat::master::{sm_watchdog, CIA402_PROFILE, RX_MAPPING, SUPPORTS_CST, TX_MAPPING};
use ethercat::units::Units;
use ethercrab::error::Error as BusError;

use crate::{Args, LOCKSTEP_WATCHDOG_MS};

/// A failure of start-up: exit 2 for `Input`, else 1.
pub(crate) enum StartError {
    /// Exit 2: the user must act (arguments, scenario, another drive than expected).
    Input(String),
    /// Exit 1: a failure at run time.
    Run(String),
}

/// `what: {error}` as a run-time failure.
pub(crate) fn run_err(what: &str) -> impl Fn(BusError) -> StartError + '_ {
    move |e| StartError::Run(format!("{what}: {e}"))
}

/// Checks the drive's identity and profile, maps the CST PDOs and sets the SM watchdog (in
/// PRE-OP).
pub(crate) async fn configure(
    sub: &ethercrab::SubDeviceRef<'_, &ethercrab::SubDevice>,
    scenario: &Scenario,
    args: &Args,
) -> Result<Configured, StartError> {
    let id = sub.identity();
    let e = scenario.ethercat();
    let described = format!(
        "{} (vendor {:#010x}, product {:#010x}, revision {:#010x})",
        sub.name(),
        id.vendor_id,
        id.product_id,
        id.revision
    );
    if !args.any_drive {
        if let Some(v) = e.expected_vendor_id.filter(|&v| v != id.vendor_id) {
            return Err(StartError::Input(format!(
                "the drive is {described}; ethercat.expected_vendor_id = {v:#010x} (--any-drive accepts any CiA 402 drive)"
            )));
        }
        if let Some(p) = e.expected_product_code.filter(|&p| p != id.product_id) {
            return Err(StartError::Input(format!(
                "the drive is {described}; ethercat.expected_product_code = {p:#010x} (--any-drive accepts any CiA 402 drive)"
            )));
        }
    }
    let device_type: u32 = sub.sdo_read(0x1000, 0).await.map_err(run_err("SDO 0x1000 (device type)"))?;
    if device_type & 0xFFFF != CIA402_PROFILE {
        return Err(StartError::Input(format!(
            "{described} is not a CiA 402 drive: 0x1000 = {device_type:#010x} (profile {}, not 402)",
            device_type & 0xFFFF
        )));
    }
    let modes: u32 = sub.sdo_read(0x6502, 0).await.map_err(run_err("SDO 0x6502 (supported drive modes)"))?;
    if modes & SUPPORTS_CST == 0 {
        return Err(StartError::Input(format!(
            "{described} does not support cyclic synchronous torque (0x6502 = {modes:#010x}, bit 9 clear): the paper's law commands torque"
        )));
    }
    let counts: u32 = sub.sdo_read(0x608F, 1).await.map_err(run_err("SDO 0x608F:01 (encoder increments)"))?;
    let units = Units::of(scenario);
    if counts != units.counts_per_rev {
        return Err(StartError::Input(format!(
            "{described} counts {counts} increments per revolution (0x608F:01); the scenario says {} ([sensor] counts_per_rev, else ethercat.position_counts_per_rev)",
            units.counts_per_rev
        )));
    }
    // The CST mapping, over CoE (PRE-OP): assignment off, entries, count, assignment on.
    let sdo = run_err("SDO write of the PDO mapping");
    for (assign, pdo, entries) in [(0x1C12u16, 0x1600u16, &RX_MAPPING[..]), (0x1C13, 0x1A00, &TX_MAPPING[..])]
    {
        sub.sdo_write(assign, 0, 0u8).await.map_err(&sdo)?;
        sub.sdo_write(pdo, 0, 0u8).await.map_err(&sdo)?;
        for (i, &entry) in entries.iter().enumerate() {
            sub.sdo_write(pdo, (i + 1) as u8, entry).await.map_err(&sdo)?;
        }
        sub.sdo_write(pdo, 0, entries.len() as u8).await.map_err(&sdo)?;
        sub.sdo_write(assign, 1, pdo).await.map_err(&sdo)?;
        sub.sdo_write(assign, 0, 1u8).await.map_err(&sdo)?;
    }
    sub.sdo_write(0x6060, 0, ethercat::od::MODE_CST).await.map_err(run_err("SDO 0x6060 (CST)"))?;
    let max_torque: u16 = sub.sdo_read(0x6072, 0).await.map_err(run_err("SDO 0x6072 (max torque)"))?;
    // The SM watchdog: realtime `ethercat.watchdog_ms`, else `loop.watchdog_periods`
    // periods; lockstep has no wall clock (a period lasts as long as the controller takes, up
    // to the kit's 5 s), so a long one that still stops a dead driver's torque.
    let ms = match args.common.mode {
        Mode::Lockstep => LOCKSTEP_WATCHDOG_MS,
        Mode::Realtime if e.watchdog_ms > 0.0 => e.watchdog_ms,
        Mode::Realtime => f64::from(scenario.loop_config().watchdog_periods) * scenario.dt_s() * 1e3,
    };
    let wd = run_err("SM watchdog registers");
    let watchdog = match sm_watchdog(ms) {
        Some((divider, time)) => {
            sub.register_write(0x0400u16, divider).await.map_err(&wd)?;
            sub.register_write(0x0420u16, time).await.map_err(&wd)?;
            // What the ESC times: (divider + 2) · 40 ns per unit.
            Some(Duration::from_nanos(u64::from(time) * (u64::from(divider) + 2) * 40))
        }
        None => None,
    };
    Ok(Configured { described: format!("{described}, SM watchdog {ms} ms"), watchdog, max_torque })
}

/// What start-up found and set.
pub(crate) struct Configured {
    /// The drive, as the start-up line names it.
    pub(crate) described: String,
    /// The SM watchdog's time, as the ESC times it (`None`: off).
    pub(crate) watchdog: Option<Duration>,
    /// 0x6072 (‰ of rated torque).
    pub(crate) max_torque: u16,
}
