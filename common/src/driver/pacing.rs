//! The lockstep driver's pacing: how far it may run ahead of its monitors, as a pure policy of
//! the progress they reported ([`Monitors::pace`]), so that it is unit-tested like the gates;
//! `wait_for_monitor` in the driver does the receiving, the waiting and the line.

use crate::timeouts::{MONITOR_LEAD_LIMIT, MONITOR_STALL_LIMIT};
use std::time::{Duration, Instant};

/// How long the driver sleeps between two looks at a lagging monitor's progress.
pub(super) const PACE_POLL: Duration = Duration::from_micros(200);

/// What the driver does before state `k`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Pace {
    /// Publish: the slowest monitor waited for is within [`MONITOR_LEAD_LIMIT`] states.
    Go,
    /// Wait and look again: it is behind, and moved within [`MONITOR_STALL_LIMIT`].
    Wait,
    /// Its progress has not moved for [`MONITOR_STALL_LIMIT`]: leave it behind (never wait for
    /// it again) and say so. `slot` is `None` when no monitor ever reported.
    LeaveBehind {
        /// Its slot, for [`Monitors::leave_behind`].
        slot: Option<usize>,
        /// The state it stopped at.
        seq: u64,
    },
    /// Every monitor that reported was left behind: none is waited for any more.
    NoneLeft,
}

/// The lockstep driver's view of its monitors' progress: one entry per progress publisher
/// (at most [`crate::service::MAX_PROGRESS_PUBLISHERS`] at once), so the run waits for the slowest live
/// monitor, not the fastest. Fixed size: no allocation in the loop.
#[derive(Debug, Default)]
pub(super) struct Monitors {
    entries: [Option<MonitorSeen>; crate::service::MAX_PROGRESS_PUBLISHERS],
}

/// What the driver knows of one monitor.
#[derive(Debug, Clone, Copy)]
struct MonitorSeen {
    /// Its progress publisher's id.
    publisher: u128,
    /// The highest state seq it has taken.
    state_seq: u64,
    /// When that last moved.
    moved: Instant,
    /// It stalled once: never waited for again.
    left_behind: bool,
}

impl Monitors {
    /// A progress report from publisher `id`. A publisher not seen before takes a free slot,
    /// or the slot of the one that moved least recently (a monitor that died and restarted).
    pub(super) fn note(&mut self, id: u128, state_seq: u64, now: Instant) {
        if let Some(seen) = self.entries.iter_mut().flatten().find(|e| e.publisher == id) {
            if state_seq > seen.state_seq {
                (seen.state_seq, seen.moved) = (state_seq, now);
            }
            return;
        }
        let slot = match self.entries.iter().position(Option::is_none) {
            Some(free) => free,
            None => {
                let oldest = self.entries.iter().enumerate().min_by_key(|(_, e)| e.map(|e| e.moved));
                oldest.map_or(0, |(i, _)| i)
            }
        };
        self.entries[slot] = Some(MonitorSeen { publisher: id, state_seq, moved: now, left_behind: false });
    }

    /// The slowest monitor still waited for, with its slot. Before any report, `None`: the run
    /// counts the monitor as at state 0.
    fn slowest(&self) -> Option<(usize, MonitorSeen)> {
        self.entries
            .iter()
            .enumerate()
            .filter_map(|(i, e)| e.filter(|e| !e.left_behind).map(|e| (i, e)))
            .min_by_key(|(_, e)| e.state_seq)
    }
}

impl Monitors {
    /// The policy: before state `k`, with the wait begun at `started`, at `now`. Before any
    /// report the driver waits (a first report says the monitor is connected: see the
    /// driver's `wait_for_monitor`), up to the stall limit from when the wait began.
    pub(super) fn pace(&self, k: u64, started: Instant, now: Instant) -> Pace {
        let (slot, seq, moved) = match self.slowest() {
            Some((slot, seen)) => (Some(slot), seen.state_seq, seen.moved.max(started)),
            None if self.entries.iter().any(Option::is_some) => return Pace::NoneLeft,
            None => (None, 0, started),
        };
        if slot.is_some() && k < seq + MONITOR_LEAD_LIMIT {
            Pace::Go
        } else if now.saturating_duration_since(moved) > MONITOR_STALL_LIMIT {
            Pace::LeaveBehind { slot, seq }
        } else {
            Pace::Wait
        }
    }

    /// The monitor in `slot` is never waited for again.
    pub(super) fn leave_behind(&mut self, slot: usize) {
        if let Some(entry) = self.entries[slot].as_mut() {
            entry.left_behind = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const STALL: Duration = MONITOR_STALL_LIMIT;
    const LEAD: u64 = MONITOR_LEAD_LIMIT;

    #[test]
    fn a_driver_within_the_lead_of_its_monitor_goes_on() {
        let t0 = Instant::now();
        let mut m = Monitors::default();
        // No report yet: wait for the first, even at state 0 (it says the monitor is connected).
        assert_eq!(m.pace(0, t0, t0), Pace::Wait);
        m.note(7, 0, t0);
        assert_eq!(m.pace(LEAD - 1, t0, t0), Pace::Go);
        assert_eq!(m.pace(LEAD, t0, t0), Pace::Wait);
        m.note(7, 100, t0);
        assert_eq!(m.pace(LEAD + 99, t0, t0), Pace::Go);
        assert_eq!(m.pace(LEAD + 100, t0, t0), Pace::Wait);
    }

    #[test]
    fn the_slowest_live_monitor_sets_the_pace() {
        let t0 = Instant::now();
        let mut m = Monitors::default();
        m.note(1, 5000, t0);
        m.note(2, 10, t0);
        assert_eq!(m.pace(LEAD + 10, t0, t0), Pace::Wait, "the slow one holds the run back");
        m.note(2, 4000, t0);
        assert_eq!(m.pace(LEAD + 10, t0, t0), Pace::Go);
        // A report that goes back is ignored.
        m.note(2, 3, t0);
        assert_eq!(m.pace(LEAD + 10, t0, t0), Pace::Go);
    }

    #[test]
    fn a_stalled_monitor_is_left_behind_and_the_other_sets_the_pace() {
        let t0 = Instant::now();
        let mut m = Monitors::default();
        m.note(1, 10, t0);
        m.note(2, 20, t0);
        let k = LEAD + 30;
        assert_eq!(m.pace(k, t0, t0 + STALL), Pace::Wait, "not yet: exactly the limit");
        let later = t0 + STALL + Duration::from_millis(1);
        let Pace::LeaveBehind { slot: Some(slot), seq: 10 } = m.pace(k, t0, later) else {
            panic!("the slowest is left behind: {:?}", m.pace(k, t0, later));
        };
        m.leave_behind(slot);
        assert!(matches!(m.pace(k, t0, later), Pace::LeaveBehind { seq: 20, .. }), "then the other");
        m.note(2, 40, later);
        assert_eq!(m.pace(k, t0, later), Pace::Go, "the live one moved on");
    }

    #[test]
    fn the_stall_is_timed_from_the_wait_not_from_an_old_report() {
        let t0 = Instant::now();
        let mut m = Monitors::default();
        m.note(1, 0, t0);
        let started = t0 + 10 * STALL;
        assert_eq!(m.pace(LEAD, started, started + STALL / 2), Pace::Wait);
    }

    #[test]
    fn without_any_report_the_monitor_is_left_behind_by_no_slot_and_when_all_are_gone_none_is_left() {
        let t0 = Instant::now();
        let m = Monitors::default();
        let later = t0 + STALL + Duration::from_millis(1);
        assert_eq!(m.pace(0, t0, t0 + STALL), Pace::Wait);
        assert_eq!(m.pace(0, t0, later), Pace::LeaveBehind { slot: None, seq: 0 });
        let mut m = Monitors::default();
        m.note(1, 0, t0);
        m.leave_behind(0);
        assert_eq!(m.pace(LEAD, t0, later), Pace::NoneLeft);
        assert_eq!(m.pace(0, t0, t0), Pace::NoneLeft, "never waited for again");
    }

    #[test]
    fn a_new_publisher_takes_the_slot_of_the_one_that_moved_least_recently() {
        let t0 = Instant::now();
        let mut m = Monitors::default();
        let n = crate::service::MAX_PROGRESS_PUBLISHERS;
        for id in 0..n {
            m.note(id as u128, 1000, t0 + Duration::from_millis(id as u64 + 1));
        }
        // Publisher 0 moved least recently: a restarted monitor (id 99) replaces it.
        m.note(99, 0, t0 + Duration::from_secs(1));
        assert!(m.entries.iter().flatten().all(|e| e.publisher != 0));
        assert_eq!(m.pace(LEAD, t0, t0), Pace::Wait, "and the new one, at 0, sets the pace");
    }
}
