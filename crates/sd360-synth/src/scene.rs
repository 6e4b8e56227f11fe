//! A scene: the architecture, the objects in it, their materials and the lights; and the queries the
//! renderer makes of it (nearest hit, is a segment blocked).

use crate::mesh::{MeshLibrary, MeshRef};
use crate::primitives::{Ray, Shape, ShapeHit};
use crate::shell::Shell;
use crate::texture_library::TextureLibrary;
use crate::textures::{Material, Pattern};
use glam::{DVec2, DVec3, Vec3};
use std::sync::Arc;

#[derive(Debug, Clone, Copy)]
pub struct Object {
    /// The object's shape; for a mesh, its bounding box (placement, bins and clearances use it).
    pub shape: Shape,
    /// Material; for a mesh, that of its material 0, the others following it.
    pub material: u16,
    /// The triangles inside the box, if the object is a mesh.
    pub mesh: Option<MeshRef>,
}

/// A light: a small disc or panel, sampled at four fixed points and its centre. Each colour sample
/// is lit by one of them, chosen by the sample's place in a fixed pattern, so neighbouring samples
/// give a soft shadow edge that is the same in both cameras (no random light sampling, hence no
/// noise that differs between them).
#[derive(Debug, Clone, Copy)]
pub struct Light {
    pub points: [DVec3; 4],
    /// Radiant intensity, linear RGB; irradiance falls off with the square of the distance.
    pub intensity: Vec3,
    /// Outside the free space (the sun above a courtyard): its light comes in only through the
    /// sky.
    pub far: bool,
}

/// Distance at which a sky hit's point is put (rays into the sky have `t` = infinity).
pub const SKY_DISTANCE: f64 = 1e6;
/// Height of the cloud layer the sky's texture lies on, metres.
pub const CLOUD_HEIGHT: f64 = 1000.0;
/// Marks sky hits in [`Hit::surface`].
pub const SKY_SURFACE: u32 = u32::MAX;

/// Index of the centre in [`Light::sample_point`].
pub const LIGHT_CENTRE: usize = 4;

impl Light {
    /// Sample point `k` (0..4), or the centre for [`LIGHT_CENTRE`].
    #[inline]
    pub fn sample_point(&self, k: usize) -> DVec3 {
        if k < 4 {
            self.points[k]
        } else {
            (self.points[0] + self.points[1] + self.points[2] + self.points[3]) * 0.25
        }
    }
}

#[derive(Debug, Clone)]
pub struct Scene {
    pub shell: Shell,
    pub objects: Vec<Object>,
    pub materials: Vec<Material>,
    pub lights: Vec<Light>,
    /// Light that arrives from everywhere (inter-reflections, not traced), linear RGB.
    pub ambient: Vec3,
    /// Photographs that [`Pattern::Image`] materials index; `None` in procedural scenes.
    pub textures: Option<Arc<TextureLibrary>>,
    /// Meshes that objects' [`MeshRef`]s index.
    pub meshes: Option<Arc<MeshLibrary>>,
}

/// The nearest surface along a ray.
#[derive(Debug, Clone, Copy)]
pub struct Hit {
    pub t: f64,
    pub point: DVec3,
    /// Unit normal facing the free space (toward the ray's origin side).
    pub normal: DVec3,
    pub uv: DVec2,
    pub material: u16,
    /// Identifies the face hit (object or shell), to tell a depth edge from a texture edge.
    pub surface: u32,
}

/// Marks shell surfaces in [`Hit::surface`].
pub const SHELL_SURFACE: u32 = 1 << 31;

impl Scene {
    /// Where a ray enters object `i` within `(t_min, t_max)`, and the material offset of the part
    /// it meets (0 for analytic shapes).
    #[inline]
    pub fn intersect_object(
        &self,
        i: usize,
        ray: &Ray,
        t_min: f64,
        t_max: f64,
    ) -> Option<(ShapeHit, u16)> {
        let o = &self.objects[i];
        match (o.mesh, &o.shape, &self.meshes) {
            (
                Some(m),
                Shape::Cuboid {
                    centre, cos, sin, ..
                },
                Some(lib),
            ) => lib.meshes[m.mesh as usize]
                .intersect_instance(ray, *centre, *cos, *sin, m.scale, t_min, t_max),
            (Some(_), _, _) => panic!("mesh object {i} without its mesh library or box"),
            (None, shape, _) => shape.intersect(ray, t_min, t_max).map(|h| (h, 0)),
        }
    }

    /// Albedo of material `m` at a hit, for a pixel footprint of `footprint` metres: photographs
    /// looked up in the scene's library, everything else procedural.
    pub fn albedo(&self, m: &Material, hit: &Hit, footprint: f64) -> Vec3 {
        if let (
            Pattern::Image {
                texture,
                tile,
                offset,
                wrap,
            },
            Some(lib),
        ) = (m.pattern, &self.textures)
        {
            let (c, s) = m.rot;
            let uv = DVec2::new(c * hit.uv.x - s * hit.uv.y, s * hit.uv.x + c * hit.uv.y);
            let st = (uv - offset) / tile;
            let f = footprint / tile.min_element();
            return lib.textures[texture as usize].sample(st, f, wrap) * m.a;
        }
        m.albedo(hit.uv, hit.point, footprint)
    }

    /// Bounding spheres of the objects, several per object, tagged with the object's index, for
    /// [`crate::bins::DirBins`].
    pub fn bounds(&self) -> Vec<(DVec3, f64, u32)> {
        self.objects
            .iter()
            .enumerate()
            .flat_map(|(i, o)| {
                o.shape
                    .bounding_spheres()
                    .into_iter()
                    .map(move |(c, r)| (c, r, i as u32))
            })
            .collect()
    }

    /// Nearest hit among the shell and the listed objects.
    pub fn trace_with(&self, ray: &Ray, candidates: &[u32]) -> Option<Hit> {
        let wall = self.shell.exit(ray)?;
        let sky = wall.is_sky(&self.shell);
        // Past an open top lies only sky: objects beyond it (in a taller room behind a door)
        // are hidden by that room's own walls, which the walk through the spaces never reaches.
        let mut best_t = wall.t;
        let mut best = None;
        for &i in candidates {
            if let Some((h, part)) = self.intersect_object(i as usize, ray, 1e-9, best_t) {
                best_t = h.t;
                best = Some((i, h, part));
            }
        }
        Some(match best {
            Some((i, h, part)) => Hit {
                t: h.t,
                point: ray.at(h.t),
                normal: h.normal,
                uv: h.uv,
                material: self.objects[i as usize].material + part,
                surface: (i << 3) | h.face as u32,
            },
            None if sky => {
                // Clouds on a plane far above, seen the same from both cameras: at infinity
                // the baseline does not matter.
                let d = ray.dir;
                let k = CLOUD_HEIGHT / d.z.max(0.01);
                Hit {
                    t: f64::INFINITY,
                    point: ray.origin + d * SKY_DISTANCE,
                    normal: -d,
                    uv: DVec2::new(d.x * k, d.y * k),
                    material: self.shell.spaces[wall.space].materials[wall.face],
                    surface: SKY_SURFACE,
                }
            }
            None => {
                let p = ray.at(wall.t);
                Hit {
                    t: wall.t,
                    point: p,
                    normal: wall.normal(),
                    uv: wall.uv(p),
                    material: self.shell.spaces[wall.space].materials[wall.face],
                    surface: SHELL_SURFACE | ((wall.space as u32) << 3) | wall.face as u32,
                }
            }
        })
    }

    /// Nearest hit, testing every object (no acceleration: for checks and tests).
    pub fn trace(&self, ray: &Ray) -> Option<Hit> {
        let all: Vec<u32> = (0..self.objects.len() as u32).collect();
        self.trace_with(ray, &all)
    }

    /// Whether anything among the shell and the listed objects lies strictly between `from` (a point
    /// in free space, such as a light) and the point `dist` away along unit `dir`.
    pub fn blocked(&self, from: DVec3, dir: DVec3, dist: f64, candidates: &[u32]) -> bool {
        self.blocked_from(from, dir, dist, candidates, false)
    }

    /// [`Scene::blocked`] for a light that may be `far` (outside the free space): its segment is
    /// then followed from the lit point outward, and only the sky lets it through.
    pub fn blocked_from(
        &self,
        from: DVec3,
        dir: DVec3,
        dist: f64,
        candidates: &[u32],
        far: bool,
    ) -> bool {
        if far {
            let back = Ray {
                origin: from + dir * dist,
                dir: -dir,
            };
            let t_min = 1e-6 + dist * 1e-12;
            let Some(exit) = self.shell.exit(&back).filter(|w| w.is_sky(&self.shell)) else {
                return true;
            };
            return candidates.iter().any(|&i| {
                self.intersect_object(i as usize, &back, t_min, exit.t)
                    .is_some()
            });
        }
        let ray = Ray { origin: from, dir };
        // Relative slack: the far end lies on a surface, which must not shadow itself.
        let t_max = dist * (1.0 - 1e-7) - 1e-7;
        // Both ends in one (convex) space: no wall can be in between. Otherwise walls are the
        // likely blocker (a light in the next room), so they are tested before the objects.
        let to = ray.at(dist);
        let same_space = self
            .shell
            .spaces
            .iter()
            .any(|s| s.contains(from, 0.0) && s.contains(to, -1e-6));
        if !same_space && self.shell.exit(&ray).is_none_or(|w| w.t < t_max) {
            return true;
        }
        candidates.iter().any(|&i| {
            self.intersect_object(i as usize, &ray, 1e-9, t_max)
                .is_some()
        })
    }
}
