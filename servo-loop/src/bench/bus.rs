//! `bench --bus`: the realtime loop over EtherCAT beside the same loop over shared memory, in
//! the same bench: `ecat-driver` against `ecat-drive-sim` in an `ecat-lab` (root), then
//! plant-sim, paper-pd at `--bus-dt-us` (the paper's adaptive gains were chosen for 100 µs).
//! What the bus adds is the frames: their round trip, the periods they lose, and the SM
//! watchdog's faults when the host stalls past it.

use super::loop_run;
use super::stats::Dist;
use super::Bench;
use monitor::record::RecordKind;
use serde::Serialize;
use std::path::Path;
use std::time::Duration;

/// One transport's figures.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TransportRun {
    /// The loop's `io_latency` (ns).
    pub io_ns: Option<Dist>,
    /// The loop's `wake_latency` (ns).
    pub wake_ns: Option<Dist>,
    /// Deadline misses.
    pub deadline_misses: Option<u64>,
    /// Late max |e| (rad).
    pub late_max_abs_e_rad: Option<f64>,
    /// The report folder.
    pub out: String,
}

/// The bus's own figures (`ecat-driver --bus-report`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct BusFigures {
    /// Cyclic frames answered.
    pub frames: u64,
    /// Frames lost (timeouts, short working counters, errors).
    pub lost_frames: u64,
    /// Periods lost.
    pub lost_periods: u64,
    /// Drive faults seen (SM watchdog expiries when the host stalled).
    pub drive_faults: u64,
    /// Frame round trip p50/p99/max (µs).
    pub round_trip_us: [f64; 3],
    /// DC sync offset p50/p99/max (µs): where in the Sync0 cycle the frame reached the drive.
    pub dc_sync_offset_us: Option<[f64; 3]>,
}

/// `bench --bus`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BusResult {
    /// The period (µs).
    pub dt_us: f64,
    /// The loop over EtherCAT.
    pub bus: TransportRun,
    /// The bus's figures.
    pub bus_figures: Option<BusFigures>,
    /// The same loop over shared memory (plant-sim).
    pub shm: TransportRun,
    /// io_latency p50, bus over shared memory.
    pub io_p50_bus_over_shm: Option<f64>,
    /// Why a part could not run or failed.
    pub errors: Vec<String>,
}

fn transport(report_dir: &Path) -> TransportRun {
    let report: Option<serde_json::Value> = std::fs::read_to_string(report_dir.join("report.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok());
    let dist = |name: &str| {
        report
            .as_ref()
            .and_then(|r| {
                serde_json::from_value::<monitor::latency::LatencySummary>(r["latency_ns"][name].clone()).ok()
            })
            .map(|s| Dist::of_summary(&s))
    };
    TransportRun {
        io_ns: dist("io_latency"),
        wake_ns: dist("wake_latency"),
        deadline_misses: report.as_ref().and_then(|r| r["counters"]["deadline_misses"].as_u64()),
        late_max_abs_e_rad: report.as_ref().and_then(|r| r["tracking"]["max_abs_e_late"].as_f64()),
        out: report_dir.display().to_string(),
    }
}

fn figures(path: &Path) -> Option<BusFigures> {
    let b: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()?;
    let three = |v: &serde_json::Value| Some([v["p50"].as_f64()?, v["p99"].as_f64()?, v["max"].as_f64()?]);
    Some(BusFigures {
        frames: b["frames"].as_u64()?,
        lost_frames: b["lost_frames"].as_u64()?,
        lost_periods: b["lost_periods"].as_u64()?,
        drive_faults: b["drive_faults"].as_u64()?,
        round_trip_us: three(&b["round_trip_us"])?,
        dc_sync_offset_us: three(&b["dc_sync_offset_us"]),
    })
}

/// Runs the two loops, `loop_s` each.
pub(super) fn bus_vs_shm(bench: &Bench<'_>, dt_us: f64, loop_s: f64) -> BusResult {
    let opts = bench.opts;
    let mut res = BusResult { dt_us, ..BusResult::default() };
    let dir = opts.out.join("bus");
    if let Err(e) = std::fs::create_dir_all(&dir) {
        res.errors.push(format!("{}: {e}", dir.display()));
        return res;
    }
    let bin = opts.exe.parent().map(Path::to_path_buf).unwrap_or_default();
    if let Some(name) = crate::lab::missing_binary(&bin) {
        res.errors.push(format!(
            "{name} not found beside servo-loop: build with `cargo build --release --workspace`"
        ));
        return res;
    }
    if let Err(why) = crate::lab::lab_possible() {
        res.errors.push(format!("skipped: the lab {why}"));
        return res;
    }
    let file = match crate::lab::paper_pd_at(&dir, dt_us * 1e-6) {
        Ok(file) => file,
        Err(e) => {
            res.errors.push(format!("--bus-dt-us = {dt_us}: {e}"));
            return res;
        }
    };
    let file_s = file.display().to_string();
    let bus_out = dir.join("bus");
    let bus_json = dir.join("bus.json");
    let sim = crate::lab::realtime_sim(&file_s, &[]);
    let (duration, prefix, out_s) = (loop_s.to_string(), bench.prefix("bus"), bus_out.display().to_string());
    let run = [
        "--mode",
        "realtime",
        "--scenario",
        &file_s,
        "--duration",
        &duration,
        "--prefix",
        &prefix,
        "--out",
        &out_s,
    ];
    let extra = format!(" --bus-report {}", bus_json.display());
    let limit = Duration::from_secs_f64(120.0 + 3.0 * loop_s);
    match crate::lab::spawn_run(&bin, &dir, &sim, &run, &extra).map(|mut lab| lab.wait_timeout(limit)) {
        Ok(Ok(Some(s))) if s.success() => {
            res.bus = transport(&bus_out);
            res.bus_figures = figures(&bus_json);
        }
        Ok(Ok(Some(s))) => {
            res.errors.push(format!("the loop over the bus: {s}; see {}", dir.join("lab.err").display()))
        }
        Ok(_) => res.errors.push(format!("the loop over the bus did not end within {limit:?}")),
        Err(e) => res.errors.push(format!("ecat-lab: {e}")),
    }
    // Shared memory, right after.
    std::thread::sleep(Duration::from_millis(200));
    let shm_out = dir.join("shm");
    match loop_run::run(
        &opts.exe,
        &file,
        "realtime",
        Some(loop_s),
        &shm_out,
        &bench.prefix("bus-shm"),
        RecordKind::None,
    ) {
        Ok(_) => res.shm = transport(&shm_out),
        Err(e) => res.errors.push(format!("the loop over shared memory: {e}")),
    }
    res.io_p50_bus_over_shm = match (&res.bus.io_ns, &res.shm.io_ns) {
        (Some(b), Some(s)) if s.p50 > 0 => Some(b.p50 as f64 / s.p50 as f64),
        _ => None,
    };
    res
}
