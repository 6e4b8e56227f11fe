//! What an image file must pass before it is decoded: a JPEG must reach its end-of-image marker
//! (decoders fill a truncated file's missing half with grey and say nothing), and the decoded
//! pair must fit a pixel budget (a small file may claim a huge size, and a really huge pair takes
//! minutes and gigabytes before anything fails).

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
        // Two images as float RGB, the network's inputs and outputs aside.
        let gib = (2 * pixels * 12) as f64 / (1u64 << 30) as f64;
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

/// Whether a JPEG's markers reach its end-of-image marker (EOI) after the last scan. Walks the
/// segments (each with its length) and, in entropy-coded data, skips stuffed bytes (`FF 00`) and
/// restart markers; progressive files have several scans and tables between them.
pub fn jpeg_is_complete(bytes: &[u8]) -> bool {
    if bytes.len() < 4 || bytes[0] != 0xFF || bytes[1] != 0xD8 {
        return false;
    }
    let mut i = 2;
    loop {
        // Fill bytes (several FF) may precede a marker.
        while i < bytes.len() && bytes[i] == 0xFF && i + 1 < bytes.len() && bytes[i + 1] == 0xFF {
            i += 1;
        }
        if i + 1 >= bytes.len() || bytes[i] != 0xFF {
            return false;
        }
        let marker = bytes[i + 1];
        i += 2;
        match marker {
            0xD9 => return true,
            0xD0..=0xD7 | 0x01 => continue,
            _ => {}
        }
        if i + 1 >= bytes.len() {
            return false;
        }
        let len = u16::from_be_bytes([bytes[i], bytes[i + 1]]) as usize;
        if len < 2 {
            return false;
        }
        i += len;
        if marker == 0xDA {
            // Entropy-coded data up to the next marker that is neither stuffing nor a restart.
            loop {
                if i + 1 >= bytes.len() {
                    return false;
                }
                if bytes[i] == 0xFF && bytes[i + 1] != 0x00 && !(0xD0..=0xD7).contains(&bytes[i + 1]) && bytes[i + 1] != 0xFF {
                    break;
                }
                i += 1;
            }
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
            assert!(jpeg_is_complete(&full));
            for cut in [full.len() / 2, full.len() - 2, full.len() - 1, 10] {
                assert!(!jpeg_is_complete(&full[..cut]), "cut at {cut} of {}", full.len());
            }
            // Bytes after the end marker (camera trailers) do not matter.
            let mut trailer = full.clone();
            trailer.extend(b"trailing camera data");
            assert!(jpeg_is_complete(&trailer));
        }
        assert!(!jpeg_is_complete(b"\x89PNG"));
    }

    #[test]
    fn pixel_limit_names_the_file_and_the_flag() {
        let e = check_pixels(Path::new("big.png"), 20000, 10000).unwrap_err().to_string();
        assert!(e.contains("big.png") && e.contains("20000x10000") && e.contains("--max-pixels"), "{e}");
        assert!(check_pixels(Path::new("ok.png"), 4096, 2048).is_ok());
    }
}
