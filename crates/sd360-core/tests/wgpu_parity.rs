//! The wgpu backend against PyTorch's outputs and against tract, on the golden fixtures, on
//! whatever adapter the machine has (lavapipe on CI). Set `SD360_SKIP_GPU_TESTS=1` to skip on a
//! machine without any Vulkan/Metal/DX12 adapter.
#![cfg(all(feature = "wgpu", feature = "tract"))]

mod common;

use common::{cost_diff, disparity_diff, fixture, fixture_input, npy_vec};
use sd360_core::backend::tract::TractBackend;
use sd360_core::backend::wgpu::{GpuOptions, WgpuBackend};
use sd360_core::backend::{Backend, NetworkOutput};
use sd360_core::model::Model;

fn skip() -> bool {
    let skip = std::env::var_os("SD360_SKIP_GPU_TESTS").is_some();
    if skip {
        eprintln!("SD360_SKIP_GPU_TESTS is set: skipping");
    }
    skip
}

fn run_gpu(max_binding_bytes: Option<u64>) -> (NetworkOutput, String, usize) {
    let model = Model::from_path(&fixture("tiny.onnx")).expect("fixture model loads");
    let options = GpuOptions { allow_software: true, max_binding_bytes };
    let mut backend = WgpuBackend::new(&model, &options).expect("the model builds on the GPU");
    let out = backend.run(&fixture_input()).expect("the GPU runs the model");
    (out, backend.describe(), backend.dispatches())
}

fn check(what: &str, out: &NetworkOutput, cost: &[f32], disparity: &[f32]) {
    let (cmax, c999) = cost_diff(&out.cost, cost);
    let (dmax, d999, d50) = disparity_diff(&out.disparity, disparity);
    eprintln!("{what}: cost rel diff max {cmax:.2e}, 99.9% {c999:.2e}; disparity (deg) max {dmax:.2e}, 99.9% {d999:.2e}, median {d50:.2e}");
    assert!(out.cost.iter().chain(&out.disparity).all(|v| v.is_finite()), "{what}: non-finite output");
    assert!(cmax < 1e-4, "{what}: cost differs by {cmax:.2e} of its range");
    assert!(d999 < 1e-3, "{what}: 99.9 % of disparities within 1e-3 deg, got {d999:.2e}");
    assert!(dmax < 1e-2, "{what}: max disparity difference {dmax:.2e} deg");
}

#[test]
fn wgpu_matches_pytorch_and_tract_on_the_fixture_model() {
    if skip() {
        return;
    }
    let (gpu, adapter, _) = run_gpu(None);
    eprintln!("ran on {adapter}");
    check("wgpu vs PyTorch", &gpu, &npy_vec("cost.npy"), &npy_vec("disparity.npy"));

    let model = Model::from_path(&fixture("tiny.onnx")).unwrap();
    let cpu = TractBackend::new(&model, 2).unwrap().run(&fixture_input()).unwrap();
    check("wgpu vs tract", &gpu, &cpu.cost, &cpu.disparity);
}

/// Volumes larger than the device's storage binding limit are split by level range; forcing a
/// tiny limit splits every 3D tensor of the fixture model and must not change the result.
#[test]
fn splitting_large_volumes_gives_the_same_result() {
    if skip() {
        return;
    }
    let (whole, _, whole_dispatches) = run_gpu(None);
    let (split, _, split_dispatches) = run_gpu(Some(256 << 10));
    eprintln!("dispatches: {whole_dispatches} whole, {split_dispatches} split");
    assert!(split_dispatches > whole_dispatches + 20, "the small binding limit did not split the volumes");
    let (cmax, _) = cost_diff(&split.cost, &whole.cost);
    let (dmax, _, _) = disparity_diff(&split.disparity, &whole.disparity);
    eprintln!("split vs whole: cost rel max {cmax:.2e}, disparity max {dmax:.2e} deg");
    assert!(cmax < 1e-5 && dmax < 1e-3, "splitting changed the result");
}

/// A device too small for the model is an error naming the problem, not a panic.
#[test]
fn a_device_too_small_for_the_model_is_an_error() {
    if skip() {
        return;
    }
    let model = Model::from_path(&fixture("tiny.onnx")).unwrap();
    let options = GpuOptions { allow_software: true, max_binding_bytes: Some(4 << 10) };
    let e = WgpuBackend::new(&model, &options).err().expect("4 KiB bindings cannot hold the fixture's layers").to_string();
    eprintln!("{e}");
    assert!(e.contains("tiny.onnx") && e.contains("binding"), "{e}");
}
