//! Test support for hmsynth's hostile-input tests: [`CappedAllocator`], a global allocator
//! that refuses any single allocation above a cap (so a file whose header claims gigabytes
//! aborts the test binary instead of exhausting the machine), records the largest request and
//! the requests refused, and counts each thread's live bytes so that a test can measure the
//! peak memory of one call ([`peak_during`]).
//!
//! Each test binary that wants it installs it once:
//! ```ignore
//! #[global_allocator]
//! static ALLOC: hms_testkit::CappedAllocator = hms_testkit::CappedAllocator::new(256 << 20);
//! ```
//! and asserts, after feeding a reader mutated files, that [`largest`] stayed below the cap
//! and [`refused`] is 0. A dev-dependency only: nothing in the libraries uses it.
//!
//! This crate holds the workspace's only test-side `unsafe` code: implementing
//! [`GlobalAlloc`] is unsafe by definition. Every method forwards to the system allocator
//! unchanged, or returns null for a request above the cap, which `GlobalAlloc` permits (the
//! standard library then reports an allocation failure).
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

static LARGEST: AtomicUsize = AtomicUsize::new(0);
static REFUSED: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static LIVE: Cell<usize> = const { Cell::new(0) };
    static PEAK: Cell<usize> = const { Cell::new(0) };
}

/// Adds `add` and removes `sub` live bytes of the calling thread, raising its peak.
fn track(add: usize, sub: usize) {
    // `try_with`: the thread-local may be gone while a thread shuts down.
    let _ = LIVE.try_with(|l| {
        let v = l.get().saturating_add(add).saturating_sub(sub);
        l.set(v);
        let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
    });
}

/// The system allocator with a cap on single allocations (see the crate docs).
#[derive(Debug)]
pub struct CappedAllocator {
    cap: usize,
}

impl CappedAllocator {
    /// An allocator refusing single requests above `cap` bytes.
    pub const fn new(cap: usize) -> Self {
        Self { cap }
    }

    /// The cap in bytes.
    pub const fn cap(&self) -> usize {
        self.cap
    }

    fn admit(&self, size: usize) -> bool {
        LARGEST.fetch_max(size, Ordering::Relaxed);
        if size > self.cap {
            REFUSED.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        true
    }
}

// SAFETY: every method forwards to `System` with the caller's arguments, whose contracts are
// the caller's, or returns null, which `GlobalAlloc` permits for a failed allocation. The
// counters are atomics and thread-local cells without destructors, which never allocate.
unsafe impl GlobalAlloc for CappedAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !self.admit(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: the caller's contract for `alloc` is passed on.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            track(layout.size(), 0);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !self.admit(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: the caller's contract for `alloc_zeroed` is passed on.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            track(layout.size(), 0);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` / `realloc` with this layout.
        unsafe { System.dealloc(ptr, layout) };
        track(0, layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if !self.admit(new_size) {
            return std::ptr::null_mut();
        }
        // SAFETY: as for `dealloc`; `new_size` is non-zero by the caller's contract.
        let q = unsafe { System.realloc(ptr, layout, new_size) };
        if !q.is_null() {
            track(new_size, layout.size());
        }
        q
    }
}

/// The largest single allocation requested so far in this process, in bytes.
pub fn largest() -> usize {
    LARGEST.load(Ordering::Relaxed)
}

/// How many requests were refused so far in this process.
pub fn refused() -> usize {
    REFUSED.load(Ordering::Relaxed)
}

/// Runs `f` and returns its result with the calling thread's peak of live bytes during it,
/// above what was live when it started (allocations of other threads are not counted).
pub fn peak_during<R>(f: impl FnOnce() -> R) -> (R, usize) {
    let start = LIVE.with(Cell::get);
    PEAK.with(|p| p.set(start));
    let r = f();
    let peak = PEAK.with(Cell::get).saturating_sub(start);
    (r, peak)
}
