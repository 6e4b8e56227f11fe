//! Rendering a pair: both equirectangular images, supersampled, and the top camera's exact depth and
//! disparity from each pixel-centre ray.

use crate::bins::DirBins;
use crate::camera::{auto_exposure, develop, random_development, random_looks};
use crate::clutter::CLUTTER_SHARE;
use crate::config::SynthConfig;
use crate::consumer::random_consumer;
use crate::layout::{Plan, PHOTOGRAPHIC_PLANS};
use crate::primitives::Ray;
use crate::rig::Rig;
use crate::rng::{chance, uniform, weighted};
use crate::rng::{pair_seed, stream};
use crate::scene::{Hit, Scene, CLOUD_HEIGHT, LIGHT_CENTRE, SKY_SURFACE};
use crate::shading::{shade, LightBins};
use crate::world::{generate, generate_with};
use glam::{DMat3, DVec3, Vec3};
use rayon::prelude::*;
use sd360_core::geometry::{theta_of, Equirect};
use std::f64::consts::PI;

/// Pixels per side of a direction cell of the camera bins (rays of one pixel never straddle cells).
const CELL_PIXELS: usize = 8;
/// Share of photographic pairs whose bottom camera is slightly off the ideal rig.
const MISALIGNED_SHARE: f64 = 0.25;
/// Largest rig error drawn: tilt and turn of the bottom camera, degrees (real rigs on a bar).
const MAX_TILT_DEG: f64 = 0.5;
const MAX_TURN_DEG: f64 = 2.0;

/// One rendered pair, all row-major `H x W`.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderedPair {
    pub index: u64,
    pub height: usize,
    pub width: usize,
    /// Top camera, interleaved RGB8.
    pub top: Vec<u8>,
    /// Bottom camera, interleaved RGB8.
    pub bottom: Vec<u8>,
    /// Degrees, `θ_bottom − θ_top` of the point each top pixel sees; 0 = invalid.
    pub disparity: Vec<f32>,
    /// Metres along the top pixel's ray; 0 = invalid.
    pub depth: Vec<f32>,
    /// 255 where the ground truth holds: a valid disparity, or the sky (disparity 0 at
    /// infinity, a true value, not a hole; its depth stays 0 = unknown).
    pub valid: Vec<u8>,
}

/// The scene and rig of pair `index`, as [`render_pair`] renders them.
pub fn scene_of(cfg: &SynthConfig, index: u64) -> (Scene, Rig) {
    let seed = pair_seed(cfg.seed, cfg.split.salt(), index);
    let yaw = cfg.max_yaw_deg.to_radians();
    let (scene, mut rig) = match &cfg.photo {
        None => generate(seed, cfg.baseline, yaw),
        Some(photo) => photographic_scene(cfg, photo, seed, yaw),
    };
    if let Some(m) = &cfg.misalign {
        let zero = m.tilt_deg == 0.0 && m.yaw_deg == 0.0;
        rig.bottom_rotation = (!zero).then(|| m.bottom_to_top());
    }
    (scene, rig)
}

fn photographic_scene(
    cfg: &SynthConfig,
    photo: &crate::Photographic,
    seed: u64,
    yaw: f64,
) -> (Scene, Rig) {
    // Photographs are taken in halls, corridors, offices and courtyards too.
    let weights = PHOTOGRAPHIC_PLANS.map(|(_, w)| w);
    let plan = PHOTOGRAPHIC_PLANS[weighted(&mut stream(seed, 13), &weights)].0;
    let (mut scene, mut rig) = generate_with(seed, cfg.baseline, yaw, &plan);
    if plan == Plan::STAIRWELL {
        crate::stairs::add(&mut scene, &rig, photo, &mut stream(seed, 15));
    }
    // Streams of their own: the procedural scene above is drawn exactly as before.
    crate::photo::apply(&mut scene, photo, &mut stream(seed, 8));
    let mut rng = stream(seed, 9);
    let cluttered = chance(&mut rng, CLUTTER_SHARE);
    if cluttered {
        crate::clutter::add(&mut scene, &rig, photo, &mut stream(seed, 10));
    }
    crate::mesh_furniture::place(&mut scene, &rig, photo, &mut stream(seed, 14), cluttered);
    if cfg.camera_effects && chance(&mut rng, MISALIGNED_SHARE) {
        rig.bottom_rotation = Some(Rig::misalignment(
            uniform(&mut rng, 0.0, MAX_TILT_DEG).to_radians(),
            uniform(&mut rng, -PI, PI),
            uniform(&mut rng, -MAX_TURN_DEG, MAX_TURN_DEG).to_radians(),
        ));
    }
    (scene, rig)
}

/// Renders pair `index` of the configured split. Panics on an invalid config (call
/// [`SynthConfig::validate`] first); the work runs on rayon's pool.
pub fn render_pair(cfg: &SynthConfig, index: u64) -> RenderedPair {
    cfg.validate().expect("invalid SynthConfig");
    let (scene, rig) = scene_of(cfg, index);
    let seed = pair_seed(cfg.seed, cfg.split.salt(), index);
    let mut pair = render_scene(&scene, &rig, cfg, seed);
    pair.index = index;
    pair
}

/// Sub-pixel sample offsets (rows, cols) of the `n x n` stratified grid (`n` ≥ 3).
fn grid_offsets(n: u32) -> Vec<(f64, f64)> {
    let n = n as usize;
    let mut v = Vec::with_capacity(n * n);
    for i in 0..n {
        for j in 0..n {
            v.push((
                (i as f64 + 0.5) / n as f64 - 0.5,
                (j as f64 + 0.5) / n as f64 - 0.5,
            ));
        }
    }
    v
}

/// cos and sin of latitude per row, and of longitude per column, at a fixed sub-pixel offset: the
/// four trigonometric calls a ray needs, done once per row and column instead of per sample.
struct AngleTable {
    rows: Vec<(f64, f64)>,
    cols: Vec<(f64, f64)>,
}

impl AngleTable {
    /// `rows` rows and the image's columns, at offset (dy, dx) from the pixel centres.
    fn new(eq: &Equirect, rows: usize, dy: f64, dx: f64) -> Self {
        let rows = (0..rows)
            .map(|r| {
                let lat = eq.lat_deg(r as f64 + dy).to_radians();
                (lat.cos(), lat.sin())
            })
            .collect();
        let cols = (0..eq.width)
            .map(|c| {
                let lon = eq.lon_deg(c as f64 + dx).to_radians();
                (lon.cos(), lon.sin())
            })
            .collect();
        AngleTable { rows, cols }
    }

    /// The camera-frame ray, as `sd360_core::geometry::ray_from_angles` builds it.
    #[inline]
    fn ray(&self, r: usize, c: usize) -> DVec3 {
        let (cl, sl) = self.rows[r];
        let (co, so) = self.cols[c];
        DVec3::new(cl * co, -cl * so, sl)
    }
}

/// What one camera needs to cast rays.
struct Camera<'a> {
    origin: DVec3,
    /// Lat-lon bins aligned with the pixels, or cube bins in the world frame for a camera turned
    /// off the rig (its pixels' rays no longer follow the lat-lon cells).
    bins: DirBins,
    rotation: Option<DMat3>,
    rig: &'a Rig,
    scene: &'a Scene,
    lights: &'a LightBins,
    eq: Equirect,
    /// Rows of the bins' cells (twice as many columns).
    bin_rows: usize,
}

impl Camera<'_> {
    /// Radiance along a camera-frame ray that falls in pixel (row, col)'s bin cell, lit by light
    /// sample point `light_point`; and what it hit.
    #[inline]
    fn sample(
        &self,
        dir: DVec3,
        row: usize,
        col: usize,
        light_point: usize,
    ) -> (Vec3, Option<Hit>) {
        let (h, w) = (self.eq.height, self.eq.width);
        let (dir, cell) = match self.rotation {
            None => (
                self.rig.to_world(dir),
                self.bins
                    .cell(row * self.bin_rows / h, col * 2 * self.bin_rows / w),
            ),
            Some(r) => {
                let d = self.rig.to_world(r * dir);
                (d, self.bins.lookup(d))
            }
        };
        let ray = Ray {
            origin: self.origin,
            dir,
        };
        match self.scene.trace_with(&ray, cell) {
            Some(hit) => {
                // The pixel's size on the surface, stretched by grazing incidence (capped: at true
                // grazing the whole texture would average out).
                let cos = hit.normal.dot(dir).abs().max(0.2);
                // The sky lies on its cloud plane for filtering.
                let distance = if hit.t.is_finite() {
                    hit.t
                } else {
                    CLOUD_HEIGHT / dir.z.max(0.01)
                };
                let footprint = distance * (PI / h as f64) / cos;
                (
                    shade(self.scene, self.lights, &hit, light_point, footprint, dir),
                    Some(hit),
                )
            }
            None => (Vec3::ZERO, None),
        }
    }
}

/// Linear radiance of a camera, and the hit of every pixel-centre ray.
fn render_camera(cam: &Camera, samples: u32) -> (Vec<Vec3>, Vec<Option<Hit>>) {
    let (h, w) = (cam.eq.height, cam.eq.width);
    let centre = AngleTable::new(&cam.eq, h, 0.0, 0.0);
    let mut centre_rgb = vec![Vec3::ZERO; h * w];
    let mut hits = vec![None; h * w];
    // Pixel centres, lit by each light's centre. They are also the ground-truth rays.
    centre_rgb
        .par_chunks_mut(w)
        .zip(hits.par_chunks_mut(w))
        .enumerate()
        .for_each(|(r, (rgb, hit))| {
            for c in 0..w {
                (rgb[c], hit[c]) = cam.sample(centre.ray(r, c), r, c, LIGHT_CENTRE);
            }
        });
    match samples {
        1 => (centre_rgb, hits),
        2 => {
            // Quincunx: the centre (weight 1/2) and the four pixel corners (1/8 each), corners
            // shared with the neighbours, so five samples per pixel cost two rays. Each corner is
            // lit by the light point of its parity, so every pixel sees all four points.
            let corners_t = AngleTable::new(&cam.eq, h + 1, -0.5, -0.5);
            let mut corners = vec![Vec3::ZERO; (h + 1) * w];
            corners.par_chunks_mut(w).enumerate().for_each(|(i, row)| {
                let cell_row = i.min(h - 1);
                for (j, out) in row.iter_mut().enumerate() {
                    *out = cam
                        .sample(corners_t.ray(i, j), cell_row, j, (i % 2) * 2 + j % 2)
                        .0;
                }
            });
            let mut out = centre_rgb;
            out.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
                for (c, px) in row.iter_mut().enumerate() {
                    let c1 = (c + 1) % w; // the image wraps around in longitude
                    let k = corners[r * w + c]
                        + corners[r * w + c1]
                        + corners[(r + 1) * w + c]
                        + corners[(r + 1) * w + c1];
                    *px = *px * 0.5 + k * 0.125;
                }
            });
            (out, hits)
        }
        n => {
            let tables: Vec<AngleTable> = grid_offsets(n)
                .into_iter()
                .map(|(dy, dx)| AngleTable::new(&cam.eq, h, dy, dx))
                .collect();
            let mut out = vec![Vec3::ZERO; h * w];
            out.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
                for (c, px) in row.iter_mut().enumerate() {
                    let mut acc = Vec3::ZERO;
                    for (k, t) in tables.iter().enumerate() {
                        acc += cam.sample(t.ray(r, c), r, c, k % 4).0;
                    }
                    *px = acc / tables.len() as f32;
                }
            });
            (out, hits)
        }
    }
}

/// Renders a given scene from a given rig. `seed` drives the camera looks and sensor noise.
pub fn render_scene(scene: &Scene, rig: &Rig, cfg: &SynthConfig, seed: u64) -> RenderedPair {
    let (h, w) = (cfg.height, cfg.width());
    let eq = Equirect::new(h, w);
    let bounds = scene.bounds();
    let light_bins = LightBins::build(scene);
    let bin_rows = (h / CELL_PIXELS).max(1);
    let camera = |origin: DVec3, rotation: Option<DMat3>| Camera {
        origin,
        bins: match rotation {
            None => DirBins::build(origin, rig.yaw, &bounds, bin_rows, 2 * bin_rows),
            Some(_) => DirBins::build_cube(origin, &bounds, bin_rows),
        },
        rotation,
        bin_rows,
        rig,
        scene,
        lights: &light_bins,
        eq,
    };
    let (mut top_linear, top_hits) = render_camera(&camera(rig.top(), None), cfg.samples);
    let (mut bottom_linear, _) =
        render_camera(&camera(rig.bottom, rig.bottom_rotation), cfg.samples);

    // Ground truth from the pixel-centre rays of the top camera: both polar angles from the
    // actual point (the rig's yaw about z leaves polar angles unchanged).
    let top = rig.top();
    let mut depth = vec![0f32; h * w];
    let mut disparity = vec![0f32; h * w];
    let mut valid = vec![0u8; h * w];
    for (((hit, z), d), ok) in top_hits
        .iter()
        .zip(&mut depth)
        .zip(&mut disparity)
        .zip(&mut valid)
    {
        let Some(hit) = hit else { continue };
        if hit.surface == SKY_SURFACE {
            *ok = 255;
            continue;
        }
        let disp = (theta_of(hit.point - rig.bottom) - theta_of(hit.point - top)).to_degrees();
        if hit.t.is_finite() && hit.t > 0.0 && disp.is_finite() && disp > 0.0 {
            *z = hit.t as f32;
            *d = disp as f32;
            *ok = 255;
        }
    }

    let mut rng = stream(seed, 2);
    let dev = random_development(&mut rng);
    let (top_look, bottom_look) = random_looks(&mut rng, cfg.camera_effects);
    // Consumer cameras in the photographic style, each its own (a stream of their own, so the
    // procedural style's noise is drawn as before).
    let (top_consumer, bottom_consumer) = match &cfg.photo {
        Some(_) if cfg.camera_effects => {
            let mut rng = stream(seed, 12);
            (
                Some(random_consumer(&mut rng)),
                Some(random_consumer(&mut rng)),
            )
        }
        _ => (None, None),
    };
    // One exposure for both, from the top image, as a rig with synchronised auto-exposure.
    let exposure = auto_exposure(&top_linear, dev.key);
    let top = develop(
        &mut top_linear,
        w,
        exposure,
        dev,
        &top_look,
        top_consumer.as_ref(),
        &mut stream(seed, 3),
    );
    let bottom = develop(
        &mut bottom_linear,
        w,
        exposure,
        dev,
        &bottom_look,
        bottom_consumer.as_ref(),
        &mut stream(seed, 4),
    );
    RenderedPair {
        index: 0,
        height: h,
        width: w,
        top,
        bottom,
        disparity,
        depth,
        valid,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_samples_stay_inside_the_pixel_and_average_to_its_centre() {
        for n in 3..=5 {
            let s = grid_offsets(n);
            assert_eq!(s.len(), (n * n) as usize);
            let (sy, sx) = s.iter().fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
            assert!(sy.abs() < 1e-12 && sx.abs() < 1e-12);
            assert!(s.iter().all(|&(y, x)| y.abs() < 0.5 && x.abs() < 0.5));
        }
    }

    #[test]
    fn angle_table_matches_core_rays() {
        let eq = Equirect::new(16, 32);
        let t = AngleTable::new(&eq, 16, 0.0, 0.0);
        for r in 0..16 {
            for c in 0..32 {
                assert!(t.ray(r, c).abs_diff_eq(eq.ray(r, c), 1e-15));
            }
        }
    }
}
