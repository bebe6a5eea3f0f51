//! `conform --mode lockstep`, the drive: conform answers every state at once, except the
//! answers it holds back (a driver that does not wait shows itself by publishing meanwhile),
//! then stops answering altogether and waits for the driver to give up. The lockstep rules and
//! their verdicts are `crate::conform::judge::lockstep`.

use super::plan::ConformPlan;
use super::process::DriverProcess;
use super::run::{answer, note, Idle, Ports};
use super::ConformRunError;
use crate::conform::judge::lockstep::{Ending, Hold, LockstepRecord, HOLD_AT, HOLD_BACK};
use crate::conform::judge::record::{Record, Seen};
use common::rt::monotonic_ns;
use std::time::{Duration, Instant};

/// The contract's lockstep timeout: no answer for this long and the controller is gone.
pub use common::timeouts::LOCKSTEP_ANSWER_TIMEOUT as LOCKSTEP_TIMEOUT;
/// How much longer than that conform waits for the driver to give up.
const GIVE_UP_SLACK: Duration = Duration::from_secs(5);
/// How often conform tells the driver how far its monitor ports have read (states).
const PROGRESS_EVERY: u64 = 256;

/// Answers every state as the profile says, holds back the answers at [`HOLD_AT`], then stops
/// answering and waits for the driver to give up.
pub fn drive(
    plan: &ConformPlan,
    ports: &Ports,
    first: Seen,
    driver: &mut Option<DriverProcess>,
    record: &mut Record,
) -> Result<LockstepRecord, ConformRunError> {
    let base = first.state.seq;
    let total = plan.profile.total_periods();
    let mut lockstep = LockstepRecord { holds: Vec::new(), ending: Ending::NotReached, answering_ns: 0 };
    let mut next = Some(first);
    let mut holds_due = HOLD_AT.iter().peekable();
    let mut idle = Idle::new();
    loop {
        let seen = match next.take() {
            Some(s) => Some(s),
            None => ports.states.receive()?.map(|s| Seen { state: *s, rx_ns: monotonic_ns() }),
        };
        if let Some(s) = seen {
            note(record, s);
            if record.end_of_run.is_some() {
                record.cut_short.get_or_insert_with(|| "the driver ended its run".to_owned());
                return Ok(lockstep);
            }
            let offset = s.state.seq.saturating_sub(base);
            if offset >= total {
                break;
            }
            if holds_due.next_if(|&&at| offset >= at).is_some() {
                lockstep.holds.push(hold_back(ports, s.state.seq, record)?);
            }
            answer(plan, ports, &s, offset, record)?;
            if s.state.seq.is_multiple_of(PROGRESS_EVERY) {
                ports.drain_monitor()?;
                ports.progress(s.state.seq)?;
            }
            idle.received();
            continue;
        }
        if let Some(why) = idle.wait(ports, driver)? {
            record.cut_short = Some(why);
            return Ok(lockstep);
        }
    }
    // No more answers: the driver must give up.
    let stopped = Instant::now();
    lockstep.answering_ns = monotonic_ns().saturating_sub(first.rx_ns);
    lockstep.ending = loop {
        while let Some(s) = ports.states.receive()? {
            note(record, Seen { state: *s, rx_ns: monotonic_ns() });
        }
        ports.drain_monitor()?;
        let after = stopped.elapsed();
        match driver.as_mut() {
            Some(p) => {
                if let Some(status) = p.exited() {
                    break Ending::Exited { status, after };
                }
            }
            None if record.end_of_run.is_some() => break Ending::EndedAttached { after },
            None => {}
        }
        if after > LOCKSTEP_TIMEOUT + GIVE_UP_SLACK {
            break Ending::StillRunning { after };
        }
        if common::stop::requested() {
            return Err(ConformRunError::Interrupted);
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    // The END_OF_RUN state published right before the exit.
    while let Some(s) = ports.states.receive()? {
        note(record, Seen { state: *s, rx_ns: monotonic_ns() });
    }
    Ok(lockstep)
}

/// Holds the answer to `seq` back for [`HOLD_BACK`], noting what comes meanwhile.
fn hold_back(ports: &Ports, seq: u64, record: &mut Record) -> Result<Hold, ConformRunError> {
    let mut early = None;
    let from = Instant::now();
    while from.elapsed() < HOLD_BACK {
        while let Some(s) = ports.states.receive()? {
            let seen = Seen { state: *s, rx_ns: monotonic_ns() };
            note(record, seen);
            if seen.state.seq > seq && !seen.state.is_end_of_run() {
                early.get_or_insert(seen.state.seq);
            }
        }
        ports.drain_monitor()?;
        std::thread::sleep(Duration::from_micros(200));
    }
    Ok(Hold { seq, early })
}
