//! `sd360 synth`: render a synthetic dataset split (sd360-synth) with a progress bar.

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use sd360_synth::mesh::MeshLibrary;
use sd360_synth::texture_library::DEFAULT_TEXTURE_SIZE;
use sd360_synth::{
    render_dataset, write_preview, Misalign, PairStatus, Photographic, Split, SynthConfig, TextureLibrary,
};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SplitArg {
    Train,
    Val,
    Test,
}

impl From<SplitArg> for Split {
    fn from(s: SplitArg) -> Self {
        match s {
            SplitArg::Train => Split::Train,
            SplitArg::Val => Split::Val,
            SplitArg::Test => Split::Test,
        }
    }
}

/// Render a synthetic top-bottom 360° stereo dataset with exact ground truth.
///
/// Writes <OUT>/<SPLIT>/image_up/<n>.png, image_down/<n>.png, disp_up/<n>.npy (float32 degrees),
/// depth_up/<n>.npy (float32 metres), 0 = invalid, and meta.json. Pair n depends only on the seed,
/// the split, n and the textures given: running again skips complete pairs, a larger --count adds
/// pairs.
///
/// Without --textures the rooms are procedural; with it they are photographic: photographs on
/// walls, floors and furniture, pictures on posters and in windows, gloss and reflections, clutter
/// in a share of the scenes, consumer-camera optics, tone curves and JPEG, small rig errors
/// (scripts/assets.sh installs the texture packages the default model was trained on).
#[derive(Debug, Args)]
#[command(
    after_help = "Examples:\n  sd360 synth --out data/synth --count 20 --preview synth.png\n  \
sd360 synth --out data/synth --count 200 --split val --seed 7 --height 256\n  \
sd360 synth --out data/photo --count 20 --textures .cache/assets/train --pictures .cache/assets/pictures \\\n    \
--furniture .cache/assets/furniture"
)]
pub struct SynthArgs {
    /// Dataset folder; the split's pairs go into <OUT>/<SPLIT>/.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of pairs in the split (pairs 0..N; existing complete ones are kept), at most
    /// 10,000,000.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=10_000_000))]
    pub count: u64,
    /// Which split; each has its own scenes for the same seed.
    #[arg(long, value_enum, default_value_t = SplitArg::Train)]
    pub split: SplitArg,
    /// Image height in rows (width is twice it); a multiple of 16.
    #[arg(long, default_value_t = 512)]
    pub height: usize,
    /// Distance between the two cameras, metres.
    #[arg(long, default_value_t = sd360_core::DEFAULT_BASELINE)]
    pub baseline: f64,
    /// Seed of the whole dataset.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Colour anti-aliasing: 1 = pixel centre, 2 = quincunx (5 samples for 2 rays), n ≥ 3 = n x n grid.
    #[arg(long, default_value_t = 2)]
    pub samples: u32,
    /// Largest turn of the rig about the vertical, degrees (0..=180).
    #[arg(long, default_value_t = 180.0)]
    pub max_yaw: f64,
    /// Make the two cameras photometrically identical (no exposure, white-balance, blur or noise
    /// differences).
    #[arg(long)]
    pub no_camera_effects: bool,
    /// Photographic style: folders, archives (.zip, .pk3, .jar, .sh3f) or files of surface
    /// textures (PNG, JPEG, TGA, WebP); may be given several times.
    #[arg(long, value_name = "PATH")]
    pub textures: Vec<PathBuf>,
    /// Images for posters, pictures, rugs and views through windows (default: the textures).
    #[arg(long, value_name = "PATH", requires = "textures")]
    pub pictures: Vec<PathBuf>,
    /// Furniture meshes: Sweet Home 3D catalogues (.sh3f, or folders holding them) placed in the
    /// photographic rooms with their materials and textures.
    #[arg(long, value_name = "PATH", requires = "textures")]
    pub furniture: Vec<PathBuf>,
    /// Longest side textures are kept at, pixels (larger images are shrunk when loaded).
    #[arg(long, default_value_t = DEFAULT_TEXTURE_SIZE, requires = "textures")]
    pub texture_size: u32,
    /// A known rig error for every pair: the bottom camera tilted by this many degrees (about the
    /// horizontal axis at --misalign-axis), replacing the photographic style's random rig errors;
    /// recorded in meta.json as the rig's bottom_to_top rotation. 0 with --misalign-yaw 0 renders
    /// a perfectly built rig.
    #[arg(long, value_name = "DEG")]
    pub misalign_tilt: Option<f64>,
    /// With --misalign-tilt: the bottom camera's turn about the vertical, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 0.0, requires = "misalign_tilt")]
    pub misalign_yaw: f64,
    /// With --misalign-tilt: longitude of the tilt's axis in the top camera's frame, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 30.0, requires = "misalign_tilt")]
    pub misalign_axis: f64,
    /// Also write a contact sheet (PNG) of the first pairs: top | bottom | depth.
    #[arg(long)]
    pub preview: Option<PathBuf>,
    /// Pairs on the contact sheet.
    #[arg(long, default_value_t = 4)]
    pub preview_pairs: u64,
}

impl SynthArgs {
    /// The settings, with the photographs loaded (reported on stderr).
    pub fn config(&self) -> Result<SynthConfig> {
        let photo = if self.textures.is_empty() {
            None
        } else {
            let load = |paths: &[PathBuf], what: &str| -> Result<TextureLibrary> {
                let lib = TextureLibrary::load(paths, self.texture_size)
                    .with_context(|| format!("loading the {what}"))?;
                eprintln!(
                    "sd360 synth: {} {what} ({} images skipped: too small or unreadable)",
                    lib.len(),
                    lib.skipped.len()
                );
                Ok(lib)
            };
            let textures = load(&self.textures, "textures")?;
            let pictures = if self.pictures.is_empty() {
                None
            } else {
                Some(load(&self.pictures, "pictures")?)
            };
            let photo = Photographic::new(textures, pictures);
            Some(if self.furniture.is_empty() {
                photo
            } else {
                let meshes = MeshLibrary::load(&self.furniture, self.texture_size)
                    .context("loading the furniture")?;
                eprintln!(
                    "sd360 synth: {} furniture models ({} left out: doors, windows, too large or \
                     unreadable)",
                    meshes.meshes.len(),
                    meshes.skipped.len()
                );
                photo.with_furniture(meshes)
            })
        };
        Ok(SynthConfig {
            height: self.height,
            baseline: self.baseline,
            seed: self.seed,
            split: self.split.into(),
            samples: self.samples,
            max_yaw_deg: self.max_yaw,
            camera_effects: !self.no_camera_effects,
            photo,
            misalign: self.misalign_tilt.map(|tilt_deg| Misalign {
                tilt_deg,
                yaw_deg: self.misalign_yaw,
                axis_lon_deg: self.misalign_axis,
            }),
        })
    }
}

pub fn run(args: &SynthArgs) -> Result<()> {
    if let Some(p) = &args.preview {
        if !p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")) {
            bail!("{}: a preview is written as .png", p.display());
        }
        if args.preview_pairs == 0 {
            bail!("--preview-pairs must be at least 1");
        }
    }
    let cfg = args.config()?;
    cfg.validate()?;
    let split_dir = args.out.join(cfg.split.name());
    let bar = ProgressBar::new(args.count).with_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} pairs, {elapsed} elapsed, eta {eta} {msg}",
        )
        .expect("progress template"),
    );
    let start = Instant::now();
    let summary = render_dataset(&cfg, &args.out, args.count, &|status| {
        if let PairStatus::Skipped(_) = status {
            bar.set_message("(skipping pairs already on disk)");
        }
        bar.inc(1);
    })
    .with_context(|| format!("rendering into {}", split_dir.display()))?;
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let per_pair = if summary.rendered > 0 {
        format!(", {:.2} s per pair", secs / summary.rendered as f64)
    } else {
        String::new()
    };
    eprintln!(
        "sd360 synth: {} rendered, {} already there, in {}{per_pair}",
        summary.rendered,
        summary.skipped,
        split_dir.display()
    );
    if let Some(p) = &args.preview {
        let n = args.preview_pairs.min(args.count);
        write_preview(&cfg, n, p)
            .with_context(|| format!("writing the preview {}", p.display()))?;
        eprintln!("sd360 synth: contact sheet of {n} pairs in {}", p.display());
    }
    Ok(())
}
