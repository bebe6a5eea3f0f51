//! servo-loop's control laws: the PD baseline of the paper's Fig. 3 and the robust adaptive
//! deadzone compensator of eq. (13)–(21), and the [`Supervisor`] that decides, state by state,
//! what the controller answers — the one decision path of the controller process, the offline
//! runner and replay, so all compute the very same numbers.
//!
//! The laws are pure: no IPC, no clock, no allocation, no logging.
//!
//! ```
//! use common::config::Scenario;
//! use common::sample::StateSample;
//! use controller::{Reply, Supervisor};
//!
//! let scenario = Scenario::builtin("paper-adaptive")?;
//! let mut supervisor = Supervisor::new(&scenario);
//! let state = StateSample::zeroed(); // θ = 0 at t = 0, θd = 2
//! let Reply::Send(cmd) = supervisor.on_state(&state) else { panic!("a first state is answered") };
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
pub use supervisor::{ControllerCounters, Reply, Supervisor};

use common::sample::{CommandSample, Flags, StateSample, LAYOUT_VERSION};
use common::trajectory::Reference;

/// One step of the law on what it sees: the observer's `estimate` of `state`, the `reference`
/// at the state's own sim time, and the command that answers it (timestamps left 0 for the
/// caller to fill in). `adapt = false` freezes the estimates for this step.
///
/// The one place a state becomes a command; [`Supervisor::on_state`] is the one caller that
/// decides around it (the gate, the estimate, divergence and recovery), in the controller
/// process, the offline loop and replay alike.
#[inline]
pub fn respond<L: ControlLaw>(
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
