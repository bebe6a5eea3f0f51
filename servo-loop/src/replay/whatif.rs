//! What-if replay (`servo-loop whatif DIR --set KEY=VALUE`): the recorded states through another
//! scenario's controller — other gains, another law or observer — by the same walk as the
//! replay, and what it would have sent beside what was sent: `whatif.csv` and `whatif.png`.
//!
//! Open loop: the plant never saw these commands, so the states stay the recorded ones. It
//! shows what another controller would have answered to the very same situation, step by step,
//! not the run it would have made.

use super::{walk, ReplayError};
use common::config::Scenario;
use common::sample::NONE;
use monitor::plot::{write_png, Chart, Color, Scale, Series};
use monitor::record::Record;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One answered state: the recorded command's figures and the what-if's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WhatIfRow {
    /// The step.
    pub seq: u64,
    /// Its sim time (s).
    pub t_s: f64,
    /// Recorded, then what-if: u, w, Ĵ, B̂, d̂₊, d̂₋, θ̂, θ̇̂.
    pub recorded: [f64; 8],
    /// The what-if controller's (NaN where it would have sent nothing).
    pub whatif: [f64; 8],
}

/// The CSV columns of each of [`WhatIfRow::recorded`] / [`WhatIfRow::whatif`].
pub(crate) const COLUMNS: [&str; 8] =
    ["u", "w", "j_hat", "b_hat", "d_plus_hat", "d_minus_hat", "theta_hat", "omega_hat"];

fn figures(c: &common::sample::CommandSample) -> [f64; 8] {
    [c.u_v, c.w_v, c.j_hat, c.b_hat, c.d_plus_hat_v, c.d_minus_hat_v, c.theta_hat_rad, c.omega_hat_rad_s]
}

/// What a what-if replay computed.
#[derive(Debug, Clone, Default)]
pub(crate) struct WhatIf {
    /// One row per recorded command that answered a state.
    pub rows: Vec<WhatIfRow>,
    /// Controller starts in the record.
    pub controller_starts: usize,
    /// The walk stopped at this command: its state is not in the record.
    pub stopped_at: Option<usize>,
}

impl WhatIf {
    /// max |u_whatif − u_recorded| and its RMS (V), over the rows where both exist.
    pub(crate) fn u_difference(&self) -> (f64, f64) {
        let d: Vec<f64> =
            self.rows.iter().map(|r| r.whatif[0] - r.recorded[0]).filter(|d| d.is_finite()).collect();
        let max = d.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let rms =
            if d.is_empty() { 0.0 } else { (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt() };
        (max, rms)
    }
}

/// Runs `whatif` (the record's scenario with `--set` applied) on the recorded states.
pub(crate) fn what_if(record: &Record, whatif: &Scenario) -> WhatIf {
    let mut rows = Vec::with_capacity(record.commands.len());
    let (_, starts, stopped_at) = walk(record, whatif, |step| {
        let c = &step.recorded.sample;
        if c.seq == NONE {
            return; // a stale notice answers no state
        }
        rows.push(WhatIfRow {
            seq: c.seq,
            t_s: c.t_sim_s,
            recorded: figures(c),
            whatif: step.replayed.as_ref().map_or([f64::NAN; 8], figures),
        });
    });
    WhatIf { rows, controller_starts: starts, stopped_at }
}

/// Writes `dir/whatif.csv` and `dir/whatif.png`; returns their paths.
pub(crate) fn write(dir: &Path, w: &WhatIf, title: &str) -> Result<(PathBuf, PathBuf), ReplayError> {
    let failed = |path: &Path| {
        let path = path.to_owned();
        move |e: String| ReplayError::Write { path, message: e }
    };
    std::fs::create_dir_all(dir).map_err(|e| failed(dir)(e.to_string()))?;
    let csv = dir.join("whatif.csv");
    let mut text = String::with_capacity(w.rows.len() * 200);
    text.push_str("seq,t");
    for prefix in ["recorded", "whatif"] {
        for c in COLUMNS {
            let _ = write!(text, ",{c}_{prefix}");
        }
    }
    text.push('\n');
    for r in &w.rows {
        let _ = write!(text, "{},{}", r.seq, r.t_s);
        for v in r.recorded.iter().chain(&r.whatif) {
            let _ = write!(text, ",{v}");
        }
        text.push('\n');
    }
    std::fs::write(&csv, text).map_err(|e| failed(&csv)(e.to_string()))?;
    let png = dir.join("whatif.png");
    let series_of = |i: usize, which: fn(&WhatIfRow) -> &[f64; 8]| -> Vec<(f64, f64)> {
        w.rows.iter().map(|r| (r.t_s, which(r)[i])).collect()
    };
    let panels = [
        (0, "u (V)", "u"),
        (2, "Ĵ (V·s²/rad)", "Ĵ"),
        (3, "B̂ (V·s/rad)", "B̂"),
        (4, "d̂₊ (V)", "d̂₊"),
        (5, "d̂₋ (V)", "d̂₋"),
    ];
    // The what-if first, the recorded drawn over it: where they agree, the recorded shows.
    let data: Vec<[Vec<(f64, f64)>; 2]> = panels
        .iter()
        .map(|&(i, _, _)| [series_of(i, |r| &r.whatif), series_of(i, |r| &r.recorded)])
        .collect();
    let labels: Vec<[String; 2]> = panels
        .iter()
        .map(|&(_, _, n)| [format!("{n} what-if (open loop)"), format!("{n} recorded")])
        .collect();
    let series: Vec<[Series<'_>; 2]> = (0..panels.len())
        .map(|k| {
            [
                Series { label: &labels[k][0], points: &data[k][0], color: Color::Blue },
                Series { label: &labels[k][1], points: &data[k][1], color: Color::Red },
            ]
        })
        .collect();
    let titles: Vec<String> = panels
        .iter()
        .enumerate()
        .map(|(k, &(_, _, n))| if k == 0 { format!("{title}: {n}") } else { n.to_owned() })
        .collect();
    let charts: Vec<Chart<'_>> = (0..panels.len())
        .map(|k| Chart {
            title: &titles[k],
            x_label: "t (s)",
            y_label: panels[k].1,
            series: &series[k],
            x_scale: Scale::Linear,
            y_scale: Scale::Linear,
            y_range: None,
        })
        .collect();
    write_png(&png, 1200, 300, &charts).map_err(|e| failed(&png)(e.to_string()))?;
    Ok((csv, png))
}

/// The lines `servo-loop whatif` prints.
pub(crate) fn text(w: &WhatIf, set: &[String], csv: &Path, png: &Path) -> String {
    let (max, rms) = w.u_difference();
    let mut out = String::new();
    let _ = writeln!(out, "what-if: {} on the recorded states", set.join(" "));
    let _ = writeln!(
        out,
        "  open loop: the recorded states, not the ones these commands would have caused; {} answered states from {} controller start(s)",
        w.rows.len(),
        w.controller_starts
    );
    if let Some(i) = w.stopped_at {
        let _ = writeln!(out, "  note: stopped at command {i}: its state is not in the record");
    }
    let _ = writeln!(out, "  u what-if − recorded: max |Δu| {max:.6} V, rms {rms:.6} V");
    let _ = writeln!(out, "  wrote {} and {}", csv.display(), png.display());
    out
}

/// `servo-loop whatif`'s arguments.
#[derive(Debug, Clone, clap::Args)]
pub struct WhatIfArgs {
    /// A run's output folder (or the record.mcap itself).
    pub dir: PathBuf,
    /// Set a scenario key, KEY=VALUE (repeatable, at least one, as `sim --set`): the controller
    /// whose commands to compute on the recorded states.
    #[arg(long = "set", value_name = "KEY=VALUE", required = true)]
    pub set: Vec<String>,
    /// Where the what-if files go (default: DIR).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Closed loop: run the `--set` controller against this identified plant (an
    /// `identified.toml` of `servo-loop identify`: its J, B, Coulomb friction, deadzone and
    /// delay), from the record's initial state: a model's prediction of the tracking, beside the
    /// recorded one; whatif-closed.json.
    #[arg(long, value_name = "IDENTIFIED_TOML")]
    pub plant: Option<PathBuf>,
}

/// `servo-loop whatif DIR --set …`: the commands the `--set` controller would have sent on the
/// recorded states (open loop), beside the recorded ones: `whatif.csv`, `whatif.png`. Compares
/// nothing: a difference is the answer, not a failure.
pub fn main(args: &WhatIfArgs) -> Result<(), ReplayError> {
    let pairs = args
        .set
        .iter()
        .map(|s| common::config::overrides::parse_assignment(s))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| ReplayError::Set(e.to_string()))?;
    if let Some(plant) = &args.plant {
        return closed_loop(args, &pairs, plant);
    }
    let (path, record, scenario) = super::load(&args.dir, &pairs)?;
    let w = what_if(&record, &scenario);
    let folder = args.out.clone().unwrap_or_else(|| path.parent().map(PathBuf::from).unwrap_or_default());
    let title = format!("{} what-if {}", scenario.name(), args.set.join(" "));
    let (csv, png) = write(&folder, &w, &title)?;
    print!("{}", text(&w, &args.set, &csv, &png));
    Ok(())
}

/// `whatif --plant`: the closed-loop prediction against the identified plant.
fn closed_loop(args: &WhatIfArgs, pairs: &[(&str, &str)], plant: &Path) -> Result<(), ReplayError> {
    use crate::identify::whatif::{against_identified, predict, recorded_tracking};
    let (path, record, recorded) = super::load(&args.dir, &[])?;
    let identified = Scenario::load(&plant.display().to_string())
        .map_err(|e| ReplayError::Set(format!("--plant: {e}")))?;
    let scenario =
        against_identified(&recorded, &record, identified.file(), pairs).map_err(ReplayError::Set)?;
    let predicted = predict(&scenario);
    let before = recorded_tracking(&record);
    let folder = args.out.clone().unwrap_or_else(|| path.parent().map(PathBuf::from).unwrap_or_default());
    std::fs::create_dir_all(&folder)
        .map_err(|e| ReplayError::Write { path: folder.clone(), message: e.to_string() })?;
    let json_path = folder.join("whatif-closed.json");
    let body = serde_json::json!({
        "note": "a prediction from the identified model (plant, deadzone, delay of --plant), not a measurement",
        "record": path.display().to_string(),
        "plant": plant.display().to_string(),
        "set": args.set,
        "recorded": before,
        "predicted": predicted,
    });
    std::fs::write(&json_path, body.to_string())
        .map_err(|e| ReplayError::Write { path: json_path.clone(), message: e.to_string() })?;
    let fmt = |t: Option<crate::identify::whatif::Tracking>| {
        t.map_or("-".to_owned(), |t| {
            format!(
                "rms e {:.6} rad, max |e| {:.6} rad; second half: rms e {:.6}, max |e| {:.6}",
                t.rms_e, t.max_abs_e, t.rms_e_late, t.max_abs_e_late
            )
        })
    };
    println!(
        "what-if, closed loop: {} against the plant identified in {}",
        args.set.join(" "),
        plant.display()
    );
    println!(
        "  PREDICTION from the identified model (J, B, T_c, d+, d-, delay), from the record's initial state:"
    );
    println!("  recorded:   {}", fmt(before));
    println!("  predicted:  {}", fmt(predicted));
    println!("  wrote {}", json_path.display());
    Ok(())
}
