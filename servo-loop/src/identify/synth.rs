//! A record made offline, in process: the emulator and the controller's [`Supervisor`] in
//! lockstep (or with a fixed delay, each command applied that long after its state was
//! sampled, the period split exactly by the very [`EmulatedDriver`] `plant-sim` runs), every
//! state and command kept as the monitor would record them. For the identification's tests and
//! benchmark, and for `identify --whatif`'s ground truth: the same record `servo-loop run`
//! writes, without three processes.

use common::config::Scenario;
use common::driver::Driver;
use common::sample::{Flags, NONE};
use common::validate::is_valid_command;
use controller::{Reply, Supervisor};
use monitor::record::{Record, RecordedCommand, RecordedState, METADATA_SCENARIO};
use plant_sim::EmulatedDriver;
use std::collections::{BTreeMap, VecDeque};

/// Runs `scenario` offline and returns its record (states, commands, scenario metadata).
/// `[delay] fixed_us` is applied; a `from_hlog` delay is not (use `servo-loop run` for one).
pub fn offline_record(scenario: &Scenario) -> Record {
    let steps = scenario.steps();
    let period_ns = scenario.period_ns();
    let delay_ns = (scenario.delay().fixed_us * 1e3).round() as u64;
    let mut driver = EmulatedDriver::new(scenario);
    let mut supervisor = Supervisor::new(scenario);
    let mut states = Vec::with_capacity(steps as usize + 1);
    let mut commands = Vec::with_capacity(steps as usize);
    let mut queue: VecDeque<(u64, u64, f64)> = VecDeque::new();
    let limit = scenario.limits().u_max_cmd_v;
    for k in 0..steps {
        let t_s = scenario.t_of_step(k);
        let state = driver.read(k, t_s).state(k, t_s);
        states.push(RecordedState { sample: state, publisher: 1 });
        if let Reply::Send(cmd) = supervisor.on_state(&state) {
            commands.push(RecordedCommand { sample: cmd, publisher: 2 });
            let valid = is_valid_command(&cmd, limit);
            queue.push_back((k * period_ns + delay_ns, cmd.seq, if valid { cmd.u_v } else { f64::NAN }));
        }
        let end_ns = (k + 1) * period_ns;
        while let Some(&(at_ns, seq, u_v)) = queue.front().filter(|p| p.0 < end_ns) {
            queue.pop_front();
            let since_s = at_ns.saturating_sub(k * period_ns) as f64 * 1e-9;
            if u_v.is_finite() {
                driver.apply(u_v, seq, since_s);
            } else {
                driver.go_safe(since_s);
            }
        }
    }
    let t_end = scenario.t_of_step(steps);
    let _ = driver.read(steps, t_end);
    driver.apply(0.0, NONE, 0.0);
    // The driver's end of run, flagged as `run_driver` flags it.
    let mut last = driver.read(steps, t_end).state(steps, t_end);
    last.flags |= Flags::END_OF_RUN | Flags::SAFE_OUTPUT;
    states.push(RecordedState { sample: last, publisher: 1 });
    let mut info = BTreeMap::new();
    info.insert("scenario.toml".to_owned(), scenario.file().to_toml());
    info.insert("name".to_owned(), scenario.name().to_owned());
    info.insert("mode".to_owned(), "offline".to_owned());
    let mut metadata = BTreeMap::new();
    metadata.insert(METADATA_SCENARIO.to_owned(), info);
    Record { states, commands, statuses: Vec::new(), metadata, truncated: None }
}
