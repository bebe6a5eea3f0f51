//! The offline step must not allocate: counted by a global allocator around the loop alone.
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used))] // tests may unwrap and expect: a panic is the failure report
#![allow(unsafe_code, reason = "a counting global allocator")]

use common::config::Scenario;
use servo_loop::sim::OfflineLoop;
use std::alloc::{GlobalAlloc, Layout, System};

struct Counting;

std::thread_local! {
    /// This thread's allocations: the test harness and the other tests allocate on their own
    /// threads meanwhile, and must not show in a loop's count.
    static MINE: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

fn count() {
    // `try_with`: a thread being torn down has no slot left, and is no test's loop.
    let _ = MINE.try_with(|n| n.set(n.get() + 1));
}

fn mine() -> u64 {
    MINE.with(std::cell::Cell::get)
}

// SAFETY: every call is forwarded to the system allocator with the caller's arguments; the
// count is a thread-local integer, which allocates nothing.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller's contract for `alloc`, passed on unchanged.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator, i.e. from `System`, with `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: `ptr` came from `System` with `layout`; the caller's contract, passed on.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_offline_loop_does_not_allocate_per_step() {
    for (name, every) in [("paper-adaptive", 1), ("paper-pd", 10), ("paper-saturated", 7)] {
        let s = Scenario::builtin(name).unwrap();
        let mut run = OfflineLoop::new(&s, every);
        let before = mine();
        run.run();
        let during = mine() - before;
        assert_eq!(during, 0, "{name}: {during} allocations in 100 000 steps");
        assert_eq!(run.recorder().steps(), 100_000);
    }
}

/// A drive in and out of its states (the knob), every transition recorded by the monitor's
/// recorder (its list reserved at start-up): still no allocation per step.
#[test]
fn the_drive_state_knob_and_its_transitions_do_not_allocate_per_step() {
    use plant_sim::drive::{parse_disable, parse_fault, parse_quick_stop, DriveSchedule};
    let s = Scenario::builtin("paper-adaptive").unwrap();
    let mut windows =
        vec![parse_fault("10000..15000:0x7500").unwrap(), parse_quick_stop("20000..20100").unwrap()];
    // More transitions than the report lists: the rest are counted only.
    windows.extend(
        (0..40).map(|i| parse_disable(&format!("{}..{}", 30_000 + 100 * i, 30_050 + 100 * i)).unwrap()),
    );
    let mut run = OfflineLoop::new(&s, 1).with_drive(DriveSchedule::new(windows).unwrap());
    let before = mine();
    run.run();
    let during = mine() - before;
    assert_eq!(during, 0, "{during} allocations in 100 000 steps");
    let d = run.recorder().report("sim", 0.0).drive_state.unwrap();
    assert_eq!((d.transitions, d.first.len()), (84, monitor::recorder::DRIVE_TRANSITIONS_KEPT));
}

#[test]
fn no_sensor_model_or_observer_allocates_per_step() {
    let base = Scenario::builtin("encoder-16k").unwrap();
    for observer in ["none", "difference", "lowpass", "kalman"] {
        let s = base
            .with_overrides(&[
                ("observer.kind", observer),
                ("observer.delay_periods", "3"),
                ("sensor.velocity", "filtered"),
                ("sensor.noise_rad", "1e-4"),
                ("sensor.delay_periods", "3"),
                ("run.duration_s", "2"),
            ])
            .unwrap();
        let mut run = OfflineLoop::new(&s, 1);
        let before = mine();
        run.run();
        let during = mine() - before;
        assert_eq!(during, 0, "observer {observer}: {during} allocations in 20 000 steps");
        assert_eq!(run.recorder().steps(), 20_000);
    }
}
