//! The servo-loop launcher: the offline runner and the paper reproduction. The `servo-loop`
//! binary is thin glue over this.

pub mod bench;
pub mod check_rt;
pub mod child;
pub mod cli;
pub mod conform;
pub(crate) mod driver_command;
pub mod faults;
pub mod identify;
pub mod ktrace;
pub(crate) mod lab;
pub mod launch;
pub mod orphan;
pub mod paper;
pub(crate) mod preflight;
pub mod replay;
pub mod scenarios;
pub mod sim;
pub mod study;
