//! A contact sheet for a person to look at: one row per pair, top image | bottom image | depth
//! (turbo, near = warm, invalid = black).

use crate::config::SynthConfig;
use crate::error::Result;
use crate::render::{render_pair, RenderedPair};
use sd360_core::io::color::write_rgb8_png;
use sd360_core::io::preview::colorize_depth;
use sd360_core::ScalarMap;
use std::path::Path;

/// Thumbnail height of a sheet; larger images are box-filtered down to it.
pub const THUMB_HEIGHT: usize = 256;
const GAP: usize = 4;
const BACKGROUND: [u8; 3] = [40, 40, 40];

/// Sheet of the given pairs: `(width, height, rgb8)`.
pub fn contact_sheet(pairs: &[RenderedPair]) -> (usize, usize, Vec<u8>) {
    let Some(first) = pairs.first() else {
        return (1, 1, BACKGROUND.to_vec());
    };
    let factor = (first.height / THUMB_HEIGHT).max(1);
    let (th, tw) = (first.height / factor, first.width / factor);
    let sheet_w = 3 * tw + 4 * GAP;
    let sheet_h = pairs.len() * (th + GAP) + GAP;
    let mut sheet: Vec<u8> = BACKGROUND
        .iter()
        .copied()
        .cycle()
        .take(sheet_w * sheet_h * 3)
        .collect();
    for (i, p) in pairs.iter().enumerate() {
        let depth = colorize_depth(&ScalarMap::new(p.height, p.width, p.depth.clone()));
        for (j, img) in [&p.top, &p.bottom, &depth].into_iter().enumerate() {
            let thumb = shrink(img, p.width, p.height, factor);
            let (x0, y0) = (GAP + j * (tw + GAP), GAP + i * (th + GAP));
            for r in 0..th {
                let dst = ((y0 + r) * sheet_w + x0) * 3;
                sheet[dst..dst + tw * 3].copy_from_slice(&thumb[r * tw * 3..(r + 1) * tw * 3]);
            }
        }
    }
    (sheet_w, sheet_h, sheet)
}

/// Box-filters interleaved RGB8 down by an integer factor.
fn shrink(rgb: &[u8], width: usize, height: usize, factor: usize) -> Vec<u8> {
    if factor == 1 {
        return rgb.to_vec();
    }
    let (w, h) = (width / factor, height / factor);
    let mut out = Vec::with_capacity(w * h * 3);
    for r in 0..h {
        for c in 0..w {
            for ch in 0..3 {
                let mut sum = 0u32;
                for dy in 0..factor {
                    for dx in 0..factor {
                        sum += rgb[((r * factor + dy) * width + c * factor + dx) * 3 + ch] as u32;
                    }
                }
                out.push(((sum + (factor * factor / 2) as u32) / (factor * factor) as u32) as u8);
            }
        }
    }
    out
}

/// Renders pairs `0..n` of `cfg` (the same pairs a dataset with these settings holds) and writes
/// their contact sheet to `path` (PNG).
pub fn write_preview(cfg: &SynthConfig, n: u64, path: &Path) -> Result<()> {
    cfg.validate()?;
    let pairs: Vec<RenderedPair> = (0..n).map(|i| render_pair(cfg, i)).collect();
    let (w, h, rgb) = contact_sheet(&pairs);
    write_rgb8_png(path, w, h, &rgb)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shrink_averages_blocks() {
        let rgb: Vec<u8> = [10u8, 20, 30, 40].iter().flat_map(|&v| [v, v, v]).collect();
        assert_eq!(shrink(&rgb, 2, 2, 2), vec![25, 25, 25]);
    }
}
