//! The process's allocator, counting: bytes allocated now and the most since the last reset.
//!
//! `VmHWM` says how high the resident memory went, not what held it; this says what the heap
//! held (tensors, operator scratch, the plan's tables), which `sd360 bench --profile` reads after
//! every node. Two relaxed atomic adds per allocation cost nothing next to a network's work.
//! On Linux (glibc) blocks of 1 MiB and more go through [`crate::block_cache`], which reuses
//! freed tensors instead of having the kernel fault in fresh pages for each.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

pub struct Counting;

static NOW: AtomicU64 = AtomicU64::new(0);
static PEAK: AtomicU64 = AtomicU64::new(0);
/// The most ever allocated at once (the bound of the block cache's resident memory).
static HIGH: AtomicU64 = AtomicU64::new(0);

#[global_allocator]
static GLOBAL: Counting = Counting;

fn grew(bytes: usize) {
    let now = NOW.fetch_add(bytes as u64, Relaxed) + bytes as u64;
    PEAK.fetch_max(now, Relaxed);
    HIGH.fetch_max(now, Relaxed);
}

/// Whether a block goes through the block cache (large, page alignment at most).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn cached(layout: Layout) -> bool {
    layout.size() >= crate::block_cache::FROM && layout.align() <= 4096
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn cached(_layout: Layout) -> bool {
    false
}

/// A cached block: (address, whether it is fresh, i.e. zero).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn cache_alloc(size: usize) -> (*mut u8, bool) {
    let now = NOW.load(Relaxed) as usize;
    crate::block_cache::alloc(size, now, (HIGH.load(Relaxed) as usize).max(now + size))
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn cache_alloc(_size: usize) -> (*mut u8, bool) {
    unreachable!("no block cache here")
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
unsafe fn cache_free(p: *mut u8, size: usize) {
    unsafe { crate::block_cache::free(p, size) }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
unsafe fn cache_free(_p: *mut u8, _size: usize) {
    unreachable!("no block cache here")
}

fn shrank(bytes: usize) {
    NOW.fetch_sub(bytes as u64, Relaxed);
}

// SAFETY: every call goes to the system allocator, or for large blocks to the block cache's
// page-aligned mappings (never both for one block: `cached` depends on the layout alone, which
// `dealloc` and `realloc` receive unchanged); the sizes are counted.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = if cached(layout) { cache_alloc(layout.size()).0 } else { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = if cached(layout) {
            let (p, fresh) = cache_alloc(layout.size());
            if !p.is_null() && !fresh {
                // SAFETY: the block is ours and at least this long
                unsafe { std::ptr::write_bytes(p, 0, layout.size()) };
            }
            p
        } else {
            System.alloc_zeroed(layout)
        };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if cached(layout) {
            // SAFETY: the block came from `cache_alloc` with this size (same layout)
            unsafe { cache_free(ptr, layout.size()) };
        } else {
            System.dealloc(ptr, layout);
        }
        shrank(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY (the layout): `realloc`'s contract keeps the alignment and asks for a nonzero size
        let new_layout = unsafe { Layout::from_size_align_unchecked(new_size, layout.align()) };
        if cached(layout) || cached(new_layout) {
            let p = unsafe { self.alloc(new_layout) };
            if !p.is_null() {
                // SAFETY: both blocks are live and at least this long; they do not overlap
                unsafe {
                    std::ptr::copy_nonoverlapping(ptr, p, layout.size().min(new_size));
                    self.dealloc(ptr, layout);
                }
            }
            return p;
        }
        let p = System.realloc(ptr, layout, new_size);
        if !p.is_null() {
            shrank(layout.size());
            grew(new_size);
        }
        p
    }
}

/// Heap bytes allocated now.
pub fn now() -> u64 {
    NOW.load(Relaxed)
}

/// The most heap bytes allocated at once since the last call (or since the start), then starts
/// a new window at the current level.
pub fn take_peak() -> u64 {
    PEAK.swap(NOW.load(Relaxed), Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The two tests read the process's totals; one at a time.
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

    /// A freed large block comes back for the next request of its size (zeroed when asked), and
    /// the kept blocks never hold the resident memory above the heap's all-time peak.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    #[test]
    fn large_blocks_are_reused_within_the_peak() {
        let _one = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        let layout = Layout::from_size_align(40 << 20, 64).unwrap();
        // SAFETY: every block is freed once, with its own layout, and read only within it.
        unsafe {
            let a = Counting.alloc(layout);
            a.write_bytes(7, layout.size());
            Counting.dealloc(a, layout);
            let b = Counting.alloc_zeroed(layout);
            assert_eq!(a, b, "the freed block was not reused");
            assert!(std::slice::from_raw_parts(b, layout.size()).iter().all(|&v| v == 0), "reused for alloc_zeroed but not zeroed");
            Counting.dealloc(b, layout);
            assert!(crate::block_cache::kept_bytes() >= layout.size());
            // a block larger than the all-time peak leaves nothing kept beside it
            let huge = Layout::from_size_align((HIGH.load(Relaxed) as usize).max(1 << 30) + (64 << 20), 64).unwrap();
            let c = Counting.alloc(huge);
            assert!(!c.is_null());
            let in_use = NOW.load(Relaxed) as usize;
            let kept = crate::block_cache::kept_bytes();
            assert!(in_use + kept <= HIGH.load(Relaxed) as usize + 4096, "resident {in_use} + kept {kept} above the peak {}", HIGH.load(Relaxed));
            Counting.dealloc(c, huge);
        }
    }

    #[test]
    fn counts_a_large_allocation_while_it_lives_and_keeps_its_peak_after() {
        let _one = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
        // Other tests allocate on other threads, so compare against a margin far above their noise.
        let size = 256 << 20;
        take_peak();
        let before = now();
        let v = std::hint::black_box(vec![1u8; size]);
        assert!(now() >= before + size as u64 - (16 << 20), "now {} before {before}", now());
        drop(v);
        assert!(now() < before + (16 << 20), "freed memory still counted: {} vs {before}", now());
        let peak = take_peak();
        assert!(peak >= before + size as u64 - (16 << 20), "peak {peak} before {before}");
        assert!(take_peak() < before + (16 << 20), "the window did not restart");
    }
}
