//! Colour images in: PNG and JPEG, 8 or 16 bit, grey, RGB or RGBA, as float RGB in [0, 1].

use super::{extension, write_atomic};
use crate::error::{Error, Result};
use image::ImageEncoder;
use std::path::{Path, PathBuf};

/// Interleaved RGB, row-major, values in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct ColorImage {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl ColorImage {
    pub fn pixel(&self, row: usize, col: usize) -> [f32; 3] {
        let i = 3 * (row * self.width + col);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Rec. 601 luma per pixel, row-major, in [0, 1] for inputs in [0, 1].
    pub fn luma(&self) -> Vec<f32> {
        self.data.chunks_exact(3).map(|p| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2]).collect()
    }

    /// 8-bit RGB, rounded.
    pub fn to_rgb8(&self) -> Vec<u8> {
        self.data.iter().map(|&v| unit_to_u8(v)).collect()
    }
}

pub(crate) fn unit_to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Whether a path names a kind of image we read (.png, .jpg, .jpeg).
pub fn is_supported_image(path: &Path) -> bool {
    matches!(extension(path).as_str(), "png" | "jpg" | "jpeg")
}

fn check_supported(path: &Path) -> Result<()> {
    if !is_supported_image(path) {
        return Err(Error::UnsupportedFormat {
            path: path.to_owned(),
            extension: extension(path),
            expected: ".png, .jpg, .jpeg",
        });
    }
    Ok(())
}

fn decode_error(path: &Path, e: image::ImageError) -> Error {
    Error::Decode {
        path: path.to_owned(),
        message: e.to_string(),
    }
}

/// The decoder of a PNG's or JPEG's bytes once they pass the checks of [`super::limits`] (size
/// within the pixel limit; a JPEG complete and big enough for its size), and its EXIF orientation
/// (a camera mounted upside down or a mirrored export says so there; viewers show the image turned
/// accordingly, and so do we).
fn checked_decoder<'a>(
    path: &Path,
    bytes: &'a [u8],
) -> Result<(impl image::ImageDecoder + 'a, image::metadata::Orientation)> {
    use image::ImageDecoder;
    let reader = image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    // Before the decoder, which may stop at a cut inside the header with a vaguer message.
    let jpeg_scan = match reader.format() {
        Some(image::ImageFormat::Jpeg) => Some(super::limits::check_jpeg_complete(path, bytes)?),
        _ => None,
    };
    let mut decoder = reader.into_decoder().map_err(|e| decode_error(path, e))?;
    let (w, h) = decoder.dimensions();
    super::limits::check_pixels(path, w as u64, h as u64)?;
    if let Some(scan) = jpeg_scan {
        super::limits::check_jpeg_data(path, scan, w as u64, h as u64)?;
    }
    let orientation = decoder.orientation().map_err(|e| decode_error(path, e))?;
    Ok((decoder, orientation))
}

/// Reads a PNG or JPEG into float RGB.
pub fn read_color(path: &Path) -> Result<ColorImage> {
    check_supported(path)?;
    let bytes = super::input::read(path, super::input::InputKind::Image)?;
    decode_color(path, &bytes)
}

/// Decodes a PNG's or JPEG's bytes into float RGB; `path` names them in errors.
pub fn decode_color(path: &Path, bytes: &[u8]) -> Result<ColorImage> {
    let rgb = decode_image(path, bytes)?.to_rgb32f();
    Ok(ColorImage {
        height: rgb.height() as usize,
        width: rgb.width() as usize,
        data: rgb.into_raw(),
    })
}

/// A PNG's or JPEG's bytes decoded as they are stored (grey, 16-bit, ...) after the checks of
/// [`checked_decoder`], EXIF orientation applied: for every reader of image files.
pub(crate) fn decode_image(path: &Path, bytes: &[u8]) -> Result<image::DynamicImage> {
    let (decoder, orientation) = checked_decoder(path, bytes)?;
    let mut decoded = image::DynamicImage::from_decoder(decoder).map_err(|e| decode_error(path, e))?;
    decoded.apply_orientation(orientation);
    Ok(decoded)
}

/// The `(height, width)` an image will have once read (EXIF orientation applied), after every
/// check short of decoding: what can be checked before any long work starts.
pub fn probe_size(path: &Path) -> Result<(usize, usize)> {
    use image::metadata::Orientation;
    use image::ImageDecoder;
    let bytes = super::input::read(path, super::input::InputKind::Image)?;
    let (decoder, orientation) = checked_decoder(path, &bytes)?;
    let (w, h) = decoder.dimensions();
    let turned = matches!(
        orientation,
        Orientation::Rotate90 | Orientation::Rotate270 | Orientation::Rotate90FlipH | Orientation::Rotate270FlipH
    );
    Ok(if turned { (w as usize, h as usize) } else { (h as usize, w as usize) })
}

/// Checks a pair's headers (kinds, sizes, 2:1, the pixel limit) without decoding it.
pub fn probe_pair(top: &Path, bottom: &Path) -> Result<(usize, usize)> {
    check_supported(top)?;
    check_supported(bottom)?;
    let (th, tw) = probe_size(top)?;
    check_equirect_size(top, th, tw)?;
    let b = probe_size(bottom)?;
    check_same_size(top, (th, tw), bottom, b)?;
    Ok((th, tw))
}

/// Fails unless the image is twice as wide as high.
pub fn check_equirect(path: &Path, image: &ColorImage) -> Result<()> {
    check_equirect_size(path, image.height, image.width)
}

fn check_equirect_size(path: &Path, height: usize, width: usize) -> Result<()> {
    if width != 2 * height || height == 0 {
        return Err(Error::Aspect {
            path: path.to_owned(),
            width,
            height,
        });
    }
    Ok(())
}

/// Fails unless two files have the same size; names both in the message.
pub fn check_same_size(
    first: &Path,
    first_size: (usize, usize),
    second: &Path,
    second_size: (usize, usize),
) -> Result<()> {
    if first_size != second_size {
        let text = |(h, w): (usize, usize)| format!("{w}x{h}");
        return Err(Error::SizeMismatch {
            first: PathBuf::from(first),
            first_size: text(first_size),
            second: PathBuf::from(second),
            second_size: text(second_size),
        });
    }
    Ok(())
}

/// Reads a top/bottom pair and checks that both are equirectangular and of one size.
pub fn read_pair(top: &Path, bottom: &Path) -> Result<(ColorImage, ColorImage)> {
    let t = read_color(top)?;
    let b = read_color(bottom)?;
    check_equirect(top, &t)?;
    check_same_size(top, (t.height, t.width), bottom, (b.height, b.width))?;
    Ok((t, b))
}

/// Writes 8-bit RGB as PNG.
pub fn write_rgb8_png(path: &Path, width: usize, height: usize, rgb: &[u8]) -> Result<()> {
    assert_eq!(rgb.len(), 3 * width * height, "RGB buffer does not match its size");
    write_atomic(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(rgb, width as u32, height as u32, image::ExtendedColorType::Rgb8)
            .map_err(std::io::Error::other)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgb, Rgba};

    #[test]
    fn truncated_and_oversized_images_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let rgb = vec![90u8; 64 * 32 * 3];
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut jpeg).encode(&rgb, 64, 32, image::ExtendedColorType::Rgb8).unwrap();
        let path = dir.path().join("half.jpg");
        std::fs::write(&path, &jpeg[..jpeg.len() / 2]).unwrap();
        let e = read_color(&path).unwrap_err().to_string();
        assert!(e.contains("half.jpg") && e.contains("truncated"), "{e}");
        std::fs::write(&path, &jpeg).unwrap();
        assert!(read_color(&path).is_ok());
        // The whole file, its header patched to claim 4000x2000 (SOF0: FF C0, length, precision,
        // height, width): complete, but 0.1 bit a block.
        let sof = jpeg.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
        let mut claims = jpeg.clone();
        claims[sof + 5..sof + 9].copy_from_slice(&[0x07, 0xD0, 0x0F, 0xA0]);
        let path = dir.path().join("claims.jpg");
        std::fs::write(&path, &claims).unwrap();
        for e in [read_color(&path).unwrap_err(), probe_size(&path).unwrap_err()] {
            let e = e.to_string();
            assert!(e.contains("claims.jpg") && e.contains("4000x2000") && e.contains("bytes of image data"), "{e}");
        }
    }

    #[test]
    fn exif_orientation_is_applied() {
        // 32x16, black on the left half, white on the right; EXIF says "rotated 180°".
        let (w, h) = (32u32, 16u32);
        let rgb: Vec<u8> = (0..w * h).flat_map(|i| if i % w < w / 2 { [0u8; 3] } else { [255u8; 3] }).collect();
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut jpeg).encode(&rgb, w, h, image::ExtendedColorType::Rgb8).unwrap();
        let mut exif = b"Exif\0\0II*\0\x08\0\0\0\x01\0".to_vec();
        exif.extend([0x12, 0x01, 3, 0, 1, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0]);
        let mut file = jpeg[..2].to_vec();
        file.extend([0xFF, 0xE1]);
        file.extend(((exif.len() + 2) as u16).to_be_bytes());
        file.extend(exif);
        file.extend(&jpeg[2..]);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("upside_down.jpg");
        std::fs::write(&path, file).unwrap();
        let img = read_color(&path).unwrap();
        assert_eq!((img.width, img.height), (32, 16));
        assert!(img.pixel(8, 2)[0] > 0.9 && img.pixel(8, 29)[0] < 0.1);
    }

    #[test]
    fn reads_every_supported_layout() {
        let dir = tempfile::tempdir().unwrap();
        let p = |n: &str| dir.path().join(n);
        ImageBuffer::<Rgb<u8>, _>::from_fn(4, 2, |x, y| Rgb([x as u8 * 60, y as u8 * 255, 7]))
            .save(p("rgb8.png"))
            .unwrap();
        ImageBuffer::<Luma<u16>, _>::from_fn(4, 2, |x, _| Luma([x as u16 * 20000]))
            .save(p("grey16.png"))
            .unwrap();
        ImageBuffer::<Rgba<u8>, _>::from_fn(4, 2, |_, _| Rgba([255, 0, 51, 10]))
            .save(p("rgba8.png"))
            .unwrap();
        ImageBuffer::<Rgb<u8>, _>::from_fn(16, 8, |_, _| Rgb([200, 100, 50]))
            .save(p("rgb.jpg"))
            .unwrap();

        let rgb = read_color(&p("rgb8.png")).unwrap();
        assert_eq!((rgb.height, rgb.width), (2, 4));
        assert_eq!(rgb.pixel(1, 2), [120.0 / 255.0, 1.0, 7.0 / 255.0]);
        let grey = read_color(&p("grey16.png")).unwrap();
        let g = 60000.0 / 65535.0;
        assert!(grey.pixel(0, 3).iter().all(|v| (v - g).abs() < 1e-6));
        let rgba = read_color(&p("rgba8.png")).unwrap();
        assert_eq!(rgba.pixel(0, 0), [1.0, 0.0, 0.2]);
        let jpg = read_color(&p("rgb.jpg")).unwrap();
        let px = jpg.pixel(4, 8);
        assert!((px[0] - 200.0 / 255.0).abs() < 0.03, "{px:?}");
    }

    #[test]
    fn clear_errors_for_bad_inputs() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("missing.png");
        let e = read_color(&missing).unwrap_err().to_string();
        assert!(e.contains("missing.png") && e.contains("not found"), "{e}");

        let corrupt = dir.path().join("corrupt.png");
        std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\nthis is not a png").unwrap();
        let e = read_color(&corrupt).unwrap_err().to_string();
        assert!(e.contains("corrupt.png") && e.contains("cannot decode"), "{e}");

        let e = read_color(Path::new("x.tiff")).unwrap_err().to_string();
        assert!(e.contains("unsupported"), "{e}");

        let top = dir.path().join("top.png");
        let bottom = dir.path().join("bottom.png");
        let square = dir.path().join("square.png");
        ImageBuffer::<Rgb<u8>, _>::new(8, 4).save(&top).unwrap();
        ImageBuffer::<Rgb<u8>, _>::new(16, 8).save(&bottom).unwrap();
        ImageBuffer::<Rgb<u8>, _>::new(8, 8).save(&square).unwrap();
        let e = read_pair(&top, &bottom).unwrap_err().to_string();
        assert!(e.contains("bottom.png") && e.contains("16x8") && e.contains("8x4"), "{e}");
        let e = read_pair(&square, &square).unwrap_err().to_string();
        assert!(e.contains("square.png") && e.contains("twice as wide"), "{e}");
        assert!(read_pair(&top, &top).is_ok());
    }
}
