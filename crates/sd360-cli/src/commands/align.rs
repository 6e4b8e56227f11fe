//! `sd360 align`: a rig file from one or more pairs of that rig.

use crate::args::AlignArgs;
use anyhow::{bail, Context, Result};
use sd360_core::io::color;
use sd360_core::rig::align::{align as estimate, AlignParams, PairInput};
use std::path::PathBuf;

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
    if !super::has_extension(&a.output, "json") {
        bail!("{}: a rig is written as .json", a.output.display());
    }
    if let Some(b) = a.baseline {
        if !(b.is_finite() && b > 0.0) {
            bail!("--baseline must be a positive number of metres, got {b}");
        }
    }
    if a.max_rows < 64 {
        bail!("--max-rows must be at least 64, got {}", a.max_rows);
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
    let found = pool.install(|| estimate(&inputs, a.baseline, &params))?;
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
