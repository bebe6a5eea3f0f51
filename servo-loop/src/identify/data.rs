//! From a record to the series the fit takes: per period, the measured angle (from the encoder
//! counts when the drive has an encoder) and the voltage commanded for it, plus what the record's
//! timestamps say of the loop delay. Pure: a [`Record`] in, [`Samples`] out.

use common::config::Scenario;
use common::deadzone::saturate;
use common::sample::{Flags, NONE};
use monitor::record::Record;

/// The longest run of periods without a state whose θ is interpolated (linearly, between the
/// states either side): over 1 ms at 20 rad/s² the chord is off by 2.5·10⁻⁶ rad, a hundredth
/// of a 16k count. Longer gaps stay NaN and their windows are left out.
pub const MAX_INTERPOLATED_PERIODS: usize = 10;

/// Fills runs of at most `max` NaN between two finite values linearly; returns how many.
pub fn interpolate_short_gaps(x: &mut [f64], max: usize) -> usize {
    let mut filled = 0;
    let mut k = 0;
    while k < x.len() {
        if x[k].is_nan() {
            let start = k;
            while k < x.len() && x[k].is_nan() {
                k += 1;
            }
            let len = k - start;
            if start > 0 && k < x.len() && len <= max {
                let (a, b) = (x[start - 1], x[k]);
                for (i, v) in x[start..k].iter_mut().enumerate() {
                    *v = a + (b - a) * (i + 1) as f64 / (len + 1) as f64;
                }
                filled += len;
            }
        } else {
            k += 1;
        }
    }
    filled
}

/// The series of one record, one entry per period.
#[derive(Debug, Clone, PartialEq)]
pub struct Samples {
    /// The period (s).
    pub dt_s: f64,
    /// The `seq` of the first period.
    pub first_seq: u64,
    /// Measured θ (rad): `count·2π/counts_per_rev` with an encoder, else the state's θ; NaN
    /// for a period without a state.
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
    /// Periods with no state (skipped by realtime overruns).
    pub missing_states: usize,
    /// States flagged `STALE_COMMAND`: the period's command had not arrived when the next state
    /// was read (a realtime deadline miss); the constant-delay model cannot follow those.
    pub stale_command_states: usize,
    /// Of those, the ones in short gaps (≤ [`MAX_INTERPOLATED_PERIODS`]) whose θ is interpolated.
    pub interpolated_states: usize,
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
    /// States out of order (a restarted driver starts its seq again).
    #[error("the states' seq do not increase: {after} is followed by {next} (a restarted driver?); identify one run at a time")]
    NotIncreasing {
        /// The state before.
        after: u64,
        /// The next one.
        next: u64,
    },
    /// Most periods have no state.
    #[error("{missing} of {periods} periods have no state (skipped by overruns): too few to identify from")]
    MostlyMissing {
        /// Periods without a state.
        missing: usize,
        /// Periods from the first state to the last.
        periods: usize,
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
        if pair[1].seq <= pair[0].seq {
            return Err(SamplesError::NotIncreasing { after: pair[0].seq, next: pair[1].seq });
        }
    }
    let first_seq = states[0].seq;
    // One entry per period from the first state to the last: a period the record has no state
    // of (a realtime overrun: the driver skipped it) is NaN, and the fit leaves out the windows
    // that hold one.
    // Increasing seqs, so `n` ≥ the states' count; a corrupt seq near 2^64 is refused as
    // mostly missing rather than sizing a buffer from it.
    let span = states[states.len() - 1].seq - first_seq;
    let n = usize::try_from(span).ok().and_then(|s| s.checked_add(1)).unwrap_or(usize::MAX);
    let missing_states = n - states.len();
    if missing_states > n / 2 {
        return Err(SamplesError::MostlyMissing { missing: missing_states, periods: n });
    }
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
    let mut theta_rad = vec![f64::NAN; n];
    for s in &states {
        let theta = if s.counts_per_rev > 0 {
            s.encoder_count as f64 * core::f64::consts::TAU / f64::from(s.counts_per_rev)
        } else {
            s.theta_rad
        };
        if !theta.is_finite() {
            return Err(SamplesError::NotFinite(s.seq));
        }
        theta_rad[(s.seq - first_seq) as usize] = theta;
    }
    let interpolated_states = interpolate_short_gaps(&mut theta_rad, MAX_INTERPOLATED_PERIODS);
    let omega_true_rad_s = if states.iter().all(|s| s.flags.contains(Flags::TRUE_STATE)) {
        let mut w = vec![f64::NAN; n];
        for s in &states {
            w[(s.seq - first_seq) as usize] = s.omega_true_rad_s;
        }
        w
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
        missing_states,
        interpolated_states,
        stale_command_states: states.iter().filter(|s| s.flags.contains(Flags::STALE_COMMAND)).count(),
        stamped_delay_us,
        online_estimates,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_gaps_are_interpolated_long_ones_kept() {
        let n = f64::NAN;
        let mut x = [0.0, n, n, 3.0, n, n, n, n, 8.0, n];
        assert_eq!(interpolate_short_gaps(&mut x, 3), 2);
        assert_eq!(&x[..4], &[0.0, 1.0, 2.0, 3.0]);
        assert!(x[4..8].iter().all(|v| v.is_nan()) && x[9].is_nan(), "{x:?}");
    }
}
