//! The judge of `servo-loop conform` (**contract**): given what a run recorded (the states
//! seen, the commands sent) and the profile it was driven through, which rule of the driver
//! contract (`docs/driver-contract.md`) held. Pure functions, no IPC and no clock: the rest of
//! [`crate::conform`] starts the driver, drives it and prints the report. It is the launcher's,
//! not the contract crate's: a driver links `common`, and never needs to judge itself.
//!
//! - [`profile`]: the command profile, in driver periods (`Profile`, `FOLLOW_V`, `RESUME_V`,
//!   `INVALID`).
//! - [`record`]: what a run recorded (`Record`, `Seen`, `Sent`).
//! - [`realtime`]: the realtime verdicts (`analyse`), and what both modes share.
//! - [`lockstep`]: the lockstep verdicts.
//! - [`report`]: the verdict types (`Verdict`, `CheckResult`, `CHECKS`, `ConformReport`).

pub mod lockstep;
pub mod profile;
pub mod realtime;
pub mod record;
pub mod report;
