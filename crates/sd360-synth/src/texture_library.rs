//! Photographic textures read from folders of images and from archives of them (.zip and the
//! zip-based .pk3, .jar, .sh3f), kept as sRGB mip pyramids for filtered lookups.
//!
//! The library's order is sorted by source and entry name, so a texture index drawn from a pair's
//! seed names the same image on every machine that has the same packages; [`TextureLibrary::digest`]
//! fingerprints that list so a dataset is never resumed with another one.

use crate::error::{Result, SynthError};
use crate::sources::{fnv1a, FNV_START};
use crate::textures::srgb_to_linear;
use glam::{DVec2, Vec3};
use image::{ImageReader, RgbImage};
use rayon::prelude::*;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// File name endings read as images.
const IMAGE_EXTENSIONS: [&str; 5] = ["png", "jpg", "jpeg", "tga", "webp"];
/// File name endings opened as zip archives of images.
const ARCHIVE_EXTENSIONS: [&str; 4] = ["zip", "pk3", "jar", "sh3f"];
/// Smaller images are icons, cursors or masks, not surfaces.
pub const MIN_TEXTURE_SIDE: u32 = 64;
/// Entries larger than this are not read (a damaged archive could claim anything).
const MAX_ENTRY_BYTES: u64 = 64 << 20;
/// Largest side kept by default: a 1 m tile then has 4 mm texels, finer than a 512-row pixel at
/// 1.5 m; larger libraries would cost memory without showing.
pub const DEFAULT_TEXTURE_SIZE: u32 = 256;

/// One mip level, interleaved sRGB8.
#[derive(Debug, Clone)]
struct Level {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

/// A texture: its name (source and entry), a mip pyramid down to 1x1 and its mean colour.
#[derive(Debug, Clone)]
pub struct Texture {
    pub name: String,
    /// Width over height of the original image (a poster keeps its proportions).
    pub aspect: f64,
    /// Linear RGB average.
    pub mean: Vec3,
    levels: Vec<Level>,
}

fn srgb_lut() -> &'static [f32; 256] {
    static LUT: OnceLock<[f32; 256]> = OnceLock::new();
    LUT.get_or_init(|| std::array::from_fn(|i| srgb_to_linear(i as f64 / 255.0)))
}

impl Texture {
    /// A texture from an RGB image, shrunk so its longer side is at most `max_side`.
    pub fn from_image(name: String, img: &RgbImage, max_side: u32) -> Self {
        let (w0, h0) = img.dimensions();
        let aspect = w0 as f64 / h0 as f64;
        let scale = (max_side as f64 / w0.max(h0) as f64).min(1.0);
        let (w, h) = (
            ((w0 as f64 * scale).round() as u32).max(1),
            ((h0 as f64 * scale).round() as u32).max(1),
        );
        let base = if (w, h) == (w0, h0) {
            img.clone()
        } else {
            image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle)
        };
        let mut levels = vec![Level {
            width: w as usize,
            height: h as usize,
            rgb: base.into_raw(),
        }];
        while levels.last().is_some_and(|l| l.width > 1 || l.height > 1) {
            levels.push(halve(levels.last().expect("a level")));
        }
        let lut = srgb_lut();
        let top = levels.last().expect("1x1 level");
        let mean = Vec3::new(
            lut[top.rgb[0] as usize],
            lut[top.rgb[1] as usize],
            lut[top.rgb[2] as usize],
        );
        Texture {
            name,
            aspect,
            mean,
            levels,
        }
    }

    pub fn width(&self) -> usize {
        self.levels[0].width
    }

    pub fn height(&self) -> usize {
        self.levels[0].height
    }

    /// Linear RGB at texture coordinates `st` (1 = one repeat of the image; wrapped when `wrap`,
    /// clamped to the edge otherwise), filtered over `footprint` (in the same units): trilinear
    /// between the two mip levels around the footprint.
    pub fn sample(&self, st: DVec2, footprint: f64, wrap: bool) -> Vec3 {
        let texels = footprint.max(1e-12) * self.width().max(self.height()) as f64;
        let lod = texels.log2().clamp(0.0, (self.levels.len() - 1) as f64);
        let l0 = lod.floor() as usize;
        let t = (lod - l0 as f64) as f32;
        let a = self.bilinear(l0, st, wrap);
        if t == 0.0 || l0 + 1 >= self.levels.len() {
            return a;
        }
        a * (1.0 - t) + self.bilinear(l0 + 1, st, wrap) * t
    }

    fn bilinear(&self, level: usize, st: DVec2, wrap: bool) -> Vec3 {
        let l = &self.levels[level];
        let lut = srgb_lut();
        // Texel centres at (i + 0.5) / width; row 0 is the top of the image, t = 1.
        let x = st.x * l.width as f64 - 0.5;
        let y = (1.0 - st.y) * l.height as f64 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let index = |v: f64, n: usize| -> usize {
            let i = v as i64;
            if wrap {
                i.rem_euclid(n as i64) as usize
            } else {
                i.clamp(0, n as i64 - 1) as usize
            }
        };
        let (xa, xb) = (index(x0, l.width), index(x0 + 1.0, l.width));
        let (ya, yb) = (index(y0, l.height), index(y0 + 1.0, l.height));
        let px = |xi: usize, yi: usize| {
            let o = (yi * l.width + xi) * 3;
            Vec3::new(
                lut[l.rgb[o] as usize],
                lut[l.rgb[o + 1] as usize],
                lut[l.rgb[o + 2] as usize],
            )
        };
        let top = px(xa, ya) * (1.0 - fx) + px(xb, ya) * fx;
        let bottom = px(xa, yb) * (1.0 - fx) + px(xb, yb) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

/// The next mip level: 2x2 box filter in linear light (odd sides keep their last row/column).
fn halve(l: &Level) -> Level {
    let lut = srgb_lut();
    let (w, h) = (l.width.div_ceil(2), l.height.div_ceil(2));
    let mut rgb = Vec::with_capacity(w * h * 3);
    for r in 0..h {
        for c in 0..w {
            for ch in 0..3 {
                let mut sum = 0.0;
                for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    let (y, x) = (
                        (2 * r + dy).min(l.height - 1),
                        (2 * c + dx).min(l.width - 1),
                    );
                    sum += lut[l.rgb[(y * l.width + x) * 3 + ch] as usize];
                }
                rgb.push((crate::textures::linear_to_srgb(sum * 0.25) * 255.0 + 0.5) as u8);
            }
        }
    }
    Level {
        width: w,
        height: h,
        rgb,
    }
}

/// A set of textures from one or more sources.
#[derive(Debug, Clone)]
pub struct TextureLibrary {
    pub textures: Vec<Texture>,
    /// The folders and archives given, as given.
    pub sources: Vec<PathBuf>,
    /// Images found but not used (too small, undecodable), with the reason.
    pub skipped: Vec<(String, String)>,
    /// FNV-1a of the texture size and the used files' names and contents: equal for equal
    /// libraries.
    pub digest: u64,
}

impl PartialEq for TextureLibrary {
    fn eq(&self, other: &Self) -> bool {
        self.digest == other.digest
    }
}

fn extension_of(name: &str) -> Option<String> {
    Path::new(name)
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
}

fn is_image(name: &str) -> bool {
    extension_of(name).is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.as_str()))
}

fn is_archive(name: &str) -> bool {
    extension_of(name).is_some_and(|e| ARCHIVE_EXTENSIONS.contains(&e.as_str()))
}

/// Encoded images to decode: (name, bytes, or why they could not be read).
type Encoded = Vec<(String, std::result::Result<Vec<u8>, String>)>;

fn io_err(path: &Path, source: std::io::Error) -> SynthError {
    SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn read_archive(path: &Path, out: &mut Encoded) -> Result<()> {
    let bad = |message: String| SynthError::Config(format!("{}: {message}", path.display()));
    let file = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .map_err(|e| bad(format!("not a readable zip archive ({e})")))?;
    // Entries whose names do not decode are not textures anyone named.
    let mut names: Vec<String> = zip
        .file_names()
        .filter_map(|n| n.ok().map(|n| n.to_string()))
        .filter(|n| is_image(n))
        .collect();
    names.sort();
    for name in names {
        // One damaged or oddly compressed entry costs that texture, not the whole package.
        let bytes = crate::sources::zip_entry(&mut zip, &name, MAX_ENTRY_BYTES);
        out.push((format!("{}!{name}", path.display()), bytes));
    }
    Ok(())
}

/// Decodes one image; `Err` says why it is not a texture.
fn decode(name: &str, bytes: &[u8], max_side: u32) -> std::result::Result<Texture, String> {
    // TGA has no magic number: trust a name's ending first, the content after.
    let mut reader = ImageReader::new(Cursor::new(bytes));
    match image::ImageFormat::from_path(name.rsplit('!').next().unwrap_or(name)) {
        Ok(f) => reader.set_format(f),
        Err(_) => reader = reader.with_guessed_format().map_err(|e| e.to_string())?,
    }
    let img = reader.decode().map_err(|e| e.to_string())?;
    if img.width() < MIN_TEXTURE_SIDE || img.height() < MIN_TEXTURE_SIDE {
        return Err(format!(
            "{}x{} is below {MIN_TEXTURE_SIDE} px",
            img.width(),
            img.height()
        ));
    }
    Ok(Texture::from_image(
        name.to_string(),
        &img.to_rgb8(),
        max_side,
    ))
}

impl TextureLibrary {
    /// Reads every image in the given folders (recursively), archives and image files. An empty
    /// result is an error naming the sources: a photographic render without photographs would be
    /// a silent wrong result.
    pub fn load(sources: &[PathBuf], max_side: u32) -> Result<Self> {
        if !(16..=4096).contains(&max_side) {
            return Err(SynthError::Config(format!(
                "texture size {max_side} must be in 16..=4096"
            )));
        }
        let mut encoded: Encoded = Vec::new();
        let files = crate::sources::files_of(sources, |_| true, "folder, archive or image")?;
        for f in files {
            let name = f.to_string_lossy().to_string();
            if is_archive(&name) {
                read_archive(&f, &mut encoded)?;
            } else if is_image(&name) {
                let bytes = std::fs::read(&f).map_err(|e| io_err(&f, e))?;
                encoded.push((name, Ok(bytes)));
            }
        }
        let decoded: Vec<(String, std::result::Result<Texture, String>)> = encoded
            .par_iter()
            .map(|(name, bytes)| {
                let texture = bytes
                    .as_ref()
                    .map_err(|e| format!("unreadable: {e}"))
                    .and_then(|b| decode(name, b, max_side));
                (name.clone(), texture)
            })
            .collect();
        // The digest covers the used files' contents, so re-encoded or edited images count as
        // other textures; names are taken without the folder the packages were unpacked into.
        let mut h = fnv1a(FNV_START, &max_side.to_le_bytes());
        let mut textures = Vec::new();
        let mut skipped = Vec::new();
        for ((name, r), (_, bytes)) in decoded.into_iter().zip(&encoded) {
            match r {
                Ok(t) => {
                    h = fnv1a(h, short_name(&name).as_bytes());
                    h = fnv1a(h, bytes.as_deref().unwrap_or_default());
                    textures.push(t)
                }
                Err(why) => skipped.push((name, why)),
            }
        }
        if textures.is_empty() {
            let list: Vec<String> = sources.iter().map(|s| s.display().to_string()).collect();
            return Err(SynthError::Config(format!(
                "no usable texture (PNG, JPEG, TGA or WebP of at least {MIN_TEXTURE_SIDE} px, \
                 alone or in .zip/.pk3/.jar/.sh3f) in {}",
                list.join(", ")
            )));
        }
        Ok(TextureLibrary {
            textures,
            sources: sources.to_vec(),
            skipped,
            digest: h,
        })
    }

    pub fn len(&self) -> usize {
        self.textures.len()
    }

    pub fn is_empty(&self) -> bool {
        self.textures.is_empty()
    }
}

/// A texture's name without the folder it was installed into, so the digest of the same packages
/// is the same wherever they were extracted.
fn short_name(name: &str) -> &str {
    let (file, entry) = match name.split_once('!') {
        Some((f, e)) => (f, Some(e)),
        None => (name, None),
    };
    match entry {
        Some(e) => {
            let archive = file.rsplit('/').next().unwrap_or(file);
            // Keep the archive's own name, then the entry.
            &name[name.len() - e.len() - 1 - archive.len()..]
        }
        None => file.rsplit('/').next().unwrap_or(file),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(n: u32, cell: u32) -> RgbImage {
        RgbImage::from_fn(n, n, |x, y| {
            if ((x / cell) + (y / cell)) % 2 == 0 {
                image::Rgb([255, 255, 255])
            } else {
                image::Rgb([0, 0, 0])
            }
        })
    }

    #[test]
    fn mip_pyramid_averages_to_the_mean_and_filters_far_lookups() {
        let t = Texture::from_image("c".into(), &checker(128, 8), 256);
        assert_eq!((t.width(), t.height()), (128, 128));
        let half = srgb_to_linear(1.0) * 0.5;
        assert!((t.mean.x - half).abs() < 0.02, "{}", t.mean.x);
        // A sharp lookup sees black or white; one spanning many cells sees their average.
        let sharp = t.sample(DVec2::new(0.5 / 128.0 + 0.0, 1.0 - 0.5 / 128.0), 1e-6, true);
        assert!(sharp.x > 0.99, "{sharp}");
        let far = t.sample(DVec2::new(0.3, 0.7), 0.5, true);
        assert!((far.x - half).abs() < 0.05, "{far}");
    }

    #[test]
    fn wrapping_and_clamping_differ_only_past_the_edge() {
        let img = RgbImage::from_fn(64, 64, |x, _| image::Rgb([(x * 4) as u8, 0, 0]));
        let t = Texture::from_image("ramp".into(), &img, 64);
        let inside = DVec2::new(0.5, 0.5);
        assert_eq!(t.sample(inside, 1e-6, true), t.sample(inside, 1e-6, false));
        // Just past s = 1 a wrapped lookup is back at the dark left edge, a clamped one stays bright.
        let past = DVec2::new(1.0 + 0.25 / 64.0, 0.5);
        assert!(t.sample(past, 1e-6, true).x < 0.5);
        assert!(t.sample(past, 1e-6, false).x > 0.9);
    }

    #[test]
    fn loads_folders_and_archives_in_a_fixed_order() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        std::fs::create_dir_all(root.join("b")).unwrap();
        checker(64, 4).save(root.join("b/wall.png")).unwrap();
        image::DynamicImage::ImageRgb8(checker(80, 5))
            .save(root.join("floor.jpg"))
            .unwrap();
        image::DynamicImage::ImageRgb8(checker(70, 7))
            .save_with_format(root.join("stone.tga"), image::ImageFormat::Tga)
            .unwrap();
        checker(16, 2).save(root.join("icon.png")).unwrap();
        std::fs::write(root.join("notes.txt"), "not an image").unwrap();
        std::fs::write(root.join("broken.png"), b"\x89PNG\r\n\x1a\n garbage").unwrap();
        // An archive holding one texture and one non-image entry.
        let mut png = Vec::new();
        checker(96, 8)
            .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let zip_path = root.join("pack.pk3");
        {
            let mut z = zip::ZipWriter::new(std::fs::File::create(&zip_path).unwrap());
            let opts = zip::write::SimpleFileOptions::default();
            z.start_file("textures/base/tile.png", opts).unwrap();
            std::io::Write::write_all(&mut z, &png).unwrap();
            z.start_file("readme.txt", opts).unwrap();
            std::io::Write::write_all(&mut z, b"hi").unwrap();
            z.finish().unwrap();
        }
        let lib = TextureLibrary::load(&[root.to_path_buf()], 64).unwrap();
        let names: Vec<&str> = lib.textures.iter().map(|t| short_name(&t.name)).collect();
        assert_eq!(
            names,
            [
                "wall.png",
                "floor.jpg",
                "pack.pk3!textures/base/tile.png",
                "stone.tga"
            ]
        );
        assert!(lib
            .textures
            .iter()
            .all(|t| t.width() <= 64 && t.height() <= 64));
        let skipped: Vec<&str> = lib.skipped.iter().map(|(n, _)| short_name(n)).collect();
        assert_eq!(skipped, ["broken.png", "icon.png"]);
        // The same files elsewhere give the same digest.
        let copy = tempfile::tempdir().unwrap();
        for f in ["floor.jpg", "stone.tga", "pack.pk3"] {
            std::fs::copy(root.join(f), copy.path().join(f)).unwrap();
        }
        std::fs::create_dir_all(copy.path().join("b")).unwrap();
        std::fs::copy(root.join("b/wall.png"), copy.path().join("b/wall.png")).unwrap();
        let again = TextureLibrary::load(&[copy.path().to_path_buf()], 64).unwrap();
        assert_eq!(again.digest, lib.digest);
        assert_eq!(again.len(), 4);
    }

    #[test]
    fn an_empty_or_missing_source_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let e = TextureLibrary::load(&[dir.path().to_path_buf()], 256).unwrap_err();
        assert!(e.to_string().contains("no usable texture"), "{e}");
        let missing = dir.path().join("nope");
        let e = TextureLibrary::load(&[missing], 256).unwrap_err();
        assert!(e.to_string().contains("no such folder"), "{e}");
        let bad = dir.path().join("bad.zip");
        std::fs::write(&bad, b"PK not really").unwrap();
        let e = TextureLibrary::load(&[bad], 256).unwrap_err();
        assert!(
            e.to_string().contains("bad.zip") && e.to_string().contains("zip"),
            "{e}"
        );
    }
}
