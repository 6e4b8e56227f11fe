//! Depth map (+ the top colour image) → points in the top camera's frame (see [`crate::geometry`]).

use crate::error::{Error, Result};
use crate::io::color::{unit_to_u8, ColorImage};
use crate::map::ScalarMap;

/// Which pixels become points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudOptions {
    /// Points nearer than this (metres) are dropped.
    pub min_range: f32,
    /// Points farther than this (metres) are dropped.
    pub max_range: f32,
    /// Fraction of the rows dropped at the top and at the bottom, where Eq. 1 is ill-conditioned.
    pub pole_crop: f32,
}

impl Default for CloudOptions {
    fn default() -> Self {
        Self {
            min_range: 0.0,
            max_range: f32::INFINITY,
            pole_crop: 0.0,
        }
    }
}

impl CloudOptions {
    /// Rows kept, as a half-open range.
    pub fn rows(&self, height: usize) -> std::ops::Range<usize> {
        let crop = ((self.pole_crop.clamp(0.0, 0.5) * height as f32).round() as usize).min(height / 2);
        crop..height - crop
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    pub points: Vec<[f32; 3]>,
    pub colors: Vec<[u8; 3]>,
}

impl PointCloud {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }
}

/// One point per valid depth pixel in range; grey 200 when no colour image is given. The colour
/// image, when given, must have the depth map's size.
pub fn from_depth(
    depth: &ScalarMap,
    color: Option<&ColorImage>,
    options: &CloudOptions,
) -> Result<PointCloud> {
    if let Some(c) = color {
        if (c.height, c.width) != (depth.height, depth.width) {
            return Err(Error::Invalid(format!(
                "colour image is {}x{} but the depth map is {}x{}",
                c.width, c.height, depth.width, depth.height
            )));
        }
    }
    if !(options.min_range >= 0.0 && options.min_range < options.max_range) {
        return Err(Error::Invalid(format!(
            "range {}..{} m is empty",
            options.min_range, options.max_range
        )));
    }
    let size = depth.size();
    let mut cloud = PointCloud::default();
    for r in options.rows(depth.height) {
        for c in 0..depth.width {
            let z = depth.get(r, c);
            if z <= 0.0 || z < options.min_range || z > options.max_range {
                continue;
            }
            let p = size.ray(r, c) * z as f64;
            cloud.points.push([p.x as f32, p.y as f32, p.z as f32]);
            cloud.colors.push(match color {
                Some(img) => img.pixel(r, c).map(unit_to_u8),
                None => [200; 3],
            });
        }
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_lie_on_their_rays_at_their_depth() {
        let depth = ScalarMap::new(4, 8, (0..32).map(|i| if i % 5 == 0 { 0.0 } else { 1.0 + i as f32 }).collect());
        let cloud = from_depth(&depth, None, &CloudOptions::default()).unwrap();
        assert_eq!(cloud.len(), 32 - 7);
        for (p, _) in cloud.points.iter().zip(&cloud.colors) {
            let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            assert!(depth.data.iter().any(|&z| (z - r).abs() < 1e-5), "{r}");
        }
        // Row 0 looks up: its points have positive z.
        assert!(cloud.points[0][2] > 0.0);
    }

    #[test]
    fn options_filter_rows_and_ranges() {
        let depth = ScalarMap::new(10, 20, vec![3.0; 200]);
        let opts = CloudOptions { pole_crop: 0.2, ..Default::default() };
        assert_eq!(from_depth(&depth, None, &opts).unwrap().len(), 6 * 20);
        let opts = CloudOptions { max_range: 2.0, ..Default::default() };
        assert!(from_depth(&depth, None, &opts).unwrap().is_empty());
        let opts = CloudOptions { min_range: 5.0, max_range: 1.0, ..Default::default() };
        assert!(from_depth(&depth, None, &opts).is_err());
    }

    #[test]
    fn colour_must_match_depth() {
        let depth = ScalarMap::new(2, 4, vec![1.0; 8]);
        let color = ColorImage { height: 2, width: 4, data: (0..24).map(|i| i as f32 / 23.0).collect() };
        let cloud = from_depth(&depth, Some(&color), &CloudOptions::default()).unwrap();
        assert_eq!(cloud.colors[0], [0, 11, 22]);
        let small = ColorImage { height: 1, width: 2, data: vec![0.0; 6] };
        let e = from_depth(&depth, Some(&small), &CloudOptions::default()).unwrap_err();
        assert!(e.to_string().contains("2x1"), "{e}");
    }
}
