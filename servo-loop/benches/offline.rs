//! Offline closed-loop speed: trajectory + law + plant + recorder statistics, no file output.
//! Run: `cargo bench -p servo-loop --bench offline`. Reports steps per second for each
//! scenario and, as the baseline measured in the same run, a loop that only evaluates the
//! reference trajectory (the two sin/cos pairs every step needs). Last, the cost of the Kalman
//! observer: `encoder-16k-observer` against `encoder-16k` (the same loop without an observer),
//! measured in the same run (target ≤ 2×).
#![allow(clippy::expect_used, reason = "a benchmark: a failed set-up ends it with its message")]

use common::config::{Scenario, BUILTIN_NAMES};
use servo_loop::sim::OfflineLoop;
use std::hint::black_box;
use std::time::Instant;

const REPEATS: usize = 15;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let base = Scenario::builtin("paper-adaptive").expect("built-in");
    let steps = base.steps();
    let trajectory = *base.reference();
    let baseline = median(
        (0..REPEATS)
            .map(|_| {
                let start = Instant::now();
                let mut acc = 0.0;
                for k in 0..steps {
                    acc += trajectory.at(black_box(base.t_of_step(k))).alpha_rad_s2;
                }
                black_box(acc);
                start.elapsed().as_secs_f64()
            })
            .collect(),
    );
    println!(
        "machine: {} cores; {REPEATS} repeats, median",
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!("{:<24} {:>10} {:>14} {:>12}", "loop", "10 s run", "steps/s", "vs baseline");
    println!(
        "{:<24} {:>8.2}ms {:>14.3e} {:>12}",
        "trajectory only",
        baseline * 1e3,
        steps as f64 / baseline,
        "1.00x"
    );
    let mut times = Vec::new();
    for name in BUILTIN_NAMES {
        let s = Scenario::builtin(name).expect("built-in");
        let t = median(
            (0..REPEATS)
                .map(|_| {
                    let mut run = OfflineLoop::new(&s, 10);
                    run.run()
                })
                .collect(),
        );
        println!("{:<24} {:>8.2}ms {:>14.3e} {:>11.2}x", name, t * 1e3, steps as f64 / t, t / baseline);
        times.push((name, t));
    }
    let time_of = |name: &str| times.iter().find(|(n, _)| *n == name).map_or(f64::NAN, |&(_, t)| t);
    let ratio = time_of("encoder-16k-observer") / time_of("encoder-16k");
    println!(
        "kalman observer / no observer (encoder-16k-observer / encoder-16k): {ratio:.2}x (target <= 2x)"
    );
}
