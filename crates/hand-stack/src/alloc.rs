//! The stack's global allocator: the system allocator during start-up,
//! and a static, pre-reserved TLSF pool once the cycles run, so that a
//! process can prove that its cycles never call into the heap (a `malloc`
//! can take a lock, grow the heap with a system call or fault a page in:
//! unbounded latency in a real-time loop).
//!
//! Our own cycle code allocates nothing, but iceoryx2 0.10 allocates one
//! small block (an `Rc` around the sample's shared state) for every sample
//! a publisher loans, and its public API offers no way around it. Once
//! [`AllocWindow::cycle_done`] has seen the first cycle, every allocation
//! is served in O(1), without a lock held by another thread or a system
//! call, by a Two-Level Segregated Fit allocator (`rlsf`, the standard
//! real-time allocator) over a 1 MiB array in the binary's `.bss`, which
//! `mlockall` keeps resident. Only if that pool were ever exhausted would an
//! allocation fall back to the system allocator, and that is what
//! [`heap_allocations`] counts, the figure the reports and the test check.
//!
//! Each binary of the stack installs it:
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: supervisor::procs::alloc::CountingAllocator = supervisor::procs::alloc::CountingAllocator;
//! ```
//!
//! Without the allocator installed both counts stay 0, so the report is
//! only meaningful from the stack's own binaries (which all install it).

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::UnsafeCell;
use std::mem::MaybeUninit;
use std::ptr::NonNull;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

/// Calls into the system allocator (allocations and reallocations).
static HEAP_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
/// Allocations served by the real-time pool.
static POOL_ALLOCATIONS: AtomicU64 = AtomicU64::new(0);
/// Set by the first [`AllocWindow::cycle_done`]: from then on allocations
/// come from the pool.
static POOL_ACTIVE: AtomicBool = AtomicBool::new(false);

/// Size of the real-time pool. The cycles hold a handful of blocks of a
/// few hundred bytes at a time; a mebibyte is a wide margin.
const POOL_BYTES: usize = 1 << 20;

type Pool = rlsf::Tlsf<'static, u16, u16, 16, 16>;

struct Arena(UnsafeCell<[MaybeUninit<u8>; POOL_BYTES]>);
// SAFETY: the arena is handed to the TLSF exactly once (under `POOL`'s lock,
// guarded by `pool_initialised`), and only the TLSF touches it afterwards.
unsafe impl Sync for Arena {}
static ARENA: Arena = Arena(UnsafeCell::new([MaybeUninit::uninit(); POOL_BYTES]));

/// The TLSF over [`ARENA`]; `None` until the pool is first used. In the
/// cycles only the cycle's thread allocates, so the lock is uncontended: an
/// atomic exchange, no system call (`std`'s futex mutex does not allocate).
static POOL: Mutex<Option<Pool>> = Mutex::new(None);

fn in_arena(ptr: *mut u8) -> bool {
    let start = ARENA.0.get() as usize;
    (start..start + POOL_BYTES).contains(&(ptr as usize))
}

fn with_pool<R>(f: impl FnOnce(&mut Pool) -> R) -> R {
    let mut guard = POOL.lock().unwrap_or_else(|e| e.into_inner());
    let pool = guard.get_or_insert_with(|| {
        let mut tlsf = Pool::new();
        // SAFETY: the only place that makes a reference to the arena, run
        // once (the `Option` is `None` exactly once, under the lock).
        let arena: &'static mut [MaybeUninit<u8>] = unsafe { &mut *ARENA.0.get() };
        tlsf.insert_free_block(arena);
        tlsf
    });
    f(pool)
}

/// The system allocator during start-up, the real-time pool in the cycles,
/// counting both.
pub struct CountingAllocator;

// SAFETY: a block is freed by the allocator that made it (the arena's
// address range tells them apart); every other call is forwarded with the
// caller's guarantees. The counters are relaxed atomic adds, which neither
// allocate nor block.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if POOL_ACTIVE.load(Ordering::Relaxed) {
            if let Some(p) = with_pool(|pool| pool.allocate(layout)) {
                POOL_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
                return p.as_ptr();
            }
        }
        HEAP_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if in_arena(ptr) {
            // SAFETY: `ptr` came from the pool with `layout`'s alignment.
            with_pool(|pool| unsafe {
                pool.deallocate(NonNull::new_unchecked(ptr), layout.align())
            });
        } else {
            // SAFETY: forwarded with the caller's guarantees.
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if in_arena(ptr) || POOL_ACTIVE.load(Ordering::Relaxed) {
            // Through alloc + copy + dealloc, so each block stays with the
            // allocator that made it.
            // SAFETY: the caller guarantees `new_size` with `layout.align()`
            // is a valid layout.
            let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
            // SAFETY: as for `alloc`.
            let new = unsafe { self.alloc(new_layout) };
            if !new.is_null() {
                // SAFETY: both blocks are valid for the smaller size and
                // distinct.
                unsafe { std::ptr::copy_nonoverlapping(ptr, new, layout.size().min(new_size)) };
                // SAFETY: `ptr` was allocated with `layout`.
                unsafe { self.dealloc(ptr, layout) };
            }
            return new;
        }
        HEAP_ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's guarantees.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// Calls into the system allocator so far in this process.
pub fn heap_allocations() -> u64 {
    HEAP_ALLOCATIONS.load(Ordering::Relaxed)
}

/// Allocations served by the real-time pool so far in this process.
pub fn pool_allocations() -> u64 {
    POOL_ALLOCATIONS.load(Ordering::Relaxed)
}

/// Heap allocations so far (see [`heap_allocations`]).
pub fn allocations() -> u64 {
    heap_allocations()
}

/// Counts the allocations of a loop after its first cycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct AllocWindow {
    start: Option<u64>,
}

impl AllocWindow {
    /// Call at the end of every cycle: the first call opens the window and
    /// switches the process's allocations to the real-time pool.
    pub fn cycle_done(&mut self) {
        if self.start.is_none() {
            POOL_ACTIVE.store(true, Ordering::Relaxed);
            self.start = Some(allocations());
        }
    }

    /// Allocations since the end of the first cycle (0 if none ran).
    pub fn count(&self) -> u64 {
        self.start.map_or(0, |s| allocations() - s)
    }
}
