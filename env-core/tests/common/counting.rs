//! A counting global allocator for the footprint tests (`env-core/tests/footprint.rs`,
//! `server/tests/footprint.rs`, which includes this file): it forwards every call to the
//! system allocator and counts the bytes live and their peak. It counts the whole process:
//! a test binary that installs it must run one test function, so that nothing allocates
//! beside what it measures.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicI64, Ordering};

/// The allocator (install it with `#[global_allocator]`).
pub struct Counting;

static LIVE: AtomicI64 = AtomicI64::new(0);
static PEAK: AtomicI64 = AtomicI64::new(0);

fn grow(by: i64) {
    let now = LIVE.fetch_add(by, Ordering::SeqCst) + by;
    PEAK.fetch_max(now, Ordering::SeqCst);
}

// SAFETY: forwards every call to the system allocator unchanged; only counts sizes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        grow(l.size() as i64);
        System.alloc(l)
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        grow(l.size() as i64);
        System.alloc_zeroed(l)
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size() as i64, Ordering::SeqCst);
        System.dealloc(p, l)
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        grow(n as i64 - l.size() as i64);
        System.realloc(p, l, n)
    }
}

/// Bytes live now.
pub fn live() -> i64 {
    LIVE.load(Ordering::SeqCst)
}

/// Starts a measurement: the peak is reset to what is live now, which is returned (the
/// base to subtract).
pub fn start() -> i64 {
    let base = live();
    PEAK.store(base, Ordering::SeqCst);
    base
}

/// The peak since [`start`].
pub fn peak() -> i64 {
    PEAK.load(Ordering::SeqCst)
}
