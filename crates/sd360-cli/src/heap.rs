//! The process's allocator, counting: bytes allocated now and the most since the last reset.
//!
//! `VmHWM` says how high the resident memory went, not what held it; this says what the heap
//! held (tensors, operator scratch, the plan's tables), which `sd360 bench --profile` reads after
//! every node. Two relaxed atomic adds per allocation cost nothing next to a network's work.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering::Relaxed};

pub struct Counting;

static NOW: AtomicU64 = AtomicU64::new(0);
static PEAK: AtomicU64 = AtomicU64::new(0);

#[global_allocator]
static GLOBAL: Counting = Counting;

fn grew(bytes: usize) {
    let now = NOW.fetch_add(bytes as u64, Relaxed) + bytes as u64;
    PEAK.fetch_max(now, Relaxed);
}

fn shrank(bytes: usize) {
    NOW.fetch_sub(bytes as u64, Relaxed);
}

// SAFETY: every call goes to the system allocator unchanged; only the sizes are counted.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc(layout);
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = System.alloc_zeroed(layout);
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        System.dealloc(ptr, layout);
        shrank(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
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

    #[test]
    fn counts_a_large_allocation_while_it_lives_and_keeps_its_peak_after() {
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
