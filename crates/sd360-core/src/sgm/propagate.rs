//! Edge-aware propagation of the confident matches into the rest of the map: a normalised
//! convolution (Knutsson & Westin 1993) with the domain transform's recursive filter (Gastal &
//! Oliveira 2011) guided by the top image's colours.
//!
//! Where census has nothing to match (plain walls, floors, ceilings) semi-global matching
//! leaves guesses; the nearest confident pixels on the same surface know better. The filter
//! spreads each pixel's disparity, weighted by its confidence, along the image with a reach that
//! shrinks at every colour edge, and divides by the spread of the weights: confident values
//! travel far across a plain wall but not onto the door beside it. Both passes are recursive,
//! so the cost does not depend on the reach. Rows wrap at the seam; on the sphere a pixel of
//! latitude φ is `cos φ` as wide as one at the equator, so the horizontal passes count their
//! spatial steps in that width and a confident pixel near a pole reaches as far in angle as one
//! at the equator.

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
}

/// Pass pairs of the domain transform.
pub const ITERATIONS: usize = 3;

/// `values` smoothed with weights `weights` (0 = no information), guided by `guide`'s colours.
/// Pixels that receive no weight at all keep their value.
pub fn propagate(
    values: &[f32],
    weights: &[f32],
    guide: &ColorImage,
    p: &Propagation,
) -> Vec<f32> {
    let (h, w) = (guide.height, guide.width);
    assert_eq!(values.len(), h * w, "propagate: values size");
    assert_eq!(weights.len(), h * w, "propagate: weights size");
    let ratio = p.sigma_space / p.sigma_color;
    let diff = |i: usize, j: usize| -> f32 {
        let (a, b) = (&guide.data[3 * i..3 * i + 3], &guide.data[3 * j..3 * j + 3]);
        255.0 * ((a[0] - b[0]).abs() + (a[1] - b[1]).abs() + (a[2] - b[2]).abs())
    };
    // Domain distances to the previous pixel of the row (wrapping) and of the column.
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
    let mut num: Vec<f32> = values.iter().zip(weights).map(|(v, k)| v * k).collect();
    let mut den = weights.to_vec();
    let n = p.iterations.max(1);
    for it in 0..n {
        // Each pass pair's sigma, so that the passes together have variance sigma_space².
        let sigma = p.sigma_space * 3f32.sqrt() * 2f32.powi((n - it - 1) as i32)
            / (4f32.powi(n as i32) - 1.0).sqrt();
        let a = (-(2f32.sqrt()) / sigma).exp();
        rows_pass(&mut num, &mut den, &across, a, w);
        columns_pass(&mut num, &mut den, &down, a, h, w);
    }
    values
        .iter()
        .zip(num.iter().zip(&den))
        .map(|(&v, (&s, &k))| if k > 1e-12 { s / k } else { v })
        .collect()
}

/// The recursive filter along each row, forward then backward, one extra lap first so that
/// the seam is not a start: after a lap the entry point has decayed by `a^(W)`.
fn rows_pass(num: &mut [f32], den: &mut [f32], dist: &[f32], a: f32, w: usize) {
    num.par_chunks_mut(w)
        .zip(den.par_chunks_mut(w))
        .zip(dist.par_chunks(w))
        .for_each(|((nr, dr), dist)| {
            let weight: Vec<f32> = dist.iter().map(|&d| a.powf(d)).collect();
            // Forward: the step c−1 → c carries the weight of c; backward, c+1 → c that of c+1.
            wrapping_lap(nr, dr, 0..w, |c| weight[c]);
            wrapping_lap(nr, dr, (0..w).rev(), |c| weight[(c + 1) % w]);
        });
}

/// `y_c = x_c + k(c)·(y_prev − x_c)` over the columns in `order`, twice round the row (the first
/// lap only warms the state up), starting from the value before the first column.
fn wrapping_lap(
    nr: &mut [f32],
    dr: &mut [f32],
    order: impl Iterator<Item = usize> + Clone,
    k: impl Fn(usize) -> f32,
) {
    let before = order.clone().last().expect("a row has columns");
    let (mut yn, mut yd) = (nr[before], dr[before]);
    for lap in 0..2 {
        for c in order.clone() {
            let (kc, xn, xd) = (k(c), nr[c], dr[c]);
            yn = xn + kc * (yn - xn);
            yd = xd + kc * (yd - xd);
            if lap == 1 {
                nr[c] = yn;
                dr[c] = yd;
            }
        }
    }
}

/// The recursive filter down each column and back up (no wrap: the poles end the columns).
fn columns_pass(num: &mut [f32], den: &mut [f32], dist: &[f32], a: f32, h: usize, w: usize) {
    let weight: Vec<f32> = dist.iter().map(|&d| a.powf(d)).collect();
    // Rows in sequence, columns as the vector: each row reads the one before it.
    for r in 1..h {
        let (above, here) = num.split_at_mut(r * w);
        let (above_d, here_d) = den.split_at_mut(r * w);
        let (pn, pd) = (&above[(r - 1) * w..], &above_d[(r - 1) * w..]);
        for c in 0..w {
            let k = weight[r * w + c];
            here[c] += k * (pn[c] - here[c]);
            here_d[c] += k * (pd[c] - here_d[c]);
        }
    }
    for r in (0..h - 1).rev() {
        let (here, below) = num.split_at_mut((r + 1) * w);
        let (here_d, below_d) = den.split_at_mut((r + 1) * w);
        let (row, row_d) = (&mut here[r * w..], &mut here_d[r * w..]);
        for c in 0..w {
            let k = weight[(r + 1) * w + c];
            row[c] += k * (below[c] - row[c]);
            row_d[c] += k * (below_d[c] - row_d[c]);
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

    #[test]
    fn confident_values_fill_their_surface_and_stop_at_its_edge() {
        let (h, w) = (16, 64);
        // Two surfaces: columns 0..32 dark, 32..64 bright (the seam is an edge too).
        let two = guide(h, w, |_, c| if c < 32 { 0.2 } else { 0.8 });
        let mut values = vec![100.0f32; h * w];
        let mut weights = vec![0.0f32; h * w];
        for (i, (v, k)) in values.iter_mut().zip(&mut weights).enumerate() {
            let (r, c) = (i / w, i % w);
            // A few confident pixels on each surface; guesses of 100 everywhere else.
            if r % 5 == 2 && c % 9 == 4 {
                *v = if c < 32 { 5.0 } else { 9.0 };
                *k = 1.0;
            }
        }
        let p = Propagation { sigma_space: 20.0, sigma_color: 40.0, iterations: ITERATIONS };
        let out = propagate(&values, &weights, &two, &p);
        for (i, &o) in out.iter().enumerate() {
            let expect = if i % w < 32 { 5.0 } else { 9.0 };
            assert!((o - expect).abs() < 1e-3, "pixel {i}: {o} for {expect}");
        }
        // Without the edge the two surfaces' values mix: the edge is what kept them apart.
        let flat = guide(h, w, |_, _| 0.5);
        let mixed = propagate(&values, &weights, &flat, &p);
        assert!(mixed.iter().all(|o| (5.2..8.8).contains(o)), "{mixed:?}");
    }

    #[test]
    fn a_rolled_map_gives_the_rolled_result() {
        let (h, w, s) = (12, 96, 37);
        let g = guide(h, w, |r, c| hash(r * w + c, 1));
        let values: Vec<f32> = (0..h * w).map(|i| 20.0 * hash(i, 2)).collect();
        let weights: Vec<f32> = (0..h * w).map(|i| (hash(i, 3) - 0.5).max(0.0)).collect();
        let roll = |v: &[f32]| -> Vec<f32> {
            (0..h * w).map(|i| v[(i / w) * w + (i % w + w - s) % w]).collect()
        };
        let mut rolled_guide = g.clone();
        for i in 0..h * w {
            let j = (i / w) * w + (i % w + w - s) % w;
            rolled_guide.data[3 * i..3 * i + 3].copy_from_slice(&g.data[3 * j..3 * j + 3]);
        }
        let p = Propagation { sigma_space: 4.0, sigma_color: 40.0, iterations: ITERATIONS };
        let a = roll(&propagate(&values, &weights, &g, &p));
        let b = propagate(&roll(&values), &roll(&weights), &rolled_guide, &p);
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            assert!((x - y).abs() < 1e-4, "pixel {i}: {x} vs {y}");
        }
        // The result is a weighted mean: within the range of the weighted values.
        let (lo, hi) = (0.0, 20.0);
        assert!(a.iter().all(|v| (lo..=hi).contains(v)));
    }

    #[test]
    fn pixels_that_no_weight_reaches_keep_their_value() {
        let (h, w) = (8, 16);
        let g = guide(h, w, |r, c| hash(r * w + c, 4));
        let values: Vec<f32> = (0..h * w).map(|i| i as f32).collect();
        let p = Propagation { sigma_space: 10.0, sigma_color: 40.0, iterations: ITERATIONS };
        assert_eq!(propagate(&values, &vec![0.0; h * w], &g, &p), values);
        // Uniform weights on a constant map leave it constant.
        let constant = vec![3.25f32; h * w];
        let out = propagate(&constant, &vec![1.0; h * w], &g, &p);
        assert!(out.iter().all(|v| (v - 3.25).abs() < 1e-5), "{out:?}");
    }
}
