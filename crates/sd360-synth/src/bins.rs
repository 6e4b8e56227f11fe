//! The acceleration structure: every ray the renderer casts starts at one of a few fixed points (the
//! two camera centres, the sample points of each light), so for each such point the sphere of
//! directions is cut into latitude-longitude cells, and each cell lists the objects whose bounding
//! sphere it can see. A ray then tests only its cell's list, typically a handful of objects.

use glam::DVec3;
use std::f64::consts::PI;

#[derive(Debug, Clone)]
pub struct DirBins {
    pub origin: DVec3,
    layout: Layout,
    /// `items[start[i]..start[i + 1]]` are the objects of cell `i`.
    start: Vec<u32>,
    items: Vec<u32>,
}

/// How directions are cut into cells.
#[derive(Debug, Clone, Copy)]
enum Layout {
    /// Latitude-longitude cells aligned with an equirectangular image's pixels (camera rays, whose
    /// cell follows from the pixel without trigonometry), row-major.
    LatLon { cols: usize },
    /// `n x n` cells on each face of a cube (rays of any direction: the cell follows from a
    /// division, not from `atan2`), face-major.
    Cube { n: usize },
}

impl DirBins {
    /// Bins aligned with the pixels of an equirectangular camera at `origin` whose frame is turned
    /// by `yaw` about +z from the world; `bounds` are world-frame bounding spheres tagged with their
    /// object (an object may have several, listed together).
    pub fn build(
        origin: DVec3,
        yaw: f64,
        bounds: &[(DVec3, f64, u32)],
        rows: usize,
        cols: usize,
    ) -> Self {
        let lat_step = PI / rows as f64;
        let lon_step = 2.0 * PI / cols as f64;
        let mut cells = Vec::with_capacity(rows * cols);
        for i in 0..rows {
            let lat_hi = PI / 2.0 - i as f64 * lat_step;
            let lat_lo = lat_hi - lat_step;
            for j in 0..cols {
                let lon_lo = -PI + j as f64 * lon_step;
                let lon_hi = lon_lo + lon_step;
                let centre = dir(lat_hi - lat_step / 2.0, lon_lo + lon_step / 2.0);
                // A lat-lon cell's farthest point from its centre is one of its corners (the
                // distance along each edge, a meridian arc or a parallel, peaks at its ends).
                let corners = [
                    dir(lat_lo, lon_lo),
                    dir(lat_lo, lon_hi),
                    dir(lat_hi, lon_lo),
                    dir(lat_hi, lon_hi),
                ];
                cells.push((centre, corners));
            }
        }
        Self::from_cells(origin, yaw, bounds, Layout::LatLon { cols }, &cells)
    }

    /// Bins on an `n x n`-per-face cube around `origin`, in the world frame (shadow rays).
    pub fn build_cube(origin: DVec3, bounds: &[(DVec3, f64, u32)], n: usize) -> Self {
        let mut cells = Vec::with_capacity(6 * n * n);
        let at = |face: usize, u: f64, v: f64| -> DVec3 {
            let (axis, sign) = (face / 2, if face % 2 == 0 { 1.0 } else { -1.0 });
            let mut d = DVec3::ZERO;
            d[axis] = sign;
            d[(axis + 1) % 3] = u;
            d[(axis + 2) % 3] = v;
            d.normalize()
        };
        let step = 2.0 / n as f64;
        for face in 0..6 {
            for i in 0..n {
                let u0 = -1.0 + i as f64 * step;
                for j in 0..n {
                    let v0 = -1.0 + j as f64 * step;
                    // Cube cells are bounded by great circles, so their corners are again the
                    // farthest points from the centre.
                    let corners = [
                        at(face, u0, v0),
                        at(face, u0 + step, v0),
                        at(face, u0, v0 + step),
                        at(face, u0 + step, v0 + step),
                    ];
                    cells.push((at(face, u0 + step / 2.0, v0 + step / 2.0), corners));
                }
            }
        }
        Self::from_cells(origin, 0.0, bounds, Layout::Cube { n }, &cells)
    }

    fn from_cells(
        origin: DVec3,
        yaw: f64,
        bounds: &[(DVec3, f64, u32)],
        layout: Layout,
        cells: &[(DVec3, [DVec3; 4])],
    ) -> Self {
        let (cy, sy) = (yaw.cos(), yaw.sin());
        // Object direction and angular radius, in the bins' frame.
        let objects: Vec<(DVec3, f64, f64, f64, bool)> = bounds
            .iter()
            .map(|&(c, r, _)| {
                let v = c - origin;
                let v = DVec3::new(cy * v.x + sy * v.y, -sy * v.x + cy * v.y, v.z);
                let dist = v.length();
                // A sphere around the origin is seen in every direction.
                if dist <= r * 1.0001 + 1e-9 {
                    (DVec3::Z, 0.0, 0.0, 0.0, true)
                } else {
                    let alpha = (r / dist).asin();
                    (v / dist, alpha, alpha.cos(), alpha.sin(), false)
                }
            })
            .collect();
        let mut start = Vec::with_capacity(cells.len() + 1);
        let mut items = Vec::new();
        start.push(0);
        for (centre, corners) in cells {
            let beta = corners
                .iter()
                .map(|c| centre.dot(*c).clamp(-1.0, 1.0).acos())
                .fold(0.0, f64::max)
                + 1e-6;
            let (cb, sb) = (beta.cos(), beta.sin());
            let first = items.len();
            for (&(v, alpha, ca, sa, always), &(_, _, object)) in objects.iter().zip(bounds) {
                // Seen when the angle between the cell centre and the sphere is below
                // alpha + beta, compared through cos(alpha + beta) = ca·cb − sa·sb.
                let seen = always || alpha + beta >= PI || centre.dot(v) >= ca * cb - sa * sb;
                // An object's spheres are consecutive, so a repeat is always the last entry.
                if seen && (items.len() == first || items.last() != Some(&object)) {
                    items.push(object);
                }
            }
            start.push(items.len() as u32);
        }
        DirBins {
            origin,
            layout,
            start,
            items,
        }
    }

    #[inline]
    fn slot(&self, i: usize) -> &[u32] {
        &self.items[self.start[i] as usize..self.start[i + 1] as usize]
    }

    /// Objects of cell (row, col) of lat-lon bins.
    #[inline]
    pub fn cell(&self, row: usize, col: usize) -> &[u32] {
        match self.layout {
            Layout::LatLon { cols, .. } => self.slot(row * cols + col),
            Layout::Cube { .. } => panic!("cell(row, col) of cube bins"),
        }
    }

    /// Objects for a world-frame direction (any length) of cube bins.
    #[inline]
    pub fn lookup(&self, d: DVec3) -> &[u32] {
        let Layout::Cube { n } = self.layout else {
            panic!("lookup(dir) of lat-lon bins");
        };
        let a = d.abs();
        let axis = if a.x >= a.y && a.x >= a.z {
            0
        } else if a.y >= a.z {
            1
        } else {
            2
        };
        let face = 2 * axis + (d[axis] < 0.0) as usize;
        let inv = 1.0 / a[axis];
        let cell = |x: f64| (((x * inv + 1.0) * 0.5 * n as f64) as usize).min(n - 1);
        let i = cell(d[(axis + 1) % 3]);
        let j = cell(d[(axis + 2) % 3]);
        self.slot((face * n + i) * n + j)
    }
}

fn dir(lat: f64, lon: f64) -> DVec3 {
    sd360_core::geometry::ray_from_angles(lat, lon)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::{hash32, unit};

    #[test]
    fn every_direction_that_meets_a_sphere_finds_it_in_its_cell() {
        let spheres: Vec<(DVec3, f64, u32)> = (0..40)
            .map(|i| {
                let h = hash32(i);
                let c = DVec3::new(
                    unit(h) * 8.0 - 4.0,
                    unit(hash32(h ^ 1)) * 8.0 - 4.0,
                    unit(hash32(h ^ 2)) * 4.0 - 2.0,
                );
                (c, 0.05 + unit(hash32(h ^ 3)) * 0.8, i)
            })
            .collect();
        let origin = DVec3::new(0.1, -0.2, 0.3);
        for yaw in [0.0, 0.7] {
            let bins = DirBins::build(origin, yaw, &spheres, 16, 32);
            let (cy, sy) = (f64::cos(yaw), f64::sin(yaw));
            let mut checked = 0;
            for k in 0..20_000u32 {
                let h = hash32(k.wrapping_mul(7919));
                let lat = (unit(h) * 2.0 - 1.0).asin();
                let lon = unit(hash32(h)) * 2.0 * PI - PI;
                let local = dir(lat, lon);
                let world = DVec3::new(
                    cy * local.x - sy * local.y,
                    sy * local.x + cy * local.y,
                    local.z,
                );
                let row = (((PI / 2.0 - lat) / PI * 16.0) as usize).min(15);
                let col = (((lon + PI) / (2.0 * PI) * 32.0) as usize).min(31);
                let cell = bins.cell(row, col);
                for (i, &(c, r, _)) in spheres.iter().enumerate() {
                    let oc = origin - c;
                    let b = oc.dot(world);
                    let disc = b * b - (oc.length_squared() - r * r);
                    if disc >= 0.0 && -b + disc.sqrt() > 0.0 {
                        checked += 1;
                        assert!(
                            cell.contains(&(i as u32)),
                            "direction {k} misses sphere {i}"
                        );
                    }
                }
            }
            assert!(checked > 1000);
            // And the lists are short: binning is worth it.
            let total: usize = (0..16)
                .flat_map(|r| (0..32).map(move |c| (r, c)))
                .map(|(r, c)| bins.cell(r, c).len())
                .sum();
            assert!(total < 16 * 32 * 40 / 3, "{total}");
        }
        let cube = DirBins::build_cube(origin, &spheres, 8);
        let mut checked = 0;
        for k in 0..20_000u32 {
            let h = hash32(k.wrapping_mul(104_729));
            let d = DVec3::new(
                unit(h) - 0.5,
                unit(hash32(h)) - 0.5,
                unit(hash32(h ^ 9)) - 0.5,
            )
            .normalize();
            let cell = cube.lookup(d * 3.0);
            for (i, &(c, r, _)) in spheres.iter().enumerate() {
                let oc = origin - c;
                let b = oc.dot(d);
                let disc = b * b - (oc.length_squared() - r * r);
                if disc >= 0.0 && -b + disc.sqrt() > 0.0 {
                    checked += 1;
                    assert!(
                        cell.contains(&(i as u32)),
                        "cube: direction {k} misses sphere {i}"
                    );
                }
            }
        }
        assert!(checked > 1000);
    }
}
