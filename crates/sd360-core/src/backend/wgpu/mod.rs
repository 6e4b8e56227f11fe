//! The GPU backend: the network of SPEC section 2 built in Rust from the model's architecture
//! config, weights taken from the ONNX initializers (BatchNorm folded in at load time), every op
//! one of our WGSL kernels (`shaders/`), run through wgpu (Vulkan, Metal or DX12).
//!
//! Pipelines, weights, activation buffers and bind groups are made once per model
//! ([`WgpuBackend::new`]); each pair is then three uploads, one submission and two readbacks.

pub mod context;
pub mod network;
pub mod ops;
pub mod plan;
pub mod shaders;
pub mod tensor;

pub use context::{Gpu, GpuOptions};

use super::{Backend, NetworkOutput};
use crate::error::{Error, Result};
use crate::model::Model;
use crate::preprocess::NetworkInput;
use network::Network;
use std::sync::Arc;

/// The wgpu release this backend is built against (pinned in Cargo.toml).
const WGPU_VERSION: &str = "30.0.2";

pub struct WgpuBackend {
    gpu: Arc<Gpu>,
    net: Network,
}

impl WgpuBackend {
    /// Opens a device as `options` allow and builds the model on it.
    pub fn new(model: &Model, options: &GpuOptions) -> Result<Self> {
        Self::on(Arc::new(Gpu::new(options)?), model)
    }

    /// Builds the model on an open device.
    pub fn on(gpu: Arc<Gpu>, model: &Model) -> Result<Self> {
        let net = Network::build(gpu.clone(), model)?;
        gpu.wait("uploading the model's weights")?;
        Ok(Self { gpu, net })
    }

    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// Dispatches one run records (more when large volumes are split by level range).
    pub fn dispatches(&self) -> usize {
        self.net.plan.labels().len()
    }

    /// Bytes held by activation buffers (weights excluded), for benchmarks.
    pub fn activation_bytes(&self) -> usize {
        self.net.activation_bytes
    }
}

impl Backend for WgpuBackend {
    fn describe(&self) -> String {
        format!("wgpu {WGPU_VERSION} on {}", self.gpu.describe())
    }

    fn run(&mut self, input: &NetworkInput) -> Result<NetworkOutput> {
        let [_, _, h, w] = self.net.top.dims;
        if (input.height, input.width) != (h, w) {
            return Err(Error::Invalid(format!("network input is {}x{}, the model was built for {w}x{h}", input.width, input.height)));
        }
        let plan = &self.net.plan;
        plan.write(&self.net.top, 0, &input.top);
        plan.write(&self.net.bottom, 0, &input.bottom);
        plan.write(&self.net.polar, 0, &input.polar);
        plan.submit()?;
        let disparity = self.gpu.read(&self.net.disparity.buffer, 0, self.net.disparity.len())?;
        let cost = self.gpu.read(&self.net.cost.buffer, 0, self.net.cost.len())?;
        Ok(NetworkOutput { disparity, cost })
    }
}
