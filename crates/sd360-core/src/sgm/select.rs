//! From the aggregated costs to a disparity per pixel: the best level of each top pixel with a
//! sub-level (equiangular) fit on the costs, the margin to the next-best level, and the best level of each bottom pixel
//! (the bottom view matched against the top one, read from the same sums along the diagonal
//! `S(r_b + k, c, k)`) for the consistency check.

use rayon::prelude::*;

/// Row-major `[h][w]` results.
#[derive(Debug, Clone)]
pub struct Selection {
    pub height: usize,
    pub width: usize,
    /// Best level of each top pixel, with the sub-level fit's offset (levels, ≥ 0).
    pub top: Vec<f32>,
    /// Integer best level of each top pixel.
    pub top_level: Vec<u16>,
    /// `(S₂ − S₁) / S₂`: how much the best level beats the best one at least two levels away.
    pub margin: Vec<f32>,
    /// Integer best level of each bottom pixel (`u16::MAX` where no top pixel reaches it).
    pub bottom_level: Vec<u16>,
}

/// `acc` is `S`, row-major `[h][w][levels]`; level `k` of top row `r` exists for `k ≤ r`.
pub fn select(acc: &[u16], h: usize, w: usize, levels: usize) -> Selection {
    let d = levels;
    assert_eq!(acc.len(), h * w * d, "select: volume size");
    let chunk = (w / (4 * rayon::current_num_threads())).max(8).min(w);
    let starts: Vec<usize> = (0..w).step_by(chunk).collect();
    // Column runs in parallel: the bottom view of a column only reads that column.
    let parts: Vec<_> = starts
        .par_iter()
        .map(|&c0| {
            let c1 = (c0 + chunk).min(w);
            let n = c1 - c0;
            let mut top = vec![0f32; h * n];
            let mut top_level = vec![0u16; h * n];
            let mut margin = vec![0f32; h * n];
            let mut bottom_best = vec![(u16::MAX, u16::MAX); h * n];
            for r in 0..h {
                let reach = d.min(r + 1);
                for (i, c) in (c0..c1).enumerate() {
                    let s = &acc[(r * w + c) * d..][..reach];
                    let (mut k1, mut s1) = (0usize, u16::MAX);
                    for (k, &v) in s.iter().enumerate() {
                        if v < s1 {
                            (k1, s1) = (k, v);
                        }
                        let b = &mut bottom_best[(r - k) * n + i];
                        if v < b.0 {
                            *b = (v, k as u16);
                        }
                    }
                    let s2 = s
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| k.abs_diff(k1) >= 2)
                        .map(|(_, &v)| v)
                        .min()
                        .unwrap_or(s1);
                    let offset = if k1 >= 1 && k1 + 1 < reach {
                        // The equiangular (V) fit: census costs grow linearly away from the
                        // match, where a parabola pulls the result toward whole levels.
                        let (a, b, c) = (s[k1 - 1] as f32, s1 as f32, s[k1 + 1] as f32);
                        let rise = a.max(c) - b;
                        if rise > 0.0 {
                            ((a - c) / (2.0 * rise)).clamp(-0.5, 0.5)
                        } else {
                            0.0
                        }
                    } else {
                        0.0
                    };
                    top[r * n + i] = k1 as f32 + offset;
                    top_level[r * n + i] = k1 as u16;
                    margin[r * n + i] = if s2 > 0 {
                        (s2 - s1) as f32 / s2 as f32
                    } else {
                        0.0
                    };
                }
            }
            (c0, n, top, top_level, margin, bottom_best)
        })
        .collect();
    let mut out = Selection {
        height: h,
        width: w,
        top: vec![0.0; h * w],
        top_level: vec![0; h * w],
        margin: vec![0.0; h * w],
        bottom_level: vec![u16::MAX; h * w],
    };
    for (c0, n, top, top_level, margin, bottom) in parts {
        for r in 0..h {
            let (dst, src) = (r * w + c0..r * w + c0 + n, r * n..(r + 1) * n);
            out.top[dst.clone()].copy_from_slice(&top[src.clone()]);
            out.top_level[dst.clone()].copy_from_slice(&top_level[src.clone()]);
            out.margin[dst.clone()].copy_from_slice(&margin[src.clone()]);
            for (o, b) in out.bottom_level[dst].iter_mut().zip(&bottom[src]) {
                *o = b.1;
            }
        }
    }
    out
}

impl Selection {
    /// The consistency check of each top pixel: valid where the bottom pixel it matches matches
    /// back to it within `tolerance` levels; occluded where that bottom pixel matches a nearer
    /// surface (a larger level: the point is hidden from the bottom camera); mismatched otherwise.
    pub fn status(&self, tolerance: u16) -> Vec<super::filter::Status> {
        use super::filter::Status;
        let w = self.width;
        (0..self.height * w)
            .map(|i| {
                let (r, c) = (i / w, i % w);
                let k = self.top_level[i];
                let back = self.bottom_level[(r - k as usize) * w + c];
                if back == u16::MAX {
                    Status::Mismatched
                } else if back.abs_diff(k) <= tolerance {
                    Status::Valid
                } else if back > k {
                    Status::Occluded
                } else {
                    Status::Mismatched
                }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_levels_sub_level_fit_and_the_bottom_view() {
        // 3 rows, 1 column, 3 levels; row 2's costs have a minimum between levels 1 and 2.
        let acc: Vec<u16> = vec![5, 0, 0, 9, 3, 0, 40, 10, 20];
        let s = select(&acc, 3, 1, 3);
        assert_eq!(s.top_level, vec![0, 1, 1]);
        // V through (0, 40), (1, 10), (2, 20), slopes ±30: vertex at 1 + 20/60.
        assert!((s.top[2] - (1.0 + 1.0 / 3.0)).abs() < 1e-6, "{:?}", s.top);
        assert_eq!(
            s.margin[2], 0.0,
            "no level is two away from level 1 within reach 3"
        );
        // Bottom row 0 is reached by (0,0)=5, (1,1)=3, (2,2)=20 → level 1.
        assert_eq!(s.bottom_level[0], 1);
        // Bottom row 1: (1,0)=9, (2,1)=10 → level 0.
        assert_eq!(s.bottom_level[1], 0);
        use crate::sgm::filter::Status::{Mismatched, Occluded, Valid};
        // Row 0's bottom match prefers level 1 (nearer): occluded; row 2's prefers 0: mismatched.
        assert_eq!(s.status(0), vec![Occluded, Valid, Mismatched]);
        assert_eq!(s.status(1), vec![Valid, Valid, Valid]);
    }
}
