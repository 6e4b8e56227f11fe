//! Shading: Lambertian ambient plus the lights, with shadows traced from each light sample point;
//! on glossy materials a Blinn-Phong highlight and, from [`MIRROR_GLOSS`], one traced mirror
//! bounce weighted by Schlick's Fresnel term. Both move with the viewpoint, so the top and the
//! bottom camera see them in different places, as they see real floors, screens and glass.

use crate::bins::DirBins;
use crate::primitives::Ray;
use crate::scene::{Hit, Scene, LIGHT_CENTRE};
use crate::textures::MIRROR_GLOSS;
use glam::{DVec3, Vec3};

/// Cube-map cells per face side around each light.
const LIGHT_BIN_CELLS: usize = 16;
/// Lights whose sample points spread wider than this get bins per point.
const SHARED_BINS_SPREAD: f64 = 0.1;

/// Shadow-ray acceleration: cube bins around the lights.
///
/// A small light's sample points share one set: a ray from a sample point `s` within `ρ` of the
/// light's centre `L` runs parallel to the ray from `L` in the same direction, never more than `ρ`
/// from it, so if it meets a sphere of radius `r` the ray from `L` meets the same sphere grown by
/// `ρ`; binning the grown spheres around `L` is conservative. Wide lights (windows, long fixtures)
/// would grow every sphere too much, so each of their points gets its own set.
pub struct LightBins {
    /// Per light: one set shared by all points, or one per [`crate::scene::Light::sample_point`].
    bins: Vec<Vec<DirBins>>,
    /// Every object: mirror rays start anywhere, so no direction bins serve them.
    all: Vec<u32>,
}

impl LightBins {
    pub fn build(scene: &Scene) -> Self {
        let bounds = scene.bounds();
        let bins = scene
            .lights
            .iter()
            .map(|l| {
                let centre = l.sample_point(LIGHT_CENTRE);
                let rho = l
                    .points
                    .iter()
                    .map(|p| (*p - centre).length())
                    .fold(0.0, f64::max);
                if rho <= SHARED_BINS_SPREAD {
                    let grown: Vec<_> = bounds
                        .iter()
                        .map(|&(c, r, i)| (c, r + rho + 1e-9, i))
                        .collect();
                    vec![DirBins::build_cube(centre, &grown, LIGHT_BIN_CELLS)]
                } else {
                    (0..=LIGHT_CENTRE)
                        .map(|k| DirBins::build_cube(l.sample_point(k), &bounds, LIGHT_BIN_CELLS))
                        .collect()
                }
            })
            .collect();
        LightBins {
            bins,
            all: (0..scene.objects.len() as u32).collect(),
        }
    }

    #[inline]
    fn get(&self, light: usize, point: usize) -> &DirBins {
        let b = &self.bins[light];
        if b.len() == 1 {
            &b[0]
        } else {
            &b[point]
        }
    }
}

/// Radiance leaving `hit` toward the camera along unit `view` (the ray that found it), linear RGB.
/// `light_point` picks each light's sample point ([`crate::scene::Light::sample_point`]);
/// `footprint` is the pixel's size on the surface, metres.
pub fn shade(
    scene: &Scene,
    bins: &LightBins,
    hit: &Hit,
    light_point: usize,
    footprint: f64,
    view: DVec3,
) -> Vec3 {
    shade_bounce(scene, bins, hit, light_point, footprint, view, true)
}

fn shade_bounce(
    scene: &Scene,
    bins: &LightBins,
    hit: &Hit,
    light_point: usize,
    footprint: f64,
    view: DVec3,
    mirror: bool,
) -> Vec3 {
    let m = &scene.materials[hit.material as usize];
    let albedo = scene.albedo(m, hit, footprint);
    if m.emission > 0.0 {
        // Emitters (windows, shades) are far brighter than anything they would receive.
        return albedo * (m.emission + 0.2);
    }
    let n = hit.normal;
    let glossy = m.gloss > 0.0;
    // Blinn-Phong normalised so a sharper highlight is brighter, not darker.
    let spec_norm = (m.shininess + 8.0) / (8.0 * std::f32::consts::PI);
    let mut irradiance = scene.ambient * (0.8 + 0.2 * n.z as f32);
    let mut highlight = Vec3::ZERO;
    for (i, light) in scene.lights.iter().enumerate() {
        let point = light.sample_point(light_point);
        let to_light = point - hit.point;
        let dist2 = to_light.length_squared();
        let dist = dist2.sqrt();
        let l = to_light / dist;
        let cos = n.dot(l);
        if cos <= 0.0 {
            continue;
        }
        let candidates = bins.get(i, light_point).lookup(-l);
        if scene.blocked_from(point, -l, dist, candidates, light.far) {
            continue;
        }
        // A light is a small disc, not a point: do not let irradiance blow up right next to it.
        let e = light.intensity * (cos / dist2.max(0.04)) as f32;
        irradiance += e;
        if glossy {
            let h = (l - view).normalize_or_zero();
            highlight += e * (n.dot(h).max(0.0) as f32).powf(m.shininess) * spec_norm;
        }
    }
    if !glossy {
        return albedo * irradiance;
    }
    let cos_v = (-view.dot(n)).clamp(0.0, 1.0) as f32;
    let fresnel = m.gloss + (1.0 - m.gloss) * (1.0 - cos_v).powi(5);
    let mut out = albedo * irradiance * (1.0 - fresnel) + highlight * m.gloss;
    if mirror && m.gloss >= MIRROR_GLOSS {
        let r = view - n * (2.0 * view.dot(n));
        let ray = Ray {
            origin: hit.point + n * 1e-6,
            dir: r,
        };
        if let Some(h2) = scene.trace_with(&ray, &bins.all) {
            // The reflected surface is seen from farther away: its footprint grows with the path.
            let f2 = footprint * (1.0 + h2.t / hit.t.max(1e-3));
            out += shade_bounce(scene, bins, &h2, light_point, f2, r, false) * fresnel;
        }
    }
    out
}
