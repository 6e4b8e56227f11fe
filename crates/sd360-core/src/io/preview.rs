//! Colour-mapped previews for a person to look at: turbo, near = warm, invalid = black.

use super::color::write_rgb8_png;
use crate::error::Result;
use crate::map::{MapKind, ScalarMap};
use std::path::Path;

/// RGB8 preview of a depth map. Colours follow inverse depth (so detail near the camera, where a
/// stereo rig resolves it, gets most of the colour range), stretched between robust percentiles.
pub fn colorize_depth(depth: &ScalarMap) -> Vec<u8> {
    let nearness: Vec<f32> = depth
        .data
        .iter()
        .map(|&z| if z > 0.0 { 1.0 / z } else { 0.0 })
        .collect();
    colorize(&nearness)
}

/// RGB8 preview of a disparity map: larger disparity is nearer, so warmer.
pub fn colorize_disparity(disparity: &ScalarMap) -> Vec<u8> {
    colorize(&disparity.data)
}

pub fn write_preview(path: &Path, map: &ScalarMap, kind: MapKind) -> Result<()> {
    let rgb = match kind {
        MapKind::Depth => colorize_depth(map),
        MapKind::Disparity => colorize_disparity(map),
        MapKind::Confidence => map.data.iter().flat_map(|&v| [crate::io::color::unit_to_u8(v); 3]).collect(),
    };
    write_rgb8_png(path, map.width, map.height, &rgb)
}

const TURBO_START: f64 = 0.1;

/// Maps positive values (0 = invalid) onto turbo, the 2nd-98th percentile range spanning the map.
fn colorize(values: &[f32]) -> Vec<u8> {
    let (lo, hi) = percentile_range(values, 0.02, 0.98);
    let valid: Vec<Option<f32>> = values.iter().map(|&v| (v > 0.0).then_some(v)).collect();
    colorize_fixed(&valid, lo, hi)
}

/// RGB8 of values on a fixed scale: `lo` (and below) is blue, `hi` (and above) red, `None`
/// (invalid) black. For maps whose colours must mean the same in every image, such as error maps.
pub fn colorize_fixed(values: &[Option<f32>], lo: f32, hi: f32) -> Vec<u8> {
    let span = (hi - lo).max(f32::EPSILON);
    let mut rgb = Vec::with_capacity(3 * values.len());
    for v in values {
        match v {
            Some(v) => {
                let t = ((v - lo) / span).clamp(0.0, 1.0);
                // Turbo's first tenth is near-black, too close to the invalid colour: start at blue.
                let c = colorous::TURBO.eval_continuous(TURBO_START + (1.0 - TURBO_START) * t as f64);
                rgb.extend_from_slice(&[c.r, c.g, c.b]);
            }
            None => rgb.extend_from_slice(&[0, 0, 0]),
        }
    }
    rgb
}

fn percentile_range(values: &[f32], lo: f64, hi: f64) -> (f32, f32) {
    let mut valid: Vec<f32> = values.iter().copied().filter(|v| *v > 0.0).collect();
    if valid.is_empty() {
        return (0.0, 1.0);
    }
    valid.sort_unstable_by(f32::total_cmp);
    let at = |q: f64| valid[((valid.len() - 1) as f64 * q).round() as usize];
    (at(lo), at(hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn near_is_warm_far_is_cold_invalid_is_black() {
        let depth = ScalarMap::new(1, 4, vec![0.5, 2.0, 20.0, 0.0]);
        let rgb = colorize_depth(&depth);
        let (near, far, invalid) = (&rgb[0..3], &rgb[6..9], &rgb[9..12]);
        assert!(near[0] > near[2], "near should be red-ish: {near:?}");
        assert!(far[2] > far[0], "far should be blue-ish: {far:?}");
        assert_eq!(invalid, &[0, 0, 0]);
    }

    #[test]
    fn fixed_scale_saturates_and_keeps_invalid_black() {
        let rgb = colorize_fixed(&[Some(0.0), Some(5.0), Some(50.0), None], 0.0, 5.0);
        assert!(rgb[2] > rgb[0], "0 should be blue: {:?}", &rgb[0..3]);
        assert_eq!(&rgb[3..6], &rgb[6..9], "values above the scale saturate");
        assert!(rgb[3] > rgb[5], "the top of the scale should be red: {:?}", &rgb[3..6]);
        assert_eq!(&rgb[9..12], &[0, 0, 0]);
    }
}
