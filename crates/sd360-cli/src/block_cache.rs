//! Large blocks (a network's tensors, 1 MiB and more) mapped by hand and kept after `free` for the next
//! allocation of the same size, as long as that keeps the resident memory at or under the most
//! the heap has held at once.
//!
//! glibc maps every block above its mmap threshold afresh (`main::tune_allocator` keeps that
//! threshold low so freed tensors leave the resident memory at once) and the kernel then faults
//! in and zeroes each of its pages when the network first writes it: a 512x1024 pair took 1.64
//! million page faults and 3.6-5.4 s of kernel time next to 7-10 s of our own on two Zen 5 cores.
//! A tensor of the same shape comes back many times per pair (each layer of a level has the same
//! output size), so a freed block is kept and handed to the next request of its exact size: the
//! same pair then took 0.74 million faults, 1.5 s of kernel time and 4.3-4.5 s of wall time
//! against 6.3-10 s before (that hour drifted), at the same `VmHWM` (947 MB). From 8 MiB on
//! instead of 1 MiB: 0.87 million faults, 4.8 s.
//!
//! The bound: `resident` = blocks in use + blocks kept never exceeds the heap's all-time peak
//! (what glibc alone would have reached). Keeping a freed block leaves `resident` as it was; a
//! fresh mapping that would push `resident` past the peak first unmaps kept blocks, oldest
//! first. So `VmHWM` stays where it was while the faults of the repeats go away.

use std::sync::Mutex;

/// Blocks from this size on go through the cache (smaller ones stay with glibc).
pub const FROM: usize = 1 << 20;

const PAGE: usize = 4096;

/// Blocks kept at most (a network level has a handful of tensor sizes).
const SLOTS: usize = 64;

struct Kept {
    /// (address, mapped length), oldest first.
    blocks: [(usize, usize); SLOTS],
    n: usize,
    bytes: usize,
}

static KEPT: Mutex<Kept> = Mutex::new(Kept { blocks: [(0, 0); SLOTS], n: 0, bytes: 0 });

fn mapped_len(size: usize) -> usize {
    size.next_multiple_of(PAGE)
}

fn kept() -> std::sync::MutexGuard<'static, Kept> {
    // nothing panics while the lock is held, so a poisoned lock holds consistent data
    KEPT.lock().unwrap_or_else(|p| p.into_inner())
}

impl Kept {
    /// Block `i` out of the list: (address, mapped length).
    fn remove(&mut self, i: usize) -> (usize, usize) {
        let block = self.blocks[i];
        self.blocks.copy_within(i + 1..self.n, i);
        self.n -= 1;
        self.bytes -= block.1;
        block
    }

    fn take(&mut self, len: usize) -> Option<usize> {
        let i = self.blocks[..self.n].iter().position(|&(_, l)| l == len)?;
        Some(self.remove(i).0)
    }

    fn unmap_oldest(&mut self) {
        let (addr, len) = self.remove(0);
        // SAFETY: the block was mapped by `alloc` with this length and nothing refers to it.
        unsafe { libc::munmap(addr as *mut libc::c_void, len) };
    }
}

/// A block of `size` bytes (at least [`FROM`], page-aligned), and whether it is fresh (zero) or
/// reused (holding old data); null when the system has no memory. `in_use` is the heap's bytes
/// in use before this block, `peak` the most it has held at once, this block included.
pub fn alloc(size: usize, in_use: usize, peak: usize) -> (*mut u8, bool) {
    let len = mapped_len(size);
    {
        let mut k = kept();
        if let Some(addr) = k.take(len) {
            return (addr as *mut u8, false);
        }
        while k.n > 0 && in_use + k.bytes + len > peak {
            k.unmap_oldest();
        }
    }
    // SAFETY: a fresh anonymous private mapping; no existing memory is touched.
    let p = unsafe { libc::mmap(std::ptr::null_mut(), len, libc::PROT_READ | libc::PROT_WRITE, libc::MAP_PRIVATE | libc::MAP_ANONYMOUS, -1, 0) };
    if p == libc::MAP_FAILED { (std::ptr::null_mut(), true) } else { (p.cast(), true) }
}

/// Gives back a block from [`alloc`] of `size` bytes: kept for reuse (when every slot is taken,
/// the oldest kept block is unmapped to make room).
///
/// # Safety
/// `p` came from [`alloc`] with this `size` and is not used afterwards.
pub unsafe fn free(p: *mut u8, size: usize) {
    let len = mapped_len(size);
    let mut k = kept();
    if k.n == SLOTS {
        k.unmap_oldest();
    }
    let n = k.n;
    k.blocks[n] = (p as usize, len);
    k.n += 1;
    k.bytes += len;
}

/// Bytes kept for reuse now.
#[cfg(test)]
pub fn kept_bytes() -> usize {
    kept().bytes
}
