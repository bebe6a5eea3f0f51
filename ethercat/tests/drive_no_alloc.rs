//! The drive's cycle allocates nothing after start-up: outputs, inputs, Sync0, ticks, SDO
//! uploads and downloads.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::config::Scenario;
use ethercat::app::{AlState, Application};
use ethercat::cia402::master_controlword;
use ethercat::drive::{Drive, Timing};
use ethercat::units::Units;
/// The system allocator, counting: the cycle's own thread is what is counted
/// (`thread_allocations`), the test harness allocates on threads of its own meanwhile.
#[global_allocator]
static GLOBAL: common::alloc_count::CountingAllocator = common::alloc_count::CountingAllocator;

fn mine() -> u64 {
    common::alloc_count::thread_allocations()
}

#[test]
fn a_cycle_allocates_nothing_in_either_timing() {
    let s = Scenario::builtin("encoder-16k-observer").unwrap();
    for timing in [Timing::Lockstep, Timing::Realtime] {
        let mut drive = Drive::new(&s, Units::of(&s), timing);
        drive.request_state(AlState::Init, AlState::PreOp).unwrap();
        drive.request_state(AlState::PreOp, AlState::SafeOp).unwrap();
        drive.request_state(AlState::SafeOp, AlState::Op).unwrap();
        let (mut inputs, mut reply) = ([0u8; 15], [0u8; 128]);
        // An SDO upload of 0x1008 (a normal transfer) and of 0x6041 (expedited), alternating.
        let upload = |counter: u8, index: u16| {
            let i = index.to_le_bytes();
            [10, 0, 0, 0, 0, 0x03 | (counter << 4), 0x00, 0x20, 0x40, i[0], i[1], 0, 0, 0, 0, 0]
        };
        // And an expedited download of 0x6072 (max torque, its default).
        let download = [10, 0, 0, 0, 0, 0x33, 0x00, 0x20, 0x2B, 0x72, 0x60, 0, 0xFF, 0x7F, 0, 0];
        let requests = [upload(1, 0x1008), upload(2, 0x6041), download];
        let mut previous = 0u16;
        let before = mine();
        assert!(before > 0, "the counting allocator is installed (start-up allocated)");
        for k in 0..20_000u64 {
            let now = 1_000_000 + k * s.period_ns();
            drive.sync0(now);
            drive.read_inputs(&mut inputs);
            let cw = master_controlword(u16::from_le_bytes([inputs[0], inputs[1]]), previous);
            previous = cw;
            let c = cw.to_le_bytes();
            let t = ((k % 700) as i16 - 350).to_le_bytes();
            drive.write_outputs(&[c[0], c[1], 10, t[0], t[1]], true, now);
            drive.tick(now + 1000);
            if k % 10 == 0 {
                let n = drive.mailbox(&requests[(k / 10 % 3) as usize], &mut reply);
                assert!(n >= 16);
            }
        }
        let during = mine() - before;
        assert_eq!(during, 0, "{timing:?}: {during} allocations in 20 000 cycles");
        assert!(drive.record().writes == 20_000 && drive.plant().servo().theta_rad() != 0.0);
    }
}
