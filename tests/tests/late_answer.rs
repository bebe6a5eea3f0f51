//! The realtime plant and a late answer, in a test binary of its own: cargo runs test binaries
//! one after another, so no other test's loop spins beside this one's "controller" (in
//! `loop.rs`, five lockstep loops did, and one CI run had not one answer in time).
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::driver::LAST_LOOK_DIVISOR;
use common::rt::{apply_rt, monotonic_ns, RtSettings};
use common::sample::{CommandSample, StateSample, LAYOUT_VERSION, NONE};
use common::service::{ServiceNames, ServoNode};
use servo_tests::{spin_until, temp_dir, unique_prefix, Proc, RUN_LIMIT};

/// Answers published before the plant's last look that a run needs to judge the plant.
const NEEDED: u32 = 20;

/// What one run showed.
struct Outcome {
    pairs: u32,
    before_last_look: u32,
    in_time: u32,
}

/// A controller that answers every odd state late by one period: on state k (odd) it sends the
/// answer to k − 1 and, a few µs later, the answer to k. The plant must keep waiting for k's
/// answer after applying k − 1's; stopping at the first command it gets would leave every
/// later answer one period behind (a lag that keeps itself going).
///
/// This test's "controller" runs at normal priority, so when it answers is up to the scheduler.
/// What is not: an answer published before the plant's last look of its period must be applied
/// in that period. That is asserted for every one. A run in which too few answers were in time
/// to judge (the test was starved) is run again, up to three times; a broken rule never is.
#[test]
fn a_late_answer_does_not_leave_the_plant_a_period_behind() {
    let mut runs = Vec::new();
    for attempt in 0..3 {
        let o = run_once(attempt);
        let judged = o.before_last_look >= NEEDED;
        runs.push(o);
        if judged {
            return;
        }
    }
    let seen: Vec<String> = runs
        .iter()
        .map(|o| format!("{} of {} ({} applied in time)", o.before_last_look, o.pairs, o.in_time))
        .collect();
    panic!(
        "in no run were {NEEDED} answers published before the plant's last look: {}; this test's controller was starved",
        seen.join(", ")
    );
}

fn run_once(attempt: u32) -> Outcome {
    let dir = temp_dir(&format!("late-answer-{attempt}"));
    let prefix = unique_prefix("late-answer");
    let args = [
        "--scenario",
        "paper-pd",
        "--mode",
        "realtime",
        "--duration",
        "0.5",
        "--prefix",
        &prefix,
        "--no-monitor",
    ];
    let mut plant = Proc::spawn("plant-sim", &args, &dir);
    let answering = prefix.clone();
    let (seen, sent_ns) = std::thread::spawn(move || answer_late(&answering)).join().unwrap();
    assert!(plant.wait(RUN_LIMIT).success());
    // State k + 1 (k odd, no period lost between) tells whether k's answer reached the plant
    // within period k.
    let mut o = Outcome { pairs: 0, before_last_look: 0, in_time: 0 };
    for w in seen.windows(2) {
        let (prev, s) = (w[0], w[1]);
        if prev.seq % 2 == 1 && s.seq == prev.seq + 1 && !s.is_end_of_run() {
            o.pairs += 1;
            let period_ns = s.t_deadline_ns - prev.t_deadline_ns;
            let last_look_ns = s.t_deadline_ns - period_ns / LAST_LOOK_DIVISOR;
            let applied = s.cmd_seq_applied == prev.seq && s.t_cmd_rx_ns != NONE;
            if sent_ns[prev.seq as usize] < last_look_ns {
                o.before_last_look += 1;
                assert!(
                    applied,
                    "answer {} was published {} ns before the plant's last look, and was not \
                     applied in its period ({} of {} so far were)",
                    prev.seq,
                    last_look_ns - sent_ns[prev.seq as usize],
                    o.in_time,
                    o.pairs
                );
            }
            o.in_time += u32::from(applied);
        }
    }
    assert!(o.pairs > 100, "{} pairs of {} states", o.pairs, seen.len());
    // Stopping at the first command, 9 of 1 392 answers were in time, though nearly all were
    // published in time. How many are published in time depends on the load (all on a quiet
    // machine, 109 of 822 in one CI run, none in another); a handful tells the plants apart.
    o
}

/// The late controller: the states it saw, and when it published the answer to each `seq`.
fn answer_late(prefix: &str) -> (Vec<StateSample>, Vec<u64>) {
    // Off the plant's core (1 in the scenario), where the FIFO plant spinning for its answer
    // would take the CPU from this thread. Pinned in a thread of its own: a pin of the test's
    // thread would be inherited by the plant it spawns, which would then be refused its core.
    let _ = apply_rt(&RtSettings { core: Some(0), fifo_priority: None, lock_memory: false });
    let names = ServiceNames::new(prefix, "x").unwrap();
    let node = ServoNode::create("late-answer-test").unwrap();
    let services = node.open_services(&names).unwrap();
    let states = services.state_subscriber(256).unwrap();
    let commands = services.command_publisher().unwrap();
    // When each answer was published (after `send` returns, so it is in the plant's queue).
    let mut sent_ns = vec![NONE; 16_384];
    let mut send = |seq: u64| {
        let cmd = CommandSample { seq, layout_version: LAYOUT_VERSION, ..CommandSample::zeroed() };
        commands.loan_uninit().unwrap().write_payload(cmd).send().unwrap();
        sent_ns[seq as usize] = monotonic_ns();
    };
    let mut seen: Vec<StateSample> = Vec::with_capacity(16_384);
    // Busy-polls, as a controller does.
    let ended = spin_until(RUN_LIMIT, || {
        while let Some(s) = states.receive().unwrap() {
            let s = *s;
            seen.push(s);
            if s.is_end_of_run() {
                return true;
            }
            if s.seq % 2 == 1 {
                send(s.seq - 1);
                // A few µs later: after the plant has taken the late one.
                spin_until(std::time::Duration::from_micros(10), || false);
                send(s.seq);
            }
        }
        false
    });
    assert!(ended, "no end of run");
    (seen, sent_ns)
}
