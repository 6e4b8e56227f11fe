//! tract vs PyTorch on the golden fixtures of `tests/fixtures` (see its README for how they were
//! made): the tamed small-variant model, its exact network inputs and PyTorch's outputs.
#![cfg(feature = "tract")]

use ndarray::ArrayD;
use ndarray_npy::ReadNpyExt;
use sd360_core::backend::tract::TractBackend;
use sd360_core::backend::Backend;
use sd360_core::model::Model;
use sd360_core::preprocess::NetworkInput;
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures").join(name)
}

fn npy(name: &str) -> ArrayD<f32> {
    let file = std::fs::File::open(fixture(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    ArrayD::<f32>::read_npy(file).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// Sorted absolute differences, for quantiles.
fn abs_diffs(a: &[f32], b: &[f32]) -> Vec<f32> {
    assert_eq!(a.len(), b.len(), "output sizes differ");
    let mut d: Vec<f32> = a.iter().zip(b).map(|(x, y)| (x - y).abs()).collect();
    d.sort_unstable_by(f32::total_cmp);
    d
}

fn quantile(sorted: &[f32], q: f64) -> f32 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

#[test]
fn tract_matches_pytorch_on_the_fixture_model() {
    let model = Model::from_path(&fixture("tiny.onnx")).expect("fixture model loads");
    let (top, bottom, polar) = (npy("top.npy"), npy("bottom.npy"), npy("polar.npy"));
    let shape = top.shape().to_vec();
    assert_eq!(shape.len(), 4, "top.npy is [1, 3, H, W]");
    let (h, w) = (shape[2], shape[3]);
    assert_eq!((h, w), (model.info.input_height, model.info.input_width));
    let input = NetworkInput {
        height: h,
        width: w,
        top: top.iter().copied().collect(),
        bottom: bottom.iter().copied().collect(),
        polar: polar.iter().copied().collect(),
    };
    let mut backend = TractBackend::new(&model, 2).expect("tract plans the model");
    let out = backend.run(&input).expect("tract runs the model");

    let cost_ref: Vec<f32> = npy("cost.npy").iter().copied().collect();
    let range = cost_ref.iter().fold(0f32, |m, v| m.max(v.abs()));
    let d = abs_diffs(&out.cost, &cost_ref);
    let (cmax, c999) = (d[d.len() - 1] / range, quantile(&d, 0.999) / range);
    eprintln!("cost: |ref| max {range}, rel diff max {cmax:.2e}, 99.9% {c999:.2e}");
    assert!(cmax < 1e-4, "cost differs by {cmax:.2e} of its range");

    let disp_ref: Vec<f32> = npy("disparity.npy").iter().copied().collect();
    let d = abs_diffs(&out.disparity, &disp_ref);
    let (dmax, d999, d50) = (d[d.len() - 1], quantile(&d, 0.999), quantile(&d, 0.5));
    eprintln!("disparity (deg): diff max {dmax:.2e}, 99.9% {d999:.2e}, median {d50:.2e}");
    assert!(d999 < 1e-3, "99.9 % of disparities within 1e-3 deg, got {d999:.2e}");
    assert!(dmax < 1e-2, "max disparity difference {dmax:.2e} deg");
}

#[test]
fn refuses_a_file_that_is_not_a_model() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("top.onnx");
    std::fs::write(&path, b"definitely not protobuf \x00\xff").unwrap();
    let e = Model::from_path(&path).unwrap_err().to_string();
    assert!(e.contains("top.onnx"), "{e}");
}
