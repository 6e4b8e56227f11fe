//! One interface, one folder per device: `tract` runs the ONNX graph on the CPU; the wgpu backend
//! (our own WGSL kernels) comes next to it.

#[cfg(feature = "tract")]
pub mod tract;

use crate::error::Result;
use crate::preprocess::NetworkInput;

/// What a backend returns for one pair, at the network's (padded) resolution.
#[derive(Debug, Clone)]
pub struct NetworkOutput {
    /// Disparity in degrees, `[H, W + 2·pad]`.
    pub disparity: Vec<f32>,
    /// The pre-upsampling cost `cost3`, `[1, D, H/4, (W + 2·pad)/4]`, for parity checks.
    pub cost: Vec<f32>,
}

pub trait Backend {
    /// A short description for people: which device and library ran.
    fn describe(&self) -> String;

    fn run(&mut self, input: &NetworkInput) -> Result<NetworkOutput>;
}
