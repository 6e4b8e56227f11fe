//! A dataset split in the paper's layout (SPEC section 3), read as the Python trainer reads it:
//! `<root>/<split>/image_up/<n>.png`, `image_down/<n>.png`, `disp_up/<n>.npy` (float disparity
//! in degrees of the top view, 0 = invalid). Samples are the stems of `image_up/*.png`, in the
//! trainer's order (shorter names first, so numeric names sort numerically).
//!
//! A split may also have `valid_up/<n>.png` (8-bit, 255 = ground truth valid), as `sd360 synth`'s
//! photographic splits do, so that sky at infinity can be a valid disparity of 0. Where that
//! folder exists every sample must have its mask (a partial folder would mix two meanings of 0),
//! and the metrics use it ([`super::metrics`]); without it nothing changes.

use super::metrics::ValidMask;
use crate::error::{Error, Result};
use crate::io::color::{self, ColorImage};
use crate::io::write_atomic;
use crate::map::ScalarMap;
use image::ImageEncoder;
use ndarray::{Array2, Array3, Axis};
use ndarray_npy::ReadNpyExt;
use std::io::Read as _;
use std::path::{Path, PathBuf};

const FOLDERS: [&str; 3] = ["image_up", "image_down", "disp_up"];

/// The optional folder of ground-truth masks, `valid_up/<n>.png`.
pub const MASK_FOLDER: &str = "valid_up";

/// The split evaluated when none is named (the paper reports its test split).
pub const DEFAULT_SPLIT: &str = "test";

/// One pair and its ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The file stem shared by the three files.
    pub name: String,
    pub top: PathBuf,
    pub bottom: PathBuf,
    pub disparity: PathBuf,
    /// `valid_up/<name>.png`, where the split has that folder.
    pub valid: Option<PathBuf>,
}

/// A sample's files read, at their own size.
#[derive(Debug, Clone)]
pub struct LoadedSample {
    pub top: ColorImage,
    pub bottom: ColorImage,
    /// Degrees, 0 where invalid (NaN, infinite or negative in the file).
    pub disparity: ScalarMap,
    /// The mask, false also where the file's disparity was NaN, infinite or negative (see
    /// [`Sample::load`]).
    pub valid: Option<ValidMask>,
}

/// The samples of one split.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The folder that holds `image_up/`, `image_down/` and `disp_up/`.
    pub split_dir: PathBuf,
    /// The split asked for; when the folder given was itself a split folder, its name.
    pub split: String,
    /// True when the folder given was the split folder itself rather than the dataset root.
    pub given_split_dir: bool,
    pub samples: Vec<Sample>,
    /// Whether the split has `valid_up/` (then every sample has its mask).
    pub masks: bool,
    /// The split's `meta.json` (what `sd360 synth` records: seed, size, baseline), if present.
    pub meta: Option<serde_json::Value>,
}

impl Dataset {
    /// Lists `<dir>/<split>` (`split` None: [`DEFAULT_SPLIT`]). `dir` may also be the split
    /// folder itself, when that is unambiguous: it holds `image_up/`, has no `<split>/` below it,
    /// and either no split was asked for or the folder has the split's name. Fails, naming the
    /// path, on a missing folder, an empty split, an image without its bottom image or ground
    /// truth, or one without its mask where the split has `valid_up/`.
    pub fn open(dir: &Path, split: Option<&str>) -> Result<Self> {
        if !dir.is_dir() {
            return Err(Error::data(dir, "dataset folder not found"));
        }
        let name = split.unwrap_or(DEFAULT_SPLIT);
        let below = dir.join(name);
        let folder_name =
            dir.canonicalize().ok().and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
        let (split_dir, given_split_dir) = if below.join("image_up").is_dir() {
            (below, false)
        } else if dir.join("image_up").is_dir() && !below.exists() {
            if let Some(s) = split.filter(|s| folder_name.as_deref() != Some(*s)) {
                return Err(Error::data(
                    dir,
                    format!(
                        "this is itself a split folder (it holds image_up), not split {s:?}: give the \
                         dataset root, or this folder without --split"
                    ),
                ));
            }
            (dir.to_owned(), true)
        } else {
            return Err(Error::data(
                below.join("image_up"),
                "folder not found (expected <DIR>/<split>/image_up, image_down, disp_up, \
                 or DIR itself holding them)",
            ));
        };
        for f in FOLDERS {
            if !split_dir.join(f).is_dir() {
                return Err(Error::data(
                    split_dir.join(f),
                    "folder not found (the paper's layout needs image_up, image_down, disp_up)",
                ));
            }
        }
        let up = split_dir.join("image_up");
        let entries = std::fs::read_dir(&up).map_err(|e| Error::io(&up, e))?;
        let mut names = Vec::new();
        for entry in entries {
            let path = entry.map_err(|e| Error::io(&up, e))?.path();
            // Python's glob("*.png"): exactly that extension.
            if path.extension().is_some_and(|e| e == "png") && path.is_file() {
                if let Some(stem) = path.file_stem().and_then(|s| s.to_str()) {
                    names.push(stem.to_owned());
                }
            }
        }
        if names.is_empty() {
            return Err(Error::data(&up, "no .png images"));
        }
        names.sort_by(|a, b| (a.len(), a).cmp(&(b.len(), b)));
        let masks = split_dir.join(MASK_FOLDER).is_dir();
        let mut samples = Vec::with_capacity(names.len());
        for name in names {
            let s = Sample {
                top: up.join(format!("{name}.png")),
                bottom: split_dir.join("image_down").join(format!("{name}.png")),
                disparity: split_dir.join("disp_up").join(format!("{name}.npy")),
                valid: masks.then(|| split_dir.join(MASK_FOLDER).join(format!("{name}.png"))),
                name,
            };
            for p in [&s.bottom, &s.disparity] {
                if !p.is_file() {
                    return Err(Error::data(p, format!("file not found (needed by {})", s.top.display())));
                }
            }
            samples.push(s);
        }
        // After the other files, as the trainer checks them (list_samples).
        check_masks_complete(&split_dir, &samples)?;
        let meta_path = split_dir.join("meta.json");
        let meta = crate::io::input::read_text(&meta_path, crate::io::input::InputKind::Text).ok().map(|text| {
            serde_json::from_str(&text)
                .unwrap_or_else(|e| serde_json::Value::String(format!("unreadable meta.json: {e}")))
        });
        let split = match (given_split_dir, folder_name) {
            (true, Some(f)) => f,
            _ => name.to_owned(),
        };
        Ok(Self { split_dir, split, given_split_dir, samples, masks, meta })
    }

    /// Keeps the first `n` samples (the trainer's `limit`).
    pub fn truncate(&mut self, n: usize) {
        self.samples.truncate(n);
    }

    /// The `baseline` recorded in `meta.json`, if any (metres).
    pub fn meta_baseline(&self) -> Option<f64> {
        self.meta.as_ref()?.get("baseline")?.as_f64()
    }
}

/// Every sample has its mask where the split has `valid_up/`; else the first missing one is named.
fn check_masks_complete(split_dir: &Path, samples: &[Sample]) -> Result<()> {
    let missing: Vec<&Path> =
        samples.iter().filter_map(|s| s.valid.as_deref()).filter(|p| !p.is_file()).collect();
    match missing.first() {
        None => Ok(()),
        Some(first) => Err(Error::data(
            first,
            format!(
                "file not found: {} exists, so every sample needs its mask ({} of {} lack one)",
                split_dir.join(MASK_FOLDER).display(),
                missing.len(),
                samples.len()
            ),
        )),
    }
}

impl Sample {
    /// Cheap checks before any inference: both images decode far enough to give their size, the
    /// two sizes agree and are 2:1, the ground truth is readable and of that size, and so is the
    /// mask, if any, in a colour type the trainer accepts. Returns `(height, width)`.
    pub fn check(&self) -> Result<(usize, usize)> {
        let top = image_size(&self.top)?;
        let bottom = image_size(&self.bottom)?;
        if top.1 != 2 * top.0 || top.0 == 0 {
            return Err(Error::Aspect { path: self.top.clone(), width: top.1, height: top.0 });
        }
        color::check_same_size(&self.top, top, &self.bottom, bottom)?;
        let gt = read_ground_truth(&self.disparity)?;
        color::check_same_size(&self.top, top, &self.disparity, (gt.height, gt.width))?;
        if let Some(p) = &self.valid {
            // The header alone: the mask is decoded when the sample is loaded.
            let (file, _) = crate::io::input::open(p, crate::io::input::InputKind::Image)?;
            let mut head = Vec::with_capacity(26);
            file.take(26).read_to_end(&mut head).map_err(|e| Error::io(p, e))?;
            color::check_same_size(&self.top, top, p, mask_header(p, &head)?.size)?;
        }
        Ok(top)
    }

    /// The pair, its ground truth and its mask at their own size, checked as [`Sample::check`]
    /// does. The mask is cleared where the file's disparity is NaN, infinite or negative: the
    /// map holds those as 0, which a mask would otherwise admit, while the trainer's
    /// `0 <= gt < 68` excludes them.
    pub fn load(&self) -> Result<LoadedSample> {
        let (top, bottom) = color::read_pair(&self.top, &self.bottom)?;
        let raw = read_raw_ground_truth(&self.disparity)?;
        let (h, w) = raw.dim();
        color::check_same_size(&self.top, (top.height, top.width), &self.disparity, (h, w))?;
        let valid = match &self.valid {
            Some(p) => {
                let mask = read_valid_mask(p)?;
                color::check_same_size(&self.top, (top.height, top.width), p, (mask.height, mask.width))?;
                let data =
                    mask.data.iter().zip(&raw).map(|(&m, &g)| m && g.is_finite() && g >= 0.0).collect();
                Some(ValidMask::new(h, w, data))
            }
            None => None,
        };
        let disparity = ScalarMap::new(h, w, raw.into_iter().collect());
        Ok(LoadedSample { top, bottom, disparity, valid })
    }
}

fn image_size(path: &Path) -> Result<(usize, usize)> {
    color::probe_size(path)
}

/// A ground-truth disparity file: float32 or float64 `H x W`, or `H x W x C` of which channel 0 is
/// taken (as the trainer does). NaN, infinite and negative values become 0 (invalid), which the
/// metrics exclude anyway without a mask; with one, [`Sample::load`] clears the mask there.
pub fn read_ground_truth(path: &Path) -> Result<ScalarMap> {
    decode_ground_truth(path, &crate::io::input::read(path, crate::io::input::InputKind::Map)?)
}

/// A ground-truth file's bytes as [`read_ground_truth`] takes them; `path` names them in errors.
pub fn decode_ground_truth(path: &Path, bytes: &[u8]) -> Result<ScalarMap> {
    let array = decode_raw_ground_truth(path, bytes)?;
    let (h, w) = array.dim();
    Ok(ScalarMap::new(h, w, array.into_iter().collect()))
}

/// The file's values as float32, NaN and negative values kept (the masks need to see them).
fn read_raw_ground_truth(path: &Path) -> Result<Array2<f32>> {
    decode_raw_ground_truth(path, &crate::io::input::read(path, crate::io::input::InputKind::Map)?)
}

/// A ground-truth file's bytes as [`read_raw_ground_truth`] takes them; `path` names them in errors.
pub(crate) fn decode_raw_ground_truth(path: &Path, bytes: &[u8]) -> Result<Array2<f32>> {
    crate::io::maps::check_npy_shape(path, bytes)?;
    let two_d = Array2::<f32>::read_npy(bytes)
        .or_else(|_| Array2::<f64>::read_npy(bytes).map(|a| a.mapv(|v| v as f32)));
    if let Ok(array) = two_d {
        return Ok(array);
    }
    let array = Array3::<f32>::read_npy(bytes)
        .or_else(|_| Array3::<f64>::read_npy(bytes).map(|a| a.mapv(|v| v as f32)))
        .map_err(|e| {
            Error::data(path, format!("not a float32/float64 H x W (or H x W x C) .npy array ({e})"))
        })?;
    first_channel(array, path)
}

fn first_channel(a: Array3<f32>, path: &Path) -> Result<Array2<f32>> {
    if a.dim().2 == 0 {
        return Err(Error::data(path, "an H x W x 0 array holds no disparity"));
    }
    Ok(a.index_axis(Axis(2), 0).to_owned())
}

/// Nearest-neighbour resampling of a disparity map (invalid zeros must not be blended), with the
/// source index `floor((o + 0.5)·in/out)` of PIL's `Image.NEAREST`, which the trainer uses.
pub fn resize_nearest(map: &ScalarMap, height: usize, width: usize) -> ScalarMap {
    if (map.height, map.width) == (height, width) {
        return map.clone();
    }
    ScalarMap::new(height, width, nearest(&map.data, (map.height, map.width), (height, width)))
}

/// A mask resampled as its disparity map is (the trainer resizes both with `Image.NEAREST`, so a
/// pixel keeps its mask).
pub fn resize_mask(mask: &ValidMask, height: usize, width: usize) -> ValidMask {
    ValidMask::new(height, width, nearest(&mask.data, (mask.height, mask.width), (height, width)))
}

fn nearest<T: Copy>(data: &[T], (h_in, w_in): (usize, usize), (height, width): (usize, usize)) -> Vec<T> {
    let index = |o: usize, n_in: usize, n_out: usize| {
        (((o as f64 + 0.5) * n_in as f64 / n_out as f64).floor() as usize).min(n_in - 1)
    };
    let cols: Vec<usize> = (0..width).map(|c| index(c, w_in, width)).collect();
    let mut out = Vec::with_capacity(height * width);
    for r in 0..height {
        let src = index(r, h_in, height) * w_in;
        out.extend(cols.iter().map(|&c| data[src + c]));
    }
    out
}

/// What a mask file's PNG header says.
struct MaskHeader {
    /// `(height, width)`.
    size: (usize, usize),
    /// PNG colour type 3: grey levels come from the palette.
    palette: bool,
}

/// Reads the PNG header of a mask and refuses what the trainer refuses: it accepts PIL modes
/// `L`, `1` and `P` only, that is grey of 1 to 8 bits and palette images.
fn mask_header(path: &Path, bytes: &[u8]) -> Result<MaskHeader> {
    let head = match bytes.get(..26) {
        Some(h) if h[..8] == *b"\x89PNG\r\n\x1a\n" && h[12..16] == *b"IHDR" => h,
        _ => return Err(Error::data(path, "not a PNG (a valid_up mask must be an 8-bit single-channel PNG)")),
    };
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]) as usize;
    let (bits, colour) = (head[24], head[25]);
    let kind = match (colour, bits) {
        (0, 1 | 2 | 4 | 8) | (3, _) => None,
        (0, _) => Some(format!("{bits}-bit grey")),
        (2, _) => Some("RGB".into()),
        (4, _) => Some("grey with alpha".into()),
        (6, _) => Some("RGBA".into()),
        _ => Some(format!("PNG colour type {colour}")),
    };
    if let Some(kind) = kind {
        return Err(Error::data(
            path,
            format!("a valid_up mask must be an 8-bit single-channel PNG (grey or palette), got {kind}"),
        ));
    }
    Ok(MaskHeader { size: (be(&head[20..24]), be(&head[16..20])), palette: colour == 3 })
}

/// A `valid_up` mask, true where the trainer's `convert("L")` gives more than 127. Grey of fewer
/// bits is scaled to 8 (0..=255) by both decoders; a palette maps to grey with PIL's weights.
pub fn read_valid_mask(path: &Path) -> Result<ValidMask> {
    decode_valid_mask(path, &crate::io::input::read(path, crate::io::input::InputKind::Image)?)
}

/// A mask file's bytes as [`read_valid_mask`] takes them; `path` names them in errors.
pub(crate) fn decode_valid_mask(path: &Path, bytes: &[u8]) -> Result<ValidMask> {
    let header = mask_header(path, bytes)?;
    let decode = |message: String| Error::Decode { path: path.to_owned(), message };
    let image = crate::io::color::decode_image(path, bytes)?;
    let (w, h) = (image.width() as usize, image.height() as usize);
    // Grey with a tRNS chunk decodes with an alpha channel, a palette as RGB(A): the grey is
    // channel 0, or the palette colour's luminance.
    let grey: Vec<u8> = match (&image, header.palette) {
        (image::DynamicImage::ImageLuma8(g), false) => g.as_raw().clone(),
        (image::DynamicImage::ImageLumaA8(g), false) => g.pixels().map(|p| p[0]).collect(),
        (image::DynamicImage::ImageRgb8(c), true) => c.pixels().map(|p| pil_luminance(p.0)).collect(),
        (image::DynamicImage::ImageRgba8(c), true) => {
            c.pixels().map(|p| pil_luminance([p[0], p[1], p[2]])).collect()
        }
        (other, _) => return Err(decode(format!("unexpected decoded colour type {:?}", other.color()))),
    };
    Ok(ValidMask::new(h, w, grey.into_iter().map(|v| v > 127).collect()))
}

/// PIL's RGB -> L (ITU-R 601-2 luma in 16-bit fixed point, rounded), which its palette -> L uses.
fn pil_luminance([r, g, b]: [u8; 3]) -> u8 {
    ((r as u32 * 19595 + g as u32 * 38470 + b as u32 * 7471 + 0x8000) >> 16) as u8
}

/// Writes a mask as `sd360 synth` does: 8-bit grey PNG, 255 valid, 0 not.
pub fn write_valid_mask(path: &Path, mask: &ValidMask) -> Result<()> {
    let grey: Vec<u8> = mask.data.iter().map(|&v| if v { 255 } else { 0 }).collect();
    write_atomic(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(&grey, mask.width as u32, mask.height as u32, image::ExtendedColorType::L8)
            .map_err(std::io::Error::other)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray_npy::WriteNpyExt;

    fn write_sample(dir: &Path, name: &str, h: usize, gt_hw: (usize, usize)) {
        for f in FOLDERS {
            std::fs::create_dir_all(dir.join(f)).unwrap();
        }
        let rgb = vec![100u8; 3 * h * 2 * h];
        color::write_rgb8_png(&dir.join("image_up").join(format!("{name}.png")), 2 * h, h, &rgb).unwrap();
        color::write_rgb8_png(&dir.join("image_down").join(format!("{name}.png")), 2 * h, h, &rgb).unwrap();
        let gt = Array2::<f32>::from_elem(gt_hw, 3.0);
        let f = std::fs::File::create(dir.join("disp_up").join(format!("{name}.npy"))).unwrap();
        gt.write_npy(f).unwrap();
    }

    #[test]
    fn lists_in_numeric_order_from_root_or_split_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let split = tmp.path().join("test");
        for n in ["10", "2", "1"] {
            write_sample(&split, n, 16, (16, 32));
        }
        let d = Dataset::open(tmp.path(), None).unwrap();
        let names: Vec<_> = d.samples.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["1", "2", "10"]);
        assert!(!d.given_split_dir);
        assert_eq!(d.samples[0].check().unwrap(), (16, 32));
        let d = Dataset::open(&split, Some("test")).unwrap();
        assert!(d.given_split_dir);
        assert_eq!((d.split.as_str(), d.samples.len()), ("test", 3));
        assert!(Dataset::open(&split, None).unwrap().given_split_dir);
        // A split folder asked for as another split is ambiguous.
        let e = Dataset::open(&split, Some("val")).unwrap_err().to_string();
        assert!(e.contains("not split \"val\""), "{e}");
        let e = Dataset::open(tmp.path(), Some("val")).unwrap_err().to_string();
        assert!(e.contains("val/image_up"), "{e}");
    }

    #[test]
    fn missing_files_and_bad_sizes_are_named() {
        let tmp = tempfile::tempdir().unwrap();
        write_sample(tmp.path(), "0", 16, (16, 32));
        write_sample(tmp.path(), "1", 16, (8, 16));
        let d = Dataset::open(tmp.path(), None).unwrap();
        let e = d.samples[1].check().unwrap_err().to_string();
        assert!(e.contains("disp_up/1.npy") && e.contains("16x8"), "{e}");
        std::fs::write(&d.samples[0].disparity, b"not npy").unwrap();
        let e = d.samples[0].check().unwrap_err().to_string();
        assert!(e.contains("disp_up/0.npy") && e.contains(".npy array"), "{e}");
        std::fs::remove_file(&d.samples[0].bottom).unwrap();
        let e = Dataset::open(tmp.path(), None).unwrap_err().to_string();
        assert!(e.contains("image_down/0.png") && e.contains("not found"), "{e}");
    }

    #[test]
    fn palette_grey_is_pils_luminance() {
        // Values checked against PIL 13's Image.convert("L") of a "P" image.
        assert_eq!(pil_luminance([255, 255, 255]), 255);
        assert_eq!(pil_luminance([255, 0, 0]), 76);
        assert_eq!(pil_luminance([0, 255, 0]), 150);
        assert_eq!(pil_luminance([0, 0, 255]), 29);
        assert_eq!(pil_luminance([128, 128, 128]), 128);
    }

    #[test]
    fn ground_truth_may_have_a_channel_axis_and_nan() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("gt.npy");
        let mut a = Array3::<f64>::zeros((2, 4, 2));
        a[[0, 1, 0]] = 5.0;
        a[[0, 1, 1]] = 9.0;
        a[[1, 2, 0]] = f64::NAN;
        a.write_npy(std::fs::File::create(&path).unwrap()).unwrap();
        let m = read_ground_truth(&path).unwrap();
        assert_eq!((m.height, m.width), (2, 4));
        assert_eq!(m.data, [0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    }

    fn masked(h: usize, w: usize, f: impl Fn(usize) -> bool) -> ValidMask {
        ValidMask::new(h, w, (0..h * w).map(f).collect())
    }

    #[test]
    fn without_a_mask_folder_nothing_changes() {
        let tmp = tempfile::tempdir().unwrap();
        write_sample(tmp.path(), "0", 4, (4, 8));
        let d = Dataset::open(tmp.path(), None).unwrap();
        assert!(!d.masks && d.samples[0].valid.is_none());
        let loaded = d.samples[0].load().unwrap();
        assert!(loaded.valid.is_none());
        assert_eq!(loaded.disparity.data, vec![3.0; 32]);
    }

    #[test]
    fn a_partial_mask_folder_is_refused_naming_the_file() {
        let tmp = tempfile::tempdir().unwrap();
        for n in ["0", "1", "2"] {
            write_sample(tmp.path(), n, 4, (4, 8));
        }
        std::fs::create_dir(tmp.path().join(MASK_FOLDER)).unwrap();
        write_valid_mask(&tmp.path().join("valid_up/0.png"), &masked(4, 8, |_| true)).unwrap();
        let e = Dataset::open(tmp.path(), None).unwrap_err().to_string();
        assert!(e.contains("valid_up/1.png") && e.contains("not found") && e.contains("2 of 3"), "{e}");
        for n in ["1", "2"] {
            write_valid_mask(&tmp.path().join(format!("valid_up/{n}.png")), &masked(4, 8, |_| true)).unwrap();
        }
        let d = Dataset::open(tmp.path(), None).unwrap();
        assert!(d.masks);
        assert_eq!(d.samples[2].valid.as_deref(), Some(tmp.path().join("valid_up/2.png").as_path()));
    }

    #[test]
    fn masks_are_read_as_the_trainer_reads_them() {
        let tmp = tempfile::tempdir().unwrap();
        write_sample(tmp.path(), "0", 4, (4, 8));
        std::fs::create_dir(tmp.path().join(MASK_FOLDER)).unwrap();
        let path = tmp.path().join("valid_up/0.png");
        let mask = masked(4, 8, |i| i % 3 == 0);
        write_valid_mask(&path, &mask).unwrap();
        // NaN, infinite and negative disparities are 0 in the map but out of the mask (the
        // trainer's 0 <= gt < 68 drops them); a 0 stays in.
        let mut gt = Array2::<f32>::from_elem((4, 8), 3.0);
        gt[[0, 0]] = f32::NAN;
        gt[[0, 3]] = f32::INFINITY;
        gt[[1, 2]] = -1.0;
        gt[[2, 2]] = 0.0;
        gt.write_npy(std::fs::File::create(tmp.path().join("disp_up/0.npy")).unwrap()).unwrap();
        let d = Dataset::open(tmp.path(), None).unwrap();
        assert_eq!(d.samples[0].check().unwrap(), (4, 8));
        let loaded = d.samples[0].load().unwrap();
        let valid = loaded.valid.unwrap();
        let expected: Vec<bool> = (0..32).map(|i| i % 3 == 0 && ![0, 3, 10].contains(&i)).collect();
        assert_eq!(valid.data, expected);
        assert!(valid.data[18] && loaded.disparity.data[18] == 0.0, "a masked 0 counts");
        assert_eq!(
            (loaded.disparity.data[0], loaded.disparity.data[3], loaded.disparity.data[10]),
            (0.0, 0.0, 0.0)
        );

        // Colour types the trainer refuses: 16-bit grey (I;16) and RGB, named.
        let l16: Vec<u8> = (0..32u16).flat_map(|v| (v * 2000).to_be_bytes()).collect();
        write_atomic(&path, |w| {
            image::codecs::png::PngEncoder::new(w)
                .write_image(&l16, 8, 4, image::ExtendedColorType::L16)
                .map_err(std::io::Error::other)
        })
        .unwrap();
        let e = d.samples[0].check().unwrap_err().to_string();
        assert!(e.contains("valid_up/0.png") && e.contains("16-bit grey"), "{e}");
        color::write_rgb8_png(&path, 8, 4, &[255; 96]).unwrap();
        let e = d.samples[0].load().unwrap_err().to_string();
        assert!(e.contains("valid_up/0.png") && e.contains("got RGB"), "{e}");
        // A mask of another size.
        write_valid_mask(&path, &masked(2, 4, |_| true)).unwrap();
        let e = d.samples[0].check().unwrap_err().to_string();
        assert!(e.contains("valid_up/0.png") && e.contains("4x2"), "{e}");
        std::fs::write(&path, b"not a png at all, but long enough").unwrap();
        let e = d.samples[0].check().unwrap_err().to_string();
        assert!(e.contains("not a PNG"), "{e}");
    }

    #[test]
    fn masks_resize_with_the_disparity() {
        let m = ScalarMap::new(3, 6, (0..18).map(|v| v as f32).collect());
        let mask = masked(3, 6, |i| i % 2 == 1);
        for (h, w) in [(2, 4), (5, 10), (3, 6)] {
            let r = resize_nearest(&m, h, w);
            let rm = resize_mask(&mask, h, w);
            // Each output pixel keeps its source pixel's mask: odd values are the masked ones.
            assert_eq!(rm.data, r.data.iter().map(|&v| v as usize % 2 == 1).collect::<Vec<_>>());
        }
    }

    #[test]
    fn nearest_resize_takes_pil_centres() {
        let m = ScalarMap::new(2, 8, (0..16).map(|v| v as f32).collect());
        let r = resize_nearest(&m, 1, 4);
        // Source column floor((o + 0.5)·2) = 1, 3, 5, 7 of source row floor(0.5·2) = 1.
        assert_eq!(r.data, [9.0, 11.0, 13.0, 15.0]);
        let up = resize_nearest(&ScalarMap::new(1, 2, vec![1.0, 2.0]), 2, 4);
        assert_eq!(up.data, [1.0, 1.0, 2.0, 2.0, 1.0, 1.0, 2.0, 2.0]);
    }
}
