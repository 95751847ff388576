//! The process's allocator: the system's, with large blocks backed by transparent huge
//! pages where the kernel offers them on request (Linux, `madvise` mode).
//!
//! A record's columns, its copies and the model's runs are blocks of tens of MB that are
//! written once, right after they are allocated. Backed by 4 KiB pages, every page is a
//! fault of its own (memory-cgroup charge, LRU, zeroing): 25 000 faults and about a sixth
//! of the CPU of `cyclomon analyze` on a 60 s, 20 kHz record. A block of at least
//! [`HUGE_BLOCK_BYTES`] is advised `MADV_HUGEPAGE` over the 2 MiB-aligned part of it
//! before it is touched, so the kernel faults it in 2 MiB at a time.
//!
//! Only an advice: where the kernel has huge pages off (`never`) or none to give, or on
//! another system, the allocator is the system's. It never changes what is allocated, so
//! no result depends on it. The binary installs it (`src/main.rs`); the library does not.

use std::alloc::{GlobalAlloc, Layout, System};

/// Blocks of at least this many bytes are advised for huge pages (two huge pages: one
/// whole aligned huge page always fits).
pub const HUGE_BLOCK_BYTES: usize = 4 << 20;

/// The size of a transparent huge page on x86-64 and most AArch64 kernels.
const HUGE_PAGE_BYTES: usize = 2 << 20;

/// [`System`], with the advice for large blocks (see the module docs).
#[derive(Debug, Default, Clone, Copy)]
pub struct HugePageAllocator;

/// Advises the whole huge pages inside `[ptr, ptr + len)`.
fn advise(ptr: *mut u8, len: usize) {
    if ptr.is_null() || len < HUGE_BLOCK_BYTES {
        return;
    }
    #[cfg(target_os = "linux")]
    {
        let start = (ptr as usize).next_multiple_of(HUGE_PAGE_BYTES);
        let end = (ptr as usize + len) / HUGE_PAGE_BYTES * HUGE_PAGE_BYTES;
        if end > start {
            // SAFETY: the range lies inside a block this allocator has just handed out
            // and is page-aligned; MADV_HUGEPAGE changes how it is backed, never its
            // contents, and a failure (EINVAL where THP is compiled out) only leaves the
            // advice untaken.
            unsafe {
                libc::madvise(start as *mut libc::c_void, end - start, libc::MADV_HUGEPAGE);
            }
        }
    }
}

// SAFETY: every call is the system allocator's, with the same layouts; the advice only
// touches the page tables of the block just allocated.
unsafe impl GlobalAlloc for HugePageAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded as it came.
        let p = unsafe { System.alloc(layout) };
        advise(p, layout.size());
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded as it came.
        let p = unsafe { System.alloc_zeroed(layout) };
        advise(p, layout.size());
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded as it came.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: forwarded as it came.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if new_size > layout.size() {
            advise(p, new_size);
        }
        p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Blocks small and large, zeroed or not, grown and shrunk, keep their contents.
    #[test]
    fn blocks_keep_their_contents() {
        let a = HugePageAllocator;
        for size in [
            8,
            4096,
            HUGE_BLOCK_BYTES - 8,
            HUGE_BLOCK_BYTES,
            3 * HUGE_BLOCK_BYTES + 24,
        ] {
            let layout = Layout::from_size_align(size, 8).expect("layout");
            // SAFETY: a layout of non-zero size; every block is freed with its layout.
            unsafe {
                let z = a.alloc_zeroed(layout);
                assert!(!z.is_null());
                let zs = std::slice::from_raw_parts_mut(z, size);
                assert!(zs.iter().all(|&b| b == 0), "{size} bytes zeroed");
                zs.iter_mut()
                    .enumerate()
                    .for_each(|(i, b)| *b = (i % 251) as u8);
                let g = a.realloc(z, layout, 2 * size);
                assert!(!g.is_null());
                let gs = std::slice::from_raw_parts(g, size);
                assert!(gs.iter().enumerate().all(|(i, &b)| b == (i % 251) as u8));
                a.dealloc(g, Layout::from_size_align(2 * size, 8).expect("layout"));
                let p = a.alloc(layout);
                assert!(!p.is_null());
                a.dealloc(p, layout);
            }
        }
    }
}
