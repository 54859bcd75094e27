//! Helpers for the crates' own tests, free of dependencies so that any
//! crate can take it as a dev-dependency.
//!
//! `alloc`: a global allocator that counts the allocations (and
//! reallocations) of the calling thread, to show that a hot path allocates
//! nothing per cycle. A test binary installs it with
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: tandem_testkit::alloc::Counting = tandem_testkit::alloc::Counting;
//! ```
//!
//! and compares `tandem_testkit::alloc::count()` before and after the
//! code under test. Only the calling thread counts: the test harness
//! allocates on its own threads at any time.

pub mod alloc {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    /// The counting allocator (over the system allocator).
    pub struct Counting;

    thread_local! {
        static COUNT: Cell<u64> = const { Cell::new(0) };
    }

    fn bump() {
        // A thread being torn down has no counter left; it is not counted.
        let _ = COUNT.try_with(|c| c.set(c.get() + 1));
    }

    /// Allocations and reallocations of this thread so far (0 when the
    /// counting allocator is not installed).
    pub fn count() -> u64 {
        COUNT.with(|c| c.get())
    }

    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            bump();
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            unsafe { System.dealloc(ptr, layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            bump();
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }
}
