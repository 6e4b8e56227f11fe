//! Datasets on disk, in the layout of the paper's sets:
//! `<out>/<split>/image_up/<n>.png`, `image_down/<n>.png`, `disp_up/<n>.npy` (float32 degrees),
//! `depth_up/<n>.npy` (float32 metres), 0 = invalid, plus `<out>/<split>/meta.json`. Photographic
//! splits also have `valid_up/<n>.png` (8-bit grey, 255 where the ground truth holds), because
//! their sky is a valid disparity of 0.
//!
//! Every file is written atomically, so a pair whose four files exist is complete: rendering again
//! into the same folder skips those and renders the rest, and a larger count adds pairs.

use crate::config::{SynthConfig, PHOTOGRAPHIC_VERSION, RENDERER_VERSION};
use crate::error::{Result, SynthError};
use crate::render::{render_pair, RenderedPair};
use image::ImageEncoder;
use rayon::prelude::*;
use sd360_core::io::color::write_rgb8_png;
use sd360_core::io::maps::write_map;
use sd360_core::io::write_atomic;
use sd360_core::{MapKind, ScalarMap};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// The files of pair `n`.
#[derive(Debug, Clone)]
pub struct PairPaths {
    pub image_up: PathBuf,
    pub image_down: PathBuf,
    pub disp_up: PathBuf,
    pub depth_up: PathBuf,
    /// The validity mask, in photographic splits.
    pub valid_up: Option<PathBuf>,
}

impl PairPaths {
    pub fn new(split_dir: &Path, n: u64) -> Self {
        PairPaths {
            image_up: split_dir.join("image_up").join(format!("{n}.png")),
            image_down: split_dir.join("image_down").join(format!("{n}.png")),
            disp_up: split_dir.join("disp_up").join(format!("{n}.npy")),
            depth_up: split_dir.join("depth_up").join(format!("{n}.npy")),
            valid_up: None,
        }
    }

    /// The same with the validity mask (photographic splits).
    pub fn with_mask(mut self, split_dir: &Path, n: u64) -> Self {
        self.valid_up = Some(split_dir.join("valid_up").join(format!("{n}.png")));
        self
    }

    pub fn all(&self) -> Vec<&Path> {
        let mut v: Vec<&Path> = vec![
            &self.image_up,
            &self.image_down,
            &self.disp_up,
            &self.depth_up,
        ];
        v.extend(self.valid_up.as_deref());
        v
    }

    /// Whether every file of the pair is there and whole for an `h x w` pair: PNGs end with
    /// their IEND chunk, `.npy` files hold exactly `h x w` float32 after their header. A file cut
    /// short (a full disk, a copy interrupted) is rendered again instead of counted as done.
    pub fn complete(&self, h: usize, w: usize) -> bool {
        self.all().iter().all(|p| match p.extension().and_then(|e| e.to_str()) {
            Some("npy") => npy_is_whole(p, h * w * 4),
            _ => png_is_whole(p),
        })
    }
}

fn png_is_whole(path: &Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut f) = std::fs::File::open(path) else { return false };
    let mut tail = [0u8; 12];
    f.seek(SeekFrom::End(-12)).is_ok() && f.read_exact(&mut tail).is_ok() && &tail[4..8] == b"IEND"
}

fn npy_is_whole(path: &Path, data_bytes: usize) -> bool {
    use std::io::Read;
    let Ok(mut f) = std::fs::File::open(path) else { return false };
    let mut head = [0u8; 12];
    if f.read_exact(&mut head).is_err() || &head[..6] != b"\x93NUMPY" {
        return false;
    }
    // Version 1 has a 2-byte header length, versions 2 and 3 a 4-byte one.
    let (prefix, header) = match head[6] {
        1 => (10, u16::from_le_bytes([head[8], head[9]]) as usize),
        _ => (12, u32::from_le_bytes([head[8], head[9], head[10], head[11]]) as usize),
    };
    f.metadata().is_ok_and(|m| m.len() as usize == prefix + header + data_bytes)
}

/// What happened to one pair; passed to the progress callback as each pair finishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairStatus {
    Rendered(u64),
    /// All four files were already there.
    Skipped(u64),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DatasetSummary {
    pub rendered: u64,
    pub skipped: u64,
}

pub const SUBDIRS: [&str; 4] = ["image_up", "image_down", "disp_up", "depth_up"];

/// Writes one rendered pair.
pub fn write_pair(paths: &PairPaths, pair: &RenderedPair) -> Result<()> {
    let (h, w) = (pair.height, pair.width);
    write_map(
        &paths.depth_up,
        &ScalarMap::new(h, w, pair.depth.clone()),
        MapKind::Depth,
    )?;
    write_map(
        &paths.disp_up,
        &ScalarMap::new(h, w, pair.disparity.clone()),
        MapKind::Disparity,
    )?;
    if let Some(p) = &paths.valid_up {
        write_atomic(p, |out| {
            image::codecs::png::PngEncoder::new(out)
                .write_image(
                    &pair.valid,
                    w as u32,
                    h as u32,
                    image::ExtendedColorType::L8,
                )
                .map_err(std::io::Error::other)
        })?;
    }
    write_rgb8_png(&paths.image_down, w, h, &pair.bottom)?;
    // The top image last: a reader listing image_up finds only pairs whose other files exist.
    write_rgb8_png(&paths.image_up, w, h, &pair.top)?;
    Ok(())
}

/// The settings that decide the pixels, as recorded in `meta.json`.
fn settings(cfg: &SynthConfig) -> Vec<(&'static str, Value)> {
    let mut v = vec![
        ("renderer_version", json!(RENDERER_VERSION)),
        ("split", json!(cfg.split.name())),
        ("height", json!(cfg.height)),
        ("width", json!(cfg.width())),
        ("baseline", json!(cfg.baseline)),
        ("seed", json!(cfg.seed)),
        ("samples", json!(cfg.samples)),
        ("max_yaw_deg", json!(cfg.max_yaw_deg)),
        ("camera_effects", json!(cfg.camera_effects)),
    ];
    if let Some(m) = &cfg.misalign {
        let rows = m.bottom_to_top().transpose().to_cols_array_2d();
        v.push((
            "misalign",
            json!({"tilt_deg": m.tilt_deg, "yaw_deg": m.yaw_deg, "axis_lon_deg": m.axis_lon_deg,
                   "bottom_to_top": rows}),
        ));
    }
    // Only photographic splits carry these, so procedural splits rendered before the style
    // existed still resume.
    if let Some(p) = &cfg.photo {
        v.extend([
            ("style", json!("photographic")),
            ("photographic_version", json!(PHOTOGRAPHIC_VERSION)),
            ("textures", json!(p.surface_count())),
            ("pictures", json!(p.picture_count())),
            (
                "texture_digest",
                json!(format!("{:016x}", p.library.digest)),
            ),
            (
                "furniture_models",
                json!(p.furniture.as_ref().map_or(0, |f| f.meshes.len())),
            ),
            (
                "furniture_digest",
                json!(format!(
                    "{:016x}",
                    p.furniture.as_ref().map_or(0, |f| f.digest)
                )),
            ),
        ]);
    }
    v
}

fn meta_json(cfg: &SynthConfig, count: u64) -> Value {
    let mut m = serde_json::Map::new();
    m.insert("renderer".into(), json!("sd360-synth"));
    m.insert("crate_version".into(), json!(env!("CARGO_PKG_VERSION")));
    for (k, v) in settings(cfg) {
        m.insert(k.into(), v);
    }
    m.insert("count".into(), json!(count));
    m.insert(
        "disparity".into(),
        json!("degrees, theta_bottom - theta_top, 0 = invalid"),
    );
    m.insert(
        "depth".into(),
        json!("metres along the top camera's ray, 0 = invalid"),
    );
    m.insert(
        "layout".into(),
        json!("image_up/<n>.png, image_down/<n>.png, disp_up/<n>.npy, depth_up/<n>.npy"),
    );
    Value::Object(m)
}

/// Reads `meta.json` of a split, if there is one, and checks it was rendered with `cfg`'s settings.
/// Returns the pair count it records.
pub fn check_meta(split_dir: &Path, cfg: &SynthConfig) -> Result<Option<u64>> {
    let path = split_dir.join("meta.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(SynthError::Io { path, source }),
    };
    let meta: Value = serde_json::from_str(&text).map_err(|e| SynthError::Meta {
        path: path.clone(),
        message: e.to_string(),
    })?;
    for (field, want) in settings(cfg) {
        let have = meta.get(field).cloned().unwrap_or(Value::Null);
        // Numbers compare by value: 0.2 written by one version reads back as 0.2.
        let same = match (have.as_f64(), want.as_f64()) {
            (Some(a), Some(b)) => a == b,
            _ => have == want,
        };
        if !same {
            return Err(SynthError::Mismatch {
                path,
                field: field.to_string(),
                existing: have.to_string(),
                requested: want.to_string(),
            });
        }
    }
    if cfg.photo.is_none() {
        if let Some(style) = meta.get("style") {
            return Err(SynthError::Mismatch {
                path,
                field: "style".into(),
                existing: style.to_string(),
                requested: "\"procedural\"".into(),
            });
        }
    }
    Ok(meta.get("count").and_then(Value::as_u64))
}

fn write_meta(split_dir: &Path, cfg: &SynthConfig, count: u64) -> Result<()> {
    let text = serde_json::to_string_pretty(&meta_json(cfg, count)).expect("JSON of plain values");
    write_atomic(&split_dir.join("meta.json"), |w| {
        w.write_all(text.as_bytes())?;
        w.write_all(b"\n")
    })?;
    Ok(())
}

/// Renders pairs `0..count` of `cfg.split` into `out/<split>/`, skipping complete pairs, in
/// parallel. `progress` is called once per pair, from worker threads, as each finishes.
pub fn render_dataset(
    cfg: &SynthConfig,
    out: &Path,
    count: u64,
    progress: &(dyn Fn(PairStatus) + Sync),
) -> Result<DatasetSummary> {
    cfg.validate()?;
    let split_dir = out.join(cfg.split.name());
    let photographic = cfg.photo.is_some();
    let subdirs = SUBDIRS
        .iter()
        .copied()
        .chain(photographic.then_some("valid_up"));
    for sub in subdirs {
        let dir = split_dir.join(sub);
        std::fs::create_dir_all(&dir).map_err(|source| SynthError::Io { path: dir, source })?;
    }
    let previous = check_meta(&split_dir, cfg)?.unwrap_or(0);
    // Claim the folder for these settings before the first pair lands in it.
    write_meta(&split_dir, cfg, previous)?;

    let statuses: Vec<PairStatus> = (0..count)
        .into_par_iter()
        .map(|n| -> Result<PairStatus> {
            let mut paths = PairPaths::new(&split_dir, n);
            if photographic {
                paths = paths.with_mask(&split_dir, n);
            }
            let status = if paths.complete(cfg.height, cfg.width()) {
                PairStatus::Skipped(n)
            } else {
                write_pair(&paths, &render_pair(cfg, n))?;
                PairStatus::Rendered(n)
            };
            progress(status);
            Ok(status)
        })
        .collect::<Result<_>>()?;
    write_meta(&split_dir, cfg, previous.max(count))?;
    let rendered = statuses
        .iter()
        .filter(|s| matches!(s, PairStatus::Rendered(_)))
        .count() as u64;
    Ok(DatasetSummary {
        rendered,
        skipped: count - rendered,
    })
}
