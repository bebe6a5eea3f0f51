//! The command profile conform drives a driver through, in driver periods (**contract** test
//! data): which command answers the state at each offset from the first, phase by phase. The
//! launcher sends it ([`Profile::command_at`]); the judge ([`super::realtime`]) knows from it what
//! each state should report.

use common::cli::Mode;
use common::sample::LAYOUT_VERSION;

/// The phases of the command profile, in driver periods.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhaseKind {
    /// 0 V while the driver settles in.
    Warm,
    /// Segment `i` of the follow profile.
    Follow(usize),
    /// No commands: the watchdog must zero the output.
    Pause,
    /// Commands again: the driver must follow them.
    Resume,
    /// Invalid commands only.
    Invalid,
    /// 0 V before SIGTERM.
    Tail,
}

/// One phase: `len` periods from `start` (offsets from the first state seen).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phase {
    /// Which.
    pub kind: PhaseKind,
    /// First period (offset).
    pub start: u64,
    /// Periods.
    pub len: u64,
}

impl Phase {
    /// One past the last period (offset).
    pub fn end(&self) -> u64 {
        self.start + self.len
    }
}

/// The voltages of the follow segments (V).
pub const FOLLOW_V: [f64; 4] = [0.5, -0.5, 0.25, -0.25];
/// The voltage after the pause (V).
pub const RESUME_V: f64 = 0.3;
/// The invalid commands, in turn: (u_v, layout_version).
pub const INVALID: [(f64, u32); 4] = [
    (f64::NAN, LAYOUT_VERSION),
    (f64::INFINITY, LAYOUT_VERSION),
    (1e6, LAYOUT_VERSION),
    (0.2, LAYOUT_VERSION + 1),
];

/// The command profile: phase lengths follow the period and the watchdog.
#[derive(Debug, Clone, PartialEq)]
pub struct Profile {
    /// The phases, back to back.
    pub phases: Vec<Phase>,
    /// `loop.watchdog_periods`.
    pub watchdog_periods: u64,
}

impl Profile {
    /// Segments of at least 100 periods and 50 ms; pauses of the watchdog limit plus 100 periods.
    /// Lockstep has no pause and no resume: its driver would wait for the missing answer.
    pub fn new(mode: Mode, dt_s: f64, watchdog_periods: u32) -> Self {
        let segment = ((0.05 / dt_s).ceil() as u64).max(100);
        let w = u64::from(watchdog_periods);
        let pause = w + 2 + 100;
        let mut phases = Vec::new();
        let mut at = 0;
        let mut push = |kind, len| {
            phases.push(Phase { kind, start: at, len });
            at += len;
        };
        push(PhaseKind::Warm, segment);
        for i in 0..FOLLOW_V.len() {
            push(PhaseKind::Follow(i), segment);
        }
        if mode == Mode::Realtime {
            push(PhaseKind::Pause, pause);
            push(PhaseKind::Resume, segment);
        }
        push(PhaseKind::Invalid, pause);
        push(PhaseKind::Tail, segment / 2);
        Self { phases, watchdog_periods: w }
    }

    /// Periods in the whole profile.
    pub fn total_periods(&self) -> u64 {
        self.phases.last().map_or(0, Phase::end)
    }

    /// The phase of `kind`.
    pub fn phase(&self, kind: PhaseKind) -> Phase {
        // Every kind is pushed by `new`; the fallback is never taken.
        self.phases.iter().copied().find(|p| p.kind == kind).unwrap_or(Phase { kind, start: 0, len: 0 })
    }

    /// The command answering the state at `offset`: (u_v, layout_version), or `None` (pause, or
    /// past the profile).
    pub fn command_at(&self, offset: u64) -> Option<(f64, u32)> {
        let phase = self.phases.iter().find(|p| offset >= p.start && offset < p.end())?;
        match phase.kind {
            PhaseKind::Warm | PhaseKind::Tail => Some((0.0, LAYOUT_VERSION)),
            PhaseKind::Follow(i) => Some((FOLLOW_V[i], LAYOUT_VERSION)),
            PhaseKind::Pause => None,
            PhaseKind::Resume => Some((RESUME_V, LAYOUT_VERSION)),
            PhaseKind::Invalid => Some(INVALID[((offset - phase.start) % INVALID.len() as u64) as usize]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_profile_covers_every_phase_in_order() {
        let p = Profile::new(Mode::Realtime, 1e-4, 3);
        assert_eq!(p.phase(PhaseKind::Warm), Phase { kind: PhaseKind::Warm, start: 0, len: 500 });
        assert_eq!(p.phase(PhaseKind::Pause).len, 105);
        assert_eq!(p.command_at(0), Some((0.0, LAYOUT_VERSION)));
        assert_eq!(p.command_at(500), Some((0.5, LAYOUT_VERSION)));
        assert_eq!(p.command_at(p.phase(PhaseKind::Pause).start), None);
        let inv = p.phase(PhaseKind::Invalid).start;
        assert!(p.command_at(inv).unwrap().0.is_nan());
        assert_eq!(p.command_at(inv + 3).unwrap().1, LAYOUT_VERSION + 1);
        assert_eq!(p.command_at(p.total_periods()), None);
        assert_eq!(Profile::new(Mode::Realtime, 1e-3, 3).phase(PhaseKind::Warm).len, 100);
    }
}
