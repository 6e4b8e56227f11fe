//! What an image file must pass before it is decoded: a JPEG must reach its end-of-image marker
//! and hold enough image data for the size its header claims (decoders fill what is missing with
//! grey and say nothing), and the decoded pair must fit a pixel budget (a small file may claim a
//! huge size, and a really huge pair takes minutes and gigabytes before anything fails).

use crate::error::{Error, Result};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// Default largest image, pixels: 8192x16384 (two of them decode to 3.2 GB of float RGB).
pub const DEFAULT_MAX_PIXELS: u64 = 8192 * 16384;

static MAX_PIXELS: AtomicU64 = AtomicU64::new(DEFAULT_MAX_PIXELS);

/// Sets the largest image every reader in this process accepts (`--max-pixels`).
pub fn set_max_pixels(pixels: u64) {
    MAX_PIXELS.store(pixels, Ordering::Relaxed);
}

pub fn max_pixels() -> u64 {
    MAX_PIXELS.load(Ordering::Relaxed)
}

/// Refuses an image of `width x height` over the limit, with what decoding a pair would take.
pub fn check_pixels(path: &Path, width: u64, height: u64) -> Result<()> {
    let pixels = width.saturating_mul(height);
    let limit = max_pixels();
    if pixels > limit {
        let gib = pair_gib(pixels);
        return Err(Error::data(
            path,
            format!(
                "{width}x{height} is {pixels} pixels, over the limit of {limit} (decoding a pair of this \
                 size takes about {gib:.1} GiB before any estimate); --max-pixels raises the limit"
            ),
        ));
    }
    Ok(())
}

/// GiB that decoding a pair of `pixels`-pixel images takes: two images as float RGB, the network's
/// inputs and outputs aside.
fn pair_gib(pixels: u64) -> f64 {
    24.0 * pixels as f64 / (1u64 << 30) as f64
}

/// Above this many pixels an image is large enough that a user should hear what a pair costs.
pub const NOTE_PIXELS: u64 = 4096 * 8192;

/// What decoding a pair of `width x height` takes, once it is large enough to matter: two images
/// as float RGB, before the estimator's own memory.
pub fn pair_memory_note(width: u64, height: u64) -> Option<String> {
    let pixels = width.saturating_mul(height);
    (pixels > NOTE_PIXELS).then(|| {
        let gib = pair_gib(pixels);
        format!(
            "a {width}x{height} pair takes about {gib:.1} GiB to decode before the estimate, and minutes on a \
             CPU; --max-pixels {NOTE_PIXELS} refuses pairs this large"
        )
    })
}

/// Refuses a JPEG that cannot hold the image its header claims, from its `scan` bytes of image
/// data ([`check_jpeg_complete`]). Huffman coding spends at least one bit on every 8x8 block of
/// the full-resolution component (baseline: a DC code and an end-of-block code; progressive: the
/// DC scan), so fewer bits of scan data than blocks means a cut or doctored file whose decoder
/// would invent the rest. (Arithmetic-coded JPEGs, which could go below, are not decoded at all.)
pub fn check_jpeg_data(path: &Path, scan: u64, width: u64, height: u64) -> Result<()> {
    let blocks = width.div_ceil(8).saturating_mul(height.div_ceil(8));
    if scan.saturating_mul(8) < blocks {
        return Err(Error::Decode {
            path: path.to_owned(),
            message: format!(
                "its header claims {width}x{height} ({blocks} blocks of 8x8), but it holds only {scan} bytes of \
                 image data, less than one bit a block: the file is cut short or its header is wrong"
            ),
        });
    }
    Ok(())
}

/// Refuses a JPEG that ends before its end-of-image marker; returns its bytes of scan data.
pub fn check_jpeg_complete(path: &Path, bytes: &[u8]) -> Result<u64> {
    jpeg_scan_bytes(bytes).ok_or_else(|| Error::Decode {
        path: path.to_owned(),
        message: "truncated: the file ends before the JPEG's end-of-image marker".into(),
    })
}

/// The bytes of entropy-coded data in a JPEG's scans, or `None` when its markers do not reach the
/// end-of-image marker (EOI). Walks the segments (each with its length) and, in entropy-coded
/// data, skips stuffed bytes (`FF 00`) and restart markers; progressive files have several scans
/// and tables between them.
fn jpeg_scan_bytes(bytes: &[u8]) -> Option<u64> {
    if bytes.len() < 4 || bytes[0] != 0xFF || bytes[1] != 0xD8 {
        return None;
    }
    let mut scan = 0u64;
    let mut i = 2;
    loop {
        // Fill bytes (several FF) may precede a marker.
        while i < bytes.len() && bytes[i] == 0xFF && i + 1 < bytes.len() && bytes[i + 1] == 0xFF {
            i += 1;
        }
        if i + 1 >= bytes.len() || bytes[i] != 0xFF {
            return None;
        }
        let marker = bytes[i + 1];
        i += 2;
        match marker {
            0xD9 => return Some(scan),
            0xD0..=0xD7 | 0x01 => continue,
            _ => {}
        }
        if i + 1 >= bytes.len() {
            return None;
        }
        let len = u16::from_be_bytes([bytes[i], bytes[i + 1]]) as usize;
        if len < 2 {
            return None;
        }
        i += len;
        if marker == 0xDA {
            // Entropy-coded data up to the next marker that is neither stuffing nor a restart.
            let start = i;
            loop {
                if i + 1 >= bytes.len() {
                    return None;
                }
                if bytes[i] == 0xFF && bytes[i + 1] != 0x00 && !(0xD0..=0xD7).contains(&bytes[i + 1]) && bytes[i + 1] != 0xFF {
                    break;
                }
                i += 1;
            }
            scan += (i - start) as u64;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg() -> Vec<u8> {
        let rgb: Vec<u8> = (0..64 * 32 * 3).map(|i| ((i * 37) % 251) as u8).collect();
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
            .encode(&rgb, 64, 32, image::ExtendedColorType::Rgb8)
            .unwrap();
        out
    }

    /// The marker structure of a progressive JPEG with restart markers: two scans with a table
    /// between them, stuffed bytes and RSTn inside the scans.
    fn progressive_skeleton() -> Vec<u8> {
        let mut v = vec![0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x04, 0xAA, 0xBB];
        for scan in 0..2u8 {
            v.extend([0xFF, 0xDA, 0x00, 0x03, scan]);
            v.extend([0x12, 0xFF, 0x00, 0x34, 0xFF, 0xD3, 0x56, 0xFF, 0xFF, 0x00]);
            if scan == 0 {
                v.extend([0xFF, 0xC4, 0x00, 0x03, 0x01]);
            }
        }
        v.extend([0xFF, 0xD9]);
        v
    }

    #[test]
    fn complete_and_truncated_jpegs() {
        for full in [jpeg(), progressive_skeleton()] {
            assert!(jpeg_scan_bytes(&full).is_some());
            for cut in [full.len() / 2, full.len() - 2, full.len() - 1, 10] {
                assert!(jpeg_scan_bytes(&full[..cut]).is_none(), "cut at {cut} of {}", full.len());
            }
            // Bytes after the end marker (camera trailers) do not matter.
            let mut trailer = full.clone();
            trailer.extend(b"trailing camera data");
            assert!(jpeg_scan_bytes(&trailer).is_some());
        }
        assert!(jpeg_scan_bytes(b"\x89PNG").is_none());
    }

    #[test]
    fn a_jpeg_too_small_for_its_header_is_refused() {
        let full = jpeg();
        let scan = check_jpeg_complete(Path::new("ok.jpg"), &full).unwrap();
        assert!(check_jpeg_data(Path::new("ok.jpg"), scan, 64, 32).is_ok());
        // The same file with a header claiming 4000x2000, as a doctored or cut-and-patched file has.
        let e = check_jpeg_data(Path::new("claims.jpg"), scan, 4000, 2000).unwrap_err().to_string();
        assert!(e.contains("claims.jpg") && e.contains("4000x2000") && e.contains("header is wrong"), "{e}");
        let e = check_jpeg_complete(Path::new("cut.jpg"), &full[..full.len() / 2]).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        // A uniform image at the lowest quality is the most compressible real file: still far
        // above one bit a block.
        let flat = vec![128u8; 1024 * 512];
        let mut out = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 1)
            .encode(&flat, 1024, 512, image::ExtendedColorType::L8)
            .unwrap();
        let scan = jpeg_scan_bytes(&out).unwrap();
        assert!(scan * 8 >= 2 * 128 * 64, "{scan} bytes for {} blocks", 128 * 64);
        assert!(check_jpeg_data(Path::new("flat.jpg"), scan, 1024, 512).is_ok());
    }

    #[test]
    fn pixel_limit_names_the_file_and_the_flag() {
        let e = check_pixels(Path::new("big.png"), 20000, 10000).unwrap_err().to_string();
        assert!(e.contains("big.png") && e.contains("20000x10000") && e.contains("--max-pixels"), "{e}");
        assert!(check_pixels(Path::new("ok.png"), 4096, 2048).is_ok());
        let note = pair_memory_note(16000, 8000).unwrap();
        assert!(note.contains("16000x8000") && note.contains("2.9 GiB"), "{note}");
        assert!(pair_memory_note(4096, 2048).is_none());
    }
}
