//! The `sd360` binary: parses flags, hands the work to the library crates, reports errors in one place.

mod args;
mod commands;
mod model_source;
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
    let cli = args::Cli::parse();
    if let Err(e) = commands::run(cli) {
        // One line: the error and its causes, outermost first.
        eprintln!("sd360: error: {e:#}");
        std::process::exit(1);
    }
}
