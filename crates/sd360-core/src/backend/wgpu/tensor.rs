//! Activations on the device. One layout for every tensor, batch 1: `[D][C][H][W]`, f32, with
//! D = 1 for 2D feature maps. Putting D outermost makes any run of cost-volume levels one
//! contiguous byte range, so a volume larger than the device's largest storage binding is bound
//! level-range by level-range from a single buffer; and in a 2D map any run of channels is
//! contiguous, so concatenation is writing at a channel offset.

use std::sync::Arc;

#[derive(Clone)]
pub struct GpuTensor {
    pub buffer: Arc<wgpu::Buffer>,
    /// `[D, C, H, W]`.
    pub dims: [usize; 4],
}

impl GpuTensor {
    pub fn new(device: &wgpu::Device, label: &str, dims: [usize; 4]) -> Self {
        let bytes = (dims.iter().product::<usize>() * 4).max(4) as u64;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self { buffer: Arc::new(buffer), dims }
    }

    pub fn len(&self) -> usize {
        self.dims.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn levels(&self) -> usize {
        self.dims[0]
    }

    pub fn channels(&self) -> usize {
        self.dims[1]
    }

    pub fn height(&self) -> usize {
        self.dims[2]
    }

    pub fn width(&self) -> usize {
        self.dims[3]
    }

    /// Floats in one level (`C·H·W`).
    pub fn level_len(&self) -> usize {
        self.dims[1] * self.dims[2] * self.dims[3]
    }

    /// The whole tensor as a 2D map; panics if it has more than one level.
    pub fn map(&self) -> MapView {
        assert_eq!(self.dims[0], 1, "a 2D view of a {}-level tensor", self.dims[0]);
        MapView { tensor: self.clone(), channel_offset: 0, channels: self.dims[1] }
    }

    /// Channels `offset..offset + channels` of a 2D map.
    pub fn channels_view(&self, offset: usize, channels: usize) -> MapView {
        assert_eq!(self.dims[0], 1, "a channel view of a {}-level tensor", self.dims[0]);
        assert!(offset + channels <= self.dims[1], "channels {offset}+{channels} of {}", self.dims[1]);
        MapView { tensor: self.clone(), channel_offset: offset, channels }
    }
}

/// A channel range of a 2D map: what 2D ops read and write.
#[derive(Clone)]
pub struct MapView {
    pub tensor: GpuTensor,
    pub channel_offset: usize,
    pub channels: usize,
}

impl MapView {
    pub fn height(&self) -> usize {
        self.tensor.dims[2]
    }

    pub fn width(&self) -> usize {
        self.tensor.dims[3]
    }

    pub fn plane(&self) -> usize {
        self.height() * self.width()
    }

    /// First float of the view in its buffer.
    pub fn offset(&self) -> usize {
        self.channel_offset * self.plane()
    }

    pub fn len(&self) -> usize {
        self.channels * self.plane()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
