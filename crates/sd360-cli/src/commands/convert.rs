//! File conversions: disparity → depth, depth → point cloud.

use super::{check_ply_path, check_preview_path};
use crate::args::{DepthArgs, PointcloudArgs};
use anyhow::{Context, Result};
use sd360_core::io::{color, maps, ply, preview};
use sd360_core::pointcloud::{self, CloudOptions};
use sd360_core::MapKind;
use std::path::Path;

pub fn depth(a: &DepthArgs) -> Result<()> {
    maps::check_map_path(&a.output)?;
    if let Some(p) = &a.preview {
        check_preview_path(p)?;
    }
    let disparity = maps::read_map(&a.disparity, MapKind::Disparity)?;
    let depth = disparity.disparity_to_depth(a.baseline);
    maps::write_map(&a.output, &depth, MapKind::Depth)?;
    if let Some(p) = &a.preview {
        preview::write_preview(p, &depth, MapKind::Depth)?;
    }
    Ok(())
}

pub fn pointcloud(a: &PointcloudArgs) -> Result<()> {
    check_ply_path(&a.output)?;
    let depth = maps::read_map(&a.depth, MapKind::Depth)?;
    let image = match &a.color {
        Some(p) => Some(color::read_color(p)?),
        None => None,
    };
    let options = CloudOptions {
        min_range: a.min_range,
        max_range: a.max_range.unwrap_or(f32::INFINITY),
        pole_crop: a.pole_crop,
    };
    let cloud = pointcloud::from_depth(&depth, image.as_ref(), &options).with_context(|| {
        format!(
            "{} with {}",
            a.depth.display(),
            a.color.as_deref().unwrap_or(Path::new("no colour")).display()
        )
    })?;
    let format = if a.ascii { ply::PlyFormat::Ascii } else { ply::PlyFormat::default() };
    ply::write_ply(&a.output, &cloud, format, ply::TOP_FRAME)?;
    eprintln!("sd360: wrote {} points to {}", cloud.len(), a.output.display());
    Ok(())
}
