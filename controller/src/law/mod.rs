//! The control laws. One step, in the order of docs/paper-notes.md: error metric, boundary layer,
//! control output with the estimates of this step, then the forward-Euler update of the
//! estimates, first used at the next step.

mod adaptive;
mod known_inverse;
mod pd;

pub use adaptive::{project_step, RobustAdaptive};
pub use known_inverse::KnownInverse;
pub use pd::Pd;

use common::config::{ControllerConfig, LawKind};
use common::trajectory::Reference;

/// What a law sees at one step: the measured state and the reference at the state's time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawInput {
    /// θ (rad).
    pub theta_rad: f64,
    /// θ̇ (rad/s).
    pub omega_rad_s: f64,
    /// θd, θ̇d, θ̈d at the same instant.
    pub reference: Reference,
}

/// The online estimates Ĵ, B̂, d̂₊, d̂₋.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Estimates {
    /// Ĵ (V·s²/rad).
    pub j_hat: f64,
    /// B̂ (V·s/rad).
    pub b_hat: f64,
    /// d̂₊ (V).
    pub d_plus_hat_v: f64,
    /// d̂₋ (V).
    pub d_minus_hat_v: f64,
}

/// A law's output at one step, every term of `w` apart so a monitor can show what does the work.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    /// The amplifier command u (V).
    pub u_v: f64,
    /// w = pd + model + robust (V).
    pub w_v: f64,
    /// e = θd − θ (rad).
    pub e_rad: f64,
    /// s = ė + λe (rad/s).
    pub s_rad_s: f64,
    /// k_d·s (V).
    pub pd_v: f64,
    /// Ĵ(θ̈d + λė) + B̂·θ̇ (V).
    pub model_v: f64,
    /// k*·sat(s/Φ) (V).
    pub robust_v: f64,
    /// The estimates used at this step (before this step's update).
    pub used: Estimates,
}

/// A control law stepped once per sample.
pub trait ControlLaw {
    /// One step; `adapt = false` leaves the estimates unchanged.
    fn step(&mut self, input: &LawInput, adapt: bool) -> LawOutput;
    /// The current estimates (those the next step will use).
    fn estimates(&self) -> Estimates;
    /// Starts the estimates again from their initial values (after the law diverged).
    fn reset(&mut self);
}

/// Whether a step's command or the estimates it leaves are not finite: the law has diverged
/// (the paper's forward-Euler d̂ law does while |s_Δ| > 2/(dt·Γ·k), docs/paper-notes.md #1), and a
/// controller must neither send nor keep them.
#[inline]
pub fn diverged(u_v: f64, next: &Estimates) -> bool {
    !(u_v.is_finite()
        && next.j_hat.is_finite()
        && next.b_hat.is_finite()
        && next.d_plus_hat_v.is_finite()
        && next.d_minus_hat_v.is_finite())
}

/// The law a scenario selects, without dynamic dispatch.
#[derive(Debug, Clone)]
pub enum Law {
    /// The Fig. 3 baseline.
    Pd(Pd),
    /// The paper's controller.
    Adaptive(RobustAdaptive),
}

impl Law {
    /// The law of `[controller]`, stepping every `dt_s`.
    pub fn new(config: &ControllerConfig, dt_s: f64) -> Self {
        match config.law {
            LawKind::Pd => Self::Pd(Pd::new(config)),
            LawKind::Adaptive => Self::Adaptive(RobustAdaptive::new(config, dt_s)),
        }
    }
}

impl ControlLaw for Law {
    #[inline]
    fn step(&mut self, input: &LawInput, adapt: bool) -> LawOutput {
        match self {
            Self::Pd(l) => l.step(input, adapt),
            Self::Adaptive(l) => l.step(input, adapt),
        }
    }

    fn estimates(&self) -> Estimates {
        match self {
            Self::Pd(l) => l.estimates(),
            Self::Adaptive(l) => l.estimates(),
        }
    }

    fn reset(&mut self) {
        match self {
            Self::Pd(l) => l.reset(),
            Self::Adaptive(l) => l.reset(),
        }
    }
}
