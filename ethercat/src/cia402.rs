//! The CiA 402 (IEC 61800-7-201) drive state machine, both sides, as pure functions:
//! - the drive's: [`step`] (state, controlword, fault event) → the new state and the
//!   transition taken, and [`statusword`] of a state;
//! - the master's: [`master_controlword`] (statusword, last controlword) → the controlword that
//!   walks a drive to "operation enabled", through fault reset and out of quick stop.
//!
//! The drive's quick stop behaves as quick stop option codes 5–8 ("stay in quick stop active"):
//! in CST the quick stop reaction is torque off at once, then the drive waits in quick stop
//! active for "enable operation" (transition 16) or "disable voltage" (transition 12).
//! A fault reaction (torque off) takes one evaluation; the next one enters fault
//! (transition 14).

/// The states of CiA 402 Fig. "state machine".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// Not ready to switch on (power-up self test).
    NotReadyToSwitchOn,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on.
    SwitchedOn,
    /// Operation enabled: the one state where torque is applied.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

/// Every state, for tables.
pub const STATES: [State; 8] = [
    State::NotReadyToSwitchOn,
    State::SwitchOnDisabled,
    State::ReadyToSwitchOn,
    State::SwitchedOn,
    State::OperationEnabled,
    State::QuickStopActive,
    State::FaultReactionActive,
    State::Fault,
];

/// Controlword bits.
pub mod cw {
    /// Bit 0: switch on.
    pub const SWITCH_ON: u16 = 1 << 0;
    /// Bit 1: enable voltage.
    pub const ENABLE_VOLTAGE: u16 = 1 << 1;
    /// Bit 2: quick stop (active low).
    pub const QUICK_STOP: u16 = 1 << 2;
    /// Bit 3: enable operation.
    pub const ENABLE_OPERATION: u16 = 1 << 3;
    /// Bit 7: fault reset (rising edge).
    pub const FAULT_RESET: u16 = 1 << 7;
    /// "Shutdown": 0xxx x110.
    pub const SHUTDOWN: u16 = 0x0006;
    /// "Switch on": 0xxx 0111.
    pub const SWITCH_ON_CMD: u16 = 0x0007;
    /// "Enable operation" (also "switch on + enable operation"): 0xxx 1111.
    pub const ENABLE_OPERATION_CMD: u16 = 0x000F;
    /// "Disable voltage": 0xxx xx0x.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// "Quick stop": 0xxx x01x.
    pub const QUICK_STOP_CMD: u16 = 0x0002;
}

/// Statusword bits.
pub mod sw {
    /// Bit 0: ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    /// Bit 1: switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Bit 2: operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Bit 3: fault.
    pub const FAULT: u16 = 1 << 3;
    /// Bit 4: voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Bit 5: quick stop (active low).
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Bit 6: switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Bit 9: remote (the controlword is obeyed).
    pub const REMOTE: u16 = 1 << 9;
    /// Bit 12 in CST: the drive follows the target torque.
    pub const FOLLOWS_COMMAND: u16 = 1 << 12;
}

/// The commands a controlword decodes to (CiA 402 Table "command coding").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Shutdown.
    Shutdown,
    /// Switch on (from "operation enabled": disable operation).
    SwitchOn,
    /// Enable operation (from "ready to switch on": switch on + enable operation).
    EnableOperation,
    /// Disable voltage.
    DisableVoltage,
    /// Quick stop.
    QuickStop,
    /// Fault reset held (bit 7 set): no other command is obeyed while it is.
    FaultReset,
}

/// The command `controlword` codes.
pub const fn command(controlword: u16) -> Command {
    if controlword & cw::FAULT_RESET != 0 {
        Command::FaultReset
    } else if controlword & cw::ENABLE_VOLTAGE == 0 {
        Command::DisableVoltage
    } else if controlword & cw::QUICK_STOP == 0 {
        Command::QuickStop
    } else if controlword & cw::SWITCH_ON == 0 {
        Command::Shutdown
    } else if controlword & cw::ENABLE_OPERATION == 0 {
        Command::SwitchOn
    } else {
        Command::EnableOperation
    }
}

/// What one evaluation of the drive's state machine did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    /// The state now.
    pub state: State,
    /// The transition taken (CiA 402 numbering, 0–16), `None` if the state held. "Switch on +
    /// enable operation" from ready to switch on takes 3 then 4: reported as 4.
    pub transition: Option<u8>,
}

/// One evaluation of the drive's state machine: in `state`, with `controlword` now and
/// `previous` the controlword of the evaluation before (fault reset acts on bit 7's rising
/// edge), and `fault` whether a fault is present (an error the drive detected and still holds:
/// it enters fault reaction from any state, and a fault reset does nothing while it lasts).
pub const fn step(state: State, controlword: u16, previous: u16, fault: bool) -> Step {
    use State::*;
    const fn to(state: State, t: u8) -> Step {
        Step { state, transition: Some(t) }
    }
    let stay = Step { state, transition: None };
    if fault && !matches!(state, FaultReactionActive | Fault) {
        return to(FaultReactionActive, 13);
    }
    let reset_edge = controlword & cw::FAULT_RESET != 0 && previous & cw::FAULT_RESET == 0;
    match (state, command(controlword)) {
        (NotReadyToSwitchOn, _) => to(SwitchOnDisabled, 1),
        (FaultReactionActive, _) => to(Fault, 14),
        (Fault, _) if reset_edge && !fault => to(SwitchOnDisabled, 15),
        (Fault, _) => stay,
        (_, Command::FaultReset) => stay,
        (SwitchOnDisabled, Command::Shutdown) => to(ReadyToSwitchOn, 2),
        (SwitchOnDisabled, _) => stay,
        (ReadyToSwitchOn, Command::SwitchOn) => to(SwitchedOn, 3),
        (ReadyToSwitchOn, Command::EnableOperation) => to(OperationEnabled, 4),
        (ReadyToSwitchOn, Command::DisableVoltage | Command::QuickStop) => to(SwitchOnDisabled, 7),
        (ReadyToSwitchOn, _) => stay,
        (SwitchedOn, Command::EnableOperation) => to(OperationEnabled, 4),
        (SwitchedOn, Command::Shutdown) => to(ReadyToSwitchOn, 6),
        (SwitchedOn, Command::DisableVoltage | Command::QuickStop) => to(SwitchOnDisabled, 10),
        (SwitchedOn, _) => stay,
        (OperationEnabled, Command::SwitchOn) => to(SwitchedOn, 5),
        (OperationEnabled, Command::Shutdown) => to(ReadyToSwitchOn, 8),
        (OperationEnabled, Command::DisableVoltage) => to(SwitchOnDisabled, 9),
        (OperationEnabled, Command::QuickStop) => to(QuickStopActive, 11),
        (OperationEnabled, _) => stay,
        (QuickStopActive, Command::DisableVoltage) => to(SwitchOnDisabled, 12),
        (QuickStopActive, Command::EnableOperation) => to(OperationEnabled, 16),
        (QuickStopActive, _) => stay,
    }
}

/// The statusword of `state` (bits 0–6, voltage enabled and remote; bit 12 when the drive
/// follows the target torque: operation enabled in CST, `cst`).
pub const fn statusword(state: State, cst: bool) -> u16 {
    use State::*;
    let bits = match state {
        NotReadyToSwitchOn => 0,
        SwitchOnDisabled => sw::SWITCH_ON_DISABLED,
        ReadyToSwitchOn => sw::QUICK_STOP | sw::READY_TO_SWITCH_ON,
        SwitchedOn => sw::QUICK_STOP | sw::SWITCHED_ON | sw::READY_TO_SWITCH_ON,
        OperationEnabled => sw::QUICK_STOP | sw::OPERATION_ENABLED | sw::SWITCHED_ON | sw::READY_TO_SWITCH_ON,
        QuickStopActive => sw::OPERATION_ENABLED | sw::SWITCHED_ON | sw::READY_TO_SWITCH_ON,
        FaultReactionActive => sw::FAULT | sw::OPERATION_ENABLED | sw::SWITCHED_ON | sw::READY_TO_SWITCH_ON,
        Fault => sw::FAULT,
    };
    let voltage = if matches!(state, NotReadyToSwitchOn) { 0 } else { sw::VOLTAGE_ENABLED | sw::REMOTE };
    let follows = if matches!(state, OperationEnabled) && cst { sw::FOLLOWS_COMMAND } else { 0 };
    bits | voltage | follows
}

/// The state a statusword shows (CiA 402 Table "state coding": bits 0–3, 5, 6).
pub const fn state_of(statusword: u16) -> State {
    use State::*;
    match (statusword & 0x4F, statusword & 0x6F) {
        (0x00, _) => NotReadyToSwitchOn,
        (0x40, _) => SwitchOnDisabled,
        (0x0F, _) => FaultReactionActive,
        (0x08, _) => Fault,
        (_, 0x21) => ReadyToSwitchOn,
        (_, 0x23) => SwitchedOn,
        (_, 0x27) => OperationEnabled,
        (_, 0x07) => QuickStopActive,
        // Not a state of the table (a drive's bug): treat as fault, the safe reading.
        _ => Fault,
    }
}

/// The master's side: the controlword to send when the drive shows `statusword`, `previous`
/// being the controlword sent last, to bring it to "operation enabled" and keep it there.
///
/// Fault: bit 7 alternates (0, then 1) so that every other cycle is a rising edge. Quick stop
/// active: "disable voltage" (transition 12: a way out for every quick stop option code; then
/// the ordinary walk). Fault reaction active and not ready: wait with 0.
pub const fn master_controlword(statusword: u16, previous: u16) -> u16 {
    use State::*;
    match state_of(statusword) {
        NotReadyToSwitchOn | FaultReactionActive | QuickStopActive => cw::DISABLE_VOLTAGE,
        Fault if previous & cw::FAULT_RESET == 0 => cw::FAULT_RESET,
        Fault => cw::DISABLE_VOLTAGE,
        SwitchOnDisabled => cw::SHUTDOWN,
        ReadyToSwitchOn => cw::SWITCH_ON_CMD,
        SwitchedOn | OperationEnabled => cw::ENABLE_OPERATION_CMD,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use State::*;

    const SD: u16 = cw::SHUTDOWN;
    const SO: u16 = cw::SWITCH_ON_CMD;
    const EO: u16 = cw::ENABLE_OPERATION_CMD;
    const DV: u16 = cw::DISABLE_VOLTAGE;
    const QS: u16 = cw::QUICK_STOP_CMD;

    /// Transitions 1–16 of CiA 402, one row each (transition 0 is power-up: the drive starts
    /// in not ready to switch on, see the drive's own test).
    #[test]
    fn every_transition_of_the_table() {
        let table: &[(State, u16, u16, bool, State, u8)] = &[
            (NotReadyToSwitchOn, DV, DV, false, SwitchOnDisabled, 1),
            (SwitchOnDisabled, SD, DV, false, ReadyToSwitchOn, 2),
            (ReadyToSwitchOn, SO, SD, false, SwitchedOn, 3),
            (SwitchedOn, EO, SO, false, OperationEnabled, 4),
            (ReadyToSwitchOn, EO, SD, false, OperationEnabled, 4),
            (OperationEnabled, SO, EO, false, SwitchedOn, 5),
            (SwitchedOn, SD, SO, false, ReadyToSwitchOn, 6),
            (ReadyToSwitchOn, DV, SD, false, SwitchOnDisabled, 7),
            (ReadyToSwitchOn, QS, SD, false, SwitchOnDisabled, 7),
            (OperationEnabled, SD, EO, false, ReadyToSwitchOn, 8),
            (OperationEnabled, DV, EO, false, SwitchOnDisabled, 9),
            (SwitchedOn, DV, SO, false, SwitchOnDisabled, 10),
            (SwitchedOn, QS, SO, false, SwitchOnDisabled, 10),
            (OperationEnabled, QS, EO, false, QuickStopActive, 11),
            (QuickStopActive, DV, QS, false, SwitchOnDisabled, 12),
            (OperationEnabled, EO, EO, true, FaultReactionActive, 13),
            (SwitchOnDisabled, DV, DV, true, FaultReactionActive, 13),
            (QuickStopActive, QS, QS, true, FaultReactionActive, 13),
            (NotReadyToSwitchOn, DV, DV, true, FaultReactionActive, 13),
            (FaultReactionActive, EO, EO, true, Fault, 14),
            (FaultReactionActive, EO, EO, false, Fault, 14),
            (Fault, cw::FAULT_RESET, DV, false, SwitchOnDisabled, 15),
            (QuickStopActive, EO, QS, false, OperationEnabled, 16),
        ];
        for &(from, word, previous, fault, to, t) in table {
            let s = step(from, word, previous, fault);
            assert_eq!(s, Step { state: to, transition: Some(t) }, "{from:?} cw {word:#06x} fault {fault}");
        }
    }

    #[test]
    fn what_holds_a_state() {
        let table: &[(State, u16, u16, bool)] = &[
            (SwitchOnDisabled, SO, DV, false),
            (SwitchOnDisabled, EO, DV, false),
            (SwitchOnDisabled, QS, DV, false),
            (ReadyToSwitchOn, SD, SD, false),
            (SwitchedOn, SO, SO, false),
            (OperationEnabled, EO, EO, false),
            (QuickStopActive, QS, QS, false),
            (QuickStopActive, SD, QS, false),
            // Fault reset without a rising edge, or while the fault lasts.
            (Fault, cw::FAULT_RESET, cw::FAULT_RESET, false),
            (Fault, cw::FAULT_RESET, DV, true),
            (Fault, EO, DV, false),
            // Bit 7 high outside fault: nothing else is obeyed.
            (OperationEnabled, cw::FAULT_RESET | SD, EO, false),
            (SwitchOnDisabled, cw::FAULT_RESET | SD, DV, false),
        ];
        for &(from, word, previous, fault) in table {
            let s = step(from, word, previous, fault);
            assert_eq!(s, Step { state: from, transition: None }, "{from:?} cw {word:#06x}");
        }
    }

    #[test]
    fn statusword_and_state_coding_agree() {
        for state in STATES {
            for cst in [false, true] {
                assert_eq!(state_of(statusword(state, cst)), state, "{state:?}");
            }
        }
        assert_eq!(statusword(SwitchOnDisabled, true), 0x0250);
        assert_eq!(statusword(OperationEnabled, true), 0x1237);
        assert_eq!(statusword(OperationEnabled, false), 0x0237);
        assert_eq!(statusword(Fault, true), 0x0218);
        assert_eq!(statusword(QuickStopActive, true), 0x0217);
    }

    /// The master's function against the drive's: from every state, with or without a fault
    /// that clears after a while, operation enabled within 8 evaluations of the fault being
    /// gone, and it stays there.
    #[test]
    fn the_master_walks_every_state_to_operation_enabled() {
        for start in STATES {
            for fault_cycles in [0usize, 1, 3] {
                let (mut state, mut word) = (start, 0u16);
                let mut reached = None;
                for k in 0..40 {
                    let fault = k < fault_cycles;
                    let previous = word;
                    word = master_controlword(statusword(state, true), previous);
                    state = step(state, word, previous, fault).state;
                    if state == OperationEnabled && reached.is_none() {
                        reached = Some(k);
                    }
                    if reached.is_some() {
                        assert_eq!(state, OperationEnabled, "{start:?}: left at {k}");
                    }
                }
                let k = reached.unwrap_or_else(|| panic!("{start:?}, fault {fault_cycles}: never enabled"));
                assert!(k < fault_cycles + 8, "{start:?}, fault {fault_cycles}: {k} evaluations");
            }
        }
    }

    #[test]
    fn the_master_alternates_fault_reset_for_an_edge() {
        let fault = statusword(Fault, true);
        assert_eq!(master_controlword(fault, 0), cw::FAULT_RESET);
        assert_eq!(master_controlword(fault, cw::FAULT_RESET), 0);
        assert_eq!(master_controlword(statusword(QuickStopActive, true), EO), DV);
        assert_eq!(master_controlword(statusword(OperationEnabled, true), EO), EO);
    }
}
