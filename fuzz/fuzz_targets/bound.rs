//! The allocation bound every target runs under: a global allocator that aborts the
//! process (a crash libFuzzer reports, with the input) when one allocation asks for
//! more than [`MAX_ALLOCATION`] bytes or the live heap would exceed [`MAX_LIVE`].
//! libFuzzer's own `-malloc_limit_mb` needs a sanitizer's malloc hooks, which a build
//! with `--sanitizer none` does not have; `-rss_limit_mb` still bounds the process.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Largest single allocation allowed [bytes]: 64 MiB (inputs are at most 64 KiB).
pub const MAX_ALLOCATION: usize = 64 << 20;
/// Largest live heap allowed [bytes]: 256 MiB.
pub const MAX_LIVE: usize = 256 << 20;

pub struct Bounded;

static LIVE: AtomicUsize = AtomicUsize::new(0);

fn over(size: usize) -> ! {
    // No allocation here: format into a stack buffer.
    let mut buf = [0u8; 96];
    let msg = b"fuzz bound: allocation over the bound, bytes: ";
    buf[..msg.len()].copy_from_slice(msg);
    let mut n = msg.len();
    let mut digits = [0u8; 20];
    let mut d = 0;
    let mut v = size;
    loop {
        digits[d] = b'0' + (v % 10) as u8;
        d += 1;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    while d > 0 {
        d -= 1;
        buf[n] = digits[d];
        n += 1;
    }
    buf[n] = b'\n';
    n += 1;
    use std::io::Write;
    let _ = std::io::stderr().write_all(&buf[..n]);
    std::process::abort();
}

// SAFETY: forwards to the system allocator unchanged; only counts and refuses.
unsafe impl GlobalAlloc for Bounded {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let size = layout.size();
        if size > MAX_ALLOCATION || LIVE.fetch_add(size, Ordering::Relaxed) + size > MAX_LIVE {
            over(size);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let size = layout.size();
        if size > MAX_ALLOCATION || LIVE.fetch_add(size, Ordering::Relaxed) + size > MAX_LIVE {
            over(size);
        }
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let old = layout.size();
        if new_size > old {
            let grow = new_size - old;
            if new_size > MAX_ALLOCATION
                || LIVE.fetch_add(grow, Ordering::Relaxed) + grow > MAX_LIVE
            {
                over(new_size);
            }
        } else {
            LIVE.fetch_sub(old - new_size, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Bounded = Bounded;
