//! The offline runner: the closed loop in one process, feeding the same [`Recorder`] the
//! monitor feeds, with the same functions the plant and controller processes call, so `run
//! --mode lockstep` can be checked bit for bit against it.

use common::config::Scenario;
use common::sample::flags;
use controller::{respond, Law};
use monitor::{Recorder, Report};
use plant_sim::Emulator;
use std::time::Instant;

/// Everything the loop needs, built before the first step.
#[derive(Debug)]
pub struct OfflineLoop {
    scenario: Scenario,
    plant: Emulator,
    law: Law,
    recorder: Recorder,
}

impl OfflineLoop {
    /// Builds plant, law and recorder (all allocation happens here).
    pub fn new(scenario: &Scenario, trace_every: u64) -> Self {
        Self {
            scenario: scenario.clone(),
            plant: Emulator::new(scenario),
            law: Law::new(scenario.controller(), scenario.dt_s()),
            recorder: Recorder::new(scenario, trace_every),
        }
    }

    /// Runs every step and returns the wall time of the loop alone (s). Allocation-free.
    pub fn run(&mut self) -> f64 {
        let steps = self.scenario.steps();
        let dt_s = self.scenario.dt_s();
        let trajectory = *self.scenario.reference();
        let start = Instant::now();
        for k in 0..steps {
            let t_s = self.scenario.t_of_step(k);
            let state = self.plant.state(k, t_s);
            self.recorder.on_state(&state);
            let cmd = respond(&mut self.law, &trajectory, &state, true);
            self.recorder.on_command(&cmd);
            self.plant.hold(cmd.u_v, cmd.seq, t_s, dt_s);
        }
        let mut last = self.plant.state(steps, self.scenario.t_of_step(steps));
        last.flags |= flags::END_OF_RUN;
        self.recorder.on_state(&last);
        self.recorder.finish();
        start.elapsed().as_secs_f64()
    }

    /// The recorder, with what the run recorded.
    pub fn recorder(&self) -> &Recorder {
        &self.recorder
    }
}

/// Runs `scenario` offline; returns the recorder and the report.
pub fn simulate(scenario: &Scenario, trace_every: u64) -> (Recorder, Report) {
    let mut run = OfflineLoop::new(scenario, trace_every);
    let loop_s = run.run();
    let report = run.recorder.report("sim", loop_s);
    (run.recorder, report)
}
