//! The offline step must not allocate: counted by a global allocator around the loop alone.
#![cfg_attr(test, allow(clippy::unwrap_used))] // tests may unwrap: a panic is the failure report
#![allow(unsafe_code, reason = "a counting global allocator")]

use common::config::Scenario;
use servo_loop::sim::OfflineLoop;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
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
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        run.run();
        let during = ALLOCATIONS.load(Ordering::Relaxed) - before;
        assert_eq!(during, 0, "{name}: {during} allocations in 100 000 steps");
        assert_eq!(run.recorder().steps(), 100_000);
    }
}
