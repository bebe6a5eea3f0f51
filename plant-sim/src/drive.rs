//! The emulated drive's state over the run: a test knob that puts the drive in "disabled",
//! "quick stop" or "fault" (with a CiA 402 error code) over a range of steps, so that what a
//! real drive does — drop out of "operation enabled" — can be exercised without a bus, in
//! `plant-sim` and in `servo-loop sim` alike (`--drive-disable FROM..TO`,
//! `--drive-quick-stop FROM..TO`, `--drive-fault FROM..TO:CODE`).
//!
//! Command-line flags, not a scenario key: a drive fault is an event of one run, not a
//! property of the plant, and the scenario's `[sensor]`/`[amplifier]` sections stay what the
//! physics is. `servo-loop run` passes the flags on to `plant-sim`.
//!
//! The drive's state of period k is decided at its sample: state k reports it, and a drive
//! that is not enabled puts out 0 V from that sample to the next, whatever it is told (as a
//! real disabled amplifier does).

use common::sample::DriveState;

/// One window of the schedule: steps `from..to` (`to` excluded) in `state`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveWindow {
    /// The first step in `state`.
    pub from: u64,
    /// The first step enabled again (> `from`).
    pub to: u64,
    /// Disabled, quick stop or fault (never enabled).
    pub state: DriveState,
}

impl core::fmt::Display for DriveWindow {
    /// The flag that gives this window, e.g. `--drive-fault 100..200:0x7500`.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let (from, to) = (self.from, self.to);
        match self.state {
            DriveState::Fault { error_code } => write!(f, "--drive-fault {from}..{to}:{error_code:#06x}"),
            DriveState::QuickStop => write!(f, "--drive-quick-stop {from}..{to}"),
            DriveState::Disabled | DriveState::Enabled => write!(f, "--drive-disable {from}..{to}"),
        }
    }
}

/// `FROM..TO`: two step numbers, `TO > FROM`.
fn parse_span(text: &str) -> Result<(u64, u64), String> {
    let (from, to) =
        text.split_once("..").ok_or_else(|| format!("{text:?} is not FROM..TO (step numbers)"))?;
    let step = |s: &str| s.trim().parse::<u64>().map_err(|_| format!("{s:?} is not a step number"));
    let (from, to) = (step(from)?, step(to)?);
    if to <= from {
        return Err(format!("{text:?}: TO must be above FROM (TO is the first step enabled again)"));
    }
    Ok((from, to))
}

/// `--drive-disable`'s value.
pub fn parse_disable(text: &str) -> Result<DriveWindow, String> {
    let (from, to) = parse_span(text)?;
    Ok(DriveWindow { from, to, state: DriveState::Disabled })
}

/// `--drive-quick-stop`'s value.
pub fn parse_quick_stop(text: &str) -> Result<DriveWindow, String> {
    let (from, to) = parse_span(text)?;
    Ok(DriveWindow { from, to, state: DriveState::QuickStop })
}

/// `--drive-fault`'s value: `FROM..TO:CODE`, CODE the 0x603F error code (1..=0xFFFF, decimal
/// or `0x` hex).
pub fn parse_fault(text: &str) -> Result<DriveWindow, String> {
    let (span, code) = text
        .rsplit_once(':')
        .ok_or_else(|| format!("{text:?} is not FROM..TO:CODE (CODE: the 0x603F error code)"))?;
    let (from, to) = parse_span(span)?;
    let code = code.trim();
    match parse_error_code(code) {
        Some(error_code) => Ok(DriveWindow { from, to, state: DriveState::Fault { error_code } }),
        None => {
            Err(format!("CODE {code:?} must be 1..=0xFFFF (0 means no error: a fault always has a code)"))
        }
    }
}

/// A CiA 402 error code (0x603F) as a user writes it: decimal or `0x` hex, 1..=0xFFFF (0 means
/// no error); `None` otherwise.
pub fn parse_error_code(text: &str) -> Option<u16> {
    let parsed = match text.strip_prefix("0x").or_else(|| text.strip_prefix("0X")) {
        Some(hex) => u16::from_str_radix(hex, 16),
        None => text.parse::<u16>(),
    };
    parsed.ok().filter(|&code| code != 0)
}

/// The drive's state step by step: enabled but in its windows.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DriveSchedule {
    /// Sorted by `from`, none overlapping.
    windows: Vec<DriveWindow>,
}

/// Two windows of the schedule share a step.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{first} and {second} overlap: the drive is in one state at a time")]
pub struct OverlappingWindows {
    /// The earlier window.
    pub first: DriveWindow,
    /// The one that starts inside it.
    pub second: DriveWindow,
}

impl DriveSchedule {
    /// Always enabled (no knob given).
    pub const fn enabled() -> Self {
        Self { windows: Vec::new() }
    }

    /// The schedule of these windows, in any order; refused when two share a step.
    pub fn new(mut windows: Vec<DriveWindow>) -> Result<Self, OverlappingWindows> {
        windows.sort_by_key(|w| (w.from, w.to));
        if let Some(pair) = windows.windows(2).find(|p| p[1].from < p[0].to) {
            return Err(OverlappingWindows { first: pair[0], second: pair[1] });
        }
        Ok(Self { windows })
    }

    /// The drive's state at step `seq`. No allocation (a few windows, scanned).
    #[inline]
    pub fn at(&self, seq: u64) -> DriveState {
        self.windows.iter().find(|w| (w.from..w.to).contains(&seq)).map_or(DriveState::Enabled, |w| w.state)
    }

    /// Whether the drive is enabled throughout.
    pub fn is_always_enabled(&self) -> bool {
        self.windows.is_empty()
    }

    /// The windows, sorted.
    pub fn windows(&self) -> &[DriveWindow] {
        &self.windows
    }
}

/// The knob's flags, for `plant-sim` and `servo-loop sim`/`run` (each repeatable).
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct DriveArgs {
    /// Test knob: the emulated drive is disabled (0 V whatever the command) over steps
    /// FROM..TO (TO excluded, the first step enabled again). Repeatable.
    #[arg(long, value_name = "FROM..TO", value_parser = parse_disable)]
    pub drive_disable: Vec<DriveWindow>,
    /// Test knob: the emulated drive is in quick stop (0 V) over steps FROM..TO. Repeatable.
    #[arg(long, value_name = "FROM..TO", value_parser = parse_quick_stop)]
    pub drive_quick_stop: Vec<DriveWindow>,
    /// Test knob: the emulated drive is in fault with CiA 402 error code CODE (0x603F, e.g.
    /// 0x7500) over steps FROM..TO; at TO it is reset and enabled again. Repeatable.
    #[arg(long, value_name = "FROM..TO:CODE", value_parser = parse_fault)]
    pub drive_fault: Vec<DriveWindow>,
}

impl DriveArgs {
    /// The schedule the flags give (refused when two windows overlap).
    pub fn schedule(&self) -> Result<DriveSchedule, OverlappingWindows> {
        DriveSchedule::new(self.windows().collect())
    }

    /// Every window given, in flag order.
    pub fn windows(&self) -> impl Iterator<Item = DriveWindow> + '_ {
        self.drive_disable.iter().chain(&self.drive_quick_stop).chain(&self.drive_fault).copied()
    }

    /// The flags again, as words of a command line (`run` passes them on to `plant-sim`).
    pub fn to_args(&self) -> Vec<String> {
        self.windows()
            .flat_map(|w| {
                let flag = w.to_string();
                let (name, value) = flag
                    .split_once(' ')
                    .map_or((flag.clone(), String::new()), |(n, v)| (n.to_owned(), v.to_owned()));
                [name, value]
            })
            .collect()
    }

    /// Whether no window was given.
    pub fn is_empty(&self) -> bool {
        self.windows().next().is_none()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_parse_into_windows_and_back() {
        let fault = parse_fault("100..200:0x7500").expect("valid");
        assert_eq!(
            fault,
            DriveWindow { from: 100, to: 200, state: DriveState::Fault { error_code: 0x7500 } }
        );
        assert_eq!(parse_fault("1..2:29952"), Ok(fault).map(|w| DriveWindow { from: 1, to: 2, ..w }));
        assert_eq!(parse_disable("5..6").map(|w| w.state), Ok(DriveState::Disabled));
        for bad in ["5", "6..5", "5..5", "a..6", "5..-1"] {
            assert!(parse_disable(bad).is_err(), "{bad}");
        }
        for bad in ["1..2", "1..2:0", "1..2:0x10000", "1..2:x"] {
            assert!(parse_fault(bad).is_err(), "{bad}");
        }
        let args = DriveArgs {
            drive_disable: vec![parse_disable("10..20").expect("valid")],
            drive_quick_stop: vec![],
            drive_fault: vec![fault],
        };
        assert_eq!(args.to_args(), ["--drive-disable", "10..20", "--drive-fault", "100..200:0x7500"]);
    }

    #[test]
    fn the_schedule_says_each_steps_state_and_refuses_overlaps() {
        let s = DriveSchedule::new(vec![
            parse_fault("100..200:0x7500").expect("valid"),
            parse_quick_stop("10..20").expect("valid"),
        ])
        .expect("apart");
        assert_eq!(s.at(9), DriveState::Enabled);
        assert_eq!(s.at(10), DriveState::QuickStop);
        assert_eq!(s.at(19), DriveState::QuickStop);
        assert_eq!(s.at(20), DriveState::Enabled);
        assert_eq!(s.at(150), DriveState::Fault { error_code: 0x7500 });
        assert_eq!(s.at(200), DriveState::Enabled);
        let err = DriveSchedule::new(vec![
            parse_disable("10..20").expect("valid"),
            parse_disable("19..30").expect("valid"),
        ])
        .expect_err("they share step 19");
        assert_eq!(
            err.to_string(),
            "--drive-disable 10..20 and --drive-disable 19..30 overlap: the drive is in one state at a time"
        );
        assert!(DriveSchedule::new(vec![
            parse_disable("10..20").expect("valid"),
            parse_disable("20..30").expect("valid")
        ])
        .is_ok());
    }
}
