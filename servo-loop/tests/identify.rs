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
    let safe = record
        .states
        .iter()
        .filter(|s| {
            s.sample.flags.contains(Flags::SAFE_OUTPUT) && !s.sample.flags.contains(Flags::END_OF_RUN)
        })
        .count();
    println!("identify scenario: max |θ| {theta_max:.3} rad, max |u| {u_max:.3} V, safe states {safe}");
    assert!(theta_max < 2.0 && u_max < 2.0 && safe == 0, "bounds: |θ| {theta_max}, |u| {u_max}, safe {safe}");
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

/// The closed-loop what-if against the identified plant, for changes of λ, k_d, k*, Φ and the
/// σ-modification k, beside the same change run on the emulator (the truth): RMS e within
/// 10 %, max |e| within 20 %.
#[test]
fn the_closed_loop_whatif_predicts_the_emulator() {
    use servo_loop::identify::output::identified_scenario;
    use servo_loop::identify::whatif::{against_identified, from_record_start, predict};
    let id_scenario = Scenario::builtin("identify").unwrap();
    let id = identify(&offline_record(&id_scenario), &id_scenario).unwrap();
    let identified = identified_scenario(&id_scenario, &id, std::path::Path::new("identify"));
    // The paper's law on the same emulator (the `identify` built-in's plant and sensor).
    let mut f = ScenarioFile::builtin("encoder-16k").unwrap();
    f.plant.coulomb_v = 0.03;
    f.sensor.noise_rad = 2e-4;
    f.sensor.seed = 1;
    let adaptive = Scenario::validate(f).unwrap();
    let record = offline_record(&adaptive);
    let changes: [&[(&str, &str)]; 9] = [
        &[],
        &[("controller.lambda_per_s", "5")],
        &[("controller.lambda_per_s", "20")],
        &[("controller.k_d", "0.05")],
        &[("controller.k_d", "0.3")],
        &[("controller.k_star_v", "1.0")],
        &[("controller.phi_rad_s", "0.0005")],
        &[("controller.phi_rad_s", "0.02")],
        &[("controller.sigma_k", "5")],
    ];
    println!("second half of the run (after the initial transient); the whole run's Δ in brackets");
    println!(
        "| change | rms e predicted | rms e emulator | Δ | max abs e predicted | max abs e emulator | Δ |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut worst = (0.0f64, 0.0f64);
    for set in changes {
        let predicted = predict(&against_identified(&adaptive, &record, &identified, set).unwrap()).unwrap();
        let truth =
            predict(&Scenario::validate(from_record_start(&adaptive, &record, set).unwrap()).unwrap())
                .unwrap();
        let d_rms = predicted.rms_e_late / truth.rms_e_late - 1.0;
        let d_max = predicted.max_abs_e_late / truth.max_abs_e_late - 1.0;
        let d_rms_all = predicted.rms_e / truth.rms_e - 1.0;
        let d_max_all = predicted.max_abs_e / truth.max_abs_e - 1.0;
        let name = if set.is_empty() { "none".to_owned() } else { format!("{}={}", set[0].0, set[0].1) };
        println!(
            "| {name} | {:.5} | {:.5} | {:+.1} % ({:+.1} %) | {:.5} | {:.5} | {:+.1} % ({:+.1} %) |",
            predicted.rms_e_late,
            truth.rms_e_late,
            d_rms * 100.0,
            d_rms_all * 100.0,
            predicted.max_abs_e_late,
            truth.max_abs_e_late,
            d_max * 100.0,
            d_max_all * 100.0
        );
        worst =
            (worst.0.max(d_rms.abs()).max(d_rms_all.abs()), worst.1.max(d_max.abs()).max(d_max_all.abs()));
    }
    assert!(
        worst.0 < 0.10 && worst.1 < 0.20,
        "worst: rms {:.1} %, max {:.1} %",
        worst.0 * 100.0,
        worst.1 * 100.0
    );
}

/// A command applied 250 µs (2.5 periods) after its state was sampled: the delay by fit finds
/// it, and the plant is as accurate as without.
#[test]
fn a_fixed_loop_delay_is_found_by_the_fit() {
    let mut f = ScenarioFile::builtin("identify").unwrap();
    f.delay.fixed_us = 250.0;
    let scenario = Scenario::validate(f).unwrap();
    let id = identify(&offline_record(&scenario), &scenario).unwrap();
    let (est, truth) = (id.fit.plant.as_array(), id.truth.unwrap().as_array());
    println!("delay {:.4} periods, ci {:?}", est[5], id.fit.ci95[5]);
    assert!((est[5] - 2.5).abs() < 0.25, "delay {} periods, truth 2.5", est[5]);
    for i in 0..5 {
        let rel = (est[i] - truth[i]) / truth[i];
        assert!(rel.abs() < TOLERANCE[i], "{}: {} vs {} ({:+.2} %)", NAMES[i], est[i], truth[i], rel * 100.0);
    }
}
