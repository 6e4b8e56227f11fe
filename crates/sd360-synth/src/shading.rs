//! Lambertian shading: ambient plus the lights, with shadows traced from each light sample point.

use crate::bins::DirBins;
use crate::scene::{Hit, Scene, LIGHT_CENTRE};
use glam::Vec3;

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
        LightBins { bins }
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

/// Radiance leaving `hit` toward the camera, linear RGB. `light_point` picks each light's sample
/// point ([`crate::scene::Light::sample_point`]); `footprint` is the pixel's size on the surface,
/// metres.
pub fn shade(
    scene: &Scene,
    bins: &LightBins,
    hit: &Hit,
    light_point: usize,
    footprint: f64,
) -> Vec3 {
    let m = &scene.materials[hit.material as usize];
    let albedo = m.albedo(hit.uv, hit.point, footprint);
    if m.emission > 0.0 {
        // Emitters (windows, shades) are far brighter than anything they would receive.
        return albedo * (m.emission + 0.2);
    }
    let n = hit.normal;
    let mut irradiance = scene.ambient * (0.8 + 0.2 * n.z as f32);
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
        if scene.blocked(point, -l, dist, bins.get(i, light_point).lookup(-l)) {
            continue;
        }
        // A light is a small disc, not a point: do not let irradiance blow up right next to it.
        irradiance += light.intensity * (cos / dist2.max(0.04)) as f32;
    }
    albedo * irradiance
}
