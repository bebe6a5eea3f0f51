//! The contract every servo-loop process shares: the samples, the service names, the scenario
//! config, the reference trajectory, the deadzone maths (eq. 1–4 of the seed paper) and the
//! real-time helpers.
//!
//! Nothing here knows a control law or plant physics; those live in `controller` and `plant-sim`.
//!
//! This is the crate a driver links, ours or a vendor's: what the launcher alone needs (the
//! conformance judge, the pre-flight check, the child-process guard) lives in the launcher.
//!
//! The runtime (services, driver kit, RT helpers, CLI, roles, signals) is the default feature
//! `runtime`; without it the model and the plain-data contract build alone, with no iceoryx2,
//! clap or libc.

#[cfg(feature = "runtime")]
pub mod alloc_count;
#[cfg(feature = "runtime")]
pub mod cli;
pub mod config;
pub mod deadzone;
pub mod driver;
pub mod exit;
pub mod gate;
#[cfg(feature = "runtime")]
pub mod ktrace;
#[cfg(feature = "runtime")]
pub mod role;
#[cfg(feature = "runtime")]
pub mod rt;
pub mod sample;
#[cfg(feature = "runtime")]
pub mod service;
#[cfg(feature = "runtime")]
pub mod status;
#[cfg(feature = "runtime")]
pub mod stop;
pub mod timeouts;
pub mod trajectory;
pub mod validate;
