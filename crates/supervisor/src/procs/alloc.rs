//! A counting global allocator, so that a process can prove that its cycles
//! do not allocate after start-up (an allocation can take a lock or fault
//! a page in: unbounded latency in a real-time loop).
//!
//! Each binary of the stack installs it:
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: supervisor::procs::alloc::CountingAllocator = supervisor::procs::alloc::CountingAllocator;
//! ```
//!
//! and its loop reads [`allocations`] after the first cycle and at the end;
//! the difference goes into the `DONE` report. Without the allocator
//! installed the count stays 0, so the report is only meaningful from the
//! stack's own binaries (which all install it).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

/// The system allocator, counting every allocation and reallocation.
pub struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to the system allocator; the
// counter is a relaxed atomic add, which neither allocates nor blocks.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Allocations (and reallocations) so far in this process.
pub fn allocations() -> u64 {
    ALLOCATIONS.load(Ordering::Relaxed)
}

/// Counts the allocations of a loop after its first cycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct AllocWindow {
    start: Option<u64>,
}

impl AllocWindow {
    /// Call at the end of every cycle: the first call opens the window.
    pub fn cycle_done(&mut self) {
        if self.start.is_none() {
            self.start = Some(allocations());
        }
    }

    /// Allocations since the end of the first cycle (0 if none ran).
    pub fn count(&self) -> u64 {
        self.start.map_or(0, |s| allocations() - s)
    }
}
