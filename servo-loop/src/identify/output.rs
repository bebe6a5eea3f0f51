//! `identify`'s files: `identified.toml` (the paper's law on the identified drive),
//! `identify.json` (every figure) and `identify.png` (held-out part, measured vs model), and
//! the lines it prints.

use super::fit::NAMES;
use super::{label, Identification, IdentifyError};
use common::config::{ControllerConfig, LimitsConfig, Scenario, ScenarioFile, Trajectory};
use monitor::plot::{write_png, Chart, Color, Scale, Series};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The files written.
#[derive(Debug, Clone)]
pub struct Files {
    /// `identified.toml`.
    pub toml: PathBuf,
    /// `identify.json`.
    pub json: PathBuf,
    /// `identify.png`.
    pub png: PathBuf,
}

/// The scenario of the paper's law on the identified drive: the record's period, sensor,
/// observer, amplifier limit and real-time settings; the identified plant and deadzone (for the
/// emulator, and the law's starting estimates); the projection ranges the 95 % intervals of J
/// and B; the paper's gains and reference; the identified delay as the offline `[delay]` when
/// its interval excludes zero.
pub fn identified_scenario(recorded: &Scenario, id: &Identification, source: &Path) -> ScenarioFile {
    let p = &id.fit.plant;
    let ci = &id.fit.ci95;
    let mut f = recorded.file().clone();
    f.name = "identified".into();
    f.description = format!(
        "the paper's law on the drive identified from {} (J = {:.4e}, B = {:.4e}, T_c = {:.4}, d+ = {:.4}, d- = {:.4})",
        source.display(),
        p.j,
        p.b,
        p.coulomb_v,
        p.d_plus_v,
        p.d_minus_v
    );
    f.reference = Trajectory::default();
    f.limits = LimitsConfig { u_max_cmd_v: recorded.limits().u_max_cmd_v, ..LimitsConfig::default() };
    f.disturbance = Default::default();
    f.plant.j = p.j;
    f.plant.b = p.b.max(0.0);
    f.plant.coulomb_v = p.coulomb_v.max(0.0);
    f.amplifier.d_plus_v = p.d_plus_v.max(0.0);
    f.amplifier.d_minus_v = p.d_minus_v.min(0.0);
    f.controller = ControllerConfig {
        j_min: ci[0][0].max(f64::MIN_POSITIVE),
        j_max: ci[0][1],
        b_min: ci[1][0].max(0.0),
        b_max: ci[1][1],
        j_hat0: p.j,
        b_hat0: p.b.max(0.0),
        d_plus_hat0_v: p.d_plus_v.max(0.0),
        d_minus_hat0_v: p.d_minus_v.min(0.0),
        ..ControllerConfig::default()
    };
    // The delay only where it is told from zero (its interval above 0): a lockstep record's
    // ≈ 0 ± 0.3 periods would otherwise turn `sim` into the delayed loop for nothing.
    let delay = if ci[5][0] > 0.0 { p.delay_periods } else { 0.0 };
    f.delay.fixed_us = (delay * recorded.dt_s() * 1e6 * 1e3).round() / 1e3;
    f
}

fn json(recorded: &Scenario, id: &Identification, source: &Path, read_s: f64) -> serde_json::Value {
    let est = id.fit.plant.as_array();
    let truth = id.truth.map(|t| t.as_array());
    let params: serde_json::Map<String, serde_json::Value> = (0..6)
        .map(|i| {
            let mut o = serde_json::json!({
                "estimate": est[i],
                "std": id.fit.std[i],
                "ci95": id.fit.ci95[i],
            });
            if let Some(t) = truth {
                o["truth"] = t[i].into();
                o["error"] = (est[i] - t[i]).into();
                if t[i] != 0.0 {
                    o["relative_error"] = ((est[i] - t[i]) / t[i]).into();
                }
                o["ci95_covers_truth"] = (id.fit.ci95[i][0] <= t[i] && t[i] <= id.fit.ci95[i][1]).into();
            }
            (NAMES[i].to_owned(), o)
        })
        .collect();
    let online = id.online.map(|(e, how)| {
        let mut o = serde_json::json!({ "source": how, "j": e[0], "b": e[1], "d_plus_v": e[2], "d_minus_v": e[3] });
        if let Some(t) = truth {
            let rel = |x: f64, t: f64| if t == 0.0 { f64::NAN } else { (x - t) / t };
            o["relative_error"] = serde_json::json!({
                "j": rel(e[0], t[0]), "b": rel(e[1], t[1]), "d_plus_v": rel(e[2], t[3]), "d_minus_v": rel(e[3], t[4]),
            });
        }
        o
    });
    let s = &id.samples;
    serde_json::json!({
        "record": source.display().to_string(),
        "scenario": recorded.name(),
        "dt_s": s.dt_s,
        "periods": s.theta_rad.len(),
        "counts_per_rev": s.counts_per_rev,
        "velocity": "estimated from the angle: centred least-squares slope (see settings.smooth_half); the drive's own velocity is not used",
        "velocity_measured_by_drive": s.velocity_measured,
        "missing_commands": s.missing_commands,
        "missing_states": s.missing_states,
        "interpolated_states": s.interpolated_states,
        "deadzone_slope": "1 (not identifiable: a slope scales J, B, T_c and the break points alike)",
        "parameters": params,
        "delay_us": { "fit": est[5] * s.dt_s * 1e6, "fit_ci95": [id.fit.ci95[5][0] * s.dt_s * 1e6, id.fit.ci95[5][1] * s.dt_s * 1e6],
            "timestamps_mean_max": s.stamped_delay_us.map(|(m, x)| [m, x]) },
        "fit": { "periods": [0, id.validation.from], "windows": id.fit.windows, "windows_stuck": id.fit.windows_stuck, "windows_gap": id.fit.windows_gap,
            "residual_rms": id.fit.residual_rms, "omega_noise_rad_s": id.fit.omega_noise_rad_s, "iterations": id.fit.iterations,
            "window_starts": id.fit.window_starts },
        "settings": id.settings,
        "validation": { "periods": [id.validation.from, s.theta_rad.len()], "nrmse_velocity": id.validation.nrmse_velocity,
            "nrmse_position": id.validation.nrmse_position, "note": "the model run open loop on the recorded commands from the held-out part's first state" },
        "online_estimates": online,
        "timing_s": { "read_record": read_s, "identify": id.identify_s, "ratio": id.identify_s / read_s.max(1e-12) },
    })
}

fn plot(png: &Path, id: &Identification) -> Result<(), String> {
    let c = &id.validation.curves;
    let every = (c.len() / 4000).max(1);
    let pick = |i: usize| -> Vec<(f64, f64)> { c.iter().step_by(every).map(|r| (r[0], r[i])).collect() };
    let (th, thm, om, omm) = (pick(1), pick(2), pick(3), pick(4));
    let err: Vec<(f64, f64)> = c.iter().step_by(every).map(|r| (r[0], r[4] - r[3])).collect();
    let s1 = [
        Series { label: "measured", points: &th, color: Color::Blue },
        Series { label: "model", points: &thm, color: Color::Red },
    ];
    let s2 = [
        Series { label: "measured (smoothed)", points: &om, color: Color::Blue },
        Series { label: "model", points: &omm, color: Color::Red },
    ];
    let s3 = [Series { label: "", points: &err, color: Color::Gray }];
    let t1 = format!("held-out part, model open loop: θ (NRMSE {:.3})", id.validation.nrmse_position);
    let t2 = format!("θ̇ (NRMSE {:.3})", id.validation.nrmse_velocity);
    let chart = |title: &'static str, y: &'static str, series| Chart {
        title,
        x_label: "t (s)",
        y_label: y,
        series,
        x_scale: Scale::Linear,
        y_scale: Scale::Linear,
        y_range: None,
    };
    // Titles borrowed for the call only.
    let t1: &str = &t1;
    let t2: &str = &t2;
    let charts = [
        Chart { title: t1, ..chart("", "θ (rad)", &s1) },
        Chart { title: t2, ..chart("", "θ̇ (rad/s)", &s2) },
        chart("model − measured θ̇", "rad/s", &s3),
    ];
    write_png(png, 1200, 300, &charts).map_err(|e| e.to_string())
}

/// Writes the three files into `dir`.
pub fn write(
    dir: &Path,
    source: &Path,
    recorded: &Scenario,
    id: &Identification,
    read_s: f64,
) -> Result<Files, IdentifyError> {
    let failed = |path: &Path, message: String| IdentifyError::Write { path: path.to_owned(), message };
    std::fs::create_dir_all(dir).map_err(|e| failed(dir, e.to_string()))?;
    let toml = dir.join("identified.toml");
    let scenario = identified_scenario(recorded, id, source);
    // It must load as it is written: validated here, so a bad figure fails now, not at `run`.
    Scenario::validate(scenario.clone())
        .map_err(|e| failed(&toml, format!("the identified scenario is invalid: {e}")))?;
    let text = format!(
        "# servo-loop identify {}: the paper's law on the identified drive (docs/identify.md)\n{}",
        source.display(),
        scenario.to_toml()
    );
    std::fs::write(&toml, text).map_err(|e| failed(&toml, e.to_string()))?;
    let json_path = dir.join("identify.json");
    let body = serde_json::to_string_pretty(&json(recorded, id, source, read_s))
        .map_err(|e| failed(&json_path, e.to_string()))?;
    std::fs::write(&json_path, body).map_err(|e| failed(&json_path, e.to_string()))?;
    let png = dir.join("identify.png");
    plot(&png, id).map_err(|e| failed(&png, e))?;
    Ok(Files { toml, json: json_path, png })
}

/// The lines `identify` prints: the table, the validation, the timing, the files.
pub fn text(source: &Path, id: &Identification, read_s: f64, files: &Files) -> String {
    let mut out = String::new();
    let s = &id.samples;
    let _ = writeln!(
        out,
        "identify {}: {} periods of {} µs ({} without a state, {} of them interpolated), fitted on the first {:.0} %, {} windows ({} stuck and {} with a missing period left out)",
        source.display(),
        s.theta_rad.len(),
        s.dt_s * 1e6,
        s.missing_states,
        s.interpolated_states,
        super::FIT_FRACTION * 100.0,
        id.fit.windows,
        id.fit.windows_stuck,
        id.fit.windows_gap
    );
    if s.stale_command_states * 100 > s.theta_rad.len() {
        let _ = writeln!(
            out,
            "  warning: {} states flagged STALE_COMMAND: commands arrived after their period, a varying delay the constant-delay model cannot follow; expect a poorer fit (see the validation)",
            s.stale_command_states
        );
    }
    let est = id.fit.plant.as_array();
    let truth = id.truth.map(|t| t.as_array());
    let _ = writeln!(
        out,
        "  {:<18} {:>13} {:>27}{}",
        "parameter",
        "estimate",
        "95 % interval",
        if truth.is_some() { "        truth   error" } else { "" }
    );
    for i in 0..6 {
        let _ = write!(
            out,
            "  {:<18} {:>13.6e} [{:>12.6e}, {:>12.6e}]",
            label(i),
            est[i],
            id.fit.ci95[i][0],
            id.fit.ci95[i][1]
        );
        if let Some(t) = truth {
            let rel = if t[i] == 0.0 {
                "-".to_owned()
            } else {
                format!("{:+.2} %", (est[i] - t[i]) / t[i] * 100.0)
            };
            let _ = write!(out, " {:>12.6e} {rel:>8}", t[i]);
        }
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "  delay: {:.1} µs by fit{}",
        est[5] * s.dt_s * 1e6,
        match s.stamped_delay_us {
            Some((m, x)) => format!(", {m:.1} µs mean ({x:.1} max) by the record's clock stamps"),
            None => ", no clock stamps in the record".to_owned(),
        }
    );
    if let Some((e, how)) = id.online {
        let _ = write!(
            out,
            "  online (paper's law; {how}): Ĵ {:.4e}, B̂ {:.4e}, d̂₊ {:.4}, d̂₋ {:.4}",
            e[0], e[1], e[2], e[3]
        );
        if let Some(t) = truth {
            let r = |x: f64, t: f64| (x - t) / t * 100.0;
            let _ = write!(
                out,
                " (errors {:+.1} %, {:+.1} %, {:+.1} %, {:+.1} %)",
                r(e[0], t[0]),
                r(e[1], t[1]),
                r(e[2], t[3]),
                r(e[3], t[4])
            );
        }
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "  validation (held-out last {:.0} %, the model open loop on the recorded commands): NRMSE θ̇ {:.4}, θ {:.4}",
        (1.0 - super::FIT_FRACTION) * 100.0,
        id.validation.nrmse_velocity,
        id.validation.nrmse_position
    );
    let _ = writeln!(
        out,
        "  time: identify {:.3} s, reading the record {:.3} s (ratio {:.2})",
        id.identify_s,
        read_s,
        id.identify_s / read_s.max(1e-12)
    );
    let _ =
        writeln!(out, "  wrote {}, {}, {}", files.toml.display(), files.json.display(), files.png.display());
    out
}
