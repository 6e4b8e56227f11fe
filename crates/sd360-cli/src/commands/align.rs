//! `sd360 align`: a rig file from one or more pairs of that rig.

use crate::args::{AlignArgs, FramesArg};
use anyhow::{bail, Context, Result};
use sd360_core::io::color;
use sd360_core::rig::align::{align as estimate, from_levelling as levelled, mean_levelling, AlignParams, PairInput};
use sd360_core::rig::pose_tags::{self, PoseTags};
use sd360_core::rig::import::{self, Frames};
use sd360_core::rig::tilt_and_turn;
use std::path::{Path, PathBuf};

fn pair_paths(a: &AlignArgs) -> Result<Vec<(PathBuf, PathBuf)>> {
    if let (Some(t), Some(b)) = (&a.top_dir, &a.bottom_dir) {
        let tops = super::infer::list_images(t)?;
        return tops
            .into_iter()
            .map(|top| {
                let bottom = b.join(top.file_name().expect("listed file has a name"));
                if !bottom.is_file() {
                    bail!("{}: no bottom image for {}", bottom.display(), top.display());
                }
                Ok((top, bottom))
            })
            .collect();
    }
    if a.pairs.len() % 2 != 0 {
        bail!("pairs come as TOP BOTTOM: {} files given, an odd number", a.pairs.len());
    }
    Ok(a.pairs.chunks(2).map(|p| (p[0].clone(), p[1].clone())).collect())
}

pub fn align(a: &AlignArgs) -> Result<()> {
    sd360_core::io::limits::set_max_pixels(a.max_pixels);
    if !super::has_extension(&a.output, "json") {
        bail!("{}: a rig is written as .json", a.output.display());
    }
    sd360_core::io::check_writable(&a.output)?;
    if a.max_rows < 64 {
        bail!("--max-rows must be at least 64, got {}", a.max_rows);
    }
    if let Some(file) = &a.import {
        return import(a, file);
    }
    let paths = pair_paths(a)?;
    let mut images = Vec::new();
    for (t, b) in &paths {
        images.push(color::read_pair(t, b)?);
    }
    let inputs: Vec<PairInput> = paths
        .iter()
        .zip(&images)
        .map(|((t, b), (ti, bi))| PairInput {
            name: format!("{} + {}", t.display(), b.display()),
            top: ti,
            bottom: bi,
        })
        .collect();
    let params = AlignParams { max_rows: a.max_rows, ..AlignParams::default() };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(a.threads).build().context("starting threads")?;
    let top_level = if a.pose_tags { Some(mean_levelling(&tags_of(paths.iter().map(|p| &p.0))?)) } else { None };
    if a.no_matching {
        let bottom_level = mean_levelling(&tags_of(paths.iter().map(|p| &p.1))?);
        let top_level = top_level.expect("--no-matching requires --pose-tags");
        let rig = pool.install(|| levelled(&inputs, top_level, bottom_level, a.baseline, &params))?;
        let note = sd360_core::serde_json::json!({"levelled_by": "GPano pose tags of both cameras (bar taken as plumb); turn from column profiles", "pairs": paths.len()});
        rig.write(&a.output, Some(note))?;
        let (tilt, turn) = tilt_and_turn(rig.bottom_to_top);
        println!(
            "from the pose tags: bottom camera tilted {:.3}° and turned {:.3}° against the top one, the top camera {:.3}° off level; written to {}",
            tilt.to_degrees(),
            turn.to_degrees(),
            tilt_and_turn(rig.top_to_rig).0.to_degrees(),
            a.output.display()
        );
        return Ok(());
    }
    let mut found = pool.install(|| estimate(&inputs, a.baseline, &params))?;
    if let Some(level) = top_level {
        found.rig.top_to_rig = level;
        eprintln!("sd360 align: the top camera is {:.3}° off level by its pose tags; the rig frame is levelled by them", tilt_and_turn(level).0.to_degrees());
    }
    for p in &found.pairs {
        eprintln!(
            "sd360 align: {}: {} corners, {} matches, {} inliers, residual {:.4}°",
            p.name, p.corners, p.matches, p.inliers, p.rms_deg
        );
    }
    let report = sd360_core::serde_json::to_value(&found).expect("report serialises");
    found.rig.write(&a.output, Some(report))?;
    let s = found.sigma_deg;
    println!(
        "bottom camera tilted {:.3}° and turned {:.3}° against the top one (±{:.3}°, {:.3}°, {:.3}° \
         about x, y, z); residual {:.4}° ({:.2} px at {} rows) over {} pairs; written to {}",
        found.tilt_deg,
        found.turn_deg,
        s[0],
        s[1],
        s[2],
        found.rms_deg,
        found.rms_px,
        found.matched_height,
        found.pairs.len(),
        a.output.display()
    );
    Ok(())
}

fn import(a: &AlignArgs, file: &Path) -> Result<()> {
    let frames = match a.frames {
        FramesArg::Optical => Frames::Optical,
        FramesArg::Sd360 => Frames::Sd360,
    };
    if a.cameras.len() != 2 {
        bail!("--cameras takes two names, TOP,BOTTOM (got {})", a.cameras.join(","));
    }
    let ext = file.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    let mut rig = match ext.as_deref() {
        Some("yaml" | "yml") => import::from_kalibr(file, &a.cameras[0], &a.cameras[1], frames)?,
        Some("json") => import::from_stereo_json(file, frames)?,
        _ => bail!("{}: expected a Kalibr camchain (.yaml) or a stereo calibration (.json)", file.display()),
    };
    if a.baseline.is_some() {
        rig.baseline = a.baseline;
    }
    let source = sd360_core::serde_json::json!({"imported_from": file.display().to_string()});
    rig.write(&a.output, Some(source))?;
    let (tilt, turn) = tilt_and_turn(rig.bottom_to_top);
    let (axis_tilt, _) = tilt_and_turn(rig.top_to_rig);
    let baseline = rig.baseline.map_or("unknown".to_string(), |b| format!("{b:.4} m"));
    println!(
        "bottom camera tilted {tilt:.3}° and turned {turn:.3}° against the top one, the baseline \
         {axis_tilt:.3}° off the top camera's vertical, {baseline}; written to {}",
        a.output.display(),
        tilt = tilt.to_degrees(),
        turn = turn.to_degrees(),
        axis_tilt = axis_tilt.to_degrees(),
    );
    Ok(())
}

/// The pose tags of every image, or an error naming the first without them.
fn tags_of<'a>(paths: impl Iterator<Item = &'a PathBuf>) -> Result<Vec<PoseTags>> {
    paths
        .map(|p| {
            pose_tags::read(p)?.with_context(|| {
                format!("{}: no GPano:PosePitchDegrees / PoseRollDegrees in its XMP (needed by --pose-tags)", p.display())
            })
        })
        .collect()
}
