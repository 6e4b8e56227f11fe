//! Images → network inputs and network output → full-size disparity (SPEC section 4).
//!
//! The network runs at the size it was trained at (its shift filter is tied to the row count), so
//! inputs are resized to it and the disparity is resized back: an angle in degrees does not change
//! with resolution. Longitude is periodic, so `wrap_pad` columns from the other side of the image
//! are added on each side and cropped off the result; without wrapping the border columns are
//! repeated instead, which keeps the graph's input size but carries nothing across the seam.

use crate::geometry::Equirect;
use crate::io::color::ColorImage;
use crate::map::ScalarMap;
use crate::model::info::{ModelInfo, Preprocess};
use crate::resample;

const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// ITU-R 709 luma, the grey conversion of the reference's real-world inputs.
const GRAY_WEIGHTS: [f32; 3] = [0.2125, 0.7154, 0.0721];

/// The three graph inputs, planar, for one pair: `top`/`bottom` `[3, H, W]`, `polar` `[1, H, W]`.
#[derive(Debug, Clone)]
pub struct NetworkInput {
    pub height: usize,
    pub width: usize,
    pub top: Vec<f32>,
    pub bottom: Vec<f32>,
    pub polar: Vec<f32>,
}

/// How the columns beyond the image's left and right edges are filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Padding {
    /// From the other side of the panorama (longitude is periodic): the default.
    Wrap,
    /// The border column repeated.
    Edge,
}

pub fn prepare(top: &ColorImage, bottom: &ColorImage, info: &ModelInfo, padding: Padding) -> NetworkInput {
    let (h, w) = (info.trained_height, info.trained_width);
    let pad = info.wrap_pad;
    let planar = |img: &ColorImage| {
        let resized = resize_color(img, h, w);
        pad_columns(&to_planar(&resized, info.preprocess), 3, h, w, pad, padding)
    };
    NetworkInput {
        height: h,
        width: w + 2 * pad,
        top: planar(top),
        bottom: planar(bottom),
        polar: Equirect::new(h, w + 2 * pad).polar_map(),
    }
}

/// Crops the padding off the network's `[H, W + 2·pad]` disparity and resizes it to `height x width`.
pub fn finish(disparity: &[f32], info: &ModelInfo, height: usize, width: usize) -> ScalarMap {
    let (h, w, pad) = (info.trained_height, info.trained_width, info.wrap_pad);
    let full = w + 2 * pad;
    assert_eq!(disparity.len(), h * full, "network output has an unexpected size");
    let cropped: Vec<f32> = disparity.chunks_exact(full).flat_map(|row| &row[pad..pad + w]).copied().collect();
    let map = ScalarMap::new(h, w, cropped);
    resize_map(&map, height, width)
}

pub fn resize_color(img: &ColorImage, height: usize, width: usize) -> ColorImage {
    if (img.height, img.width) == (height, width) {
        return img.clone();
    }
    let data = resample::resize(&img.data, img.height, img.width, 3, height, width);
    ColorImage { height, width, data }
}

pub fn resize_map(map: &ScalarMap, height: usize, width: usize) -> ScalarMap {
    if (map.height, map.width) == (height, width) {
        return map.clone();
    }
    let data = resample::resize(&map.data, map.height, map.width, 1, height, width);
    ScalarMap::new(height, width, data)
}

/// Interleaved RGB in [0, 1] → planar `[3, H, W]` in the model's colour convention.
fn to_planar(img: &ColorImage, mode: Preprocess) -> Vec<f32> {
    let n = img.height * img.width;
    let mut out = vec![0.0; 3 * n];
    for (i, px) in img.data.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * n + i] = match mode {
                Preprocess::Ours => (px[c] - IMAGENET_MEAN[c]) / IMAGENET_STD[c],
                Preprocess::Reference => (px[c] * 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c],
                Preprocess::ReferenceGray => {
                    255.0 * (0..3).map(|k| px[k] * GRAY_WEIGHTS[k]).sum::<f32>()
                }
            };
        }
    }
    out
}

/// Adds `pad` columns on each side of every row of a planar `[channels, h, w]` tensor.
fn pad_columns(x: &[f32], channels: usize, h: usize, w: usize, pad: usize, padding: Padding) -> Vec<f32> {
    assert!(pad <= w, "padding {pad} wider than the image {w}");
    let mut out = Vec::with_capacity(channels * h * (w + 2 * pad));
    for row in x.chunks_exact(w).take(channels * h) {
        match padding {
            Padding::Wrap => {
                out.extend_from_slice(&row[w - pad..]);
                out.extend_from_slice(row);
                out.extend_from_slice(&row[..pad]);
            }
            Padding::Edge => {
                out.extend(std::iter::repeat_n(row[0], pad));
                out.extend_from_slice(row);
                out.extend(std::iter::repeat_n(row[w - 1], pad));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::info::tests::props;
    use std::path::Path;

    fn info(h: usize, pad: usize, mode: &str) -> ModelInfo {
        let mut p = props(h, pad);
        p.insert("sd360.preprocess".into(), mode.into());
        ModelInfo::from_properties(Path::new("m.onnx"), &p).unwrap()
    }

    fn ramp(h: usize, w: usize) -> ColorImage {
        let data = (0..h * w).flat_map(|i| [(i % w) as f32 / w as f32, 0.5, 1.0]).collect();
        ColorImage { height: h, width: w, data }
    }

    #[test]
    fn normalises_pads_and_builds_the_polar_map() {
        let i = info(16, 4, "ours");
        let x = prepare(&ramp(16, 32), &ramp(16, 32), &i, Padding::Wrap);
        assert_eq!((x.height, x.width), (16, 40));
        assert_eq!(x.top.len(), 3 * 16 * 40);
        // Column 0 of the padded row is image column 28 (wrapped from the right edge).
        let expect = (28.0 / 32.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0];
        assert!((x.top[0] - expect).abs() < 1e-6);
        let green = (0.5 - IMAGENET_MEAN[1]) / IMAGENET_STD[1];
        assert!((x.bottom[16 * 40 + 5] - green).abs() < 1e-6);
        assert_eq!(x.polar[0], 90.0 - 0.5 * 180.0 / 16.0);
        assert_eq!(x.polar[40 * 15 + 39], -(90.0 - 0.5 * 180.0 / 16.0));
        let e = prepare(&ramp(16, 32), &ramp(16, 32), &i, Padding::Edge);
        assert!((e.top[0] - (0.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0]).abs() < 1e-6);
    }

    #[test]
    fn reference_modes_use_0_to_255() {
        let img = ColorImage { height: 16, width: 32, data: [0.2, 0.4, 0.6].repeat(16 * 32) };
        let r = prepare(&img, &img, &info(16, 0, "reference"), Padding::Wrap);
        assert!((r.top[0] - (51.0 - 0.485) / 0.229).abs() < 1e-3);
        let g = prepare(&img, &img, &info(16, 0, "reference_gray"), Padding::Wrap);
        let grey = 255.0 * (0.2 * 0.2125 + 0.4 * 0.7154 + 0.6 * 0.0721);
        for c in 0..3 {
            assert!((g.top[c * 512] - grey).abs() < 1e-3);
        }
    }

    #[test]
    fn resizes_to_the_trained_size_and_back() {
        let i = info(16, 4, "ours");
        let x = prepare(&ramp(32, 64), &ramp(32, 64), &i, Padding::Wrap);
        assert_eq!(x.top.len(), 3 * 16 * 40);
        let out: Vec<f32> = (0..16 * 40).map(|k| 1.0 + (k % 40) as f32).collect();
        let d = finish(&out, &i, 32, 64);
        assert_eq!((d.height, d.width), (32, 64));
        // The cropped output starts at padded column 4 (value 5) and ends at column 35 (value 36).
        let (first, last) = (d.get(0, 0), d.get(31, 63));
        assert!((first - 5.0).abs() < 0.6 && (last - 36.0).abs() < 0.6, "{first} {last}");
    }
}
