//! Everything a network run needs is made once per model: pipelines (cached per shader and entry
//! point), weight buffers, activation buffers, uniform parameter blocks and bind groups. A run is
//! then the recorded list of steps encoded into one command buffer.

use super::context::Gpu;
use super::shaders;
use super::tensor::GpuTensor;
use crate::error::{Error, Result};
use std::collections::HashMap;
use std::sync::Arc;

/// One buffer binding as a kernel sees it.
pub enum Binding<'a> {
    /// Floats `offset..offset + len` of a buffer. The bound range starts at the nearest aligned
    /// offset below; the kernel must add [`Plan::storage`]'s returned base to its indices.
    Storage { buffer: &'a wgpu::Buffer, offset: usize, len: usize },
    /// A block of parameters (a `#[repr(C)]` Pod struct, WGSL uniform layout rules apply).
    Uniform(&'a [u8]),
}

enum Step {
    Dispatch { label: String, pipeline: Arc<wgpu::ComputePipeline>, bind_group: wgpu::BindGroup, workgroups: [u32; 3] },
    Copy { src: Arc<wgpu::Buffer>, src_offset: u64, dst: Arc<wgpu::Buffer>, dst_offset: u64, bytes: u64 },
}

/// Compiled pipelines, keyed by shader file and entry point.
#[derive(Default)]
pub struct KernelCache {
    modules: HashMap<&'static str, wgpu::ShaderModule>,
    pipelines: HashMap<(&'static str, String), Arc<wgpu::ComputePipeline>>,
}

impl KernelCache {
    pub fn pipeline(&mut self, gpu: &Gpu, shader: &'static str, entry: &str) -> Result<Arc<wgpu::ComputePipeline>> {
        if let Some(p) = self.pipelines.get(&(shader, entry.to_string())) {
            return Ok(p.clone());
        }
        let source = shaders::source(shader).ok_or_else(|| Error::Invalid(format!("no shader named {shader}")))?;
        let module = match self.modules.get(shader) {
            Some(m) => m.clone(),
            None => {
                let m = gpu.checked(&format!("compiling shaders/{shader}.wgsl"), || {
                    gpu.device.create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(shader),
                        source: wgpu::ShaderSource::Wgsl(source.into()),
                    })
                })?;
                self.modules.insert(shader, m.clone());
                m
            }
        };
        let pipeline = gpu.checked(&format!("building {shader}::{entry}"), || {
            gpu.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        })?;
        let pipeline = Arc::new(pipeline);
        self.pipelines.insert((shader, entry.to_string()), pipeline.clone());
        Ok(pipeline)
    }
}

/// A recorded sequence of dispatches and copies over buffers it keeps alive.
pub struct Plan {
    pub gpu: Arc<Gpu>,
    pub kernels: KernelCache,
    steps: Vec<Step>,
    /// Weights and parameter blocks (kept so their buffers live as long as the plan).
    constants: Vec<Arc<wgpu::Buffer>>,
}

impl Plan {
    pub fn new(gpu: Arc<Gpu>) -> Self {
        Self { gpu, kernels: KernelCache::default(), steps: Vec::new(), constants: Vec::new() }
    }

    /// Largest byte range one storage binding may cover on this device.
    pub fn max_binding_bytes(&self) -> usize {
        self.gpu.limits.max_storage_buffer_binding_size.min(usize::MAX as u64) as usize
    }

    /// Largest number of floats a storage binding starting at an arbitrary offset can always
    /// cover, accounting for the alignment slack in front of it.
    pub fn max_binding_floats(&self) -> usize {
        (self.max_binding_bytes() - self.alignment()) / 4
    }

    fn alignment(&self) -> usize {
        self.gpu.limits.min_storage_buffer_offset_alignment as usize
    }

    /// A new activation tensor.
    pub fn tensor(&mut self, label: &str, dims: [usize; 4]) -> Result<GpuTensor> {
        let bytes = dims.iter().product::<usize>() as u64 * 4;
        if bytes > self.gpu.limits.max_buffer_size {
            return Err(Error::Invalid(format!(
                "tensor {label} {dims:?} needs {}, more than the largest buffer {} allows ({})",
                human_bytes(bytes),
                self.gpu.describe(),
                human_bytes(self.gpu.limits.max_buffer_size)
            )));
        }
        self.gpu.checked(&format!("allocating {label} ({})", human_bytes(bytes)), || GpuTensor::new(&self.gpu.device, label, dims))
    }

    /// Uploads constant floats (weights, biases) once.
    pub fn constant(&mut self, label: &str, data: &[f32]) -> Result<Arc<wgpu::Buffer>> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        self.upload(label, bytes, wgpu::BufferUsages::STORAGE)
    }

    fn upload(&mut self, label: &str, bytes: &[u8], usage: wgpu::BufferUsages) -> Result<Arc<wgpu::Buffer>> {
        let size = (bytes.len().max(4) as u64).next_multiple_of(16);
        let buffer = self.gpu.checked(&format!("uploading {label}"), || {
            let b = self.gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage: usage | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            self.gpu.queue.write_buffer(&b, 0, bytes);
            b
        })?;
        let buffer = Arc::new(buffer);
        self.constants.push(buffer.clone());
        Ok(buffer)
    }

    /// The aligned byte range binding floats `offset..offset + len` of a buffer, and the index of
    /// float `offset` inside it (the `base` a kernel adds).
    pub fn storage_range(&self, offset: usize, len: usize) -> Result<(u64, u64, u32)> {
        let align = self.alignment();
        let start = offset * 4;
        let aligned = start / align * align;
        let size = (start + len * 4 - aligned).next_multiple_of(4).max(4);
        if size > self.max_binding_bytes() {
            return Err(Error::Invalid(format!(
                "a binding of {} exceeds the device's storage binding limit of {}",
                human_bytes(size as u64),
                human_bytes(self.max_binding_bytes() as u64)
            )));
        }
        Ok((aligned as u64, size as u64, ((start - aligned) / 4) as u32))
    }

    /// Records one dispatch of `shader::entry` with its bindings at `@group(0) @binding(i)` in order.
    pub fn dispatch(&mut self, label: &str, shader: &'static str, entry: &str, bindings: &[Binding], workgroups: [u32; 3]) -> Result<()> {
        let max = self.gpu.limits.max_compute_workgroups_per_dimension;
        if workgroups.iter().any(|&n| n > max) {
            return Err(Error::Invalid(format!("{label}: {workgroups:?} workgroups exceed the device's {max} per dimension")));
        }
        if workgroups.contains(&0) {
            return Ok(());
        }
        let pipeline = self.kernels.pipeline(&self.gpu, shader, entry)?;
        let mut uniforms = Vec::new();
        for b in bindings {
            if let Binding::Uniform(bytes) = b {
                uniforms.push(self.upload(&format!("{label} params"), bytes, wgpu::BufferUsages::UNIFORM)?);
            }
        }
        let mut next_uniform = uniforms.iter();
        let mut entries = Vec::with_capacity(bindings.len());
        for (i, b) in bindings.iter().enumerate() {
            let resource = match b {
                Binding::Storage { buffer, offset, len } => {
                    let (start, size, _) = self.storage_range(*offset, *len)?;
                    wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer, offset: start, size: wgpu::BufferSize::new(size) })
                }
                Binding::Uniform(_) => next_uniform.next().unwrap().as_entire_binding(),
            };
            entries.push(wgpu::BindGroupEntry { binding: i as u32, resource });
        }
        let bind_group = self.gpu.checked(&format!("binding {label}"), || {
            self.gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
            })
        })?;
        self.steps.push(Step::Dispatch { label: label.to_string(), pipeline, bind_group, workgroups });
        Ok(())
    }

    /// Records a copy of `len` floats between buffers (concatenation by channel range).
    pub fn copy(&mut self, src: &Arc<wgpu::Buffer>, src_offset: usize, dst: &Arc<wgpu::Buffer>, dst_offset: usize, len: usize) {
        self.steps.push(Step::Copy {
            src: src.clone(),
            src_offset: src_offset as u64 * 4,
            dst: dst.clone(),
            dst_offset: dst_offset as u64 * 4,
            bytes: len as u64 * 4,
        });
    }

    pub fn steps(&self) -> usize {
        self.steps.len()
    }

    /// Encodes every step and submits them; returns when the device has queued them (call
    /// [`Gpu::wait`] or read a result to wait for completion).
    pub fn submit(&self) -> Result<()> {
        self.gpu.checked("running the network", || {
            let mut encoder = self.gpu.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("sd360 run") });
            let mut i = 0;
            while i < self.steps.len() {
                if let Step::Copy { src, src_offset, dst, dst_offset, bytes } = &self.steps[i] {
                    encoder.copy_buffer_to_buffer(src, *src_offset, dst, *dst_offset, *bytes);
                    i += 1;
                    continue;
                }
                let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
                while let Some(Step::Dispatch { label: _, pipeline, bind_group, workgroups }) = self.steps.get(i) {
                    pass.set_pipeline(pipeline);
                    pass.set_bind_group(0, bind_group, &[]);
                    pass.dispatch_workgroups(workgroups[0], workgroups[1], workgroups[2]);
                    i += 1;
                }
            }
            self.gpu.queue.submit([encoder.finish()]);
        })
    }

    /// Labels of the recorded dispatches, in order (for tests and traces).
    pub fn labels(&self) -> Vec<&str> {
        self.steps
            .iter()
            .filter_map(|s| match s {
                Step::Dispatch { label, .. } => Some(label.as_str()),
                Step::Copy { .. } => None,
            })
            .collect()
    }

    /// Writes host floats into a tensor (network inputs).
    pub fn write(&self, tensor: &GpuTensor, offset: usize, data: &[f32]) {
        self.gpu.queue.write_buffer(&tensor.buffer, offset as u64 * 4, bytemuck::cast_slice(data));
    }
}

/// `1.5 MiB`, `12 KiB`, `3 bytes`: sizes in messages.
pub fn human_bytes(bytes: u64) -> String {
    match bytes {
        b if b >= 1 << 30 => format!("{:.1} GiB", b as f64 / (1u64 << 30) as f64),
        b if b >= 1 << 20 => format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64),
        b if b >= 1 << 10 => format!("{:.1} KiB", b as f64 / 1024.0),
        b => format!("{b} bytes"),
    }
}
