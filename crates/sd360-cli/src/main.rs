//! The `sd360` binary: parses flags, hands the work to the library crates, reports errors in one place.

mod args;
mod commands;
mod model_source;
mod synth;

use clap::Parser;

fn main() {
    let cli = args::Cli::parse();
    if let Err(e) = commands::run(cli) {
        // One line: the error and its causes, outermost first.
        eprintln!("sd360: error: {e:#}");
        std::process::exit(1);
    }
}
