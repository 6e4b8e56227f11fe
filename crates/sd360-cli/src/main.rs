//! The `sd360` binary: parses flags, hands the work to the library crates, reports errors in one place.

mod args;
mod commands;
#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod block_cache;
mod heap;
mod model_source;
mod stop;
mod synth;

use clap::Parser;

fn main() {
    // Mesa's implicit Vulkan layer `VK_LAYER_MESA_device_select` connects to a Wayland display
    // only to sort devices, and on every headless machine prints "error: XDG_RUNTIME_DIR is
    // invalid" while we list adapters. We choose adapters ourselves, so switch it off (its own
    // documented switch), before any thread exists, unless the user set it.
    if std::env::var_os("NODEVICE_SELECT").is_none() {
        std::env::set_var("NODEVICE_SELECT", "1");
    }
    tune_allocator();
    let cli = args::Cli::parse();
    if let Err(e) = commands::run(cli) {
        // One line: the error and its causes, outermost first.
        eprintln!("sd360: error: {e:#}");
        std::process::exit(1);
    }
}

/// glibc serves allocations below its mmap threshold from its heaps, and raises that threshold
/// (up to 32 MiB) each time it frees a larger mapped block. A network's tensors of a few MiB then
/// stay in the heaps after they are freed, and the resident memory grows past what is alive
/// (106 MiB more peak at 512x1024, `sd360 bench`). A fixed threshold returns them at once.
/// glibc's own `MALLOC_MMAP_THRESHOLD_` still wins where it is set.
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn tune_allocator() {
    if std::env::var_os("MALLOC_MMAP_THRESHOLD_").is_none() {
        // SAFETY: mallopt only sets a tuning parameter; it runs before any other thread exists.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, 64 << 10);
        }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn tune_allocator() {}
