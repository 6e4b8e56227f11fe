//! `sd360 infer`: one pair, or every pair of two directories.

use super::{check_ply_path, check_preview_path, estimator};
use crate::args::{FrameArg, InferArgs, MethodArg, OutputKind};
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use sd360_core::io::{color, maps, ply, preview};
use sd360_core::photometric::{self, Photometric};
use sd360_core::pipeline::{Estimate, Estimator};
use sd360_core::pointcloud::{self, CloudOptions};
use sd360_core::rig::align::AlignParams;
use sd360_core::rig::aligner::Aligner;
use sd360_core::rig::Rig;
use sd360_core::MapKind;
use std::path::{Path, PathBuf};

/// Where one pair's results go; every field optional.
#[derive(Debug, Default)]
struct Targets {
    depth: Option<PathBuf>,
    disparity: Option<PathBuf>,
    preview: Option<PathBuf>,
    ply: Option<PathBuf>,
    confidence: Option<PathBuf>,
}

/// Where a path points once written: its folder resolved (links, `..`), its own name kept.
fn resolved(path: &Path) -> PathBuf {
    let name = path.file_name().map(PathBuf::from).unwrap_or_default();
    std::fs::canonicalize(sd360_core::io::output_dir(path)).map_or_else(|_| path.to_owned(), |d| d.join(name))
}

impl Targets {
    fn paths(&self) -> Vec<&PathBuf> {
        [&self.depth, &self.disparity, &self.preview, &self.ply, &self.confidence].into_iter().flatten().collect()
    }

    /// Whether every output is there and not empty.
    fn on_disk(&self) -> bool {
        crate::stop::all_written(&self.paths())
    }

    /// No output may overwrite an input or another output.
    fn check_distinct(&self, inputs: &[&Path]) -> Result<()> {
        let outs = self.paths();
        for (i, o) in outs.iter().enumerate() {
            let r = resolved(o);
            if let Some(input) = inputs.iter().find(|p| resolved(p) == r) {
                bail!("{}: this output would overwrite the input {}", o.display(), input.display());
            }
            if let Some(other) = outs[..i].iter().find(|p| resolved(p) == r) {
                bail!("{}: two outputs on one path ({} too)", o.display(), other.display());
            }
        }
        Ok(())
    }

    fn check(&self) -> Result<()> {
        if let Some(p) = &self.depth {
            maps::check_map_path(p)?;
        }
        if let Some(p) = &self.disparity {
            maps::check_map_path(p)?;
        }
        if let Some(p) = &self.preview {
            check_preview_path(p)?;
        }
        if let Some(p) = &self.ply {
            check_ply_path(p)?;
        }
        if let Some(p) = &self.confidence {
            maps::check_map_path(p)?;
        }
        for p in self.paths() {
            sd360_core::io::check_writable(p)?;
        }
        if self.depth.is_none()
            && self.disparity.is_none()
            && self.preview.is_none()
            && self.ply.is_none()
            && self.confidence.is_none()
        {
            bail!("nothing to write: give -o DEPTH, --disparity, --preview, --ply or --confidence");
        }
        Ok(())
    }
}

/// Directory mode: the outputs of the pair whose top image is `top`.
fn pair_targets(a: &InferArgs, out_dir: &Path, top: &Path) -> Targets {
    let stem = top.file_stem().expect("listed file has a stem").to_string_lossy();
    let ext = a.format.extension();
    let out = |kind: &str, e: &str| out_dir.join(format!("{stem}.{kind}.{e}"));
    let wants = |k: OutputKind| a.outputs.contains(&k);
    Targets {
        depth: wants(OutputKind::Depth).then(|| out("depth", ext)),
        disparity: wants(OutputKind::Disparity).then(|| out("disparity", ext)),
        preview: wants(OutputKind::Preview).then(|| out("preview", "png")),
        ply: wants(OutputKind::Ply).then(|| out("cloud", "ply")),
        confidence: wants(OutputKind::Confidence).then(|| out("confidence", ext)),
    }
}

pub fn infer(a: &InferArgs) -> Result<()> {
    sd360_core::io::limits::set_max_pixels(a.run.max_pixels);
    let single = Targets {
        depth: a.output.clone(),
        disparity: a.disparity.clone(),
        preview: a.preview.clone(),
        ply: a.ply.clone(),
        confidence: a.confidence.clone(),
    };
    let wants_confidence = a.confidence.is_some() || (a.top_dir.is_some() && a.outputs.contains(&OutputKind::Confidence));
    if wants_confidence && a.run.method == MethodArg::Network {
        bail!("only semi-global matching gives a confidence: add --method sgm or --method fused");
    }
    if a.top_dir.is_none() {
        single.check()?;
        single.check_distinct(&[a.top.as_deref().unwrap(), a.bottom.as_deref().unwrap()])?;
        // The inputs' headers before the model is loaded: a bad file fails in milliseconds.
        let (h, w) = color::probe_pair(a.top.as_ref().unwrap(), a.bottom.as_ref().unwrap())?;
        if let Some(note) = sd360_core::io::limits::pair_memory_note(w as u64, h as u64) {
            eprintln!("sd360: note: {note}");
        }
    }
    let mut aligner = match &a.rig {
        Some(path) if path.as_os_str() == "auto" => Some(Aligner::per_pair(AlignParams::default())),
        Some(path) => {
            let rig = Rig::read(path)?;
            if rig.is_ideal() {
                eprintln!("sd360: {}: a perfectly built rig, the images are used as they are", path.display());
            }
            Some(Aligner::new(rig))
        }
        None => None,
    };
    let baseline = a.run.baseline.or_else(|| aligner.as_ref().and_then(|al| al.rig.baseline));
    let (mut estimator, _) = estimator::build(&a.run)?;
    let ctx = Shared { a, baseline, clouds: CloudOptions { min_range: 0.0, max_range: a.max_range, pole_crop: a.pole_crop } };
    match (&a.top_dir, &a.bottom_dir, &a.out_dir) {
        (Some(t), Some(b), Some(o)) => directory(&ctx, &mut estimator, &mut aligner, t, b, o),
        _ => {
            let (top, bottom) = (a.top.as_ref().unwrap(), a.bottom.as_ref().unwrap());
            if let Some(p) = pair(&ctx, &mut estimator, &mut aligner, top, bottom, &single)? {
                println!("{}", photometric_line(&top.display().to_string(), &p));
            }
            Ok(())
        }
    }
}

/// What every pair of one run shares.
struct Shared<'a> {
    a: &'a InferArgs,
    /// The flag's, else the rig file's, else none (the model's).
    baseline: Option<f64>,
    clouds: CloudOptions,
}

/// Runs one pair and writes its outputs; returns its photometric figures when asked for them.
fn pair(
    ctx: &Shared,
    estimator: &mut Estimator,
    aligner: &mut Option<Aligner>,
    top: &Path,
    bottom: &Path,
    targets: &Targets,
) -> Result<Option<Photometric>> {
    let (t, b) = color::read_pair(top, bottom)?;
    // With a rig, depth is estimated in the rig frame and, unless asked for that frame, turned
    // back to the top camera's pixels; the photometric check is made where the matching was.
    let aligned = aligner.as_mut().map(|al| {
        let images = al.align(&t, &b);
        if let Some(why) = al.take_note() {
            eprintln!("sd360: warning: {} + {}: used as it is, no rig found in the pair: {why}", top.display(), bottom.display());
        }
        images
    });
    let (tm, bm) = aligned.as_ref().map_or((&t, &b), |(t2, b2)| (t2, b2));
    let estimate = estimator
        .estimate(tm, bm, ctx.baseline)
        .with_context(|| format!("{} + {}", top.display(), bottom.display()))?;
    let photometric = if ctx.a.photometric { Some(photometric::check(tm, bm, &estimate.disparity)?) } else { None };
    match aligner.as_mut() {
        Some(al) if ctx.a.frame == FrameArg::Top => write(&al.to_top_frame(&estimate), &t, ply::TOP_FRAME, ctx, targets)?,
        Some(_) => write(&estimate, tm, ply::RIG_FRAME, ctx, targets)?,
        None => write(&estimate, &t, ply::TOP_FRAME, ctx, targets)?,
    }
    Ok(photometric)
}

fn photometric_line(name: &str, p: &Photometric) -> String {
    format!(
        "{name}: photometric ratio {:.3} (best constant disparity {:.2}°: {:.3})",
        p.ratio, p.best_constant_deg, p.best_constant_ratio
    )
}

fn write(e: &Estimate, top: &color::ColorImage, frame: &str, ctx: &Shared, targets: &Targets) -> Result<()> {
    if let Some(p) = &targets.depth {
        maps::write_map(p, &e.depth, MapKind::Depth)?;
    }
    if let Some(p) = &targets.disparity {
        maps::write_map(p, &e.disparity, MapKind::Disparity)?;
    }
    if let Some(p) = &targets.preview {
        preview::write_preview(p, &e.depth, MapKind::Depth)?;
    }
    if let Some(p) = &targets.ply {
        let cloud = pointcloud::from_depth(&e.depth, Some(top), &ctx.clouds)?;
        ply::write_ply(p, &cloud, ply::PlyFormat::default(), frame)?;
    }
    if let Some(p) = &targets.confidence {
        let conf = e.confidence.as_ref().context("this method gives no confidence")?;
        maps::write_map(p, conf, MapKind::Confidence)?;
    }
    Ok(())
}

/// The .png and .jpg files of a directory, sorted by name.
pub(super) fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut tops: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot list directory", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && color::is_supported_image(p))
        .collect();
    tops.sort();
    if tops.is_empty() {
        bail!("{}: no .png or .jpg images", dir.display());
    }
    Ok(tops)
}

/// Outputs are named by stem, so two top images with one stem would overwrite each other's: an
/// error naming both. Bottom images without a top one are reported (they are not used).
fn check_pair_names(tops: &[PathBuf], bottom_dir: &Path) -> Result<()> {
    let mut by_stem: std::collections::BTreeMap<String, &PathBuf> = Default::default();
    for t in tops {
        let stem = t.file_stem().expect("listed file has a stem").to_string_lossy().into_owned();
        if let Some(other) = by_stem.insert(stem.clone(), t) {
            bail!(
                "{} and {}: two top images with the stem {stem:?} would write the same outputs; rename one",
                other.display(),
                t.display()
            );
        }
    }
    let names: std::collections::BTreeSet<_> = tops.iter().filter_map(|t| t.file_name()).collect();
    let orphans: Vec<String> = list_images(bottom_dir)
        .unwrap_or_default()
        .iter()
        .filter(|b| b.file_name().is_some_and(|n| !names.contains(n)))
        .map(|b| b.display().to_string())
        .collect();
    if !orphans.is_empty() {
        let shown: Vec<&str> = orphans.iter().take(5).map(String::as_str).collect();
        let more = if orphans.len() > 5 { format!(" and {} more", orphans.len() - 5) } else { String::new() };
        eprintln!(
            "sd360: warning: {} bottom image(s) without a top image of the same name, not used: {}{more}",
            orphans.len(),
            shown.join(", ")
        );
    }
    Ok(())
}

fn directory(
    ctx: &Shared,
    estimator: &mut Estimator,
    aligner: &mut Option<Aligner>,
    top_dir: &Path,
    bottom_dir: &Path,
    out_dir: &Path,
) -> Result<()> {
    let a = ctx.a;
    let tops = list_images(top_dir)?;
    check_pair_names(&tops, bottom_dir)?;
    std::fs::create_dir_all(out_dir).with_context(|| format!("{}: cannot create", out_dir.display()))?;
    sd360_core::io::check_writable(&out_dir.join("outputs"))?;
    let bar = ProgressBar::new(tops.len() as u64).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} pairs, {elapsed} elapsed, eta {eta} {msg}")
            .expect("progress template"),
    );
    let stop = crate::stop::Stop::install();
    let mut failed = 0;
    let mut skipped = 0;
    let mut ratios = Vec::new();
    let mut interrupted = false;
    for top in &tops {
        if stop.requested() {
            interrupted = true;
            break;
        }
        let name = top.file_name().expect("listed file has a name");
        let stem = top.file_stem().expect("listed file has a stem").to_string_lossy();
        let targets = pair_targets(a, out_dir, top);
        bar.set_message(stem.to_string());
        if a.skip_existing && targets.on_disk() {
            skipped += 1;
            bar.inc(1);
            continue;
        }
        stop.set_in_flight(targets.paths().into_iter().cloned().collect());
        let bottom = bottom_dir.join(name);
        let result = if bottom.is_file() {
            pair(ctx, estimator, aligner, top, &bottom, &targets)
        } else {
            Err(anyhow::anyhow!("{}: no bottom image for {}", bottom.display(), top.display()))
        };
        if let Ok(Some(p)) = &result {
            bar.suspend(|| println!("{}", photometric_line(&stem, p)));
            ratios.push(p.ratio);
        }
        if let Err(e) = result {
            failed += 1;
            // `suspend` prints whether or not the bar is drawn (`println` is silent when stderr is
            // not a terminal, which would hide the failure from logs).
            bar.suspend(|| eprintln!("sd360: error: {e:#}"));
        }
        stop.set_in_flight(Vec::new());
        bar.inc(1);
    }
    // Before finishing the bar, which moves it to the end.
    let attempted = bar.position() as usize;
    bar.finish_and_clear();
    let done = attempted - failed - skipped;
    let already = if skipped > 0 { format!(" ({skipped} already there)") } else { String::new() };
    // Counted on disk, not from the loop: what a user will find there.
    let complete = tops.iter().filter(|t| pair_targets(a, out_dir, t).on_disk()).count();
    eprintln!(
        "sd360: {done} of {} pairs written to {}{already}; {complete} pairs complete there",
        tops.len(),
        out_dir.display()
    );
    if interrupted {
        bail!(
            "stopped by a signal after {attempted} of {} pairs (each output is whole); run again with \
             --skip-existing to do the rest",
            tops.len()
        );
    }
    if !ratios.is_empty() {
        println!("mean photometric ratio of {} pairs: {:.3}", ratios.len(), ratios.iter().sum::<f64>() / ratios.len() as f64);
    }
    if failed > 0 {
        bail!("{failed} of {} pairs failed (listed above)", tops.len());
    }
    Ok(())
}
