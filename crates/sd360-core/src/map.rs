//! Single-channel float maps: depth (metres) and disparity (degrees), row-major `H x W`.

use crate::geometry::{self, Equirect};

/// What a map holds; it decides the integer encoding of 16-bit PNGs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapKind {
    /// Metres along the top ray. 16-bit PNG: millimetres.
    Depth,
    /// Degrees, `θ_bottom − θ_top`. 16-bit PNG: degrees × 256 (the KITTI disparity convention).
    Disparity,
    /// A match's confidence, 0-1. 16-bit PNG: × 65535.
    Confidence,
}

impl MapKind {
    /// Integer units per map unit in a 16-bit PNG.
    pub fn png_scale(self) -> f32 {
        match self {
            MapKind::Depth => 1000.0,
            MapKind::Disparity => 256.0,
            MapKind::Confidence => 65535.0,
        }
    }
}

/// A float map; `0.0` marks an invalid pixel, and no pixel is NaN or infinite.
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarMap {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl ScalarMap {
    /// Builds a map, replacing NaN, infinities and negative values by 0 (invalid).
    pub fn new(height: usize, width: usize, mut data: Vec<f32>) -> Self {
        assert_eq!(data.len(), height * width, "map data does not match its size");
        for v in &mut data {
            if !(v.is_finite() && *v > 0.0) {
                *v = 0.0;
            }
        }
        Self {
            height,
            width,
            data,
        }
    }

    pub fn size(&self) -> Equirect {
        Equirect::new(self.height, self.width)
    }

    pub fn get(&self, row: usize, col: usize) -> f32 {
        self.data[row * self.width + col]
    }

    /// Disparity (degrees) → depth (metres) by Eq. 1.
    pub fn disparity_to_depth(&self, baseline: f64) -> ScalarMap {
        ScalarMap::new(
            self.height,
            self.width,
            geometry::disparity_map_to_depth(&self.data, self.size(), baseline),
        )
    }

    /// Depth (metres) → disparity (degrees), the inverse of Eq. 1.
    pub fn depth_to_disparity(&self, baseline: f64) -> ScalarMap {
        ScalarMap::new(
            self.height,
            self.width,
            geometry::depth_map_to_disparity(&self.data, self.size(), baseline),
        )
    }

    /// Values of the valid pixels.
    pub fn valid(&self) -> impl Iterator<Item = f32> + '_ {
        self.data.iter().copied().filter(|v| *v > 0.0)
    }
}
