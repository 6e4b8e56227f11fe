//! Re-projecting an equirectangular image under a rotation: each output pixel's ray `p` is looked up
//! at `Rᵀp` in the source (SPEC section 7). The source position of every output pixel is computed
//! once per rotation and size and reused for every frame.

use crate::geometry::{angles_of, Equirect};
use crate::io::color::ColorImage;
use glam::{DMat3, Vec3};
use rayon::prelude::*;

/// Source positions of every output pixel for one rotation and image size.
#[derive(Debug, Clone)]
pub struct Reprojection {
    pub height: usize,
    pub width: usize,
    /// Fractional (row, col) in the source per output pixel, row-major; rows may run past
    /// `[0, H − 1]` by up to half a pixel at the poles, columns lie in `[−0.5, W − 0.5)`.
    positions: Vec<[f32; 2]>,
}

impl Reprojection {
    /// The map of an image whose output rays are `rotation` applied to the source's: output ray
    /// `p` shows what the source saw along `rotationᵀ·p`.
    pub fn new(rotation: DMat3, height: usize, width: usize) -> Self {
        let eq = Equirect::new(height, width);
        let back = rotation.transpose();
        // Each row's rays come from per-row and per-column angles (no trigonometry per pixel
        // beyond the two arctangents of the source direction).
        let cols: Vec<(f64, f64)> = (0..width)
            .map(|c| {
                let lon = eq.lon_deg(c as f64).to_radians();
                (lon.cos(), lon.sin())
            })
            .collect();
        let mut positions = vec![[0f32; 2]; height * width];
        positions.par_chunks_mut(width).enumerate().for_each(|(r, out)| {
            let lat = eq.lat_deg(r as f64).to_radians();
            let (cl, sl) = (lat.cos(), lat.sin());
            for (o, &(co, so)) in out.iter_mut().zip(&cols) {
                let src = back * glam::DVec3::new(cl * co, -cl * so, sl);
                let (lat_s, lon_s) = angles_of(src);
                let row = (90.0 - lat_s.to_degrees()) * height as f64 / 180.0 - 0.5;
                *o = [row as f32, eq.col_of_lon(lon_s) as f32];
            }
        });
        Self { height, width, positions }
    }

    /// Whether this map was made for images of this size.
    pub fn fits(&self, height: usize, width: usize) -> bool {
        (self.height, self.width) == (height, width)
    }

    /// Bilinear re-projection of a colour image (longitude wrapped; across a pole the row is
    /// mirrored and the longitude turned half a lap, as the sphere continues).
    pub fn color(&self, image: &ColorImage) -> ColorImage {
        assert!(self.fits(image.height, image.width), "reprojection map size");
        let (h, w) = (self.height, self.width);
        let mut data = vec![0f32; h * w * 3];
        data.par_chunks_mut(w * 3).enumerate().for_each(|(r, out)| {
            let pos = &self.positions[r * w..(r + 1) * w];
            for (o, &[y, x]) in out.chunks_exact_mut(3).zip(pos) {
                let mut v = Vec3::ZERO;
                for (i, wt) in taps(h, w, y, x) {
                    v += Vec3::from_slice(&image.data[3 * i..3 * i + 3]) * wt;
                }
                o.copy_from_slice(&v.to_array());
            }
        });
        ColorImage { height: h, width: w, data }
    }

    /// Bilinear re-projection of a one-channel image.
    pub fn scalar(&self, image: &[f32]) -> Vec<f32> {
        let (h, w) = (self.height, self.width);
        assert_eq!(image.len(), h * w, "reprojection map size");
        self.positions
            .par_iter()
            .map(|&[y, x]| taps(h, w, y, x).iter().map(|&(i, wt)| image[i] * wt).sum())
            .collect()
    }

    /// Nearest-neighbour re-projection of a scalar map (depth, disparity, confidence): no value is
    /// invented between a foreground and a background pixel, and invalid (0) pixels stay 0.
    pub fn nearest(&self, map: &[f32]) -> Vec<f32> {
        let (h, w) = (self.height, self.width);
        assert_eq!(map.len(), h * w, "reprojection map size");
        self.positions
            .par_iter()
            .map(|&[y, x]| {
                let (r, c) = wrap(y.round() as i64, x.round() as i64, h, w);
                map[r * w + c]
            })
            .collect()
    }
}

/// A source pixel index of any integer position: rows past a pole come back mirrored with the
/// longitude turned by W/2; columns wrap.
#[inline]
fn wrap(r: i64, c: i64, h: usize, w: usize) -> (usize, usize) {
    let (h, wi) = (h as i64, w as i64);
    let (r, c) = if r < 0 {
        (-1 - r, c + wi / 2)
    } else if r >= h {
        (2 * h - 1 - r, c + wi / 2)
    } else {
        (r, c)
    };
    (r.clamp(0, h - 1) as usize, c.rem_euclid(wi) as usize)
}

/// The four source pixels (indices into a row-major image) and weights of bilinear sampling at
/// a fractional position.
#[inline]
fn taps(h: usize, w: usize, y: f32, x: f32) -> [(usize, f32); 4] {
    let (y0, x0) = (y.floor(), x.floor());
    let (fy, fx) = (y - y0, x - x0);
    let (y0, x0) = (y0 as i64, x0 as i64);
    let at = |r: i64, c: i64| {
        let (r, c) = if r >= 0 && (r as usize) < h && c >= 0 && (c as usize) < w {
            (r as usize, c as usize)
        } else {
            wrap(r, c, h, w)
        };
        r * w + c
    };
    [
        (at(y0, x0), (1.0 - fy) * (1.0 - fx)),
        (at(y0, x0 + 1), (1.0 - fy) * fx),
        (at(y0 + 1, x0), fy * (1.0 - fx)),
        (at(y0 + 1, x0 + 1), fy * fx),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    /// A smooth colour field on the sphere (band-limited, so bilinear sampling is accurate).
    fn field(d: DVec3) -> [f32; 3] {
        let a = 0.5 + 0.3 * (3.0 * d.x + 1.0 * d.y).sin() * (2.0 * d.z).cos();
        let b = 0.5 + 0.3 * (2.0 * d.y - d.z).sin();
        let c = 0.5 + 0.2 * d.x * d.z + 0.2 * d.y;
        [a as f32, b as f32, c as f32]
    }

    fn render(h: usize, w: usize, to_world: DMat3) -> ColorImage {
        let eq = Equirect::new(h, w);
        let mut data = Vec::with_capacity(h * w * 3);
        for r in 0..h {
            for c in 0..w {
                data.extend(field(to_world * eq.ray(r, c)));
            }
        }
        ColorImage { height: h, width: w, data }
    }

    fn max_diff(a: &ColorImage, b: &ColorImage) -> f32 {
        a.data.iter().zip(&b.data).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn matches_the_camera_turned_by_the_rotation() {
        let (h, w) = (128, 256);
        // A camera whose rays are world rays under `m`; re-projecting its image by `m` gives the
        // world-aligned camera's image, poles and seam included.
        let m = crate::rig::from_euler_zyx(0.7, 0.3, -0.2);
        let turned = render(h, w, m);
        let straight = render(h, w, DMat3::IDENTITY);
        let out = Reprojection::new(m, h, w).color(&turned);
        let diff = max_diff(&out, &straight);
        assert!(diff < 0.01, "max difference {diff}");
        // Its inverse brings the image back.
        let back = Reprojection::new(m.transpose(), h, w).color(&out);
        assert!(max_diff(&back, &turned) < 0.02);
    }

    #[test]
    fn identity_is_exact_and_nearest_keeps_values() {
        let (h, w) = (16, 32);
        let img = render(h, w, DMat3::IDENTITY);
        let map = Reprojection::new(DMat3::IDENTITY, h, w);
        assert!(max_diff(&map.color(&img), &img) < 1e-5);
        let values: Vec<f32> = (0..h * w).map(|i| i as f32).collect();
        assert_eq!(map.nearest(&values), values);
        // A half-lap turn about z moves every column by W/2.
        let half = Reprojection::new(DMat3::from_rotation_z(std::f64::consts::PI), h, w).nearest(&values);
        for r in 0..h {
            for c in 0..w {
                assert_eq!(half[r * w + c], values[r * w + (c + w / 2) % w]);
            }
        }
    }

    #[test]
    fn poles_continue_across() {
        assert_eq!(wrap(-1, 3, 8, 16), (0, 11));
        assert_eq!(wrap(8, 12, 8, 16), (7, 4));
        assert_eq!(wrap(2, -1, 8, 16), (2, 15));
    }
}
