//! One interface, one folder per device: `tract` runs the ONNX graph on the CPU; `wgpu` runs our
//! own WGSL kernels on a GPU.

pub mod precision;
#[cfg(feature = "tract")]
pub mod tract;
#[cfg(feature = "wgpu")]
pub mod wgpu;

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

/// Which backend runs the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Choice {
    /// wgpu on a hardware adapter; tract when there is only a software adapter or none.
    #[default]
    Auto,
    /// wgpu, software adapters (lavapipe, llvmpipe) included.
    Gpu,
    /// tract on the CPU.
    Cpu,
    /// tract on the CPU with every convolution on sd360's direct kernel, none as Winograd: the
    /// reference the faster paths are compared with.
    CpuDirect,
}

/// A backend for `model` as `choice` asks, and, when `Auto` had to fall back, why (for stderr).
/// `precision`: the CPU's Winograd products (bf16 needs AVX512-BF16; the GPU computes in fp32).
#[allow(unused_variables)]
pub fn open(model: &crate::model::Model, choice: Choice, threads: usize, precision: precision::Precision) -> Result<(Box<dyn Backend>, Option<String>)> {
    #[cfg(feature = "wgpu")]
    {
        let try_gpu = |allow_software| {
            let options = wgpu::GpuOptions { allow_software, ..Default::default() };
            wgpu::WgpuBackend::new(model, &options).map(|b| Box::new(b) as Box<dyn Backend>)
        };
        match choice {
            Choice::Gpu => return Ok((try_gpu(true)?, None)),
            Choice::Auto => match try_gpu(false) {
                Ok(b) => return Ok((b, None)),
                Err(e) if cfg!(feature = "tract") => {
                    let note = format!("GPU backend unavailable ({e}); running on the CPU");
                    return open(model, Choice::Cpu, threads, precision).map(|(b, _)| (b, Some(note)));
                }
                Err(e) => return Err(e),
            },
            Choice::Cpu | Choice::CpuDirect => {}
        }
    }
    #[cfg(not(feature = "wgpu"))]
    if choice == Choice::Gpu {
        return Err(crate::Error::Invalid("this build has no GPU backend (cargo feature `wgpu`)".into()));
    }
    #[cfg(feature = "tract")]
    {
        let options = tract::TractOptions { threads, winograd: (choice != Choice::CpuDirect).then_some(tract::Tiles::Chosen), precision, ..Default::default() };
        Ok((Box::new(tract::TractBackend::with_options(model, &options)?), None))
    }
    #[cfg(not(feature = "tract"))]
    Err(crate::Error::Invalid("this build has no CPU backend (cargo feature `tract`)".into()))
}
