//! `identify` on emulator records made offline (`identify::synth`): the accuracy the issue asks
//! for on the `identify` built-in, and the 95 % intervals' coverage over 50 seeded plants drawn
//! within ±50 % of the paper's values.

#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap: a panic is the failure report

use common::config::{Scenario, ScenarioFile};
use common::sample::Flags;
use plant_sim::delay::SplitMix64;
use servo_loop::identify::fit::NAMES;
use servo_loop::identify::{identify, synth::offline_record};

/// The relative error each parameter must meet on one record (J, B, T_c, d₊, d₋).
const TOLERANCE: [f64; 5] = [0.02, 0.02, 0.10, 0.05, 0.05];

#[test]
fn the_identify_scenario_gives_the_emulators_plant_within_tolerance() {
    let scenario = Scenario::builtin("identify").unwrap();
    let record = offline_record(&scenario);
    // The excitation keeps to its stated bounds: |θ| < 2 rad, |u| inside the ±2 V amplifier.
    let theta_max = record.states.iter().map(|s| s.sample.theta_true_rad.abs()).fold(0.0, f64::max);
    let u_max = record.commands.iter().map(|c| c.sample.u_v.abs()).fold(0.0, f64::max);
    let safe = record.states.iter().filter(|s| s.sample.flags.contains(Flags::SAFE_OUTPUT)).count();
    println!("identify scenario: max |θ| {theta_max:.3} rad, max |u| {u_max:.3} V, safe states {safe}");
    assert!(theta_max < 2.0 && u_max < 2.0, "bounds: |θ| {theta_max}, |u| {u_max}");
    let id = identify(&record, &scenario).unwrap();
    let truth = id.truth.unwrap().as_array();
    let est = id.fit.plant.as_array();
    for i in 0..5 {
        let rel = (est[i] - truth[i]) / truth[i];
        println!(
            "{:<14} {:>12.5e} truth {:>12.5e} error {:+.3} % ci [{:.5e}, {:.5e}]",
            NAMES[i],
            est[i],
            truth[i],
            rel * 100.0,
            id.fit.ci95[i][0],
            id.fit.ci95[i][1]
        );
        assert!(rel.abs() < TOLERANCE[i], "{}: {} vs {} ({:+.2} %)", NAMES[i], est[i], truth[i], rel * 100.0);
    }
    println!("delay {:.4} periods ci {:?}", est[5], id.fit.ci95[5]);
    assert!(est[5].abs() < 0.25, "delay {} periods, truth 0", est[5]);
    println!("validation NRMSE θ̇ {:.4}, θ {:.4}", id.validation.nrmse_velocity, id.validation.nrmse_position);
    assert!(id.validation.nrmse_velocity < 0.1, "validation NRMSE {}", id.validation.nrmse_velocity);
}

/// The plant of seed `i`: J, B, d₊, d₋, T_c each uniform within ±50 % of the paper's (T_c of
/// the `identify` built-in's 0.03 V), with its own sensor noise.
fn seeded(i: u64) -> Scenario {
    let mut f = ScenarioFile::builtin("identify").unwrap();
    let mut rng = SplitMix64::new(1000 + i);
    let mut draw = |x: f64| x * (0.5 + (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64);
    f.plant.j = draw(7.876e-3);
    f.plant.b = draw(8.666e-3);
    f.plant.coulomb_v = draw(0.03);
    f.amplifier.d_plus_v = draw(0.08);
    f.amplifier.d_minus_v = draw(-0.2);
    f.sensor.seed = i;
    Scenario::validate(f).unwrap()
}

#[test]
fn the_95_percent_intervals_cover_the_truth_in_at_least_90_percent_of_50_seeded_runs() {
    let runs = 50u64;
    let mut covered = [0usize; 6];
    let mut within = [0usize; 5];
    let mut worst = [0.0f64; 5];
    for i in 0..runs {
        let scenario = seeded(i);
        let id = identify(&offline_record(&scenario), &scenario).unwrap_or_else(|e| panic!("seed {i}: {e}"));
        let truth = id.truth.unwrap().as_array();
        let est = id.fit.plant.as_array();
        for p in 0..6 {
            if id.fit.ci95[p][0] <= truth[p] && truth[p] <= id.fit.ci95[p][1] {
                covered[p] += 1;
            }
        }
        for p in 0..5 {
            let rel = ((est[p] - truth[p]) / truth[p]).abs();
            worst[p] = worst[p].max(rel);
            if rel < TOLERANCE[p] {
                within[p] += 1;
            }
        }
    }
    for p in 0..6 {
        let extra = if p < 5 {
            format!(", within tolerance {}/{runs}, worst error {:.2} %", within[p], worst[p] * 100.0)
        } else {
            String::new()
        };
        println!("{:<14} 95 % interval covers the truth in {}/{runs}{extra}", NAMES[p], covered[p]);
    }
    for p in 0..6 {
        assert!(covered[p] * 10 >= runs as usize * 9, "{}: covered {}/{runs}", NAMES[p], covered[p]);
    }
    for p in 0..5 {
        assert_eq!(within[p], runs as usize, "{}: within tolerance in {}/{runs}", NAMES[p], within[p]);
    }
}
