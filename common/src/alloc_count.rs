//! A counting global allocator, to prove the hot-loop rule: no process of the loop allocates
//! per step once start-up is over (an allocation can take a lock or a page fault, and a period
//! is 100 µs).
//!
//! Each binary installs [`CountingAllocator`] as its `#[global_allocator]` and marks its
//! steady-state loop with [`loop_started`] and [`loop_finished`]; [`loop_allocations`] then says
//! how many allocations happened in between. The cost is one relaxed atomic increment per
//! allocation.
//!
//! Our own loop code makes none. iceoryx2 0.10 does: every `Publisher::loan_uninit` boxes the
//! sample's shared state (`ChunkMutSharedState::new`, an `Rc::new` of 48 bytes, freed on send),
//! and every way to publish goes through it. So each loop also counts its loans
//! ([`note_loan`]), and the test asserts *allocations = loans*: exactly iceoryx2's one box per
//! published sample, and any allocation of ours on top fails it.
#![allow(unsafe_code, reason = "the counting global allocator implements GlobalAlloc")]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// Allocations so far: `alloc`, `alloc_zeroed` and `realloc` calls (`dealloc` is not counted).
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
/// A loop mark not recorded yet.
const UNSET: u64 = u64::MAX;
/// [`allocations`] when the steady-state loop started, or [`UNSET`].
static LOOP_START: AtomicU64 = AtomicU64::new(UNSET);
/// [`allocations`] when the steady-state loop finished, or [`UNSET`].
static LOOP_END: AtomicU64 = AtomicU64::new(UNSET);
thread_local! {
    /// This thread is not the loop's ([`exempt_this_thread`]): its allocations are not counted.
    /// Const-initialised and without a destructor, so reading it never allocates.
    static EXEMPT: Cell<bool> = const { Cell::new(false) };
    /// This thread's allocations ([`thread_allocations`]), exempt or not; as `EXEMPT`, it never
    /// allocates.
    static MINE: Cell<u64> = const { Cell::new(0) };
}

/// Counts one allocation, unless this thread is exempt.
#[inline]
fn count() {
    // `try_with`: a thread being torn down has no slot left.
    let _ = MINE.try_with(|n| n.set(n.get() + 1));
    if !EXEMPT.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

/// Allocations the calling thread has made so far: what a test of one thread's cycle counts,
/// while a test harness allocates on threads of its own (its output capture, its timers).
pub fn thread_allocations() -> u64 {
    MINE.try_with(Cell::get).unwrap_or(0)
}

/// Marks the calling thread as off the loop (the monitor's record writer): its allocations are
/// not the loop's, and are not counted. Call it first thing in such a thread.
pub fn exempt_this_thread() {
    EXEMPT.with(|e| e.set(true));
}

/// iceoryx2 sample loans so far ([`note_loan`]), and at the two marks.
static LOANS: AtomicU64 = AtomicU64::new(0);
static LOANS_AT_START: AtomicU64 = AtomicU64::new(UNSET);
static LOANS_AT_END: AtomicU64 = AtomicU64::new(UNSET);

/// Counts one iceoryx2 sample loan (each allocates once inside iceoryx2 0.10, see the module
/// docs). Call it beside every `loan_uninit` of a loop.
#[inline]
pub fn note_loan() {
    LOANS.fetch_add(1, Ordering::Relaxed);
}

/// [`System`], counting every allocation (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAllocator;

// SAFETY: every method forwards its arguments unchanged to `System`, which upholds the
// `GlobalAlloc` contract; the only addition is a relaxed atomic increment, which neither
// allocates nor touches the memory handed out.
unsafe impl GlobalAlloc for CountingAllocator {
    #[inline]
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: the caller upholds `GlobalAlloc::alloc`'s contract (non-zero size), which
        // is `System::alloc`'s.
        unsafe { System.alloc(layout) }
    }

    #[inline]
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    #[inline]
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller passes a block this allocator, i.e. `System`, handed out, with
        // the layout it was allocated with.
        unsafe { System.dealloc(ptr, layout) }
    }

    #[inline]
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: the caller passes a block `System` handed out, its layout, and a valid
        // non-zero new size, which is `System::realloc`'s contract.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations made by this process so far (0 unless [`CountingAllocator`] is installed).
#[inline]
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Marks the start of the steady-state loop: start-up is over. Only the first call counts, so
/// a loop may call it on every pass that meets its condition.
#[inline]
pub fn loop_started() {
    if LOOP_START.compare_exchange(UNSET, allocations(), Ordering::Relaxed, Ordering::Relaxed).is_ok() {
        LOANS_AT_START.store(LOANS.load(Ordering::Relaxed), Ordering::Relaxed);
    }
}

/// Marks the end of the steady-state loop.
#[inline]
pub fn loop_finished() {
    LOOP_END.store(allocations(), Ordering::Relaxed);
    LOANS_AT_END.store(LOANS.load(Ordering::Relaxed), Ordering::Relaxed);
}

/// Allocations between [`loop_started`] and [`loop_finished`], or `None` if the loop never got
/// to both marks (it ended during start-up, or on an error).
pub fn loop_allocations() -> Option<u64> {
    let (start, end) = (LOOP_START.load(Ordering::Relaxed), LOOP_END.load(Ordering::Relaxed));
    (start != UNSET && end != UNSET).then(|| end.saturating_sub(start))
}

/// iceoryx2 loans between [`loop_started`] and [`loop_finished`], or `None`.
pub fn loop_loans() -> Option<u64> {
    let (start, end) = (LOANS_AT_START.load(Ordering::Relaxed), LOANS_AT_END.load(Ordering::Relaxed));
    (start != UNSET && end != UNSET).then(|| end.saturating_sub(start))
}

/// The environment variable that asks a binary for [`report_if_requested`]'s line.
pub const REPORT_ENV: &str = "SERVO_REPORT_ALLOCATIONS";

/// If `SERVO_REPORT_ALLOCATIONS=1`, prints `<process>: allocations in the loop: N, iceoryx2
/// loans: L` to stderr (`none measured` when the loop never reached both marks). Call it at exit.
pub fn report_if_requested(process: &str) {
    if std::env::var_os(REPORT_ENV).is_some_and(|v| v == "1") {
        match (loop_allocations(), loop_loans()) {
            (Some(n), Some(l)) => eprintln!("{process}: allocations in the loop: {n}, iceoryx2 loans: {l}"),
            _ => eprintln!("{process}: allocations in the loop: none measured"),
        }
    }
}
