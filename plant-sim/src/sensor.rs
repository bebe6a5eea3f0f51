//! The emulated drive's sensors (`[sensor]`): what a real drive would report of the plant's
//! exact θ, θ̇ — white noise on θ, an encoder's whole counts, a velocity estimated from them,
//! and a delay. Pure and seeded: the same seed gives the same readings, bit for bit (the Python
//! driver repeats these steps in this order with the same generator).
//!
//! ```
//! use common::config::{SensorConfig, VelocitySource};
//! use plant_sim::sensor::Sensor;
//!
//! let config = SensorConfig { counts_per_rev: 4, velocity: VelocitySource::Difference, ..Default::default() };
//! let mut sensor = Sensor::new(&config, 0.1);
//! assert_eq!(sensor.read(0, 0.0, 0.0).encoder.map(|e| e.count), Some(0));
//! let r = sensor.read(1, 1.7, 1.0); // 1.7 rad is one whole quarter turn and a bit
//! assert_eq!((r.encoder.map(|e| e.count), r.theta_rad), (Some(1), std::f64::consts::FRAC_PI_2));
//! assert_eq!(r.omega_rad_s, Some(std::f64::consts::FRAC_PI_2 / 0.1));
//! ```

use crate::delay::SplitMix64;
use common::config::{SensorConfig, VelocitySource};
use common::driver::EncoderReading;

/// One reading of the sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// The reported θ (rad): a whole number of counts with an encoder.
    pub theta_rad: f64,
    /// The reported θ̇ (rad/s), `None` for `velocity = "none"`.
    pub omega_rad_s: Option<f64>,
    /// The raw count, with an encoder.
    pub encoder: Option<EncoderReading>,
}

/// The sensors of one axis. See the module docs.
#[derive(Debug, Clone)]
pub struct Sensor {
    config: SensorConfig,
    count_rad: f64,
    dt_s: f64,
    noise: SplitMix64,
    /// The previous undelayed reading's `seq` and θ, for the difference.
    previous: Option<(u64, f64)>,
    filtered_rad_s: f64,
    filter_alpha: f64,
    /// The last `delay_periods + 1` undelayed readings, a ring (allocated here, never after).
    history: Vec<Reading>,
    next: usize,
    reads: u64,
    /// The reading published last, and its period: a second read in the same period (the
    /// driver kit reads again after its watchdog cut the output) gets the same reading.
    last: Option<(u64, Reading)>,
}

impl Sensor {
    /// The sensors of `[sensor]`, read every `dt_s`.
    pub fn new(config: &SensorConfig, dt_s: f64) -> Self {
        let blank = Reading { theta_rad: 0.0, omega_rad_s: None, encoder: None };
        Self {
            config: *config,
            count_rad: config.count_rad(),
            dt_s,
            noise: SplitMix64::new(config.seed),
            previous: None,
            filtered_rad_s: 0.0,
            // Exact discretisation of dx/dt = (u − x)/τ with u held over the period.
            filter_alpha: 1.0 - (-dt_s / config.velocity_tau_s).exp(),
            history: vec![blank; config.delay_periods as usize + 1],
            next: 0,
            reads: 0,
            last: None,
        }
    }

    /// The reading published at period `seq`, of the plant's exact `theta_rad`, `omega_rad_s`
    /// now. Periods in order (a skipped period is taken from `seq`); the sensors are sampled
    /// once per period, so reading the same `seq` again returns the same reading. No allocation.
    #[inline]
    pub fn read(&mut self, seq: u64, theta_rad: f64, omega_rad_s: f64) -> Reading {
        if let Some((last_seq, reading)) = self.last {
            if last_seq == seq {
                return reading;
            }
        }
        let reading = self.sample(seq, theta_rad, omega_rad_s);
        self.last = Some((seq, reading));
        reading
    }

    fn sample(&mut self, seq: u64, theta_rad: f64, omega_rad_s: f64) -> Reading {
        let now = self.measure(seq, theta_rad, omega_rad_s);
        if self.config.delay_periods == 0 {
            return now;
        }
        let n = self.history.len();
        self.history[self.next] = now;
        self.next = (self.next + 1) % n;
        self.reads += 1;
        // Until the delay line is full the drive reports what it read at power-up.
        if self.reads < n as u64 {
            self.history[0]
        } else {
            self.history[self.next]
        }
    }

    fn measure(&mut self, seq: u64, theta_rad: f64, omega_rad_s: f64) -> Reading {
        let noisy_rad = if self.config.noise_rad > 0.0 {
            theta_rad + self.config.noise_rad * standard_normal(&mut self.noise)
        } else {
            theta_rad
        };
        let (reported_rad, encoder) = if self.config.counts_per_rev == 0 {
            (noisy_rad, None)
        } else {
            // An incremental encoder counts the edges passed: floor, not round.
            let count = (noisy_rad / self.count_rad).floor() as i64;
            let encoder = EncoderReading { count, counts_per_rev: self.config.counts_per_rev };
            (count as f64 * self.count_rad, Some(encoder))
        };
        let difference_rad_s = match self.previous {
            Some((prev_seq, prev_rad)) if seq > prev_seq => {
                (reported_rad - prev_rad) / ((seq - prev_seq) as f64 * self.dt_s)
            }
            // A drive's first reading has nothing to difference against.
            _ => 0.0,
        };
        self.previous = Some((seq, reported_rad));
        let omega = match self.config.velocity {
            VelocitySource::Exact => Some(omega_rad_s),
            VelocitySource::Difference => Some(difference_rad_s),
            VelocitySource::Filtered => {
                self.filtered_rad_s += self.filter_alpha * (difference_rad_s - self.filtered_rad_s);
                Some(self.filtered_rad_s)
            }
            VelocitySource::None => None,
        };
        Reading { theta_rad: reported_rad, omega_rad_s: omega, encoder }
    }
}

/// One standard normal draw: Box–Muller, the cosine branch only (one draw per pair of uniforms:
/// simple to repeat exactly in another language).
#[inline]
pub fn standard_normal(rng: &mut SplitMix64) -> f64 {
    // 53 random bits each; u1 in (0, 1] so that ln(u1) is finite.
    let u1 = ((rng.next_u64() >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64);
    let u2 = (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
    (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encoder(n: u32) -> SensorConfig {
        SensorConfig { counts_per_rev: n, velocity: VelocitySource::Difference, ..Default::default() }
    }

    #[test]
    fn the_reported_angle_is_a_whole_number_of_counts() {
        let mut s = Sensor::new(&SensorConfig { noise_rad: 1e-3, ..encoder(16384) }, 1e-4);
        let q = std::f64::consts::TAU / 16384.0;
        for k in 0..2000u64 {
            let theta = 2.0 * (k as f64 * 1e-3).sin();
            let r = s.read(k, theta, 0.0);
            let e = r.encoder.expect("an encoder reading");
            assert_eq!(r.theta_rad, e.count as f64 * q, "step {k}");
            assert_eq!(e.counts_per_rev, 16384);
            // Within a count (below) of the noisy angle, so within noise + a count of the truth.
            assert!((r.theta_rad - theta).abs() < q + 6e-3, "step {k}: {} vs {theta}", r.theta_rad);
        }
    }

    #[test]
    fn the_exact_sensor_reports_the_plant_as_it_is() {
        let mut s = Sensor::new(&SensorConfig::default(), 1e-4);
        assert_eq!(s.read(0, 0.3, -2.0), Reading { theta_rad: 0.3, omega_rad_s: Some(-2.0), encoder: None });
    }

    #[test]
    fn noise_is_reproducible_by_seed_and_has_its_sigma() {
        let run = |seed| {
            let mut s = Sensor::new(&SensorConfig { noise_rad: 0.01, seed, ..Default::default() }, 1e-4);
            (0..20_000u64).map(|k| s.read(k, 1.0, 0.0).theta_rad - 1.0).collect::<Vec<f64>>()
        };
        let (a, b, c) = (run(7), run(7), run(8));
        assert_eq!(a, b, "same seed, same noise");
        assert_ne!(a, c, "another seed, other noise");
        let mean = a.iter().sum::<f64>() / a.len() as f64;
        let sigma = (a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / a.len() as f64).sqrt();
        assert!(mean.abs() < 3e-4 && (sigma - 0.01).abs() < 3e-4, "mean {mean}, σ {sigma}");
    }

    #[test]
    fn difference_filter_and_none_velocities() {
        let dt = 1e-3;
        let ramp = |k: u64| 0.5 * k as f64 * dt; // 0.5 rad/s
        let mut d =
            Sensor::new(&SensorConfig { velocity: VelocitySource::Difference, ..Default::default() }, dt);
        let mut f = Sensor::new(
            &SensorConfig { velocity: VelocitySource::Filtered, velocity_tau_s: 0.01, ..Default::default() },
            dt,
        );
        let mut n = Sensor::new(&SensorConfig { velocity: VelocitySource::None, ..Default::default() }, dt);
        assert_eq!(d.read(0, 0.0, 0.5).omega_rad_s, Some(0.0), "nothing to difference at first");
        let mut last = 0.0;
        for k in 0..200 {
            let _ = d.read(k + 1, ramp(k + 1), 0.5);
            last = f.read(k, ramp(k), 0.5).omega_rad_s.expect("filtered");
            assert_eq!(n.read(k, ramp(k), 0.5).omega_rad_s, None);
        }
        assert!((d.read(201, ramp(201), 0.5).omega_rad_s.expect("difference") - 0.5).abs() < 1e-9);
        // 200 periods = 20 τ: the filter has settled on the ramp's slope.
        assert!((last - 0.5).abs() < 1e-6, "filtered {last}");
        // A skipped period is differenced over its two periods.
        assert!((d.read(203, ramp(203), 0.5).omega_rad_s.expect("difference") - 0.5).abs() < 1e-9);
    }

    #[test]
    fn a_delayed_sensor_reports_the_reading_of_that_many_periods_ago() {
        let config = SensorConfig { delay_periods: 3, ..Default::default() };
        let mut s = Sensor::new(&config, 1e-4);
        let seen: Vec<f64> = (0..8u64).map(|k| s.read(k, k as f64, 0.0).theta_rad).collect();
        assert_eq!(seen, [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0]);
    }

    #[test]
    fn a_second_read_in_the_same_period_is_the_same_reading() {
        let config = SensorConfig { noise_rad: 0.1, velocity: VelocitySource::Difference, ..encoder(1024) };
        let mut s = Sensor::new(&config, 1e-4);
        let _ = s.read(0, 0.0, 0.0);
        let first = s.read(1, 0.5, 0.0);
        assert_eq!(s.read(1, 0.5, 0.0), first);
        assert_eq!(s.read(1, 0.6, 0.0), first, "sampled once per period");
    }
}
