//! Spherical geometry of a top-bottom equirectangular stereo rig (SPEC section 1).
//!
//! Conventions, fixed once for the whole project:
//! - Row `r` of an `H`-row image has latitude `lat(r) = 90° − (r + 0.5)·180°/H` and polar angle from
//!   the south pole `θ(r) = π − (r + 0.5)·π/H` (so `θ = lat + 90°`).
//! - Column `c` of a `W`-column image has longitude `lon(c) = (c + 0.5)·360°/W − 180°`; longitude grows
//!   to the right in the image, which is clockwise seen from above, as in any panorama viewer.
//! - World frame (the camera's own frame): right-handed, `z` up, `x` toward longitude 0 (the image
//!   centre column), `y` toward longitude −90° (left of the centre). A ray is
//!   `(cos lat · cos lon, −cos lat · sin lon, sin lat)`; the sign on `y` keeps point clouds unmirrored.
//! - Disparity is `θ_bottom − θ_top` in degrees (≥ 0); depth is the distance along the top camera's
//!   ray in metres. The bottom camera sits `baseline` metres below the top one, on the `z` axis.
//! - Invalid values are `0.0` everywhere (disparity and depth); no NaN or infinity leaves this module.

use glam::DVec3;
use std::f64::consts::PI;

/// Default distance between the two cameras, metres.
pub const DEFAULT_BASELINE: f64 = 0.20;

/// Size of an equirectangular image. `W = 2H` is the only aspect the network accepts, but the
/// geometry itself holds for any size (wrap-padded images are wider).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Equirect {
    pub height: usize,
    pub width: usize,
}

impl Equirect {
    pub fn new(height: usize, width: usize) -> Self {
        Self { height, width }
    }

    /// Latitude of a (fractional) row, degrees. Row centres are at `r + 0.5`, so pass an integer row.
    pub fn lat_deg(&self, row: f64) -> f64 {
        90.0 - (row + 0.5) * 180.0 / self.height as f64
    }

    /// Polar angle from the south pole of a row, radians.
    pub fn theta(&self, row: f64) -> f64 {
        PI - (row + 0.5) * PI / self.height as f64
    }

    /// Fractional row (0.0 = centre of the top row) at which polar angle `theta` lies.
    pub fn row_of_theta(&self, theta: f64) -> f64 {
        (PI - theta) * self.height as f64 / PI - 0.5
    }

    /// Longitude of a column, degrees.
    pub fn lon_deg(&self, col: f64) -> f64 {
        (col + 0.5) * 360.0 / self.width as f64 - 180.0
    }

    /// Fractional column at which longitude `lon` (radians, any range) lies, in `[−0.5, W − 0.5)`.
    pub fn col_of_lon(&self, lon: f64) -> f64 {
        let turns = (lon + PI).rem_euclid(2.0 * PI) / (2.0 * PI);
        turns * self.width as f64 - 0.5
    }

    /// Unit ray through the centre of pixel (row, col) in the camera frame.
    pub fn ray(&self, row: usize, col: usize) -> DVec3 {
        ray_from_angles(
            self.lat_deg(row as f64).to_radians(),
            self.lon_deg(col as f64).to_radians(),
        )
    }

    /// Unit ray through a fractional pixel position (supersampling).
    pub fn ray_at(&self, row: f64, col: f64) -> DVec3 {
        ray_from_angles(
            self.lat_deg(row).to_radians(),
            self.lon_deg(col).to_radians(),
        )
    }

    /// The network's polar-angle input: latitude in degrees, one value per row, constant along it.
    pub fn polar_map(&self) -> Vec<f32> {
        let mut map = Vec::with_capacity(self.height * self.width);
        for r in 0..self.height {
            let lat = self.lat_deg(r as f64) as f32;
            map.extend(std::iter::repeat_n(lat, self.width));
        }
        map
    }
}

/// Unit ray for latitude and longitude in radians.
pub fn ray_from_angles(lat: f64, lon: f64) -> DVec3 {
    DVec3::new(lat.cos() * lon.cos(), -lat.cos() * lon.sin(), lat.sin())
}

/// Latitude and longitude (radians) of a direction; the inverse of [`ray_from_angles`].
pub fn angles_of(dir: DVec3) -> (f64, f64) {
    let lat = dir.z.atan2(dir.x.hypot(dir.y));
    let lon = (-dir.y).atan2(dir.x);
    (lat, lon)
}

/// Polar angle from the south pole (radians) of a direction.
pub fn theta_of(dir: DVec3) -> f64 {
    angles_of(dir).0 + PI / 2.0
}

/// Paper Eq. 1 as it stands, `B·(sin θ / tan d + cos θ)` for `d > 0` degrees (any sign or size of
/// the result; the evaluation keeps negative depths as the reference does), 0 for `d ≤ 0` or NaN.
pub fn eq1_depth(theta: f64, disparity_deg: f64, baseline: f64) -> f64 {
    if disparity_deg > 0.0 {
        baseline * (theta.sin() / disparity_deg.to_radians().tan() + theta.cos())
    } else {
        0.0
    }
}

/// Depth (metres, along the top ray) from a disparity in degrees at polar angle `theta` (paper Eq. 1):
/// `depth = B (sin θ / tan d + cos θ)`. Returns 0 (invalid) for a disparity that is not finite and
/// positive, and for a geometrically impossible (non-positive or non-finite) depth.
pub fn disparity_to_depth(theta: f64, disparity_deg: f64, baseline: f64) -> f64 {
    let depth = eq1_depth(theta, disparity_deg, baseline);
    if depth.is_finite() && depth > 0.0 {
        depth
    } else {
        0.0
    }
}

/// Disparity (degrees) of a point at `depth` metres along the top ray at polar angle `theta`:
/// `d = atan2(B sin θ, depth − B cos θ)`. Returns 0 (invalid) for a depth that is not finite and
/// positive.
pub fn depth_to_disparity(theta: f64, depth: f64, baseline: f64) -> f64 {
    if !(depth.is_finite() && depth > 0.0) {
        return 0.0;
    }
    let d = (baseline * theta.sin()).atan2(depth - baseline * theta.cos());
    d.to_degrees()
}

/// Converts a whole disparity map (degrees, row-major `H x W`) into depth (metres).
pub fn disparity_map_to_depth(disparity: &[f32], size: Equirect, baseline: f64) -> Vec<f32> {
    map_rows(disparity, size, |theta, v| {
        disparity_to_depth(theta, v as f64, baseline) as f32
    })
}

/// Converts a whole depth map (metres, row-major `H x W`) into disparity (degrees).
pub fn depth_map_to_disparity(depth: &[f32], size: Equirect, baseline: f64) -> Vec<f32> {
    map_rows(depth, size, |theta, v| {
        depth_to_disparity(theta, v as f64, baseline) as f32
    })
}

fn map_rows(values: &[f32], size: Equirect, f: impl Fn(f64, f32) -> f32) -> Vec<f32> {
    assert_eq!(values.len(), size.height * size.width, "map size mismatch");
    values
        .chunks_exact(size.width)
        .enumerate()
        .flat_map(|(r, row)| {
            let theta = size.theta(r as f64);
            row.iter().map(move |&v| (theta, v))
        })
        .map(|(theta, v)| f(theta, v))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn row_angles_match_the_spec() {
        let e = Equirect::new(512, 1024);
        assert!(close(e.lat_deg(0.0), 89.82421875, 1e-12));
        assert!(close(e.lat_deg(511.0), -89.82421875, 1e-12));
        assert!(close(e.theta(0.0), PI - 0.5 * PI / 512.0, 1e-12));
        assert!(close(e.theta(255.5), PI / 2.0, 1e-12));
        assert!(close(e.lon_deg(0.0), -180.0 + 180.0 / 1024.0, 1e-12));
        assert!(close(e.row_of_theta(e.theta(123.0)), 123.0, 1e-9));
        for c in [0.0, 1.0, 511.5, 1023.0] {
            assert!(close(e.col_of_lon(e.lon_deg(c).to_radians()), c, 1e-9));
        }
    }

    #[test]
    fn rays_follow_the_documented_frame() {
        let e = Equirect::new(4, 8);
        // Column 3.5 is longitude 0 (+x), the middle of the image; row 1.5 is the equator.
        let fwd = e.ray_at(1.5, 3.5);
        assert!(fwd.abs_diff_eq(DVec3::X, 1e-12), "{fwd}");
        // A quarter turn to the right in the image (+90° longitude) is −y.
        let right = e.ray_at(1.5, 5.5);
        assert!(right.abs_diff_eq(-DVec3::Y, 1e-12), "{right}");
        // The top edge of the image looks straight up.
        assert!(e.ray_at(-0.5, 0.0).abs_diff_eq(DVec3::Z, 1e-12));
        for r in 0..4 {
            for c in 0..8 {
                let v = e.ray(r, c);
                assert!(close(v.length(), 1.0, 1e-12));
                let (lat, lon) = angles_of(v);
                assert!(close(lat.to_degrees(), e.lat_deg(r as f64), 1e-9));
                assert!(close(lon.to_degrees(), e.lon_deg(c as f64), 1e-9));
            }
        }
    }

    #[test]
    fn polar_map_is_latitude_per_row() {
        let e = Equirect::new(4, 8);
        let m = e.polar_map();
        assert_eq!(m.len(), 32);
        assert_eq!(&m[0..8], &[67.5f32; 8]);
        assert_eq!(&m[24..32], &[-67.5f32; 8]);
    }

    #[test]
    fn eq1_against_hand_computed_values() {
        // Equator (θ = 90°): depth = B / tan d. d = 1° with B = 0.2: 0.2 / 0.0174550649 = 11.4579923.
        assert!(close(disparity_to_depth(PI / 2.0, 1.0, 0.2), 11.457_992_326, 1e-10));
        // θ = 60°, d = 5°, B = 0.2: 0.2·(0.8660254/0.0874887 + 0.5) = 0.2·(9.8987157 + 0.5) = 2.0797431.
        assert!(close(
            disparity_to_depth(60f64.to_radians(), 5.0, 0.2),
            2.079_743_132,
            1e-8
        ));
        // θ = 150° (looking up), d = 10°, B = 0.5: 0.5·(0.5/0.1763270 − 0.8660254) = 0.5·1.9696155 = 0.9848078.
        assert!(close(
            disparity_to_depth(150f64.to_radians(), 10.0, 0.5),
            0.984_807_753,
            1e-8
        ));
    }

    #[test]
    fn invalid_disparities_give_invalid_depth() {
        for d in [0.0, -1.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(disparity_to_depth(1.0, d, 0.2), 0.0, "d = {d}");
        }
        // Near the north pole a large disparity is geometrically impossible for a positive depth.
        assert_eq!(disparity_to_depth(PI - 0.001, 80.0, 0.2), 0.0);
        for z in [0.0, -2.0, f64::NAN, f64::INFINITY] {
            assert_eq!(depth_to_disparity(1.0, z, 0.2), 0.0, "z = {z}");
        }
    }

    #[test]
    fn disparity_depth_round_trip_over_the_whole_sphere() {
        let e = Equirect::new(512, 1024);
        let mut worst: f64 = 0.0;
        for r in 0..512 {
            let theta = e.theta(r as f64);
            for &depth in &[0.3, 0.75, 1.0, 2.5, 5.0, 12.0, 40.0, 100.0] {
                let d = depth_to_disparity(theta, depth, 0.2);
                assert!(d > 0.0 && d < 180.0, "row {r} depth {depth}: d = {d}");
                let back = disparity_to_depth(theta, d, 0.2);
                worst = worst.max((back - depth).abs() / depth);
            }
        }
        assert!(worst < 1e-9, "worst relative error {worst}");
    }

    #[test]
    fn disparity_is_the_polar_angle_difference_of_a_real_point() {
        // A point seen from both cameras: bottom camera at −B on z.
        let b = 0.2;
        let e = Equirect::new(64, 128);
        for r in 0..64 {
            let ray = e.ray(r, 17);
            let point = ray * 3.7;
            let from_bottom = point + DVec3::new(0.0, 0.0, b);
            let d = (theta_of(from_bottom) - theta_of(ray)).to_degrees();
            assert!(d > 0.0);
            assert!(close(disparity_to_depth(e.theta(r as f64), d, b), 3.7, 1e-9));
            assert!(close(depth_to_disparity(e.theta(r as f64), 3.7, b), d, 1e-9));
        }
    }

    #[test]
    fn map_conversions_keep_invalid_as_zero() {
        let e = Equirect::new(2, 4);
        let disp = [0.0, 1.0, f32::NAN, -3.0, 2.0, 0.5, 1.0, 4.0];
        let depth = disparity_map_to_depth(&disp, e, 0.2);
        assert_eq!(depth[0], 0.0);
        assert_eq!(depth[2], 0.0);
        assert_eq!(depth[3], 0.0);
        assert!(depth.iter().all(|v| v.is_finite()));
        let back = depth_map_to_disparity(&depth, e, 0.2);
        for (a, b) in disp.iter().zip(&back) {
            if *a > 0.0 {
                assert!((a - b).abs() < 1e-4, "{a} vs {b}");
            } else {
                assert_eq!(*b, 0.0);
            }
        }
    }
}
