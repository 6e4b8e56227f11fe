//! One module per group of subcommands; each checks its outputs' formats before doing any work.

mod adapt;
mod align;
mod bench;
mod bench_rig;
mod convert;
mod estimator;
mod eval;
mod infer;

use crate::args::{Cli, Command};
use anyhow::{bail, Result};
use std::path::Path;

pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Infer(a) => infer::infer(&a),
        Command::Align(a) => align::align(&a),
        Command::Adapt(a) => adapt::adapt(&a),
        Command::Synth(a) => crate::synth::run(&a),
        Command::Depth(a) => convert::depth(&a),
        Command::Pointcloud(a) => convert::pointcloud(&a),
        Command::Eval(a) => eval::eval(&a),
        Command::Bench(a) => bench::bench(&a),
        Command::BenchWorker(a) => bench::worker(&a),
    }
}

fn has_extension(path: &Path, ext: &str) -> bool {
    path.extension().is_some_and(|e| e.eq_ignore_ascii_case(ext))
}

fn check_preview_path(path: &Path) -> Result<()> {
    if !has_extension(path, "png") {
        bail!("{}: a preview is written as .png", path.display());
    }
    Ok(())
}

fn check_ply_path(path: &Path) -> Result<()> {
    if !has_extension(path, "ply") {
        bail!("{}: point clouds are written as .ply", path.display());
    }
    Ok(())
}
