//! The photographic style: what turns a procedural room into one that looks photographed.
//!
//! It runs after the procedural generator, on its own random streams, so the procedural style's
//! scenes stay exactly what they were. Per material role it puts photographs on surfaces (walls,
//! floors, furniture), pictures on posters, rugs and window views, gives floors, furniture and some
//! walls gloss, and spreads light from dark and moody to saturated; a share of scenes also gets
//! clutter ([`crate::clutter`]).

use crate::mesh::MeshLibrary;
use crate::rng::{chance, log_uniform, normal, uniform, SceneRng};
use crate::scene::Scene;
use crate::texture_library::TextureLibrary;
use crate::textures::{Material, Pattern, Role};
use glam::{DVec2, Vec3};
use std::fmt;
use std::sync::Arc;

/// The photographs a photographic dataset is rendered with.
#[derive(Clone, PartialEq)]
pub struct Photographic {
    /// Surface textures first, then pictures (indices `pictures_from..`).
    pub library: Arc<TextureLibrary>,
    /// First picture; equal to `photos` when pictures come from the surfaces.
    pub pictures_from: usize,
    /// Surfaces and pictures; the furniture's textures come after them.
    photos: usize,
    /// Furniture meshes, whose textures sit at the end of the library.
    pub furniture: Option<Arc<MeshLibrary>>,
}

impl fmt::Debug for Photographic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Photographic")
            .field("textures", &self.pictures_from)
            .field("pictures", &self.picture_count())
            .field("digest", &format_args!("{:016x}", self.library.digest))
            .field(
                "furniture",
                &self.furniture.as_ref().map(|f| f.meshes.len()),
            )
            .finish()
    }
}

impl Photographic {
    /// Surfaces from `textures`; posters, rugs and window views from `pictures` (or from the
    /// surfaces when there are none).
    pub fn new(textures: TextureLibrary, pictures: Option<TextureLibrary>) -> Self {
        let pictures_from = textures.len();
        let mut library = textures;
        if let Some(p) = pictures {
            library.textures.extend(p.textures);
            library.sources.extend(p.sources);
            library.skipped.extend(p.skipped);
            // Order matters (indices are drawn into it): mix both digests, not their sum.
            library.digest = crate::rng::mix64(library.digest) ^ p.digest;
        }
        Photographic {
            photos: library.len(),
            library: Arc::new(library),
            pictures_from,
            furniture: None,
        }
    }

    /// Adds furniture meshes; their textures move into the library (after the pictures, so the
    /// surface and picture indices stay where they were).
    pub fn with_furniture(mut self, mut meshes: MeshLibrary) -> Self {
        let lib = Arc::make_mut(&mut self.library);
        for mesh in &mut meshes.meshes {
            for m in &mut mesh.materials {
                if let Some(t) = m.texture.take() {
                    m.library_texture = Some(lib.textures.len() as u32);
                    lib.textures.push(t);
                }
            }
        }
        self.furniture = Some(Arc::new(meshes));
        self
    }

    pub fn surface_count(&self) -> usize {
        self.pictures_from
    }

    pub fn picture_count(&self) -> usize {
        self.photos - self.pictures_from
    }

    fn surface(&self, rng: &mut SceneRng) -> u32 {
        rng_index(rng, self.pictures_from) as u32
    }

    fn picture(&self, rng: &mut SceneRng) -> u32 {
        if self.picture_count() == 0 {
            self.surface(rng)
        } else {
            (self.pictures_from + rng_index(rng, self.picture_count())) as u32
        }
    }

    /// Texture for any random surface (clutter).
    pub fn any(&self, rng: &mut SceneRng) -> u32 {
        rng_index(rng, self.photos) as u32
    }

    /// The tile of library texture `texture` shown `height` metres high, in its proportions.
    pub fn tile(&self, texture: u32, height: f64) -> DVec2 {
        DVec2::new(
            height * self.library.textures[texture as usize].aspect,
            height,
        )
    }

    /// Puts library texture `texture` on `m`: `tile` metres per image from `offset`, repeated when
    /// `wrap`, its colours times `tint`.
    pub fn photograph(
        &self,
        m: &mut Material,
        texture: u32,
        tile: DVec2,
        offset: DVec2,
        wrap: bool,
        tint: Vec3,
    ) {
        m.pattern = Pattern::Image {
            texture,
            tile,
            offset,
            wrap,
        };
        m.a = tint;
        // What a lookup that cannot reach the library shows: the image's mean.
        m.b = self.library.textures[texture as usize].mean * tint;
    }
}

fn rng_index(rng: &mut SceneRng, n: usize) -> usize {
    crate::rng::int(rng, 0, n.max(1) - 1)
}

/// A tint around white: photographs already carry their colour; this varies brightness and
/// shifts hue a little so one texture is not always the same surface.
fn tint(rng: &mut SceneRng, spread: f64) -> Vec3 {
    let k = (normal(rng) * spread).exp();
    let c = |rng: &mut SceneRng| (k * (normal(rng) * spread * 0.3).exp()).clamp(0.2, 1.6) as f32;
    Vec3::new(c(rng), c(rng), c(rng))
}

/// Chance that a role gets a photograph, and the tile size range (metres per image repeat).
fn surface_plan(role: Role) -> Option<(f64, (f64, f64))> {
    match role {
        Role::Wall => Some((0.75, (0.4, 3.0))),
        Role::Floor => Some((0.8, (0.3, 2.5))),
        Role::Ceiling => Some((0.4, (0.5, 3.0))),
        Role::Furniture => Some((0.7, (0.15, 1.5))),
        Role::Foliage => Some((0.5, (0.05, 0.4))),
        Role::Text => Some((0.2, (0.1, 0.6))),
        _ => None,
    }
}

/// Gloss of a role: (chance, gloss range, shininess range).
fn gloss_plan(role: Role) -> Option<(f64, (f64, f64), (f64, f64))> {
    match role {
        Role::Floor => Some((0.4, (0.02, 0.2), (20.0, 300.0))),
        Role::Furniture => Some((0.3, (0.03, 0.6), (10.0, 500.0))),
        Role::Wall => Some((0.12, (0.01, 0.05), (5.0, 40.0))),
        Role::Poster => Some((0.3, (0.04, 0.12), (50.0, 400.0))),
        _ => None,
    }
}

/// Turns a procedural scene photographic. `rng` is a stream of its own.
pub fn apply(scene: &mut Scene, photo: &Photographic, rng: &mut SceneRng) {
    scene.textures = Some(photo.library.clone());
    for m in scene.materials.iter_mut() {
        let role = m.role;
        let picture = match (role, m.pattern) {
            (Role::Poster, Pattern::Poster { size }) => Some((size, false)),
            (Role::Window, _) => {
                let s = log_uniform(rng, 1.5, 5.0);
                Some((DVec2::new(s, s), true))
            }
            _ => None,
        };
        if let Some((size, wrap)) = picture {
            if chance(rng, 0.9) {
                let texture = photo.picture(rng);
                let k = tint(rng, 0.1);
                // A poster shows its picture once, centred; a window view repeats.
                let (tile, offset) = if wrap {
                    (photo.tile(texture, size.y), DVec2::ZERO)
                } else {
                    (size, -size * 0.5)
                };
                photo.photograph(m, texture, tile, offset, wrap, k);
                m.rot = (1.0, 0.0);
            }
        } else if let Some((p, (lo, hi))) = surface_plan(role) {
            if chance(rng, p) {
                let texture = photo.surface(rng);
                let s = log_uniform(rng, lo, hi);
                let k = tint(rng, 0.2);
                let offset = DVec2::new(uniform(rng, 0.0, 10.0), uniform(rng, 0.0, 10.0));
                photo.photograph(m, texture, photo.tile(texture, s), offset, true, k);
                // Walls and floors keep photographs upright or square to the room; furniture
                // keeps the procedural turn.
                if matches!(role, Role::Wall | Role::Floor | Role::Ceiling) {
                    m.rot = if chance(rng, 0.8) {
                        (1.0, 0.0)
                    } else {
                        (0.0, 1.0)
                    };
                }
                m.grime *= 0.5;
            }
        }
        if let Some((p, (g0, g1), (s0, s1))) = gloss_plan(role) {
            if chance(rng, p) {
                m.gloss = log_uniform(rng, g0, g1) as f32;
                m.shininess = log_uniform(rng, s0, s1) as f32;
            }
        }
        if m.emission > 0.0 {
            // Lamps and windows from glowing to blown out.
            m.emission *= log_uniform(rng, 0.7, 4.0) as f32;
        }
    }
    // From dark rooms lit by one lamp to flat daylight; the camera's auto-exposure follows.
    scene.ambient *= log_uniform(rng, 0.1, 2.0) as f32;
    // In place of a traced bounce: the light the room sends back is coloured by what it is made
    // of (a red room fills its shadows with red), the average albedo of its walls, floors and
    // ceilings weighted by their area, normalised so the brightness stays the one drawn above.
    let mut bounce = Vec3::ZERO;
    for s in &scene.shell.spaces {
        let size = s.size();
        let areas = [
            size.y * size.z,
            size.y * size.z,
            size.x * size.z,
            size.x * size.z,
        ];
        let faces = areas.into_iter().chain([size.x * size.y; 2]);
        for (face, area) in faces.enumerate() {
            let m = &scene.materials[s.materials[face] as usize];
            if m.emission == 0.0 {
                bounce += m.mean_albedo(&photo.library) * area as f32;
            }
        }
    }
    let luma = bounce.dot(Vec3::new(0.2126, 0.7152, 0.0722));
    if luma > 0.0 {
        scene.ambient *= bounce / luma;
    }
    let contrast = log_uniform(rng, 0.6, 2.5) as f32;
    for l in &mut scene.lights {
        l.intensity *= contrast;
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::rng::stream;
    use crate::texture_library::Texture;
    use image::RgbImage;

    pub(crate) fn tiny_library(n: usize, colour: [u8; 3]) -> TextureLibrary {
        let textures = (0..n)
            .map(|i| {
                let img = RgbImage::from_fn(64, 64, |x, y| {
                    let k = ((x / 8 + y / 8 + i as u32) % 2) as u8;
                    image::Rgb(colour.map(|c| c / (1 + k)))
                });
                Texture::from_image(format!("t{i}"), &img, 64)
            })
            .collect();
        TextureLibrary {
            textures,
            sources: Vec::new(),
            skipped: Vec::new(),
            digest: n as u64,
        }
    }

    #[test]
    fn roles_get_photographs_pictures_and_gloss() {
        let photo = Photographic::new(
            tiny_library(3, [200, 100, 50]),
            Some(tiny_library(2, [50, 100, 200])),
        );
        assert_eq!((photo.surface_count(), photo.picture_count()), (3, 2));
        let mut images = 0;
        let mut glossy = 0;
        let mut total = 0;
        for seed in 0..20 {
            let (mut scene, _) = crate::world::generate(seed, 0.2, 3.14);
            let before = scene.materials.clone();
            apply(&mut scene, &photo, &mut stream(seed, 9));
            for (m, old) in scene.materials.iter().zip(&before) {
                total += 1;
                glossy += (m.gloss > 0.0) as usize;
                if let Pattern::Image { texture, wrap, .. } = m.pattern {
                    images += 1;
                    match m.role {
                        // Posters show a picture once; windows a repeated view.
                        Role::Poster => assert!(texture >= 3 && !wrap),
                        Role::Window => assert!(texture >= 3 && wrap),
                        Role::Lamp | Role::Other => panic!("{:?} got a photograph", m.role),
                        _ => assert!(texture < 3 && wrap),
                    }
                } else {
                    assert_eq!(m.a, old.a, "procedural materials keep their colours");
                }
                assert_eq!(m.role, old.role);
            }
            assert!(scene.textures.is_some());
        }
        assert!(images * 2 > total, "{images} of {total} photographic");
        assert!(
            glossy * 20 > total && glossy * 2 < total,
            "{glossy} of {total} glossy"
        );
    }
}
