//! The judge of `servo-loop conform` (**contract**): given what a run recorded (the states
//! seen, the commands sent) and the profile it was driven through, which rule of the driver
//! contract (`docs/driver-contract.md`) held. Pure functions, no IPC and no clock: the
//! launcher (`servo-loop/src/conform/`) starts the driver, drives it and prints the report;
//! the verdicts live here, beside the rules they judge.
//!
//! - [`profile`]: the command profile, in driver periods (`Profile`, `FOLLOW_V`, `RESUME_V`,
//!   `INVALID`).
//! - [`record`]: what a run recorded (`Record`, `Seen`, `Sent`).
//! - [`judge`]: the realtime verdicts (`analyse`), and what both modes share.
//! - [`lockstep`]: the lockstep verdicts.
//! - [`report`]: the verdict types (`Verdict`, `CheckResult`, `CHECKS`, `ConformReport`).

pub mod judge;
pub mod lockstep;
pub mod profile;
pub mod record;
pub mod report;
