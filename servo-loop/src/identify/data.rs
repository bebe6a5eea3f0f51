//! From a record to the series the fit takes: per period, the measured angle (from the encoder
//! counts when the drive has an encoder) and the voltage commanded for it, plus what the record's
//! timestamps say of the loop delay. Pure: a [`Record`] in, [`Samples`] out.

use common::config::Scenario;
use common::deadzone::saturate;
use common::sample::{Flags, NONE};
use monitor::record::Record;

/// The series of one record, one entry per period.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    /// The period (s).
    pub dt_s: f64,
    /// The `seq` of the first period.
    pub first_seq: u64,
    /// Measured θ (rad): `count·2π/counts_per_rev` with an encoder, else the state's θ.
    pub theta_rad: Vec<f64>,
    /// The voltage the controller commanded for the period, through the scenario's amplifier
    /// limit (V); a period without a command keeps the voltage held before (what a driver does
    /// until its watchdog trips).
    pub u_v: Vec<f64>,
    /// The emulator's exact θ̇ where the record has it (tests compare with it), else empty.
    pub omega_true_rad_s: Vec<f64>,
    /// Encoder counts per revolution (0: none).
    pub counts_per_rev: u32,
    /// Whether the drive reported a velocity (the fit does not use it: see docs/identify.md).
    pub velocity_measured: bool,
    /// Periods with no command.
    pub missing_commands: usize,
    /// The sensor-to-actuator latency per the clock stamps (µs): mean, max; `None` when the
    /// record has none (an offline record).
    pub stamped_delay_us: Option<(f64, f64)>,
    /// The adaptive law's estimates in the last command (Ĵ, B̂, d̂₊, d̂₋), if the run's law adapted.
    pub online_estimates: Option<[f64; 4]>,
}

/// Why a record cannot be turned into series.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SamplesError {
    /// No states.
    #[error("the record holds {0} states: nothing to identify")]
    TooShort(usize),
    /// A gap in the states.
    #[error("the states are not contiguous: seq {after} is followed by {next} (a realtime record with skipped periods); identify needs every period")]
    Gap {
        /// The state before the gap.
        after: u64,
        /// The next one.
        next: u64,
    },
    /// A state that is not finite.
    #[error("state seq {0} is not finite (θ or its count): a faulty record")]
    NotFinite(u64),
}

/// The series of `record`, run with `scenario` (its amplifier limit and period).
pub fn samples(record: &Record, scenario: &Scenario) -> Result<Samples, SamplesError> {
    let states: Vec<_> =
        record.states.iter().map(|s| &s.sample).filter(|s| !s.flags.contains(Flags::END_OF_RUN)).collect();
    if states.len() < 100 {
        return Err(SamplesError::TooShort(states.len()));
    }
    for pair in states.windows(2) {
        if pair[1].seq != pair[0].seq + 1 {
            return Err(SamplesError::Gap { after: pair[0].seq, next: pair[1].seq });
        }
    }
    let first_seq = states[0].seq;
    let n = states.len();
    let mut commanded = vec![f64::NAN; n];
    for c in &record.commands {
        let c = &c.sample;
        if c.seq == NONE || c.seq < first_seq || c.seq - first_seq >= n as u64 {
            continue;
        }
        commanded[(c.seq - first_seq) as usize] = c.u_v;
    }
    let limit = scenario.amplifier().u_max_v;
    let mut held = 0.0;
    let mut missing = 0;
    let u_v = commanded
        .iter()
        .map(|&u| {
            if u.is_finite() {
                held = saturate(u, limit);
            } else {
                missing += 1;
            }
            held
        })
        .collect();
    let mut theta_rad = Vec::with_capacity(n);
    for s in &states {
        let theta = if s.counts_per_rev > 0 {
            s.encoder_count as f64 * core::f64::consts::TAU / f64::from(s.counts_per_rev)
        } else {
            s.theta_rad
        };
        if !theta.is_finite() {
            return Err(SamplesError::NotFinite(s.seq));
        }
        theta_rad.push(theta);
    }
    let omega_true_rad_s = if states.iter().all(|s| s.flags.contains(Flags::TRUE_STATE)) {
        states.iter().map(|s| s.omega_true_rad_s).collect()
    } else {
        Vec::new()
    };
    // Latency of command k: its arrival (stamped on state k+1) − state k's publication.
    let lat: Vec<f64> = states
        .windows(2)
        .filter(|p| {
            p[1].t_cmd_rx_ns != NONE && p[0].t_publish_ns > 0 && p[1].t_cmd_rx_ns >= p[0].t_publish_ns
        })
        .map(|p| (p[1].t_cmd_rx_ns - p[0].t_publish_ns) as f64 * 1e-3)
        .collect();
    let stamped_delay_us = (!lat.is_empty())
        .then(|| (lat.iter().sum::<f64>() / lat.len() as f64, lat.iter().fold(0.0f64, |m, &x| m.max(x))));
    let adapted = scenario.controller().law == common::config::LawKind::Adaptive;
    let online_estimates = record
        .commands
        .iter()
        .rev()
        .map(|c| &c.sample)
        .find(|c| c.seq != NONE)
        .filter(|_| adapted)
        .map(|c| [c.j_hat, c.b_hat, c.d_plus_hat_v, c.d_minus_hat_v]);
    Ok(Samples {
        dt_s: scenario.dt_s(),
        first_seq,
        theta_rad,
        u_v,
        omega_true_rad_s,
        counts_per_rev: states[0].counts_per_rev,
        velocity_measured: !states[0].flags.contains(Flags::VELOCITY_NOT_MEASURED),
        missing_commands: missing,
        stamped_delay_us,
        online_estimates,
    })
}
