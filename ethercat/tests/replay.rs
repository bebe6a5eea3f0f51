//! The regression fixture `tests/fixtures/pysoem-to-op.pcapng` (SOEM through pysoem taking the
//! drive from power-on to OP, 0x1018 by SDO, the CiA 402 walk and 100 process-data cycles in
//! lockstep, recorded by `ecat-drive-sim --capture`): every frame the master sent is replayed,
//! at its recorded time, into a fresh ESC and drive, and each answer must equal the recorded
//! one byte for byte — registers, SII words, mailbox replies, working counters, inputs.
//! No network, no root: it runs everywhere.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report

use common::config::Scenario;
use ethercat::drive::{Drive, Timing};
use ethercat::esc::Esc;
use ethercat::units::Units;

/// One packet of a pcapng file: (timestamp ns, received by the device, bytes).
type Packet = (u64, bool, Vec<u8>);

/// The enhanced packet blocks of a little-endian pcapng file with ns timestamps, with the
/// direction from their `epb_flags` option (1 inbound, 2 outbound).
fn read_pcapng(bytes: &[u8]) -> Vec<Packet> {
    let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap());
    let mut packets = Vec::new();
    let mut at = 0;
    while at + 12 <= bytes.len() {
        let (kind, len) = (u32_at(at), u32_at(at + 4) as usize);
        if kind == 6 {
            let ts = (u64::from(u32_at(at + 12)) << 32) | u64::from(u32_at(at + 16));
            let caplen = u32_at(at + 20) as usize;
            let data = bytes[at + 28..at + 28 + caplen].to_vec();
            let mut opt = at + 28 + caplen.div_ceil(4) * 4;
            let mut inbound = None;
            while opt + 4 <= at + len - 4 {
                let code = u16::from_le_bytes([bytes[opt], bytes[opt + 1]]);
                let olen = usize::from(u16::from_le_bytes([bytes[opt + 2], bytes[opt + 3]]));
                if code == 0 {
                    break;
                }
                if code == 2 {
                    inbound = Some(u32_at(opt + 4) & 0x3 == 1);
                }
                opt += 4 + olen.div_ceil(4) * 4;
            }
            packets.push((ts, inbound.expect("every packet has its direction"), data));
        }
        at += len;
    }
    packets
}

#[test]
fn the_fixture_replays_byte_for_byte() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pysoem-to-op.pcapng");
    let packets = read_pcapng(&std::fs::read(&path).expect("the fixture is in the repository"));
    assert!(packets.len() > 600, "{} packets", packets.len());
    let scenario = Scenario::builtin("paper-adaptive").unwrap();
    let mut esc = Esc::new(Drive::new(&scenario, Units::of(&scenario), Timing::Lockstep), 0);
    let t0 = packets[0].0;
    let mut lrw = 0;
    for (frames, pair) in packets.chunks(2).enumerate() {
        let [(ts, true, sent), (_, false, answer)] = pair else { panic!("packets alternate: in, out") };
        // The ESC's clock as it was: the recorded time, from an origin of 1 s.
        let now = 1_000_000_000 + (ts - t0);
        if esc.next_deadline().is_some_and(|d| now >= d) {
            esc.tick(now);
        }
        let mut frame = sent.clone();
        esc.process_frame(&mut frame, now).expect("the master's frames are well-formed");
        assert_eq!(&frame, answer, "frame {frames} (at {} µs) answered differently", (ts - t0) / 1000);
        lrw += usize::from(sent[16] == 12);
    }
    assert!(lrw >= 100, "{lrw} process-data frames");
    assert_eq!(esc.state(), ethercat::app::AlState::Init, "SOEM ends the run in INIT");
}
