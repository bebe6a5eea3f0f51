//! No allocation per frame: the regression fixture's frames (start-up, SDO, the CiA 402 walk,
//! 100 process-data cycles) go through a fresh ESC and drive, and the counting allocator
//! counts nothing on the frames' thread from the first frame to the last (the harness
//! allocates on threads of its own meanwhile).
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::config::Scenario;
use ethercat::drive::{Drive, Timing};
use ethercat::esc::Esc;
use ethercat::units::Units;

#[global_allocator]
static ALLOC: common::alloc_count::CountingAllocator = common::alloc_count::CountingAllocator;

/// The master's frames of the fixture (inbound packets of the pcapng), in order.
fn master_frames() -> Vec<(u64, Vec<u8>)> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pysoem-to-op.pcapng");
    let bytes = std::fs::read(path).unwrap();
    let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap());
    let (mut at, mut frames) = (0, Vec::new());
    while at + 12 <= bytes.len() {
        let (kind, len) = (u32_at(at), u32_at(at + 4) as usize);
        if kind == 6 {
            let ts = (u64::from(u32_at(at + 12)) << 32) | u64::from(u32_at(at + 16));
            let caplen = u32_at(at + 20) as usize;
            // epb_flags is the first option: inbound = 1.
            let flags = u32_at(at + 28 + caplen.div_ceil(4) * 4 + 4);
            if flags & 3 == 1 {
                frames.push((ts, bytes[at + 28..at + 28 + caplen].to_vec()));
            }
        }
        at += len;
    }
    frames
}

#[test]
fn a_frame_allocates_nothing() {
    let frames = master_frames();
    let mut buffers: Vec<Vec<u8>> = frames.iter().map(|(_, f)| f.clone()).collect();
    let s = Scenario::builtin("paper-adaptive").unwrap();
    let mut esc = Esc::new(Drive::new(&s, Units::of(&s), Timing::Lockstep), 0);
    let t0 = frames[0].0;
    let before = common::alloc_count::thread_allocations();
    for ((ts, _), buf) in frames.iter().zip(buffers.iter_mut()) {
        let now = 1_000_000_000 + (ts - t0);
        esc.tick(now);
        esc.process_frame(buf, now).unwrap();
    }
    let after = common::alloc_count::thread_allocations();
    assert!(esc.counters().outputs >= 100 && esc.counters().mailboxes > 10, "{:?}", esc.counters());
    assert_eq!(after - before, 0, "allocations while {} frames were processed", frames.len());
}
