//! The device: adapter choice, limits, and turning wgpu's asynchronous errors (validation, out of
//! memory, device loss) into `Result`s instead of the panics wgpu raises by default.

use crate::error::{Error, Result};
use std::sync::{Arc, Mutex};

/// Which adapters may run the network.
#[derive(Debug, Clone, Default)]
pub struct GpuOptions {
    /// Accept a software rasteriser (lavapipe/llvmpipe/WARP); tests run that way.
    pub allow_software: bool,
    /// Ask the device for at most this many bytes per storage binding, to exercise the splitting
    /// of large tensors on small shapes. `None`: the adapter's own limit.
    pub max_binding_bytes: Option<u64>,
}

pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    errors: Arc<Mutex<Vec<String>>>,
}

/// Backends we build for; `WGPU_BACKEND` (e.g. `vulkan`) narrows them.
fn backends() -> wgpu::Backends {
    wgpu::Backends::from_env().unwrap_or(wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12)
}

pub fn is_software(info: &wgpu::AdapterInfo) -> bool {
    info.device_type == wgpu::DeviceType::Cpu
}

/// Every adapter the platform offers, hardware first.
pub fn adapters() -> Vec<wgpu::Adapter> {
    let mut descriptor = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    descriptor.backends = backends();
    let instance = wgpu::Instance::new(descriptor);
    let mut list = pollster::block_on(instance.enumerate_adapters(backends()));
    list.sort_by_key(|a| {
        let t = a.get_info().device_type;
        match t {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu | wgpu::DeviceType::Other => 2,
            wgpu::DeviceType::Cpu => 3,
        }
    });
    list
}

impl Gpu {
    /// The best adapter allowed by `options` (or the one `WGPU_ADAPTER_NAME` names) and a device
    /// with the adapter's own limits: wgpu's defaults would cap buffers at WebGPU's minimums.
    pub fn new(options: &GpuOptions) -> Result<Self> {
        let all = adapters();
        if all.is_empty() {
            return Err(Error::Invalid(format!(
                "no GPU adapter found for {:?} (on Linux without a GPU, install mesa-vulkan-drivers for lavapipe)",
                backends()
            )));
        }
        let wanted = std::env::var("WGPU_ADAPTER_NAME").ok().map(|s| s.to_lowercase());
        let adapter = match &wanted {
            Some(name) => all
                .into_iter()
                .find(|a| a.get_info().name.to_lowercase().contains(name.as_str()))
                .ok_or_else(|| Error::Invalid(format!("WGPU_ADAPTER_NAME={name:?} matches no adapter")))?,
            None => {
                let names: Vec<String> = all.iter().map(|a| describe_adapter(&a.get_info())).collect();
                all.into_iter()
                    .find(|a| options.allow_software || !is_software(&a.get_info()))
                    .ok_or_else(|| Error::Invalid(format!("only software GPU adapters found ({}); use the CPU backend", names.join(", "))))?
            }
        };
        let info = adapter.get_info();
        let mut limits = adapter.limits();
        if let Some(cap) = options.max_binding_bytes {
            limits.max_storage_buffer_binding_size = limits.max_storage_buffer_binding_size.min(cap);
        }
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("sd360"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| Error::Invalid(format!("cannot open {}: {e}", describe_adapter(&info))))?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| sink.lock().unwrap().push(e.to_string())));
        let sink = errors.clone();
        device.set_device_lost_callback(move |reason, message| {
            if reason != wgpu::DeviceLostReason::Destroyed {
                sink.lock().unwrap().push(format!("GPU device lost ({reason:?}): {message}"));
            }
        });
        Ok(Self { device, queue, info, limits, errors })
    }

    pub fn describe(&self) -> String {
        describe_adapter(&self.info)
    }

    pub fn is_software(&self) -> bool {
        is_software(&self.info)
    }

    /// Runs `work` and returns the first error the device reported meanwhile (out of memory first,
    /// since it explains what follows it).
    pub fn checked<T>(&self, what: &str, work: impl FnOnce() -> T) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let value = work();
        let validation = pollster::block_on(validation.pop());
        let oom = pollster::block_on(oom.pop());
        if let Some(e) = oom {
            return Err(Error::Invalid(format!("{what}: out of GPU memory on {}: {e}", self.describe())));
        }
        if let Some(e) = validation {
            return Err(Error::Invalid(format!("{what}: GPU validation error: {e}")));
        }
        self.take_errors(what)?;
        Ok(value)
    }

    /// Errors reported outside any scope (device loss, internal errors).
    pub fn take_errors(&self, what: &str) -> Result<()> {
        let mut errors = self.errors.lock().unwrap();
        if errors.is_empty() {
            return Ok(());
        }
        let message = errors.join("; ");
        errors.clear();
        Err(Error::Invalid(format!("{what}: {message}")))
    }

    /// Blocks until the queue is idle.
    pub fn wait(&self, what: &str) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::Invalid(format!("{what}: waiting for the GPU failed: {e}")))?;
        self.take_errors(what)
    }

    /// Copies `len` floats starting at element `offset` of `buffer` back to the host.
    pub fn read(&self, buffer: &wgpu::Buffer, offset: usize, len: usize) -> Result<Vec<f32>> {
        let bytes = (len * 4) as u64;
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: bytes.max(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self.device.create_command_encoder(&Default::default());
        encoder.copy_buffer_to_buffer(buffer, (offset * 4) as u64, &staging, 0, bytes);
        self.queue.submit([encoder.finish()]);
        let slice = staging.slice(..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait("reading results back")?;
        rx.recv()
            .map_err(|_| Error::Invalid("GPU readback was dropped".into()))?
            .map_err(|e| Error::Invalid(format!("cannot map the GPU result: {e}")))?;
        let view = slice.get_mapped_range().map_err(|e| Error::Invalid(format!("cannot map the GPU result: {e}")))?;
        let data: Vec<f32> = bytemuck::cast_slice(&view[..]).to_vec();
        drop(view);
        staging.unmap();
        Ok(data)
    }
}

pub fn describe_adapter(info: &wgpu::AdapterInfo) -> String {
    let kind = if is_software(info) { ", software" } else { "" };
    format!("{} ({:?}{kind})", info.name, info.backend)
}
