//! Furniture as triangle meshes: Sweet Home 3D catalogues (.sh3f: a zip of OBJ models with their
//! MTL materials and textures, and a properties file giving each model's real size), read with
//! `tobj`, traced through a bounding volume hierarchy.
//!
//! A mesh is stored in its own frame, metres, centred on its bounding box: x its width, y toward
//! its front, z up, as the procedural furniture's items are. An object in a scene is the mesh's
//! bounding box as a [`crate::primitives::Shape::Cuboid`] (so placement, bins and clearances work
//! as for any box) plus a [`MeshRef`] that says which triangles are inside.

use crate::error::{Result, SynthError};
use crate::primitives::{Ray, ShapeHit};
use crate::texture_library::Texture;
use crate::textures::srgb_to_linear;
use glam::{DVec2, DVec3, Vec3};
use std::collections::HashMap;
use std::io::{BufReader, Cursor, Read};
use std::path::{Path, PathBuf};

/// Models with more triangles are not loaded (a few catalogue entries are scanned sculptures).
pub const MAX_TRIANGLES: usize = 150_000;
/// Triangles per BVH leaf.
const LEAF: usize = 4;

/// A material of an OBJ model, from its MTL file.
#[derive(Debug, Clone)]
pub struct MeshMaterial {
    /// Diffuse colour, linear RGB.
    pub kd: Vec3,
    /// Diffuse texture (`map_Kd`), decoded; moved into a scene's texture library by
    /// [`crate::photo::Photographic::with_furniture`], which leaves its index there.
    pub texture: Option<Texture>,
    pub library_texture: Option<u32>,
    /// Specular strength (from `Ks`) and exponent (`Ns`).
    pub gloss: f32,
    pub shininess: f32,
}

impl MeshMaterial {
    /// A matte colour (linear RGB), optionally textured.
    pub fn matte(kd: Vec3, texture: Option<Texture>) -> Self {
        MeshMaterial {
            kd,
            texture,
            library_texture: None,
            gloss: 0.0,
            shininess: 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    min: [f32; 3],
    max: [f32; 3],
    /// Leaf: first triangle and count; inner: right child (the left one just before it) and
    /// count 0.
    first: u32,
    count: u32,
}

impl Node {
    /// A node before the build fills it in.
    const EMPTY: Node = Node {
        min: [0.0; 3],
        max: [0.0; 3],
        first: 0,
        count: 0,
    };
}

#[derive(Debug, Clone)]
pub struct Mesh {
    pub name: String,
    /// Bounding box size, metres (x width, y depth, z height).
    pub size: DVec3,
    /// Catalogue category (Living room, Kitchen, Lights, ...).
    pub category: String,
    positions: Vec<[f32; 3]>,
    texcoords: Vec<[f32; 2]>,
    /// Triangles: vertex indices, and the material of each.
    triangles: Vec<[u32; 3]>,
    triangle_material: Vec<u16>,
    nodes: Vec<Node>,
    pub materials: Vec<MeshMaterial>,
    /// Metres per texture-coordinate unit, from the ratio of surface to texture area (textures
    /// are filtered by the pixel footprint in texture units).
    pub uv_metres: f64,
}

/// Which mesh an object is, and at what scale (its box is the object's cuboid).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MeshRef {
    pub mesh: u32,
    pub scale: f64,
}

/// A triangle hit in the mesh's frame.
#[derive(Debug, Clone, Copy)]
pub struct MeshHit {
    pub t: f64,
    pub normal: DVec3,
    pub uv: DVec2,
    pub material: u16,
}

fn v3(p: [f32; 3]) -> DVec3 {
    DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

impl Mesh {
    /// Builds a mesh from triangles in its own frame (already in metres, z up).
    pub fn new(
        name: String,
        category: String,
        positions: Vec<[f32; 3]>,
        texcoords: Vec<[f32; 2]>,
        triangles: Vec<[u32; 3]>,
        triangle_material: Vec<u16>,
        materials: Vec<MeshMaterial>,
    ) -> Self {
        let (mut lo, mut hi) = (DVec3::splat(f64::MAX), DVec3::splat(f64::MIN));
        for t in &triangles {
            for &i in t {
                lo = lo.min(v3(positions[i as usize]));
                hi = hi.max(v3(positions[i as usize]));
            }
        }
        let centre = (lo + hi) * 0.5;
        let positions: Vec<[f32; 3]> = positions
            .iter()
            .map(|p| {
                let q = v3(*p) - centre;
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        let (mut area, mut uv_area) = (0.0, 0.0);
        for t in &triangles {
            let [a, b, c] = t.map(|i| v3(positions[i as usize]));
            area += (b - a).cross(c - a).length() * 0.5;
            if !texcoords.is_empty() {
                let [p, q, r] = t.map(|i| {
                    let uv = texcoords[i as usize];
                    DVec2::new(uv[0] as f64, uv[1] as f64)
                });
                uv_area += ((q - p).perp_dot(r - p)).abs() * 0.5;
            }
        }
        let uv_metres = if uv_area > 1e-12 {
            (area / uv_area).sqrt()
        } else {
            1.0
        };
        let mut mesh = Mesh {
            name,
            size: hi - lo,
            category,
            positions,
            texcoords,
            triangles,
            triangle_material,
            nodes: Vec::new(),
            materials,
            uv_metres,
        };
        mesh.build_bvh();
        mesh
    }

    /// A mesh of axis-aligned boxes `(min, max, material)`, with texture coordinates per face
    /// corner: simple props, and meshes for tests.
    pub fn from_boxes(
        name: &str,
        category: &str,
        parts: &[(DVec3, DVec3, u16)],
        materials: Vec<MeshMaterial>,
    ) -> Self {
        const QUADS: [[u32; 4]; 6] = [
            [0, 1, 3, 2],
            [4, 6, 7, 5],
            [0, 4, 5, 1],
            [2, 3, 7, 6],
            [0, 2, 6, 4],
            [1, 5, 7, 3],
        ];
        let (mut p, mut uv, mut t, mut m) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &(lo, hi, mat) in parts {
            let b = p.len() as u32;
            for i in 0..8u32 {
                let c = |bit: u32, a: f64, z: f64| if i & bit == 0 { a } else { z };
                p.push([
                    c(1, lo.x, hi.x) as f32,
                    c(2, lo.y, hi.y) as f32,
                    c(4, lo.z, hi.z) as f32,
                ]);
                uv.push([(i & 1) as f32, ((i >> 1) & 1) as f32]);
            }
            for q in QUADS {
                t.push([b + q[0], b + q[1], b + q[2]]);
                t.push([b + q[0], b + q[2], b + q[3]]);
                m.extend([mat, mat]);
            }
        }
        Mesh::new(name.into(), category.into(), p, uv, t, m, materials)
    }

    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    fn centroid(&self, t: usize) -> DVec3 {
        self.triangles[t]
            .iter()
            .map(|&i| v3(self.positions[i as usize]))
            .sum::<DVec3>()
            / 3.0
    }

    fn bounds(&self, range: std::ops::Range<usize>) -> ([f32; 3], [f32; 3]) {
        let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
        for t in &self.triangles[range] {
            for &i in t {
                let p = self.positions[i as usize];
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                    hi[a] = hi[a].max(p[a]);
                }
            }
        }
        (lo, hi)
    }

    /// Median split on the longest axis of the centroids, leaves of [`LEAF`] triangles. The
    /// triangles are reordered so each node covers a contiguous range.
    fn build_bvh(&mut self) {
        let n = self.triangles.len();
        if n == 0 {
            self.nodes.clear(); // intersect() finds nothing in an empty hierarchy
            return;
        }
        let mut order: Vec<usize> = (0..n).collect();
        let centroids: Vec<DVec3> = (0..n).map(|t| self.centroid(t)).collect();
        let mut nodes = Vec::with_capacity(2 * n / LEAF + 1);
        // (node index, range) still to split.
        let mut stack = vec![(0usize, 0usize, n)];
        nodes.push(Node::EMPTY);
        while let Some((node, start, end)) = stack.pop() {
            let (mut lo, mut hi) = (DVec3::splat(f64::MAX), DVec3::splat(f64::MIN));
            for &t in &order[start..end] {
                lo = lo.min(centroids[t]);
                hi = hi.max(centroids[t]);
            }
            let extent = hi - lo;
            if end - start <= LEAF || extent.max_element() <= 0.0 {
                nodes[node].first = start as u32;
                nodes[node].count = (end - start) as u32;
                continue;
            }
            let axis = if extent.x >= extent.y && extent.x >= extent.z {
                0
            } else if extent.y >= extent.z {
                1
            } else {
                2
            };
            let mid = (start + end) / 2;
            order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
                centroids[a][axis].total_cmp(&centroids[b][axis])
            });
            let left = nodes.len();
            nodes.extend([Node::EMPTY; 2]);
            let right = left + 1;
            nodes[node].first = right as u32;
            stack.push((left, start, mid));
            stack.push((right, mid, end));
        }
        self.triangles = order.iter().map(|&t| self.triangles[t]).collect();
        self.triangle_material = order.iter().map(|&t| self.triangle_material[t]).collect();
        self.nodes = nodes;
        // Bounds bottom-up: children always come after their parent.
        for i in (0..self.nodes.len()).rev() {
            let nd = self.nodes[i];
            let (lo, hi) = if nd.count > 0 {
                self.bounds(nd.first as usize..(nd.first + nd.count) as usize)
            } else {
                let (l, r) = self.children(i);
                let (l, r) = (self.nodes[l], self.nodes[r]);
                (
                    std::array::from_fn(|a| l.min[a].min(r.min[a])),
                    std::array::from_fn(|a| l.max[a].max(r.max[a])),
                )
            };
            self.nodes[i].min = lo;
            self.nodes[i].max = hi;
        }
    }

    /// Left and right child of an inner node (built side by side).
    fn children(&self, i: usize) -> (usize, usize) {
        let right = self.nodes[i].first as usize;
        (right - 1, right)
    }

    fn slab(node: &Node, o: DVec3, inv: DVec3, t_max: f64) -> Option<f64> {
        let mut t0: f64 = 0.0;
        let mut t1 = t_max;
        for a in 0..3 {
            // Boxes grown by a hair: f32 bounds must not cut off a triangle lying on them.
            let lo = node.min[a] as f64 - 1e-6;
            let hi = node.max[a] as f64 + 1e-6;
            let (mut ta, mut tb) = ((lo - o[a]) * inv[a], (hi - o[a]) * inv[a]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return None;
            }
        }
        Some(t0)
    }

    /// Möller-Trumbore, two-sided, in f64.
    fn triangle(&self, t: usize, o: DVec3, d: DVec3, t_min: f64, t_max: f64) -> Option<MeshHit> {
        let [ia, ib, ic] = self.triangles[t];
        let (a, b, c) = (
            v3(self.positions[ia as usize]),
            v3(self.positions[ib as usize]),
            v3(self.positions[ic as usize]),
        );
        let (e1, e2) = (b - a, c - a);
        let p = d.cross(e2);
        let det = e1.dot(p);
        if det.abs() < 1e-18 {
            return None;
        }
        let inv = 1.0 / det;
        let s = o - a;
        let u = s.dot(p) * inv;
        if !(0.0..=1.0).contains(&u) {
            return None;
        }
        let q = s.cross(e1);
        let v = d.dot(q) * inv;
        if v < 0.0 || u + v > 1.0 {
            return None;
        }
        let dist = e2.dot(q) * inv;
        if !(dist > t_min && dist < t_max) {
            return None;
        }
        let mut n = e1.cross(e2).normalize_or_zero();
        if n.dot(d) > 0.0 {
            n = -n;
        }
        let uv = if self.texcoords.is_empty() {
            DVec2::ZERO
        } else {
            let w = |i: u32| {
                let x = self.texcoords[i as usize];
                DVec2::new(x[0] as f64, x[1] as f64)
            };
            w(ia) * (1.0 - u - v) + w(ib) * u + w(ic) * v
        };
        Some(MeshHit {
            t: dist,
            normal: n,
            uv,
            material: self.triangle_material[t],
        })
    }

    /// Nearest triangle along a ray given in the mesh's frame, `t_min < t < t_max`.
    pub fn intersect(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<MeshHit> {
        if self.nodes.is_empty() {
            return None;
        }
        let (o, d) = (ray.origin, ray.dir);
        let inv = DVec3::ONE / d;
        let mut best: Option<MeshHit> = None;
        let mut limit = t_max;
        let mut stack = Vec::with_capacity(64);
        stack.push(0usize);
        while let Some(i) = stack.pop() {
            let node = &self.nodes[i];
            if Self::slab(node, o, inv, limit).is_none() {
                continue;
            }
            if node.count > 0 {
                for t in node.first as usize..(node.first + node.count) as usize {
                    if let Some(h) = self.triangle(t, o, d, t_min, limit) {
                        limit = h.t;
                        best = Some(h);
                    }
                }
            } else {
                let (l, r) = self.children(i);
                stack.push(r);
                stack.push(l);
            }
        }
        best
    }

    /// Every triangle tested (for checks of the BVH).
    pub fn intersect_brute_force(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<MeshHit> {
        let mut best: Option<MeshHit> = None;
        let mut limit = t_max;
        for t in 0..self.triangles.len() {
            if let Some(h) = self.triangle(t, ray.origin, ray.dir, t_min, limit) {
                limit = h.t;
                best = Some(h);
            }
        }
        best
    }

    /// A world-frame ray against an instance whose box is `(centre, cos, sin)` at `scale`: the
    /// hit with its world-frame normal, surface coordinates in metres, and the mesh material.
    pub fn intersect_instance(
        &self,
        ray: &Ray,
        centre: DVec3,
        cos: f64,
        sin: f64,
        scale: f64,
        t_min: f64,
        t_max: f64,
    ) -> Option<(ShapeHit, u16)> {
        let to_local = |v: DVec3| DVec3::new(cos * v.x + sin * v.y, -sin * v.x + cos * v.y, v.z);
        let local = Ray {
            origin: to_local(ray.origin - centre) / scale,
            dir: to_local(ray.dir),
        };
        let h = self.intersect(&local, t_min / scale, t_max / scale)?;
        let n = h.normal;
        Some((
            ShapeHit {
                t: h.t * scale,
                normal: DVec3::new(cos * n.x - sin * n.y, sin * n.x + cos * n.y, n.z),
                uv: h.uv * self.uv_metres * scale,
                face: (h.material % 8) as u8,
            },
            h.material,
        ))
    }
}

/// The meshes of one or more furniture catalogues.
#[derive(Debug, Clone, Default)]
pub struct MeshLibrary {
    pub meshes: Vec<Mesh>,
    pub skipped: Vec<(String, String)>,
    pub digest: u64,
}

impl PartialEq for MeshLibrary {
    fn eq(&self, other: &Self) -> bool {
        self.digest == other.digest
    }
}

/// Reads `key#N=value` lines of a catalogue (Java properties, Latin-1; escapes are not needed for
/// the keys read here).
fn catalogue(text: &str) -> HashMap<u32, HashMap<String, String>> {
    let mut out: HashMap<u32, HashMap<String, String>> = HashMap::new();
    for line in text.lines() {
        let Some((k, v)) = line.split_once('=') else {
            continue;
        };
        let Some((key, n)) = k.trim().rsplit_once('#') else {
            continue;
        };
        if let Ok(n) = n.parse::<u32>() {
            out.entry(n)
                .or_default()
                .insert(key.to_string(), v.trim().to_string());
        }
    }
    out
}

/// Largest catalogue entry read (models and textures), bytes.
const MAX_ENTRY_BYTES: u64 = 256 << 20;

fn zip_read<R: Read + std::io::Seek>(
    zip: &mut zip::ZipArchive<R>,
    name: &str,
) -> std::result::Result<Vec<u8>, String> {
    crate::sources::zip_entry(zip, name, MAX_ENTRY_BYTES).map_err(|e| format!("{name}: {e}"))
}

/// Joins a path relative to an entry's folder inside an archive.
fn sibling(entry: &str, rel: &str) -> String {
    let dir = entry
        .trim_start_matches('/')
        .rsplit_once('/')
        .map_or("", |x| x.0);
    let rel = rel.replace('\\', "/");
    if dir.is_empty() {
        rel
    } else {
        format!("{dir}/{rel}")
    }
}

/// One catalogue model: OBJ and its MTL from the archive, Sweet Home 3D's frame (y up, front +z)
/// turned into ours (z up, front +y), rotated by `modelRotation`, stretched to the catalogue's
/// width, depth and height (centimetres).
fn load_model<R: Read + std::io::Seek>(
    zip: &mut zip::ZipArchive<R>,
    entry: &HashMap<String, String>,
    texture_side: u32,
) -> std::result::Result<Mesh, String> {
    let model = entry.get("model").ok_or("no model")?;
    let obj = zip_read(zip, model)?;
    // tobj asks for MTL files through a shared closure: lend it the archive.
    let archive = std::cell::RefCell::new(&mut *zip);
    let (models, mats) = tobj::load_obj_buf(
        &mut BufReader::new(Cursor::new(obj)),
        &tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ..Default::default()
        },
        |p| {
            let name = sibling(model, &p.to_string_lossy());
            let bytes = zip_read(&mut archive.borrow_mut(), &name)
                .map_err(|_| tobj::LoadError::OpenFileFailed)?;
            tobj::load_mtl_buf(&mut BufReader::new(Cursor::new(bytes)))
        },
    )
    .map_err(|e| format!("{model}: {e}"))?;
    let mats = mats.unwrap_or_default();
    let triangles_total: usize = models.iter().map(|m| m.mesh.indices.len() / 3).sum();
    if triangles_total == 0 {
        return Err(format!("{model}: no triangles"));
    }
    if triangles_total > MAX_TRIANGLES {
        return Err(format!(
            "{model}: {triangles_total} triangles (over {MAX_TRIANGLES})"
        ));
    }
    let num = |k: &str| entry.get(k).and_then(|v| v.parse::<f64>().ok());
    let rotation: Option<[f64; 9]> = entry.get("modelRotation").and_then(|r| {
        let v: Vec<f64> = r
            .split_whitespace()
            .filter_map(|x| x.parse().ok())
            .collect();
        v.try_into().ok()
    });
    // Sweet Home 3D frame, rotated: x right, y up, z front. Ours: x' = -x, y' = z, z' = y (a
    // proper rotation, so faces keep their orientation).
    let to_ours = |p: [f32; 3]| -> DVec3 {
        let mut q = v3(p);
        if let Some(m) = rotation {
            q = DVec3::new(
                m[0] * q.x + m[1] * q.y + m[2] * q.z,
                m[3] * q.x + m[4] * q.y + m[5] * q.z,
                m[6] * q.x + m[7] * q.y + m[8] * q.z,
            );
        }
        DVec3::new(-q.x, q.z, q.y)
    };
    let mut materials: Vec<MeshMaterial> = mats
        .iter()
        .map(|m| {
            let kd = m.diffuse.unwrap_or([0.7, 0.7, 0.7]);
            let ks = m.specular.unwrap_or([0.0; 3]);
            let texture = m.diffuse_texture.as_ref().and_then(|t| {
                let name = sibling(model, t);
                let bytes = zip_read(zip, &name).ok()?;
                let img = image::load_from_memory(&bytes).ok()?;
                Some(Texture::from_image(name, &img.to_rgb8(), texture_side))
            });
            let kd = Vec3::new(
                srgb_to_linear(kd[0] as f64),
                srgb_to_linear(kd[1] as f64),
                srgb_to_linear(kd[2] as f64),
            );
            MeshMaterial {
                kd,
                texture,
                library_texture: None,
                gloss: ((ks[0] + ks[1] + ks[2]) / 3.0 * 0.3).clamp(0.0, 0.3),
                shininess: m.shininess.unwrap_or(20.0).clamp(1.0, 1000.0),
            }
        })
        .collect();
    let default_material = materials.len() as u16;
    materials.push(MeshMaterial {
        kd: Vec3::splat(0.5),
        texture: None,
        library_texture: None,
        gloss: 0.0,
        shininess: 1.0,
    });
    let mut positions = Vec::new();
    let mut texcoords = Vec::new();
    let mut triangles = Vec::new();
    let mut triangle_material = Vec::new();
    // Texture coordinates only where every part has one per vertex.
    let textured = models.iter().all(|m| {
        !m.mesh.texcoords.is_empty() && m.mesh.texcoords.len() * 3 == m.mesh.positions.len() * 2
    });
    for m in &models {
        let base = positions.len() as u32;
        for p in m.mesh.positions.chunks_exact(3) {
            let q = to_ours([p[0], p[1], p[2]]);
            positions.push([q.x as f32, q.y as f32, q.z as f32]);
        }
        if textured {
            for t in m.mesh.texcoords.chunks_exact(2) {
                texcoords.push([t[0], t[1]]);
            }
        }
        // Transparent parts (glass) would be opaque here: leave them out.
        let material = m.mesh.material_id.map_or(default_material, |i| i as u16);
        if mats
            .get(material as usize)
            .and_then(|x| x.dissolve)
            .is_some_and(|d| d < 0.5)
        {
            continue;
        }
        for t in m.mesh.indices.chunks_exact(3) {
            triangles.push([base + t[0], base + t[1], base + t[2]]);
            triangle_material.push(material.min(default_material));
        }
    }
    if triangles.is_empty() {
        return Err(format!("{model}: only transparent parts"));
    }
    let mut mesh = Mesh::new(
        model.clone(),
        entry.get("category").cloned().unwrap_or_default(),
        positions,
        texcoords,
        triangles,
        triangle_material,
        std::mem::take(&mut materials),
    );
    // Stretch to the catalogue's size, as Sweet Home 3D shows the model.
    if let (Some(w), Some(d), Some(h)) = (num("width"), num("depth"), num("height")) {
        let want = DVec3::new(w, d, h) / 100.0;
        if !(want.is_finite() && want.min_element() > 0.0 && want.max_element() <= 30.0) {
            return Err(format!("{model}: catalogue size {w} x {d} x {h} cm"));
        }
        let k = want / mesh.size.max(DVec3::splat(1e-6));
        for p in &mut mesh.positions {
            *p = [
                (p[0] as f64 * k.x) as f32,
                (p[1] as f64 * k.y) as f32,
                (p[2] as f64 * k.z) as f32,
            ];
        }
        mesh.size = want;
        let area_scale = (k.x * k.y * k.z).powf(2.0 / 3.0).sqrt();
        mesh.uv_metres *= area_scale;
        mesh.build_bvh();
    }
    Ok(mesh)
}

impl MeshLibrary {
    /// Reads every model of the .sh3f catalogues found in `sources` (files or folders searched
    /// recursively), leaving out doors and windows (they belong in walls) and models that do not
    /// load; an empty result is an error naming the sources.
    pub fn load(sources: &[PathBuf], texture_side: u32) -> Result<Self> {
        let sh3f = |p: &Path| {
            p.extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("sh3f"))
        };
        let files = crate::sources::files_of(sources, sh3f, "folder or catalogue")?;
        let mut lib = MeshLibrary::default();
        let mut h = crate::sources::FNV_START;
        for f in files {
            let bad = |m: String| SynthError::Config(format!("{}: {m}", f.display()));
            let file = std::fs::File::open(&f).map_err(|e| SynthError::Io {
                path: f.clone(),
                source: e,
            })?;
            let mut zip = zip::ZipArchive::new(BufReader::new(file))
                .map_err(|e| bad(format!("not a readable catalogue ({e})")))?;
            let props = zip_read(&mut zip, "PluginFurnitureCatalog.properties").map_err(bad)?;
            let text: String = props.iter().map(|&b| b as char).collect();
            let entries = catalogue(&text);
            let mut ids: Vec<u32> = entries.keys().copied().collect();
            ids.sort_unstable();
            for id in ids {
                let e = &entries[&id];
                if e.get("doorOrWindow").is_some_and(|v| v == "true") {
                    continue;
                }
                let name = format!(
                    "{}#{id}",
                    f.file_name()
                        .map_or(String::new(), |n| n.to_string_lossy().to_string())
                );
                match load_model(&mut zip, e, texture_side) {
                    Ok(m) => {
                        let desc = format!("{name}:{}:{:?};", m.triangle_count(), m.size);
                        h = crate::sources::fnv1a(h, desc.as_bytes());
                        lib.meshes.push(m);
                    }
                    Err(why) => lib.skipped.push((name, why)),
                }
            }
        }
        if lib.meshes.is_empty() {
            let list: Vec<String> = sources.iter().map(|s| s.display().to_string()).collect();
            return Err(SynthError::Config(format!(
                "no loadable furniture model (Sweet Home 3D .sh3f catalogues) in {}",
                list.join(", ")
            )));
        }
        lib.digest = h;
        Ok(lib)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{normal, stream};

    /// A random soup of triangles in a 2 m box.
    fn soup(n: usize, seed: u64) -> Mesh {
        let mut rng = stream(seed, 0);
        let mut positions = Vec::new();
        let mut triangles = Vec::new();
        for t in 0..n {
            let c = DVec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 0.5;
            for _ in 0..3 {
                let p = c + DVec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 0.1;
                positions.push([p.x as f32, p.y as f32, p.z as f32]);
            }
            let b = 3 * t as u32;
            triangles.push([b, b + 1, b + 2]);
        }
        let mats = vec![MeshMaterial {
            kd: Vec3::ONE,
            texture: None,
            library_texture: None,
            gloss: 0.0,
            shininess: 1.0,
        }];
        Mesh::new(
            "soup".into(),
            String::new(),
            positions,
            Vec::new(),
            triangles,
            vec![0; n],
            mats,
        )
    }

    #[test]
    fn bvh_finds_the_same_nearest_triangle_as_brute_force() {
        for (n, seed) in [(1, 1), (7, 2), (300, 3), (2000, 4)] {
            let mesh = soup(n, seed);
            let mut rng = stream(seed, 1);
            let mut hits = 0;
            for _ in 0..400 {
                let origin = DVec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 2.0;
                let dir = (DVec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 0.3
                    - origin)
                    .normalize();
                let ray = Ray { origin, dir };
                let a = mesh.intersect(&ray, 1e-9, f64::INFINITY);
                let b = mesh.intersect_brute_force(&ray, 1e-9, f64::INFINITY);
                match (a, b) {
                    (Some(a), Some(b)) => {
                        assert_eq!(a.t, b.t, "n {n}");
                        hits += 1;
                    }
                    (None, None) => {}
                    (a, b) => panic!("n {n}: bvh {a:?} vs brute force {b:?}"),
                }
            }
            assert!(n < 300 || hits > 20, "n {n}: only {hits} hits");
        }
    }

    #[test]
    fn instances_are_the_mesh_moved_turned_and_scaled() {
        let mesh = soup(200, 5);
        let (centre, yaw, scale) = (DVec3::new(3.0, -1.0, 0.5), 0.7f64, 1.3);
        let (c, s) = (yaw.cos(), yaw.sin());
        let mut rng = stream(5, 2);
        for _ in 0..200 {
            let local_target =
                DVec3::new(normal(&mut rng), normal(&mut rng), normal(&mut rng)) * 0.3;
            let local_origin = DVec3::new(2.0, 0.3, 0.1);
            let dir_l = (local_target - local_origin).normalize();
            let want = mesh.intersect(
                &Ray {
                    origin: local_origin,
                    dir: dir_l,
                },
                0.0,
                1e9,
            );
            let rot = |v: DVec3| DVec3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z);
            let world = Ray {
                origin: centre + rot(local_origin) * scale,
                dir: rot(dir_l),
            };
            let got = mesh.intersect_instance(&world, centre, c, s, scale, 0.0, 1e9);
            match (want, got) {
                (Some(w), Some((g, _))) => {
                    assert!((g.t - w.t * scale).abs() < 1e-9);
                    assert!(g.normal.abs_diff_eq(rot(w.normal), 1e-12));
                }
                (None, None) => {}
                (w, g) => panic!("{w:?} vs {g:?}"),
            }
        }
    }

    #[test]
    fn catalogue_models_load_at_their_catalogue_size() {
        // A catalogue with one OBJ cube (Sweet Home 3D frame: y up), its MTL, a texture, and a
        // door that must be left out.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cat.sh3f");
        let obj = "mtllib box.mtl\nv 0 0 0\nv 2 0 0\nv 2 1 0\nv 0 1 0\nv 0 0 4\nv 2 0 4\nv 2 1 4\n\
                   v 0 1 4\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl red\n\
                   f 1/1 2/2 3/3 4/4\nf 5/1 8/4 7/3 6/2\nf 1/1 5/2 6/3 2/4\nf 2/1 6/2 7/3 3/4\n\
                   f 3/1 7/2 8/3 4/4\nf 4/1 8/2 5/3 1/4\n";
        let mtl = "newmtl red\nKd 0.8 0.1 0.1\nKs 0.5 0.5 0.5\nNs 50\nmap_Kd wood.png\n";
        let mut png = Vec::new();
        image::RgbImage::from_pixel(64, 64, image::Rgb([10, 200, 10]))
            .write_to(&mut Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let props = "id#1=a\nmodel#1=/items/box/box.obj\nwidth#1=100\ndepth#1=50\nheight#1=80\n\
                     category#1=Office\nid#2=door\nmodel#2=/items/box/box.obj\ndoorOrWindow#2=true\n";
        {
            let mut z = zip::ZipWriter::new(std::fs::File::create(&path).unwrap());
            let o = zip::write::SimpleFileOptions::default();
            for (name, data) in [
                ("PluginFurnitureCatalog.properties", props.as_bytes()),
                ("items/box/box.obj", obj.as_bytes()),
                ("items/box/box.mtl", mtl.as_bytes()),
                ("items/box/wood.png", &png),
            ] {
                z.start_file(name, o).unwrap();
                std::io::Write::write_all(&mut z, data).unwrap();
            }
            z.finish().unwrap();
        }
        let lib = MeshLibrary::load(&[dir.path().to_path_buf()], 64).unwrap();
        assert_eq!(
            lib.meshes.len(),
            1,
            "the door is left out: {:?}",
            lib.skipped
        );
        let m = &lib.meshes[0];
        assert!(
            m.size.abs_diff_eq(DVec3::new(1.0, 0.5, 0.8), 1e-6),
            "{}",
            m.size
        );
        assert_eq!(m.triangle_count(), 12);
        assert_eq!(m.category, "Office");
        assert!(m.materials[0].texture.is_some() && m.materials[0].gloss > 0.0);
        // Straight down onto the top: the box is 0.8 m high, centred on its box.
        let down = Ray {
            origin: DVec3::new(0.1, 0.1, 2.0),
            dir: -DVec3::Z,
        };
        let h = m.intersect(&down, 0.0, 10.0).unwrap();
        assert!((h.t - 1.6).abs() < 1e-6, "{}", h.t);
        assert!(h.normal.abs_diff_eq(DVec3::Z, 1e-9));
        let missing = dir.path().join("nothing");
        std::fs::create_dir(&missing).unwrap();
        let e = MeshLibrary::load(&[missing], 64).unwrap_err();
        assert!(e.to_string().contains("no loadable furniture"), "{e}");
    }
}
