//! Command-line flags (clap). Only parsing lives here; `commands` turns them into work.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

#[derive(Debug, Parser)]
#[command(
    name = "sd360",
    version,
    about = "360° stereo depth from a top and a bottom equirectangular camera",
    long_about = "360° stereo depth from a top and a bottom equirectangular camera (after 360SD-Net).\n\n\
Units: disparity in degrees (θ_bottom − θ_top), depth in metres along the top camera's ray,\n\
0 = invalid in every file. Output formats are chosen by extension: .exr (float32, channel Y),\n\
.png (16-bit: depth in mm, disparity × 256), .npy (float32)."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Convert a disparity map (degrees) into depth (metres) by the paper's Eq. 1.
    #[command(after_help = "Examples:\n  sd360 depth disp.npy -o depth.exr\n  \
sd360 depth disp.exr -o depth.png --baseline 0.25 --preview depth_preview.png")]
    Depth(DepthArgs),
    /// Turn a depth map (+ the top colour image) into a PLY point cloud in the top camera's frame.
    #[command(after_help = "Examples:\n  sd360 pointcloud depth.exr --color top.png -o cloud.ply\n  \
sd360 pointcloud depth.npy -o cloud.ply --ascii --max-range 10 --pole-crop 0.05")]
    Pointcloud(PointcloudArgs),
}

#[derive(Debug, Args)]
pub struct DepthArgs {
    /// Disparity map in degrees (.npy, .exr, or 16-bit .png holding degrees × 256).
    pub disparity: PathBuf,
    /// Depth output (.exr, .png, .npy).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Distance between the two cameras, metres.
    #[arg(long, default_value_t = sd360_core::DEFAULT_BASELINE)]
    pub baseline: f64,
    /// Also write a colour-mapped preview PNG (near = warm).
    #[arg(long)]
    pub preview: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct PointcloudArgs {
    /// Depth map in metres (.npy, .exr, or 16-bit .png in millimetres).
    pub depth: PathBuf,
    /// Top colour image for the point colours (same size as the depth map).
    #[arg(long)]
    pub color: Option<PathBuf>,
    /// Output point cloud (.ply).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Write ASCII PLY instead of binary little-endian.
    #[arg(long)]
    pub ascii: bool,
    /// Drop points nearer than this, metres.
    #[arg(long, default_value_t = 0.0)]
    pub min_range: f32,
    /// Drop points farther than this, metres.
    #[arg(long)]
    pub max_range: Option<f32>,
    /// Fraction of rows dropped at each pole, where depth is ill-conditioned (e.g. 0.05).
    #[arg(long, default_value_t = 0.0)]
    pub pole_crop: f32,
}
