//! Every timeout and limit of the loop's contract, in one place (**contract**:
//! docs/driver-contract.md, "Timeouts and limits", lists each; a test checks the table and the
//! Python driver's copies against these).
//!
//! They are chosen to nest: a lockstep driver may legitimately pause between two states for up
//! to [`MONITOR_STALL_LIMIT`] (waiting for a slow monitor), so the controller's lockstep
//! stale-state limit [`LOCKSTEP_STATE_TIMEOUT`] is longer than that, and the driver's own give-up
//! [`LOCKSTEP_ANSWER_TIMEOUT`] is longer still. In realtime the limits are periods, not seconds:
//! `loop.watchdog_periods` of the scenario on both sides.

use std::time::Duration;

/// Lockstep driver: no answer to the state it published for this long means the controller is
/// gone: zero volts, an `END_OF_RUN` state, exit code 1.
pub const LOCKSTEP_ANSWER_TIMEOUT: Duration = Duration::from_secs(5);

/// Lockstep controller: no new state for this long means the driver is gone or hung: one safe
/// command flagged `STALE_STATE`, then a look once a period until states return. Longer than
/// [`MONITOR_STALL_LIMIT`], the longest pause of a correct lockstep driver.
pub const LOCKSTEP_STATE_TIMEOUT: Duration = Duration::from_secs(3);

/// Lockstep driver: a monitor whose progress has not moved for this long is left out of the
/// reckoning for the rest of the run (with a warning), never waited for again.
pub const MONITOR_STALL_LIMIT: Duration = Duration::from_secs(2);

/// Lockstep driver: how far (states) it may run ahead of the monitor's progress before it waits.
pub const MONITOR_LEAD_LIMIT: u64 = 4096;

/// Lockstep driver: how often (states) it reads the monitor's progress.
pub const PROGRESS_CHECK_EVERY: u64 = 512;

/// Every process: the default of `--start-timeout`, how long to wait for the peers (s).
pub const DEFAULT_START_TIMEOUT_S: f64 = 60.0;

/// Realtime driver: its last look for a period's answer is `1 / LAST_LOOK_DIVISOR` of a period
/// before the next deadline; a command published before then is applied in its period.
pub const LAST_LOOK_DIVISOR: u64 = 10;

/// Realtime driver: its first deadline is this many periods after the handshake, so the first
/// state is not published in the middle of the peers' last set-up.
pub const REALTIME_START_PERIODS: u64 = 10;

/// Monitor: after a stop request (SIGINT/SIGTERM), how long it keeps recording while it waits
/// for the driver's `END_OF_RUN` state, stopped by the same signal. Well within
/// [`ORPHAN_EXIT_LIMIT`].
pub const MONITOR_STOP_GRACE: Duration = Duration::from_millis(500);

/// Every loop process: a launcher's child whose launcher has died gets SIGTERM, and must be gone
/// (driver at 0 V, monitor's report written) within this long.
pub const ORPHAN_EXIT_LIMIT: Duration = Duration::from_secs(1);

const _: () = assert!(LOCKSTEP_STATE_TIMEOUT.as_nanos() > MONITOR_STALL_LIMIT.as_nanos());
const _: () = assert!(ORPHAN_EXIT_LIMIT.as_nanos() > MONITOR_STOP_GRACE.as_nanos());
const _: () = assert!(LOCKSTEP_ANSWER_TIMEOUT.as_nanos() > LOCKSTEP_STATE_TIMEOUT.as_nanos());
