//! The matching cost: a census transform of each image and the Hamming distance between them.
//!
//! Census compares every pixel of a window with the window's centre, so it depends only on the
//! order of grey values: the two cameras' exposure, white balance and tone curves (monotonic
//! changes) leave it unchanged, which is why it carries the cost rather than colour differences.

use crate::io::color::{unit_to_u8, ColorImage};

/// Window width (columns) and height (rows); 9 x 7 less the centre is 62 bits.
pub const WINDOW_W: usize = 9;
pub const WINDOW_H: usize = 7;
/// The largest Hamming distance between two census codes.
pub const COST_MAX: u8 = (WINDOW_W * WINDOW_H - 1) as u8;

/// Rec. 601 luma in 0..=255 (rounded), row-major.
pub fn grey(img: &ColorImage) -> Vec<u8> {
    img.luma().into_iter().map(unit_to_u8).collect()
}

/// Census codes, row-major `[h][w]`: bit set where the neighbour is darker than the centre.
/// Longitude wraps around (the image is periodic); rows are clamped at the poles.
pub fn census(grey: &[u8], h: usize, w: usize) -> Vec<u64> {
    assert_eq!(grey.len(), h * w, "census input size");
    let (rx, ry) = ((WINDOW_W / 2) as isize, (WINDOW_H / 2) as isize);
    let mut out = vec![0u64; h * w];
    for r in 0..h {
        let rows: Vec<usize> = (-ry..=ry)
            .map(|dy| (r as isize + dy).clamp(0, h as isize - 1) as usize)
            .collect();
        for c in 0..w {
            let centre = grey[r * w + c];
            let mut code = 0u64;
            for (iy, &rr) in rows.iter().enumerate() {
                for dx in -rx..=rx {
                    if iy as isize == ry && dx == 0 {
                        continue;
                    }
                    let cc = (c as isize + dx).rem_euclid(w as isize) as usize;
                    code = (code << 1) | u64::from(grey[rr * w + cc] < centre);
                }
            }
            out[r * w + c] = code;
        }
    }
    out
}

/// Row-major `[h][w]` to column-major `[w][h]`, so that one column's rows are contiguous.
pub fn transpose(data: &[u64], h: usize, w: usize) -> Vec<u64> {
    let mut out = vec![0u64; h * w];
    for r in 0..h {
        for c in 0..w {
            out[c * h + r] = data[r * w + c];
        }
    }
    out
}

/// The census codes of a pair, arranged for the cost of a top row against the bottom column.
pub struct CensusPair {
    pub height: usize,
    pub width: usize,
    /// Disparity levels: level `k` matches top row `r` with bottom row `r − k`.
    pub levels: usize,
    /// Top codes, row-major.
    pub top: Vec<u64>,
    /// Bottom codes, column-major.
    pub bottom_cols: Vec<u64>,
}

impl CensusPair {
    pub fn new(top_grey: &[u8], bottom_grey: &[u8], h: usize, w: usize, levels: usize) -> Self {
        assert!(
            levels >= 1 && levels <= h,
            "disparity levels must be 1..=height"
        );
        let (top, bottom) = rayon::join(|| census(top_grey, h, w), || census(bottom_grey, h, w));
        Self {
            height: h,
            width: w,
            levels,
            top,
            bottom_cols: transpose(&bottom, h, w),
        }
    }

    /// The costs of top row `r`, `[w][levels]`: Hamming distance to bottom row `r − k`, and
    /// [`COST_MAX`] where `r − k` would lie beyond the north pole (no such match exists).
    #[inline(always)]
    pub fn row_costs(&self, r: usize, cols: std::ops::Range<usize>, out: &mut [u8]) {
        let (h, d) = (self.height, self.levels);
        let reach = d.min(r + 1);
        for (c, costs) in cols.zip(out.chunks_exact_mut(d)) {
            let t = self.top[r * self.width + c];
            let column = &self.bottom_cols[c * h..(c + 1) * h];
            // Levels 0..reach read rows r, r − 1, …: the column backwards from r.
            let below = &column[r + 1 - reach..=r];
            for (cost, &b) in costs[..reach].iter_mut().zip(below.iter().rev()) {
                *cost = (t ^ b).count_ones() as u8;
            }
            costs[reach..].fill(COST_MAX);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn census_ignores_monotonic_changes_and_wraps() {
        let (h, w) = (9, 16);
        let g: Vec<u8> = (0..h * w)
            .map(|i| ((i * 37 + i / 5 * 11) % 200) as u8)
            .collect();
        let brighter: Vec<u8> = g.iter().map(|&v| (v as u32 * 5 / 4 + 5) as u8).collect();
        assert_eq!(census(&g, h, w), census(&brighter, h, w));
        // Rolling the image by a few columns rolls its codes, across the seam too.
        let s = 5;
        let rolled: Vec<u8> = (0..h * w)
            .map(|i| g[(i / w) * w + (i % w + w - s) % w])
            .collect();
        let (a, b) = (census(&g, h, w), census(&rolled, h, w));
        for r in 0..h {
            for c in 0..w {
                assert_eq!(b[r * w + (c + s) % w], a[r * w + c]);
            }
        }
    }

    #[test]
    fn row_costs_are_hamming_distances_to_the_rows_above() {
        let (h, w, d) = (6, 4, 4);
        let g: Vec<u8> = (0..h * w).map(|i| (i * 53 % 251) as u8).collect();
        let g2: Vec<u8> = (0..h * w).map(|i| (i * 91 % 247) as u8).collect();
        let pair = CensusPair::new(&g, &g2, h, w, d);
        let bottom = census(&g2, h, w);
        for r in 0..h {
            let mut out = vec![0u8; w * d];
            pair.row_costs(r, 0..w, &mut out);
            for c in 0..w {
                for k in 0..d {
                    let expect = if k <= r {
                        (pair.top[r * w + c] ^ bottom[(r - k) * w + c]).count_ones() as u8
                    } else {
                        COST_MAX
                    };
                    assert_eq!(out[c * d + k], expect, "r {r} c {c} k {k}");
                }
            }
        }
    }
}
