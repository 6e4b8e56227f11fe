//! Matches between the top and the bottom image of a rig, as bearing vectors: corners of the top
//! image spread evenly over the sphere, each found in the bottom image by normalised
//! cross-correlation of patches sampled with the equirectangular stretch undone (`1/cos lat`
//! columns per row), searched along its column (the disparity) and a little to the side (the rig
//! error), with a sub-pixel peak.
//!
//! Corners are picked per cell of an equal-area grid rather than by a feature crate's detector:
//! the rotation is only as well determined as the spread of the matches over latitude, and
//! detectors on the equirectangular plane crowd the stretched polar rows.

use crate::geometry::Equirect;
use glam::{DMat3, DVec3};
use rayon::prelude::*;

use super::estimate::Bearing;
use super::reproject::Reprojection;

/// A grey image, row-major.
#[derive(Debug, Clone)]
pub struct Grey {
    pub height: usize,
    pub width: usize,
    pub data: Vec<f32>,
}

impl Grey {
    #[inline]
    fn at(&self, r: usize, c: usize) -> f32 {
        self.data[r * self.width + c]
    }

    /// Linear along the row (wrapping), exact in rows.
    #[inline]
    fn along(&self, r: usize, x: f32) -> f32 {
        let w = self.width as i64;
        let x0 = x.floor();
        let f = x - x0;
        let x0 = x0 as i64;
        let row = &self.data[r * self.width..(r + 1) * self.width];
        let a = row[x0.rem_euclid(w) as usize];
        let b = row[(x0 + 1).rem_euclid(w) as usize];
        a + (b - a) * f
    }

    pub fn rotated(&self, rotation: DMat3) -> Grey {
        let map = Reprojection::new(rotation, self.height, self.width);
        Grey { height: self.height, width: self.width, data: map.scalar(&self.data) }
    }
}

/// How matches are searched.
#[derive(Debug, Clone, Copy)]
pub struct MatchParams {
    /// Largest disparity searched, degrees.
    pub max_disparity_deg: f64,
    /// Sideways search at the equator, degrees of longitude; it grows with `tan |lat|` (a tilt
    /// moves longitudes by about tilt·tan lat).
    pub lateral_deg: f64,
    /// Patch half-size, pixels (the patch is `2r + 1` square).
    pub radius: usize,
    /// Smallest normalised cross-correlation of a kept match.
    pub min_zncc: f32,
    /// A kept match beats every candidate three or more columns to its side by this much.
    pub min_margin: f32,
    /// Side of the corner grid's cells, degrees.
    pub cell_deg: f64,
    /// Corners are taken from latitudes `−max_lat .. max_lat − 10°` of the top image (its matches
    /// lie higher in the bottom one).
    pub max_lat_deg: f64,
}

impl Default for MatchParams {
    fn default() -> Self {
        Self {
            max_disparity_deg: 68.0,
            lateral_deg: 1.5,
            radius: 5,
            min_zncc: 0.85,
            min_margin: 0.05,
            cell_deg: 5.0,
            max_lat_deg: 75.0,
        }
    }
}

/// The bottom image's best circular shift against the top's, from column profiles (a column
/// holds the same scene points in both views of an ideal rig, whatever their depth).
#[derive(Debug, Clone, Copy)]
pub struct YawGuess {
    /// The turn `ψ` of a bottom-to-top rotation `Rz(ψ)`, radians.
    pub yaw: f64,
    /// Correlation of the profiles at that shift (−1..1).
    pub score: f64,
    /// The best correlation with the bottom image mirrored left-right.
    pub mirrored_score: f64,
}

/// Per column: the mean luma and the mean absolute horizontal gradient over `|lat| < 70°`,
/// each standardised.
fn column_profile(g: &Grey) -> Vec<f64> {
    let eq = Equirect::new(g.height, g.width);
    let rows: Vec<usize> = (0..g.height).filter(|&r| eq.lat_deg(r as f64).abs() < 70.0).collect();
    let w = g.width;
    let mut mean = vec![0f64; w];
    let mut grad = vec![0f64; w];
    for &r in &rows {
        for c in 0..w {
            mean[c] += g.at(r, c) as f64;
            grad[c] += (g.at(r, (c + 1) % w) - g.at(r, (c + w - 1) % w)).abs() as f64;
        }
    }
    let standardise = |v: &mut Vec<f64>| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let s = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt().max(1e-12);
        v.iter_mut().for_each(|x| *x = (*x - m) / s);
    };
    standardise(&mut mean);
    standardise(&mut grad);
    mean.into_iter().zip(grad).flat_map(|(a, b)| [a, b]).collect()
}

/// Best circular correlation of two interleaved profiles (two values per column) and its
/// sub-column shift `s`: `a[c] ≈ b[c + s]`.
fn best_shift(a: &[f64], b: &[f64]) -> (f64, f64) {
    let w = a.len() / 2;
    let corr: Vec<f64> = (0..w)
        .into_par_iter()
        .map(|s| {
            let mut sum = 0.0;
            for c in 0..w {
                let j = (c + s) % w;
                sum += a[2 * c] * b[2 * j] + a[2 * c + 1] * b[2 * j + 1];
            }
            sum / (2 * w) as f64
        })
        .collect();
    let (best, &score) = corr.iter().enumerate().max_by(|x, y| x.1.total_cmp(y.1)).expect("columns");
    let (l, r) = (corr[(best + w - 1) % w], corr[(best + 1) % w]);
    let denom = l - 2.0 * score + r;
    let frac = if denom < 0.0 { (0.5 * (l - r) / denom).clamp(-0.5, 0.5) } else { 0.0 };
    (best as f64 + frac, score)
}

pub fn guess_yaw(top: &Grey, bottom: &Grey) -> YawGuess {
    let a = column_profile(top);
    let b = column_profile(bottom);
    let (shift, score) = best_shift(&a, &b);
    let w = top.width;
    let mirrored: Vec<f64> = (0..w).rev().flat_map(|c| [b[2 * c], b[2 * c + 1]]).collect();
    let (_, mirrored_score) = best_shift(&a, &mirrored);
    // Content at bottom column c + s shows at top column c: lon_top = lon_bottom − ψ.
    let yaw = shift * 2.0 * std::f64::consts::PI / w as f64;
    YawGuess { yaw, score, mirrored_score }
}

/// Corners of the top image: per cell of an equal-area grid, the pixel with the largest smaller
/// eigenvalue of the 5x5 structure tensor (Shi-Tomasi), when it is textured at all.
pub fn corners(g: &Grey, p: &MatchParams) -> Vec<(usize, usize)> {
    let (h, w) = (g.height, g.width);
    let eq = Equirect::new(h, w);
    let lat_lo = -p.max_lat_deg;
    let lat_hi = p.max_lat_deg - 10.0;
    let row_range: Vec<usize> = (0..h)
        .filter(|&r| (lat_lo..=lat_hi).contains(&eq.lat_deg(r as f64)))
        .filter(|&r| r >= 3 && r + 3 < h)
        .collect();
    let score = |r: usize, c: usize| -> f32 {
        let (mut a, mut b, mut d) = (0f32, 0f32, 0f32);
        for dr in -2i64..=2 {
            let rr = (r as i64 + dr) as usize;
            for dc in -2i64..=2 {
                let cc = (c as i64 + dc).rem_euclid(w as i64) as usize;
                let gx = g.at(rr, (cc + 1) % w) - g.at(rr, (cc + w - 1) % w);
                let gy = g.at(rr + 1, cc) - g.at(rr - 1, cc);
                a += gx * gx;
                b += gx * gy;
                d += gy * gy;
            }
        }
        (a + d) / 2.0 - (((a - d) / 2.0).powi(2) + b * b).sqrt()
    };
    let band_rows = (p.cell_deg * h as f64 / 180.0).round().max(1.0) as usize;
    let bands: Vec<&[usize]> = row_range.chunks(band_rows).collect();
    bands
        .par_iter()
        .flat_map_iter(|rows| {
            let lat = eq.lat_deg(rows[rows.len() / 2] as f64).to_radians();
            let cells = ((360.0 * lat.cos() / p.cell_deg).round() as usize).max(1);
            (0..cells).filter_map(move |k| {
                let (c0, c1) = (k * w / cells, (k + 1) * w / cells);
                let mut best = (0f32, 0usize, 0usize);
                for &r in rows.iter() {
                    for c in c0..c1 {
                        let s = score(r, c);
                        if s > best.0 {
                            best = (s, r, c);
                        }
                    }
                }
                // Below this the patch is flat to the 8-bit quantisation and noise.
                (best.0 > 1e-3).then_some((best.1, best.2))
            })
        })
        .collect()
}

/// A patch around (row, col) with `stretch` columns per row step, standardised (zero mean,
/// unit norm); `None` when flat.
fn patch(g: &Grey, row: usize, col: f32, stretch: f32, k: usize, out: &mut Vec<f32>) -> Option<()> {
    out.clear();
    for v in 0..2 * k + 1 {
        let r = row + v - k;
        for u in 0..2 * k + 1 {
            out.push(g.along(r, col + (u as f32 - k as f32) * stretch));
        }
    }
    let n = out.len() as f32;
    let mean = out.iter().sum::<f32>() / n;
    out.iter_mut().for_each(|x| *x -= mean);
    let norm = out.iter().map(|x| x * x).sum::<f32>().sqrt();
    if norm < 0.02 * n.sqrt() {
        return None;
    }
    out.iter_mut().for_each(|x| *x /= norm);
    Some(())
}

fn stretch_of(eq: &Equirect, row: usize) -> f32 {
    (1.0 / eq.lat_deg(row as f64).to_radians().cos()) as f32
}

/// Vertex of the parabola through (−1, l), (0, m), (1, r), in [−0.5, 0.5].
fn vertex(l: f32, m: f32, r: f32) -> f32 {
    let d = l - 2.0 * m + r;
    if d < 0.0 {
        (0.5 * (l - r) / d).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// Finds each top corner in `bottom` (a bottom image already turned by `bottom_to_top`, so that its
/// longitudes nearly agree with the top's); `lateral_cols` overrides the sideways search with a
/// fixed number of columns. Bearings come back in the original bottom camera's frame.
pub fn match_corners(
    top: &Grey,
    bottom: &Grey,
    bottom_to_top: DMat3,
    corners: &[(usize, usize)],
    p: &MatchParams,
    lateral_cols: Option<usize>,
) -> Vec<Bearing> {
    let (h, w) = (top.height, top.width);
    let eq = Equirect::new(h, w);
    let k = p.radius;
    let px_per_deg = h as f64 / 180.0;
    let back = bottom_to_top.transpose();
    let highest_row = ((90.0 - 80.0) * px_per_deg).ceil() as usize;
    corners
        .par_iter()
        .map_init(
            || (Vec::new(), Vec::new()),
            |(a, b), &(rt, ct)| {
                patch(top, rt, ct as f32, stretch_of(&eq, rt), k, a)?;
                let lat = eq.lat_deg(rt as f64).to_radians();
                let lateral = lateral_cols.unwrap_or_else(|| {
                    let deg = p.lateral_deg * (1.0 + lat.tan().abs());
                    (deg * w as f64 / 360.0).ceil() as usize
                }) as i64;
                let rows_up = (p.max_disparity_deg * px_per_deg).ceil() as usize;
                let rows_down = (1.0 * px_per_deg).ceil() as usize + 1;
                let first = rt.saturating_sub(rows_up).max(highest_row).max(k);
                let last = (rt + rows_down).min(h - 1 - k);
                if first > last {
                    return None;
                }
                let cols = (2 * lateral + 1) as usize;
                let mut grid = vec![f32::NEG_INFINITY; (last - first + 1) * cols];
                for rb in first..=last {
                    let s = stretch_of(&eq, rb);
                    for (j, e) in (-lateral..=lateral).enumerate() {
                        if patch(bottom, rb, ct as f32 + e as f32, s, k, b).is_some() {
                            grid[(rb - first) * cols + j] = a.iter().zip(b.iter()).map(|(x, y)| x * y).sum();
                        }
                    }
                }
                let (best, &score) = grid.iter().enumerate().max_by(|x, y| x.1.total_cmp(y.1))?;
                if score < p.min_zncc {
                    return None;
                }
                let (bi, bj) = (best / cols, best % cols);
                let rival = grid
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| (i % cols).abs_diff(bj) >= 3)
                    .map(|(_, &v)| v)
                    .fold(f32::NEG_INFINITY, f32::max);
                if rival > score - p.min_margin {
                    return None;
                }
                let at = |i: usize, j: usize| grid[i * cols + j];
                let dy = if bi > 0 && bi + 1 < grid.len() / cols {
                    vertex(at(bi - 1, bj), score, at(bi + 1, bj))
                } else {
                    0.0
                };
                let dx = if bj > 0 && bj + 1 < cols { vertex(at(bi, bj - 1), score, at(bi, bj + 1)) } else { 0.0 };
                let rb = (first + bi) as f64 + dy as f64;
                let cb = ct as f64 + (bj as i64 - lateral) as f64 + dx as f64;
                let ray: DVec3 = eq.ray_at(rb, cb);
                Some(Bearing { top: eq.ray(rt, ct), bottom: back * ray })
            },
        )
        .flatten()
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Luma of a smooth random-looking field on the sphere.
    fn field(d: DVec3) -> f32 {
        let mut v = 0.5;
        for (i, f) in [(1.0, 3.1), (2.0, 5.3), (3.0, 7.7), (4.0, 11.3)] {
            let dir = DVec3::new((i * 1.3f64).sin(), (i * 2.1f64).cos(), (i * 0.7f64).sin()).normalize();
            v += 0.1 * (f * d.dot(dir) + i).sin();
        }
        v as f32
    }

    fn render(h: usize, w: usize, to_world: DMat3) -> Grey {
        let eq = Equirect::new(h, w);
        let data = (0..h * w).map(|i| field(to_world * eq.ray(i / w, i % w))).collect();
        Grey { height: h, width: w, data }
    }

    #[test]
    fn yaw_from_profiles_and_mirror_detection() {
        let (h, w) = (64, 128);
        let top = render(h, w, DMat3::IDENTITY);
        let psi = 0.9f64;
        // Bottom rays turned into the top frame by Rz(ψ).
        let bottom = render(h, w, DMat3::from_rotation_z(psi));
        let g = guess_yaw(&top, &bottom);
        assert!((g.yaw - psi).abs() < 0.01, "yaw {} vs {psi}", g.yaw);
        assert!(g.score > 0.95 && g.mirrored_score < g.score);
        let mut mirrored = bottom.clone();
        for r in 0..h {
            mirrored.data[r * w..(r + 1) * w].reverse();
        }
        let m = guess_yaw(&top, &mirrored);
        assert!(m.mirrored_score > m.score + 0.2, "{m:?}");
    }

    #[test]
    fn corners_spread_over_latitudes_and_match_exactly_on_one_camera() {
        let (h, w) = (128, 256);
        let top = render(h, w, DMat3::IDENTITY);
        let p = MatchParams::default();
        let cs = corners(&top, &p);
        assert!(cs.len() > 300, "{} corners", cs.len());
        let eq = Equirect::new(h, w);
        let lats: Vec<f64> = cs.iter().map(|&(r, _)| eq.lat_deg(r as f64)).collect();
        assert!(lats.iter().any(|&l| l > 50.0) && lats.iter().any(|&l| l < -50.0));
        // The same image as the bottom one: every match is at zero offset.
        let m = match_corners(&top, &top, DMat3::IDENTITY, &cs, &p, None);
        assert!(m.len() > cs.len() / 2, "{} of {} matched", m.len(), cs.len());
        // The sub-pixel peak of a finite patch is not exactly symmetric: within a tenth of a
        // pixel on median, a third at worst.
        let pixel = std::f64::consts::PI / h as f64;
        let mut err: Vec<f64> = m.iter().map(|b| b.top.angle_between(b.bottom) / pixel).collect();
        err.sort_by(f64::total_cmp);
        assert!(err[err.len() / 2] < 0.1 && err[err.len() - 1] < 0.35, "median {} max {}", err[err.len() / 2], err[err.len() - 1]);
    }
}
