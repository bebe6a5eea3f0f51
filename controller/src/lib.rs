//! servo-loop's control laws: the PD baseline of the paper's Fig. 3 and the robust adaptive
//! deadzone compensator of eq. (13)–(21), plus the one function that turns a received state
//! into a command ([`respond`]) — shared by the offline runner and the controller process, so
//! both compute the very same numbers.
//!
//! The laws are pure: no IPC, no clock, no allocation, no logging.
//!
//! ```
//! use common::config::Scenario;
//! use common::sample::StateSample;
//! use controller::{respond, Law, Observer};
//!
//! let scenario = Scenario::builtin("paper-adaptive")?;
//! let mut law = Law::new(scenario.controller(), scenario.dt_s());
//! let mut observer = Observer::of(&scenario);
//! let state = StateSample::zeroed(); // θ = 0 at t = 0, θd = 2
//! let cmd = respond(&mut law, &mut observer, scenario.reference(), &state, true);
//! assert_eq!(cmd.e_rad, 2.0);
//! assert!(cmd.u_v > 0.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![forbid(unsafe_code)]

pub mod law;
pub mod observer;
pub mod process;
pub mod recovery;
pub mod supervisor;

pub use law::{diverged, ControlLaw, Estimates, KnownInverse, Law, LawInput, LawOutput, Pd, RobustAdaptive};
pub use observer::{Estimate, Observer};

use common::sample::{CommandSample, Flags, StateSample, LAYOUT_VERSION};
use common::trajectory::{Reference, Trajectory};

/// One control step: the observer's estimate of the state, the reference at the state's own
/// sim time, the law, and the command that answers it (timestamps left 0 for the caller to fill
/// in). `adapt = false` freezes the estimates for this step (stale or doubtful data).
#[inline]
pub fn respond<L: ControlLaw>(
    law: &mut L,
    observer: &mut Observer,
    trajectory: &Trajectory,
    state: &StateSample,
    adapt: bool,
) -> CommandSample {
    respond_with_reference(law, observer, &trajectory.at(state.t_sim_s), state, adapt)
}

/// [`respond`] on an estimate the caller already made of `state` (the supervisor decides
/// whether the law may adapt on what the law will see, not on the raw measurement).
#[inline]
pub fn respond_to<L: ControlLaw>(
    law: &mut L,
    observer: &mut Observer,
    trajectory: &Trajectory,
    state: &StateSample,
    estimate: &Estimate,
    adapt: bool,
) -> CommandSample {
    respond_on(law, observer, &trajectory.at(state.t_sim_s), state, estimate, adapt)
}

/// [`respond`] on the reference at the state's sim time the caller already evaluated (the
/// offline loop hands the same θd to its recorder, which would otherwise evaluate it again:
/// the two sines are a sixth of an offline step).
#[inline]
pub fn respond_with_reference<L: ControlLaw>(
    law: &mut L,
    observer: &mut Observer,
    reference: &Reference,
    state: &StateSample,
    adapt: bool,
) -> CommandSample {
    let estimate = observer.update(state, &law.estimates());
    respond_on(law, observer, reference, state, &estimate, adapt)
}

#[inline]
fn respond_on<L: ControlLaw>(
    law: &mut L,
    observer: &mut Observer,
    reference: &Reference,
    state: &StateSample,
    estimate: &Estimate,
    adapt: bool,
) -> CommandSample {
    let input =
        LawInput { theta_rad: estimate.theta_rad, omega_rad_s: estimate.omega_rad_s, reference: *reference };
    let out = law.step(&input, adapt);
    observer.on_output(state.seq, out.w_v);
    CommandSample {
        seq: state.seq,
        t_sim_s: state.t_sim_s,
        u_v: out.u_v,
        w_v: out.w_v,
        e_rad: out.e_rad,
        s_rad_s: out.s_rad_s,
        j_hat: out.used.j_hat,
        b_hat: out.used.b_hat,
        d_plus_hat_v: out.used.d_plus_hat_v,
        d_minus_hat_v: out.used.d_minus_hat_v,
        pd_v: out.pd_v,
        model_v: out.model_v,
        robust_v: out.robust_v,
        precomp_v: out.u_v - out.w_v,
        theta_hat_rad: estimate.theta_rad,
        omega_hat_rad_s: estimate.omega_rad_s,
        disturbance_hat_v: estimate.disturbance_v,
        t_state_rx_ns: 0,
        t_publish_ns: 0,
        layout_version: LAYOUT_VERSION,
        flags: if adapt { Flags::EMPTY } else { Flags::ADAPTATION_FROZEN },
    }
}
