//! The golden fixtures of `tests/fixtures` (see its README for how they were made: the tamed
//! small-variant model, its exact network inputs and PyTorch's outputs) and the statistics the
//! parity tests report.
#![allow(dead_code)]

use ndarray::ArrayD;
use ndarray_npy::ReadNpyExt;
use sd360_core::preprocess::NetworkInput;
use std::path::PathBuf;

pub fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures").join(name)
}

pub fn npy(name: &str) -> ArrayD<f32> {
    let file = std::fs::File::open(fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    ArrayD::<f32>::read_npy(file).unwrap_or_else(|e| panic!("{name}: {e}"))
}

pub fn npy_vec(name: &str) -> Vec<f32> {
    npy(name).iter().copied().collect()
}

/// The fixture's network input (`top.npy`, `bottom.npy`, `polar.npy`, each `[1, C, H, W]`).
pub fn fixture_input() -> NetworkInput {
    let (top, bottom, polar) = (npy("top.npy"), npy("bottom.npy"), npy("polar.npy"));
    let shape = top.shape().to_vec();
    assert_eq!(shape.len(), 4, "top.npy is [1, 3, H, W]");
    NetworkInput {
        height: shape[2],
        width: shape[3],
        top: top.iter().copied().collect(),
        bottom: bottom.iter().copied().collect(),
        polar: polar.iter().copied().collect(),
    }
}

/// Sorted absolute differences, for quantiles.
pub fn abs_diffs(a: &[f32], b: &[f32]) -> Vec<f32> {
    assert_eq!(a.len(), b.len(), "output sizes differ");
    let mut d: Vec<f32> = a.iter().zip(b).map(|(x, y)| (x - y).abs()).collect();
    d.sort_unstable_by(f32::total_cmp);
    d
}

pub fn quantile(sorted: &[f32], q: f64) -> f32 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Cost compared relative to the reference's range: (max, 99.9 %) of |a − b| / max |ref|.
pub fn cost_diff(got: &[f32], reference: &[f32]) -> (f32, f32) {
    let range = reference.iter().fold(0f32, |m, v| m.max(v.abs()));
    let d = abs_diffs(got, reference);
    (d[d.len() - 1] / range, quantile(&d, 0.999) / range)
}

/// Disparity differences in degrees: (max, 99.9 %, median).
pub fn disparity_diff(got: &[f32], reference: &[f32]) -> (f32, f32, f32) {
    let d = abs_diffs(got, reference);
    (d[d.len() - 1], quantile(&d, 0.999), quantile(&d, 0.5))
}
