//! The photometric check of SPEC section 5, for pairs without ground truth: the bottom image
//! warped into the top view by a disparity map (top row `r` reads bottom row `r − d·H/180`,
//! linear between rows, per column), its grey L1 error against the top image over the rows left
//! after cropping 5 % at each pole, divided by the same error at zero disparity. 1.0 explains
//! nothing; lower is better. It rewards photometric fitting too, so it is a sanity check next to
//! pictures, never a target alone.

use crate::error::{Error, Result};
use crate::eval::metrics::crop_rows;
use crate::io::color::ColorImage;
use crate::map::ScalarMap;

/// Mean grey L1 error of the warped bottom image, over the cropped rows, for the disparity
/// `disparity(r, c)` in degrees.
fn warp_error(
    top: &[f32],
    bottom: &[f32],
    h: usize,
    w: usize,
    disparity: impl Fn(usize, usize) -> f32,
) -> f64 {
    let crop = crop_rows(h);
    let rows_per_degree = h as f32 / 180.0;
    let (mut sum, mut n) = (0f64, 0usize);
    for r in crop..h - crop {
        for c in 0..w {
            let y = (r as f32 - disparity(r, c) * rows_per_degree).clamp(0.0, (h - 1) as f32);
            let (y0, f) = (y.floor() as usize, y - y.floor());
            let y1 = (y0 + 1).min(h - 1);
            let b = bottom[y0 * w + c] * (1.0 - f) + bottom[y1 * w + c] * f;
            sum += (top[r * w + c] - b).abs() as f64;
            n += 1;
        }
    }
    sum / n.max(1) as f64
}

/// The pair's figures for one disparity map.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Photometric {
    /// Error with the map over error at zero disparity.
    pub ratio: f64,
    /// The best constant disparity (degrees, in steps of 1/3° up to 68°) and its ratio: what a
    /// map must beat to show any structure.
    pub best_constant_deg: f64,
    pub best_constant_ratio: f64,
}

/// The photometric ratio of `disparity` for the pair, and the best constant disparity's.
pub fn check(top: &ColorImage, bottom: &ColorImage, disparity: &ScalarMap) -> Result<Photometric> {
    let (h, w) = (top.height, top.width);
    if (bottom.height, bottom.width) != (h, w) || (disparity.height, disparity.width) != (h, w) {
        return Err(Error::Invalid(format!(
            "photometric check: top {}x{}, bottom {}x{} and disparity {}x{} must be one size",
            w, h, bottom.width, bottom.height, disparity.width, disparity.height
        )));
    }
    if h < 8 {
        return Err(Error::Invalid(
            "photometric check: fewer than 8 rows".into(),
        ));
    }
    let (t, b) = (top.luma(), bottom.luma());
    let zero = warp_error(&t, &b, h, w, |_, _| 0.0);
    if zero <= 0.0 {
        return Err(Error::Invalid(
            "photometric check: the two images are identical".into(),
        ));
    }
    let ratio = warp_error(&t, &b, h, w, |r, c| disparity.data[r * w + c]) / zero;
    let (mut best_deg, mut best) = (0.0, 1.0);
    for i in 1..=204 {
        let d = i as f32 / 3.0;
        let e = warp_error(&t, &b, h, w, |_, _| d) / zero;
        if e < best {
            (best_deg, best) = (d as f64, e);
        }
    }
    Ok(Photometric {
        ratio,
        best_constant_deg: best_deg,
        best_constant_ratio: best,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_right_constant_disparity_explains_a_shifted_pair() {
        // Bottom row r − 3 holds what top row r sees: a disparity of 3 rows = 3·180/H degrees.
        let (h, w) = (60, 120);
        let tex = |r: usize, c: usize| {
            ((r * 7 + c * 3) % 11) as f32 / 11.0 + ((r / 4 + c / 5) % 2) as f32 * 0.3
        };
        let mut top = Vec::new();
        let mut bottom = Vec::new();
        for r in 0..h {
            for c in 0..w {
                let v = tex(r, c);
                top.extend([v, v, v]);
                let u = tex((r + 3).min(h - 1), c);
                bottom.extend([u, u, u]);
            }
        }
        let top = ColorImage {
            height: h,
            width: w,
            data: top,
        };
        let bottom = ColorImage {
            height: h,
            width: w,
            data: bottom,
        };
        let d = 3.0 * 180.0 / h as f32;
        let right = ScalarMap::new(h, w, vec![d; h * w]);
        let p = check(&top, &bottom, &right).unwrap();
        assert!(p.ratio < 1e-6, "{p:?}");
        assert!(
            (p.best_constant_deg - d as f64).abs() < 1e-6 && p.best_constant_ratio < 1e-6,
            "{p:?}"
        );
        let none = ScalarMap::new(h, w, vec![0.0; h * w]);
        assert!((check(&top, &bottom, &none).unwrap().ratio - 1.0).abs() < 1e-12);
    }
}
