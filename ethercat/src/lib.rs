//! servo-loop on a real fieldbus: an EtherCAT SubDevice (ESC) with the CiA 402 drive profile in
//! front of plant-sim's own model (`ecat-drive-sim`).
//!
//! Two halves meet at [`app::Application`]:
//! - the **ESC** ([`frame`], [`esc`], [`sii`], [`socket`]): datagrams, working counters,
//!   registers, SII EEPROM, FMMUs, SyncManagers and mailbox, the AL state machine, DC; it knows
//!   nothing of drives;
//! - the **drive** ([`coe`], [`od`], [`cia402`], [`units`], [`drive`]): CoE SDO server, the
//!   object dictionary, the CiA 402 state machine and the plant behind the process data.

pub mod app;
pub mod cia402;
pub mod coe;
pub mod drive;
pub mod esc;
pub mod frame;
pub mod master;
pub mod od;
pub mod sii;
pub mod socket;
pub mod units;
pub mod wire;
