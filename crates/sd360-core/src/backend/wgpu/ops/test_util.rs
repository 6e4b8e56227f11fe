//! Helpers for the per-kernel tests: a device (lavapipe on CI machines), host <-> device copies,
//! random data and a comparison that reports the worst element.
//!
//! GPU tests need a Vulkan (or Metal/DX12) adapter; software ones count. CI installs lavapipe
//! (`mesa-vulkan-drivers`). Set `SD360_SKIP_GPU_TESTS=1` to skip them on a machine without any.

use super::super::context::{Gpu, GpuOptions};
use super::super::plan::Plan;
use super::super::tensor::GpuTensor;
use std::sync::Arc;

/// A device for tests, or `None` when `SD360_SKIP_GPU_TESTS` is set; fails the test otherwise.
pub fn gpu_with(max_binding_bytes: Option<u64>) -> Option<Arc<Gpu>> {
    if std::env::var_os("SD360_SKIP_GPU_TESTS").is_some() {
        eprintln!("SD360_SKIP_GPU_TESTS is set: skipping a GPU test");
        return None;
    }
    let options = GpuOptions { allow_software: true, max_binding_bytes };
    Some(Arc::new(Gpu::new(&options).expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)")))
}

pub fn gpu() -> Option<Arc<Gpu>> {
    gpu_with(None)
}

/// A tensor holding `data`.
pub fn upload(plan: &mut Plan, dims: [usize; 4], data: &[f32]) -> GpuTensor {
    assert_eq!(dims.iter().product::<usize>(), data.len());
    let t = plan.tensor("test input", dims).unwrap();
    plan.write(&t, 0, data);
    t
}

/// Runs the plan and reads a whole tensor back.
pub fn run_and_read(plan: &Plan, tensor: &GpuTensor) -> Vec<f32> {
    plan.submit().unwrap();
    plan.gpu.read(&tensor.buffer, 0, tensor.len()).unwrap()
}

/// Deterministic values in [-1, 1) (a 64-bit LCG; no rand dependency in the library).
pub fn random(len: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..len)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// Asserts `|a - b| <= tol · max(1, |b|)` everywhere, naming the worst index.
pub fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    let mut worst = (0usize, 0.0f32);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs() / w.abs().max(1.0);
        if !(err <= worst.1) {
            worst = (i, err);
        }
    }
    assert!(
        worst.1 <= tol,
        "{what}: element {} is {} but should be {} (relative error {:.2e} > {tol:.0e})",
        worst.0, got[worst.0], want[worst.0], worst.1
    );
}
