//! Edge-aware propagation of the confident matches into the rest of the map: a weighted
//! least-squares plane per pixel, its moments averaged by the domain transform's recursive filter
//! (Gastal & Oliveira 2011) guided by the top image's colours, as in a normalised convolution
//! (Knutsson & Westin 1993) of first order.
//!
//! Where census has nothing to match (plain walls, floors, ceilings) semi-global matching
//! leaves guesses; the confident pixels on the same surface know better. The filter averages each
//! pixel's moments, weighted by its confidence, along the image with a reach that shrinks at
//! every colour edge: confident values travel far across a plain wall but not onto the door
//! beside it. A room is mostly planes, and a plane seen from the top camera has an inverse
//! depth linear in the unit direction `u` of its pixels (`1/depth = n·u` for the plane
//! `n·X = 1`), so each pixel takes the plane fitted to the matches that reach it rather than
//! their mean: a floor's disparity, which changes steadily toward the pole, is carried across
//! its plain parts instead of flattened to the mean of its textured ones. Both passes are
//! recursive, so the cost does not depend on the reach. Rows wrap at the seam; on the sphere a
//! pixel of latitude φ is `cos φ` as wide as one at the equator, so the horizontal passes count
//! their spatial steps in that width and a confident pixel near a pole reaches as far in angle as
//! one at the equator.

use crate::io::color::ColorImage;
use rayon::prelude::*;

/// Reach and edge sensitivity.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Propagation {
    /// Spatial reach, in pixels at the equator (the filter's standard deviation).
    pub sigma_space: f32,
    /// Colour difference (sum of the RGB differences, 0-255 each) worth `sigma_space` pixels
    /// of distance: smaller stops at fainter edges.
    pub sigma_color: f32,
    /// Horizontal-vertical pass pairs (the paper's 3: the separable kernel's stripes fade).
    pub iterations: usize,
    /// Pull of a pixel's plane, relative to the weight that reaches it, toward the plane facing
    /// the pixel at the mean inverse depth: a tilt the support does not determine (matches on
    /// one side, or along one line) stays at that plane instead of following the noise.
    pub ridge: f32,
}

/// Pass pairs of the domain transform.
pub const ITERATIONS: usize = 3;

/// [`Propagation::ridge`]: on 100 photographic validation pairs (reach 14°) 0.03-0.3 gave the
/// same error within 0.5 %, 0.001 3 % more (noisy tilts); at 40°, 0.3 and 0.1 within 0.3 %.
pub const RIDGE: f32 = 0.1;

/// `levels` (disparities in row steps of a map `guide.height` rows tall) replaced by each
/// pixel's plane fitted to the matches that reach it with weights `weights` (0 = no
/// information), within `0..=max_level`; where the fitted plane passes behind the camera, the
/// mean inverse depth of the matches instead. `B/depth = sin d / sin(θ + d)` (SPEC section 1's depth
/// formula), so the plane `B/depth = n·u` is three unknowns per pixel, solved from the weighted
/// moments of `u uᵀ` and `(B/depth)·u` that the filter carries, each match weighted so that the
/// squares are of its error in levels (up to a weight of 1). Pixels that receive no weight at
/// all, or whose fit is singular, keep their value.
pub fn propagate(
    levels: &[f32],
    weights: &[f32],
    guide: &ColorImage,
    p: &Propagation,
    max_level: f32,
) -> Vec<f32> {
    propagate_on(&Domain::new(guide, p), levels, weights, max_level)
}

/// [`propagate`] over a [`Domain`] made once for several fits on the same image.
pub fn propagate_on(domain: &Domain, levels: &[f32], weights: &[f32], max_level: f32) -> Vec<f32> {
    let (h, w, p) = (domain.h, domain.w, &domain.p);
    assert_eq!(levels.len(), h * w, "propagate: values size");
    assert_eq!(weights.len(), h * w, "propagate: weights size");
    assert!(max_level >= 0.0, "propagate: largest level {max_level}");
    let step = std::f32::consts::PI / h as f32;
    let theta = |r: usize| std::f32::consts::PI - (r as f32 + 0.5) * step;
    let dir = |r: usize, c: usize| -> [f32; 3] {
        let (t, lon) = (theta(r), 2.0 * std::f32::consts::PI * (c as f32 + 0.5) / w as f32);
        [t.sin() * lon.cos(), t.sin() * lon.sin(), t.cos()]
    };
    let mut acc: Vec<[f32; 11]> = Vec::with_capacity(h * w);
    for r in 0..h {
        let t = theta(r);
        for c in 0..w {
            let i = r * w + c;
            let d = levels[i].max(0.0) * step;
            // Within a level of where the bottom view's ray passes the north pole the inverse
            // depth grows without bound (sin(θ + d) → 0): such a match would outweigh all
            // others in the fit, so it has no say.
            let (k, rho) = if t + d < std::f32::consts::PI - step {
                // The fit is in inverse depth but the matches' errors are in levels: a match
                // whose level is a large change of ρ (toward the north-pole limit) would pull the
                // fit by more than it knows, so it is weighed by (dd/dρ)² = (sin²(θ + d) / sin θ)²,
                // least squares in levels. Never above 1: toward the south pole the factor grows
                // without bound, and a few near matches there would then own the whole fit (a
                // plain floor filled at 67° in a test pair; capped, validation is the same).
                let s = (t + d).sin();
                (weights[i] * (s * s / t.sin()).powi(2).min(1.0), d.sin() / s)
            } else {
                (0.0, 0.0)
            };
            let u = dir(r, c);
            acc.push([
                k,
                k * rho,
                k * u[0] * u[0],
                k * u[0] * u[1],
                k * u[0] * u[2],
                k * u[1] * u[1],
                k * u[1] * u[2],
                k * u[2] * u[2],
                k * rho * u[0],
                k * rho * u[1],
                k * rho * u[2],
            ]);
        }
    }
    domain.filter(&mut acc);
    let mut out = levels.to_vec();
    for r in 0..h {
        let t = theta(r);
        for c in 0..w {
            let i = r * w + c;
            let m = acc[i].map(f64::from);
            if m[0] <= 1e-12 {
                continue;
            }
            let u = dir(r, c).map(f64::from);
            let (lam, mean) = (p.ridge as f64 * m[0], m[1] / m[0]);
            let a = [
                [m[2] + lam, m[3], m[4]],
                [m[3], m[5] + lam, m[6]],
                [m[4], m[6], m[7] + lam],
            ];
            let b = [m[8] + lam * mean * u[0], m[9] + lam * mean * u[1], m[10] + lam * mean * u[2]];
            let Some(n) = solve3(a, b) else { continue };
            // A plane that passes behind the camera at this pixel (a floor's fit reaching onto a
            // wall above its horizon) says nothing of it: the mean inverse depth does.
            let rho = Some(n[0] * u[0] + n[1] * u[1] + n[2] * u[2]).filter(|&v| v > 0.0).unwrap_or(mean);
            let (st, ct) = (f64::from(t).sin(), f64::from(t).cos());
            let d = if rho > 0.0 { (rho * st).atan2(1.0 - rho * ct) } else { 0.0 };
            let level = (d / step as f64) as f32;
            if level.is_finite() {
                out[i] = level.clamp(0.0, max_level);
            }
        }
    }
    out
}

/// `a·x = b` for a symmetric 3x3 `a` by Cramer's rule; `None` when singular (or not finite).
fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det3 = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let det = det3(a);
    if !det.is_normal() {
        return None;
    }
    let mut x = [0.0; 3];
    for (j, x) in x.iter_mut().enumerate() {
        let mut m = a;
        for (row, bi) in m.iter_mut().zip(b) {
            row[j] = bi;
        }
        *x = det3(m) / det;
    }
    Some(x)
}

/// The guide image's domain distances under one [`Propagation`]: what every fit on that image
/// shares.
pub struct Domain {
    h: usize,
    w: usize,
    p: Propagation,
    /// Distance to the previous pixel of the row (wrapping).
    across: Vec<f32>,
    /// Distance to the previous pixel of the column (0 on the first row).
    down: Vec<f32>,
}

impl Domain {
    pub fn new(guide: &ColorImage, p: &Propagation) -> Self {
        let (h, w) = (guide.height, guide.width);
        let ratio = p.sigma_space / p.sigma_color;
        let diff = |i: usize, j: usize| -> f32 {
            let (a, b) = (&guide.data[3 * i..3 * i + 3], &guide.data[3 * j..3 * j + 3]);
            255.0 * ((a[0] - b[0]).abs() + (a[1] - b[1]).abs() + (a[2] - b[2]).abs())
        };
        let mut across = vec![0f32; h * w];
        let mut down = vec![0f32; h * w];
        for r in 0..h {
            let lat = std::f32::consts::PI * (0.5 - (r as f32 + 0.5) / h as f32);
            let width = lat.cos().max(1e-3);
            for c in 0..w {
                let i = r * w + c;
                across[i] = width + ratio * diff(i, r * w + (c + w - 1) % w);
                down[i] = if r == 0 { 0.0 } else { 1.0 + ratio * diff(i, i - w) };
            }
        }
        Self { h, w, p: *p, across, down }
    }

    /// Every channel of `acc` averaged under the edge-aware kernel (its weights sum to 1): the
    /// domain transform's passes, linear in the channels, so any weighted moment can be carried.
    fn filter<const N: usize>(&self, acc: &mut [[f32; N]]) {
        let (h, w, p) = (self.h, self.w, &self.p);
        assert_eq!(acc.len(), h * w, "propagate: channels size");
        let n = p.iterations.max(1);
        for it in 0..n {
            // Each pass pair's sigma, so that the passes together have variance sigma_space².
            let sigma = p.sigma_space * 3f32.sqrt() * 2f32.powi((n - it - 1) as i32)
                / (4f32.powi(n as i32) - 1.0).sqrt();
            let a = (-(2f32.sqrt()) / sigma).exp();
            rows_pass(acc, &self.across, a, w);
            columns_pass(acc, &self.down, a, h, w);
        }
    }
}

/// The recursive filter along each row, forward then backward, one extra lap first so that
/// the seam is not a start: after a lap the entry point has decayed by `a^(W)`.
fn rows_pass<const N: usize>(acc: &mut [[f32; N]], dist: &[f32], a: f32, w: usize) {
    acc.par_chunks_mut(w).zip(dist.par_chunks(w)).for_each(|(row, dist)| {
        let weight: Vec<f32> = dist.iter().map(|&d| a.powf(d)).collect();
        // Forward: the step c−1 → c carries the weight of c; backward, c+1 → c that of c+1.
        wrapping_lap(row, 0..w, |c| weight[c]);
        wrapping_lap(row, (0..w).rev(), |c| weight[(c + 1) % w]);
    });
}

/// `y_c = x_c + k(c)·(y_prev − x_c)` over the columns in `order`, twice round the row (the first
/// lap only warms the state up), starting from the value before the first column.
fn wrapping_lap<const N: usize>(
    row: &mut [[f32; N]],
    order: impl Iterator<Item = usize> + Clone,
    k: impl Fn(usize) -> f32,
) {
    let before = order.clone().last().expect("a row has columns");
    let mut y = row[before];
    for lap in 0..2 {
        for c in order.clone() {
            let (kc, x) = (k(c), row[c]);
            for (y, x) in y.iter_mut().zip(x) {
                *y = x + kc * (*y - x);
            }
            if lap == 1 {
                row[c] = y;
            }
        }
    }
}

/// The recursive filter down each column and back up (no wrap: the poles end the columns).
fn columns_pass<const N: usize>(acc: &mut [[f32; N]], dist: &[f32], a: f32, h: usize, w: usize) {
    let weight: Vec<f32> = dist.iter().map(|&d| a.powf(d)).collect();
    // Rows in sequence, columns as the vector: each row reads the one before it.
    for r in 1..h {
        let (above, here) = acc.split_at_mut(r * w);
        let prev = &above[(r - 1) * w..];
        for c in 0..w {
            let k = weight[r * w + c];
            for (x, p) in here[c].iter_mut().zip(prev[c]) {
                *x += k * (p - *x);
            }
        }
    }
    for r in (0..h - 1).rev() {
        let (here, below) = acc.split_at_mut((r + 1) * w);
        let row = &mut here[r * w..];
        for c in 0..w {
            let k = weight[(r + 1) * w + c];
            for (x, b) in row[c].iter_mut().zip(below[c]) {
                *x += k * (b - *x);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn guide(h: usize, w: usize, grey: impl Fn(usize, usize) -> f32) -> ColorImage {
        let mut data = Vec::with_capacity(3 * h * w);
        for r in 0..h {
            for c in 0..w {
                let g = grey(r, c);
                data.extend_from_slice(&[g, g, g]);
            }
        }
        ColorImage { height: h, width: w, data }
    }

    /// A pseudo-random number in [0, 1) per index.
    fn hash(i: usize, seed: u64) -> f32 {
        let mut x = (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ seed;
        x ^= x >> 29;
        x = x.wrapping_mul(0xbf58_476d_1ce4_e5b9);
        x ^= x >> 32;
        (x % 10_000) as f32 / 10_000.0
    }

    /// The levels at which the top camera of a map `h` rows tall sees the plane `B/depth = n·u`
    /// (SPEC section 1: `d = atan2(B sin θ, depth − B cos θ)`), worked out in f64 apart from
    /// the code under test.
    fn plane_levels(h: usize, n: [f64; 3], r: usize, c: usize) -> f32 {
        let w = 2 * h;
        let theta = std::f64::consts::PI * (1.0 - (r as f64 + 0.5) / h as f64);
        let lon = 2.0 * std::f64::consts::PI * (c as f64 + 0.5) / w as f64;
        let u = [theta.sin() * lon.cos(), theta.sin() * lon.sin(), theta.cos()];
        let inv = n[0] * u[0] + n[1] * u[1] + n[2] * u[2];
        assert!(inv > 0.0, "the test's plane is behind pixel ({r}, {c})");
        let d = theta.sin().atan2(1.0 / inv - theta.cos());
        (d * h as f64 / std::f64::consts::PI) as f32
    }

    const LOOSE: Propagation =
        Propagation { sigma_space: 20.0, sigma_color: 40.0, iterations: ITERATIONS, ridge: 1e-6 };

    #[test]
    fn planes_fill_their_surface_from_a_few_of_its_pixels_and_stop_at_its_edge() {
        let (h, w) = (48, 96);
        // A room's ceiling (rows 0..20) and floor (rows 28..48), each a slightly tilted plane
        // (disparity changing along rows and columns), apart in colour from each other and from
        // the walls between them (rows 20..28, no matches, not checked).
        let surface = |r: usize| match r {
            0..20 => Some(0),
            28.. => Some(1),
            _ => None,
        };
        let room = guide(h, w, |r, _| [0.2, 0.5, 0.8][surface(r).map_or(1, |s| 2 * s)]);
        let planes = [[0.03, -0.02, -0.4], [0.02, 0.015, 0.45]];
        let truth = |r: usize, c: usize| surface(r).map(|s| plane_levels(h, planes[s], r, c));
        let mut levels = vec![40.0f32; h * w];
        let mut weights = vec![0.0f32; h * w];
        for r in 0..h {
            for c in 0..w {
                // A few confident pixels on each surface; guesses of 40 everywhere else.
                if let (Some(t), 2, 3) = (truth(r, c), r % 5, c % 7) {
                    levels[r * w + c] = t;
                    weights[r * w + c] = 1.0;
                }
            }
        }
        let worst = |out: &[f32], rows: std::ops::Range<usize>| {
            let mut worst = 0f32;
            for r in rows {
                for c in 0..w {
                    worst = worst.max((out[r * w + c] - truth(r, c).unwrap()).abs());
                }
            }
            worst
        };
        let out = propagate(&levels, &weights, &room, &LOOSE, 60.0);
        let (ceiling, floor) = (worst(&out, 0..20), worst(&out, 28..48));
        assert!(ceiling < 0.01 && floor < 0.01, "worst errors {ceiling}, {floor} levels");
        // Without the edges the two planes' matches mix: the edges are what kept them apart.
        let flat = guide(h, w, |_, _| 0.5);
        let mixed = propagate(&levels, &weights, &flat, &LOOSE, 60.0);
        let near_edges = worst(&mixed, 17..20).max(worst(&mixed, 28..31));
        assert!(near_edges > 0.3, "{near_edges}");
    }

    #[test]
    fn a_tilt_the_support_does_not_determine_stays_near_the_mean() {
        let (h, w) = (40, 80);
        let g = guide(h, w, |_, _| 0.5);
        // Matches along ten pixels of the equator's row, noisy around the inverse depth 0.1 (in
        // baselines): any plane through that line fits them, from the wall standing on it to a
        // floor or ceiling through it. With the ridge the fill stays near that inverse depth (the
        // plane facing each pixel: within 26 % here); without it the fitted tilt follows the
        // noise into the rows above and below (21 times off).
        let inv = 0.1;
        let facing = |r: usize, c: usize| {
            let theta = std::f64::consts::PI * (1.0 - (r as f64 + 0.5) / h as f64);
            let lon = 2.0 * std::f64::consts::PI * (c as f64 + 0.5) / w as f64;
            let s = inv * theta.sin();
            plane_levels(h, [s * lon.cos(), s * lon.sin(), inv * theta.cos()], r, c)
        };
        let mut levels = vec![0.0f32; h * w];
        let mut weights = vec![0.0f32; h * w];
        for c in 30..40 {
            levels[20 * w + c] = facing(20, c) * (1.0 + 0.05 * (hash(c, 5) - 0.5));
            weights[20 * w + c] = 1.0;
        }
        let near = |out: &[f32]| {
            (6..34).all(|r| {
                (25..45).all(|c| (out[r * w + c] / facing(r, c) - 1.0).abs() < 0.35)
            })
        };
        let p = Propagation { ridge: RIDGE, ..LOOSE };
        assert!(near(&propagate(&levels, &weights, &g, &p, 60.0)));
        assert!(!near(&propagate(&levels, &weights, &g, &LOOSE, 60.0)));
    }

    #[test]
    fn above_a_planes_horizon_the_fill_is_the_mean_not_infinitely_far() {
        let (h, w) = (32, 64);
        let g = guide(h, w, |_, _| 0.5);
        // A floor's matches, all below the equator; above it the floor's plane lies behind the
        // camera (negative inverse depth), which is no depth for the walls there.
        let floor = [0.0, 0.0, 0.3];
        let mut levels = vec![0.0f32; h * w];
        let mut weights = vec![0.0f32; h * w];
        for r in 20..h {
            for c in 0..w {
                levels[r * w + c] = plane_levels(h, floor, r, c);
                weights[r * w + c] = 1.0;
            }
        }
        let out = propagate(&levels, &weights, &g, &LOOSE, 30.0);
        assert!((0..14).all(|r| (0..w).all(|c| out[r * w + c] > 0.05)), "{:?}", &out[..w]);
        assert!((20..h).all(|r| (out[r * w] - levels[r * w]).abs() < 0.01));
    }

    #[test]
    fn a_rolled_map_gives_the_rolled_result() {
        let (h, w, s) = (12, 96, 37);
        let g = guide(h, w, |r, c| hash(r * w + c, 1));
        let values: Vec<f32> = (0..h * w).map(|i| 3.0 * hash(i, 2)).collect();
        let weights: Vec<f32> = (0..h * w).map(|i| (hash(i, 3) - 0.5).max(0.0)).collect();
        let roll = |v: &[f32]| -> Vec<f32> {
            (0..h * w).map(|i| v[(i / w) * w + (i % w + w - s) % w]).collect()
        };
        let mut rolled_guide = g.clone();
        for i in 0..h * w {
            let j = (i / w) * w + (i % w + w - s) % w;
            rolled_guide.data[3 * i..3 * i + 3].copy_from_slice(&g.data[3 * j..3 * j + 3]);
        }
        // Turning the panorama turns every pixel's direction and every plane about the
        // vertical axis alike: the fits turn with them.
        let p = Propagation { sigma_space: 4.0, ridge: RIDGE, ..LOOSE };
        let a = roll(&propagate(&values, &weights, &g, &p, 25.0));
        let b = propagate(&roll(&values), &roll(&weights), &rolled_guide, &p, 25.0);
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() < 2e-3, "pixel {i}: {x} vs {y}");
        }
    }

    #[test]
    fn pixels_that_no_weight_reaches_keep_their_value() {
        let (h, w) = (8, 16);
        let g = guide(h, w, |r, c| hash(r * w + c, 4));
        let values: Vec<f32> = (0..h * w).map(|i| i as f32 / 4.0).collect();
        let p = Propagation { sigma_space: 10.0, ridge: RIDGE, ..LOOSE };
        assert_eq!(propagate(&values, &vec![0.0; h * w], &g, &p, 60.0), values);
    }

    #[test]
    fn the_solve_inverts_a_symmetric_system_and_refuses_a_singular_one() {
        let a = [[4.0, 1.0, 0.5], [1.0, 3.0, -0.25], [0.5, -0.25, 2.0]];
        let x = [0.3, -1.2, 2.5];
        let b: Vec<f64> = a.iter().map(|row| row.iter().zip(x).map(|(m, x)| m * x).sum()).collect();
        let got = solve3(a, [b[0], b[1], b[2]]).expect("regular");
        for (g, x) in got.iter().zip(x) {
            assert!((g - x).abs() < 1e-12, "{got:?}");
        }
        assert!(solve3([[1.0, 2.0, 0.0], [2.0, 4.0, 0.0], [0.0, 0.0, 1.0]], [1.0; 3]).is_none());
    }
}
