//! The contract every servo-loop process shares: the samples, the service names, the scenario
//! config, the reference trajectory, the deadzone maths (eq. 1–4 of the seed paper) and the
//! real-time helpers.
//!
//! Nothing here knows a control law or plant physics; those live in `controller` and `plant-sim`.

pub mod alloc_count;
pub mod child;
pub mod cli;
pub mod config;
pub mod conform;
pub mod deadzone;
pub mod driver;
pub mod exit;
pub mod gate;
pub mod orphan;
pub mod role;
pub mod rt;
pub mod sample;
pub mod service;
pub mod status;
pub mod stop;
pub mod timeouts;
pub mod trajectory;
pub mod validate;
