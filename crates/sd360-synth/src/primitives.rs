//! Analytic shapes the furniture is built from, and their ray intersections.
//!
//! Everything is f64: the ground-truth disparity is a difference of two nearly equal polar angles, and
//! single precision would put visible noise into it for far surfaces.

use glam::{DVec2, DVec3};

/// Half-line `origin + t·dir`, `dir` of unit length (so `t` is a distance in metres).
#[derive(Debug, Clone, Copy)]
pub struct Ray {
    pub origin: DVec3,
    pub dir: DVec3,
}

impl Ray {
    pub fn at(&self, t: f64) -> DVec3 {
        self.origin + self.dir * t
    }
}

/// Where a ray enters a shape.
#[derive(Debug, Clone, Copy)]
pub struct ShapeHit {
    pub t: f64,
    /// Outward unit normal, world frame.
    pub normal: DVec3,
    /// Surface coordinates in metres, continuous over each face, for 2-D textures.
    pub uv: DVec2,
    /// Which face (per shape kind), so a seam between faces can be told apart from a texture edge.
    pub face: u8,
}

/// A convex solid. Boxes may be turned about the vertical axis (furniture is not always square to
/// the walls); cylinders stand upright.
#[derive(Debug, Clone, Copy)]
pub enum Shape {
    Cuboid {
        centre: DVec3,
        half: DVec3,
        /// cos and sin of the yaw about +z.
        cos: f64,
        sin: f64,
    },
    Cylinder {
        /// Centre of the bottom cap.
        base: DVec3,
        radius: f64,
        height: f64,
    },
    Sphere {
        centre: DVec3,
        radius: f64,
    },
}

impl Shape {
    pub fn cuboid(centre: DVec3, half: DVec3, yaw: f64) -> Self {
        Shape::Cuboid {
            centre,
            half,
            cos: yaw.cos(),
            sin: yaw.sin(),
        }
    }

    /// An axis-aligned box between two corners.
    pub fn aabb(min: DVec3, max: DVec3) -> Self {
        Shape::cuboid((min + max) * 0.5, (max - min) * 0.5, 0.0)
    }

    /// Centre and radius of a sphere that encloses the shape.
    pub fn bounding_sphere(&self) -> (DVec3, f64) {
        match *self {
            Shape::Cuboid { centre, half, .. } => (centre, half.length()),
            Shape::Cylinder {
                base,
                radius,
                height,
            } => (base + DVec3::Z * (height * 0.5), radius.hypot(height * 0.5)),
            Shape::Sphere { centre, radius } => (centre, radius),
        }
    }

    /// Spheres that together enclose the shape, tight for long or flat shapes (a beam, a pole, a
    /// shelf board), whose single bounding sphere would be seen from almost everywhere.
    pub fn bounding_spheres(&self) -> Vec<(DVec3, f64)> {
        let (centre, half, cos, sin) = match *self {
            Shape::Cuboid {
                centre,
                half,
                cos,
                sin,
            } => (centre, half, cos, sin),
            Shape::Cylinder {
                base,
                radius,
                height,
            } => (
                base + DVec3::Z * (height * 0.5),
                DVec3::new(radius, radius, height * 0.5),
                1.0,
                0.0,
            ),
            Shape::Sphere { .. } => return vec![self.bounding_sphere()],
        };
        // Cut into near-cubic pieces no smaller than the middle extent (or 5 cm).
        let mut sorted = [half.x, half.y, half.z];
        sorted.sort_by(f64::total_cmp);
        let piece = sorted[1].max(0.05);
        let k = (half / piece).ceil().clamp(DVec3::ONE, DVec3::splat(12.0));
        let (kx, ky, kz) = (k.x as usize, k.y as usize, k.z as usize);
        let step = half * 2.0 / k;
        let radius = (step * 0.5).length();
        let mut out = Vec::with_capacity(kx * ky * kz);
        for i in 0..kx {
            for j in 0..ky {
                for l in 0..kz {
                    let local =
                        -half + step * DVec3::new(i as f64 + 0.5, j as f64 + 0.5, l as f64 + 0.5);
                    out.push((centre + to_world(local, cos, sin), radius));
                }
            }
        }
        out
    }

    /// Axis-aligned bounds of the footprint on the floor plan, `(min, max)`.
    pub fn footprint(&self) -> (DVec2, DVec2) {
        match *self {
            Shape::Cuboid {
                centre,
                half,
                cos,
                sin,
            } => {
                let ex = half.x * cos.abs() + half.y * sin.abs();
                let ey = half.x * sin.abs() + half.y * cos.abs();
                let c = centre.truncate();
                (c - DVec2::new(ex, ey), c + DVec2::new(ex, ey))
            }
            Shape::Cylinder { base, radius, .. } => {
                let c = base.truncate();
                (c - DVec2::splat(radius), c + DVec2::splat(radius))
            }
            Shape::Sphere { centre, radius } => {
                let c = centre.truncate();
                (c - DVec2::splat(radius), c + DVec2::splat(radius))
            }
        }
    }

    /// Distance from a point outside the shape to its surface (negative inside).
    pub fn distance(&self, p: DVec3) -> f64 {
        match *self {
            Shape::Cuboid {
                centre,
                half,
                cos,
                sin,
            } => {
                let q = to_local(p - centre, cos, sin).abs() - half;
                q.max(DVec3::ZERO).length() + q.max_element().min(0.0)
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let l = p - base;
                let q = DVec2::new(
                    l.truncate().length() - radius,
                    (l.z - height * 0.5).abs() - height * 0.5,
                );
                q.max(DVec2::ZERO).length() + q.max_element().min(0.0)
            }
            Shape::Sphere { centre, radius } => (p - centre).length() - radius,
        }
    }

    /// The nearest entry of the ray into the shape with `t_min < t < t_max`. A ray that starts inside
    /// does not hit: rays leave surfaces nudged outward along the normal.
    pub fn intersect(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<ShapeHit> {
        match *self {
            Shape::Cuboid {
                centre,
                half,
                cos,
                sin,
            } => {
                let o = to_local(ray.origin - centre, cos, sin);
                let d = to_local(ray.dir, cos, sin);
                let (t, axis, negative) = slab_entry(o, d, half)?;
                if !(t > t_min && t < t_max) {
                    return None;
                }
                let p = o + d * t;
                let mut n = DVec3::ZERO;
                n[axis] = if negative { -1.0 } else { 1.0 };
                let uv = match axis {
                    0 => DVec2::new(p.y, p.z),
                    1 => DVec2::new(p.x, p.z),
                    _ => DVec2::new(p.x, p.y),
                };
                Some(ShapeHit {
                    t,
                    normal: to_world(n, cos, sin),
                    uv,
                    face: (axis * 2) as u8 + negative as u8,
                })
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => cylinder_entry(ray, base, radius, height, t_min, t_max),
            Shape::Sphere { centre, radius } => {
                let oc = ray.origin - centre;
                let b = oc.dot(ray.dir);
                let c = oc.length_squared() - radius * radius;
                let disc = b * b - c;
                if disc < 0.0 || c < 0.0 {
                    return None;
                }
                let t = -b - disc.sqrt();
                if !(t > t_min && t < t_max) {
                    return None;
                }
                let n = (ray.at(t) - centre) / radius;
                // Longitude and height in metres: a sphere's texture is mostly 3-D noise anyway.
                let uv = DVec2::new(n.y.atan2(n.x) * radius, n.z * radius);
                Some(ShapeHit {
                    t,
                    normal: n,
                    uv,
                    face: 0,
                })
            }
        }
    }
}

#[inline]
fn to_local(v: DVec3, cos: f64, sin: f64) -> DVec3 {
    DVec3::new(cos * v.x + sin * v.y, -sin * v.x + cos * v.y, v.z)
}

#[inline]
fn to_world(v: DVec3, cos: f64, sin: f64) -> DVec3 {
    DVec3::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y, v.z)
}

/// Entry of a ray into the box `[-half, half]`: `(t, axis, on the negative face)`; `None` if the ray
/// misses it, or starts inside it (`t` would be negative).
#[inline]
pub(crate) fn slab_entry(o: DVec3, d: DVec3, half: DVec3) -> Option<(f64, usize, bool)> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut axis = 0;
    let mut negative = false;
    for a in 0..3 {
        let inv = 1.0 / d[a];
        let t0 = (-half[a] - o[a]) * inv;
        let t1 = (half[a] - o[a]) * inv;
        let (lo, hi, neg) = if t0 < t1 {
            (t0, t1, true)
        } else {
            (t1, t0, false)
        };
        if lo > t_near {
            t_near = lo;
            axis = a;
            negative = neg;
        }
        t_far = t_far.min(hi);
    }
    if t_near <= t_far && t_near >= 0.0 {
        Some((t_near, axis, negative))
    } else {
        None
    }
}

fn cylinder_entry(
    ray: &Ray,
    base: DVec3,
    radius: f64,
    height: f64,
    t_min: f64,
    t_max: f64,
) -> Option<ShapeHit> {
    let o = ray.origin - base;
    let d = ray.dir;
    let mut best: Option<ShapeHit> = None;
    let mut consider = |hit: ShapeHit| {
        if hit.t > t_min && hit.t < t_max && best.is_none_or(|b| hit.t < b.t) {
            best = Some(hit);
        }
    };
    let a = d.x * d.x + d.y * d.y;
    let c = o.x * o.x + o.y * o.y - radius * radius;
    if a > 1e-18 && c > 0.0 {
        let b = o.x * d.x + o.y * d.y;
        let disc = b * b - a * c;
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = o.z + d.z * t;
            if (0.0..=height).contains(&z) {
                let p = o + d * t;
                consider(ShapeHit {
                    t,
                    normal: DVec3::new(p.x / radius, p.y / radius, 0.0),
                    uv: DVec2::new(p.y.atan2(p.x) * radius, z),
                    face: 0,
                });
            }
        }
    }
    if d.z.abs() > 1e-18 {
        for (z, nz, face) in [(0.0, -1.0, 1u8), (height, 1.0, 2u8)] {
            // Only the cap facing the ray can be an entry.
            if (o.z - z) * nz <= 0.0 {
                continue;
            }
            let t = (z - o.z) / d.z;
            let p = o + d * t;
            if p.x * p.x + p.y * p.y <= radius * radius {
                consider(ShapeHit {
                    t,
                    normal: DVec3::new(0.0, 0.0, nz),
                    uv: DVec2::new(p.x, p.y),
                    face,
                });
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray {
            origin: DVec3::from(o),
            dir: DVec3::from(d).normalize(),
        }
    }

    #[test]
    fn box_entry_distance_and_normal() {
        let s = Shape::cuboid(DVec3::new(3.0, 0.0, 0.0), DVec3::splat(0.5), 0.0);
        let h = s
            .intersect(&ray([0.0; 3], [1.0, 0.0, 0.0]), 1e-9, f64::INFINITY)
            .unwrap();
        assert!((h.t - 2.5).abs() < 1e-12);
        assert!(h.normal.abs_diff_eq(-DVec3::X, 1e-12));
        assert!(s
            .intersect(&ray([0.0; 3], [-1.0, 0.0, 0.0]), 1e-9, f64::INFINITY)
            .is_none());
        // Turned 45°: the nearest point is the corner at x = 3 − 0.5·√2.
        let r = Shape::cuboid(
            DVec3::new(3.0, 0.0, 0.0),
            DVec3::splat(0.5),
            45f64.to_radians(),
        );
        let h = r
            .intersect(&ray([0.0; 3], [1.0, 0.0, 0.0]), 1e-9, f64::INFINITY)
            .unwrap();
        assert!((h.t - (3.0 - 0.5 * 2f64.sqrt())).abs() < 1e-9, "{}", h.t);
    }

    #[test]
    fn cylinder_side_and_caps() {
        let s = Shape::Cylinder {
            base: DVec3::new(2.0, 0.0, -1.0),
            radius: 0.25,
            height: 2.0,
        };
        let side = s
            .intersect(&ray([0.0; 3], [1.0, 0.0, 0.0]), 1e-9, 1e9)
            .unwrap();
        assert!((side.t - 1.75).abs() < 1e-12 && side.face == 0);
        let top = s
            .intersect(&ray([2.0, 0.1, 3.0], [0.0, 0.0, -1.0]), 1e-9, 1e9)
            .unwrap();
        assert!((top.t - 2.0).abs() < 1e-12 && top.face == 2);
        assert!(top.normal.abs_diff_eq(DVec3::Z, 1e-12));
        assert!(s
            .intersect(&ray([0.0, 0.0, 1.5], [1.0, 0.0, 0.0]), 1e-9, 1e9)
            .is_none());
    }

    #[test]
    fn bounding_spheres_cover_the_shape() {
        let shapes = [
            Shape::cuboid(DVec3::new(1.0, 2.0, 2.5), DVec3::new(4.0, 0.1, 0.08), 0.4),
            Shape::cuboid(DVec3::ZERO, DVec3::new(0.6, 0.3, 0.01), -1.1),
            Shape::Cylinder {
                base: DVec3::new(0.5, 0.5, 0.0),
                radius: 0.02,
                height: 2.7,
            },
        ];
        for s in shapes {
            let spheres = s.bounding_spheres();
            let (c, r) = s.bounding_sphere();
            // Points of the shape's surface: where rays from around it hit.
            let mut hits = 0;
            for k in 0..4000 {
                let a = k as f64 * 2.399_963;
                let z = 1.0 - 2.0 * ((k as f64 + 0.5) / 4000.0);
                let d = DVec3::new(
                    (1.0 - z * z).sqrt() * a.cos(),
                    (1.0 - z * z).sqrt() * a.sin(),
                    z,
                );
                let o = c - d * (r + 1.0);
                let target = c + DVec3::new(
                    (k % 7) as f64 - 3.0,
                    (k % 5) as f64 - 2.0,
                    (k % 3) as f64 - 1.0,
                ) * (r / 4.0);
                let dir = (target - o).normalize();
                if let Some(h) = s.intersect(&Ray { origin: o, dir }, 1e-9, 1e9) {
                    hits += 1;
                    let p = o + dir * h.t;
                    assert!(
                        spheres
                            .iter()
                            .any(|&(sc, sr)| (p - sc).length() <= sr + 1e-9),
                        "{s:?}: {p} uncovered"
                    );
                }
            }
            assert!(hits > 100);
            let total: f64 = spheres.iter().map(|(_, sr)| sr.powi(3)).sum();
            assert!(
                total < r.powi(3),
                "pieces are not tighter than one sphere for {s:?}"
            );
        }
    }

    #[test]
    fn sphere_and_distances() {
        let s = Shape::Sphere {
            centre: DVec3::new(0.0, 4.0, 0.0),
            radius: 1.0,
        };
        let h = s
            .intersect(&ray([0.0; 3], [0.0, 1.0, 0.0]), 1e-9, 1e9)
            .unwrap();
        assert!((h.t - 3.0).abs() < 1e-12);
        assert!((s.distance(DVec3::ZERO) - 3.0).abs() < 1e-12);
        let b = Shape::aabb(DVec3::ZERO, DVec3::ONE);
        assert!((b.distance(DVec3::new(2.0, 0.5, 0.5)) - 1.0).abs() < 1e-12);
        assert!(b.distance(DVec3::splat(0.5)) < 0.0);
        let c = Shape::Cylinder {
            base: DVec3::ZERO,
            radius: 1.0,
            height: 1.0,
        };
        assert!((c.distance(DVec3::new(3.0, 0.0, 0.5)) - 2.0).abs() < 1e-12);
    }
}
