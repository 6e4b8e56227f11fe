//! A dataset split in the paper's layout (SPEC section 3), read as the Python trainer reads it:
//! `<root>/<split>/image_up/<n>.png`, `image_down/<n>.png`, `disp_up/<n>.npy` (float disparity
//! in degrees of the top view, 0 = invalid). Samples are the stems of `image_up/*.png`, in the
//! trainer's order (shorter names first, so numeric names sort numerically).

use crate::error::{Error, Result};
use crate::io::color::{self, ColorImage};
use crate::io::maps;
use crate::map::ScalarMap;
use ndarray::{Array2, Array3, Axis};
use ndarray_npy::ReadNpyExt;
use std::path::{Path, PathBuf};

const FOLDERS: [&str; 3] = ["image_up", "image_down", "disp_up"];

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
    /// The split's `meta.json` (what `sd360 synth` records: seed, size, baseline), if present.
    pub meta: Option<serde_json::Value>,
}

impl Dataset {
    /// Lists `<dir>/<split>` (`split` None: [`DEFAULT_SPLIT`]). `dir` may also be the split
    /// folder itself, when that is unambiguous: it holds `image_up/`, has no `<split>/` below it,
    /// and either no split was asked for or the folder has the split's name. Fails, naming the
    /// path, on a missing folder, an empty split or an image without its bottom image or ground
    /// truth.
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
        let mut samples = Vec::with_capacity(names.len());
        for name in names {
            let s = Sample {
                top: up.join(format!("{name}.png")),
                bottom: split_dir.join("image_down").join(format!("{name}.png")),
                disparity: split_dir.join("disp_up").join(format!("{name}.npy")),
                name,
            };
            for p in [&s.bottom, &s.disparity] {
                if !p.is_file() {
                    return Err(Error::data(p, format!("file not found (needed by {})", s.top.display())));
                }
            }
            samples.push(s);
        }
        let meta_path = split_dir.join("meta.json");
        let meta = std::fs::read_to_string(&meta_path).ok().map(|text| {
            serde_json::from_str(&text)
                .unwrap_or_else(|e| serde_json::Value::String(format!("unreadable meta.json: {e}")))
        });
        let split = match (given_split_dir, folder_name) {
            (true, Some(f)) => f,
            _ => name.to_owned(),
        };
        Ok(Self { split_dir, split, given_split_dir, samples, meta })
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

impl Sample {
    /// Cheap checks before any inference: both images decode far enough to give their size, the
    /// two sizes agree and are 2:1, and the ground truth is readable and of that size. Returns
    /// `(height, width)`.
    pub fn check(&self) -> Result<(usize, usize)> {
        let top = image_size(&self.top)?;
        let bottom = image_size(&self.bottom)?;
        if top.1 != 2 * top.0 || top.0 == 0 {
            return Err(Error::Aspect { path: self.top.clone(), width: top.1, height: top.0 });
        }
        color::check_same_size(&self.top, top, &self.bottom, bottom)?;
        let gt = read_ground_truth(&self.disparity)?;
        color::check_same_size(&self.top, top, &self.disparity, (gt.height, gt.width))?;
        Ok(top)
    }

    /// The pair and its ground truth at their own size, checked as [`Sample::check`] does.
    pub fn load(&self) -> Result<(ColorImage, ColorImage, ScalarMap)> {
        let (top, bottom) = color::read_pair(&self.top, &self.bottom)?;
        let gt = read_ground_truth(&self.disparity)?;
        color::check_same_size(&self.top, (top.height, top.width), &self.disparity, (gt.height, gt.width))?;
        Ok((top, bottom, gt))
    }
}

fn image_size(path: &Path) -> Result<(usize, usize)> {
    let decode = |message: String| Error::Decode { path: path.to_owned(), message };
    let (w, h) = image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .into_dimensions()
        .map_err(|e| decode(e.to_string()))?;
    Ok((h as usize, w as usize))
}

/// A ground-truth disparity file: float32 or float64 `H x W`, or `H x W x C` of which channel 0 is
/// taken (as the trainer does). NaN, infinite and negative values become 0 (invalid), which the
/// metrics' masks would exclude anyway.
pub fn read_ground_truth(path: &Path) -> Result<ScalarMap> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if let Ok(map) = maps::decode_npy(path, &bytes) {
        return Ok(map);
    }
    let array = Array3::<f32>::read_npy(&bytes[..])
        .or_else(|_| Array3::<f64>::read_npy(&bytes[..]).map(|a| a.mapv(|v| v as f32)))
        .map_err(|e| Error::data(path, format!("not a float32/float64 H x W (or H x W x C) .npy array ({e})")))?;
    let array = first_channel(array, path)?;
    let (h, w) = array.dim();
    Ok(ScalarMap::new(h, w, array.iter().copied().collect()))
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
    let index = |o: usize, n_in: usize, n_out: usize| {
        (((o as f64 + 0.5) * n_in as f64 / n_out as f64).floor() as usize).min(n_in - 1)
    };
    let cols: Vec<usize> = (0..width).map(|c| index(c, map.width, width)).collect();
    let mut data = Vec::with_capacity(height * width);
    for r in 0..height {
        let src = index(r, map.height, height) * map.width;
        data.extend(cols.iter().map(|&c| map.data[src + c]));
    }
    ScalarMap::new(height, width, data)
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
