//! The paper's Table I metrics (SPEC section 5), computed exactly as
//! `python-export/sd360_torch/metrics.py` does, so that `sd360 eval` and the trainer's validation
//! give the same numbers for the same predictions.
//!
//! Per image:
//! - disparity MAE / RMSE (degrees) over the pixels with `0 < gt < 68`; where the split has
//!   `valid_up` masks ([`ValidMask`]), over the masked pixels with `0 <= gt < 68` instead, because a
//!   mask can mark a disparity of 0 (sky at infinity) valid;
//! - depth MAE / RMSE (metres) from Eq. 1 in f64, over the pixels whose ground-truth depth is
//!   positive (and masked, where there is a mask: sky has no depth in metres), after dropping
//!   `round(0.05·H)` rows at the top and at the bottom (Python's `round`, ties to even). Depth is
//!   converted on the full image (θ depends on the row) and cropped after. Unlike
//!   [`crate::geometry::disparity_to_depth`], the predicted depth is *not* clamped: a prediction
//!   that Eq. 1 turns into a negative depth counts with that value, as in Python.
//!
//! A metric with no valid pixel in an image is NaN. The dataset figure of a metric is the mean of
//! the per-image figures over the images where it is not NaN ([`MetricAverager`], as Python's).

use crate::error::{Error, Result};
use crate::geometry::Equirect;
use crate::map::ScalarMap;
use serde::Serialize;

/// Ground truth at or above this many degrees is ignored by the disparity metrics (and the loss).
pub const MAX_DISPARITY_DEG: f64 = 68.0;
/// Fraction of the rows dropped at each pole for the depth metrics.
pub const CROP_FRACTION: f64 = 0.05;

/// Names of the four metrics, in the order of [`Metrics::values`] (Python's `METRIC_NAMES`).
pub const METRIC_NAMES: [&str; 4] = ["disp_mae", "disp_rmse", "depth_mae", "depth_rmse"];

/// Rows dropped at the top and at the bottom of an `height`-row image: `round(0.05·H)` with
/// Python's rounding (26 at 512 rows: rows 26..485 are kept, the reference's `[26:486]`).
pub fn crop_rows(height: usize) -> usize {
    (CROP_FRACTION * height as f64).round_ties_even() as usize
}

/// The metrics use Eq. 1 unclamped (negative depths near the north pole count, as in Python).
pub use crate::geometry::eq1_depth;

/// The four figures of one image (or their dataset means). NaN: no valid pixel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Metrics {
    /// Degrees.
    pub disp_mae: f64,
    /// Degrees.
    pub disp_rmse: f64,
    /// Metres.
    pub depth_mae: f64,
    /// Metres.
    pub depth_rmse: f64,
}

impl Metrics {
    pub fn values(&self) -> [f64; 4] {
        [self.disp_mae, self.disp_rmse, self.depth_mae, self.depth_rmse]
    }

    pub fn from_values(v: [f64; 4]) -> Self {
        Self { disp_mae: v[0], disp_rmse: v[1], depth_mae: v[2], depth_rmse: v[3] }
    }
}

/// A split's `valid_up/<n>.png` at the size of its disparity map: true where the ground truth holds
/// (the trainer's `mask > 127`).
#[derive(Debug, Clone, PartialEq)]
pub struct ValidMask {
    pub height: usize,
    pub width: usize,
    pub data: Vec<bool>,
}

impl ValidMask {
    pub fn new(height: usize, width: usize, data: Vec<bool>) -> Self {
        assert_eq!(data.len(), height * width, "mask data does not match its size");
        Self { height, width, data }
    }

    fn at(mask: Option<&Self>, index: usize) -> Option<bool> {
        mask.map(|m| m.data[index])
    }
}

/// One image's metrics and the pixel counts behind them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageMetrics {
    pub metrics: Metrics,
    /// Pixels with `0 < gt < 68` (with a mask: masked pixels with `0 <= gt < 68`).
    pub disparity_pixels: usize,
    /// Pixels of the cropped rows with a positive ground-truth depth (and masked, with a mask).
    pub depth_pixels: usize,
    /// Rows dropped at each pole for depth.
    pub crop_rows: usize,
}

/// Mean absolute and root-mean-square value of `errors`; NaN for none.
fn mae_rmse(errors: impl Iterator<Item = f64>) -> (f64, f64, usize) {
    let (mut abs, mut sq, mut n) = (0.0f64, 0.0f64, 0usize);
    for e in errors {
        abs += e.abs();
        sq += e * e;
        n += 1;
    }
    if n == 0 {
        (f64::NAN, f64::NAN, 0)
    } else {
        (abs / n as f64, (sq / n as f64).sqrt(), n)
    }
}

/// Whether a ground-truth disparity counts for the disparity metrics: `0 < gt < 68` without a
/// mask (0 means invalid), `0 <= gt < 68` inside a mask (`masked` the mask's pixel), since the
/// mask says whether a 0 is sky at infinity or a hole.
pub fn disparity_valid(gt: f32, masked: Option<bool>) -> bool {
    let below_max = (gt as f64) < MAX_DISPARITY_DEG;
    match masked {
        None => gt > 0.0 && below_max,
        Some(inside) => inside && gt >= 0.0 && below_max,
    }
}

fn check_sizes(pred: &ScalarMap, gt: &ScalarMap, valid: Option<&ValidMask>) -> Result<()> {
    if (pred.height, pred.width) != (gt.height, gt.width) {
        return Err(Error::Invalid(format!(
            "prediction {}x{} and ground truth {}x{} differ in size",
            pred.width, pred.height, gt.width, gt.height
        )));
    }
    if let Some(m) = valid.filter(|m| (m.height, m.width) != (gt.height, gt.width)) {
        return Err(Error::Invalid(format!(
            "valid mask {}x{} and ground truth {}x{} differ in size",
            m.width, m.height, gt.width, gt.height
        )));
    }
    Ok(())
}

/// Metrics of a predicted disparity map against the ground truth (degrees, one size), over the
/// pixels [`disparity_valid`] and the positive depths admit; `valid` is the split's mask, if any.
pub fn image_metrics(
    pred: &ScalarMap,
    gt: &ScalarMap,
    baseline: f64,
    valid: Option<&ValidMask>,
) -> Result<ImageMetrics> {
    check_sizes(pred, gt, valid)?;
    let (h, w) = (gt.height, gt.width);
    let pairs = || pred.data.iter().zip(&gt.data).map(|(&p, &g)| (p as f64, g)).enumerate();
    let (disp_mae, disp_rmse, disparity_pixels) = mae_rmse(
        pairs()
            .filter(|&(i, (_, g))| disparity_valid(g, ValidMask::at(valid, i)))
            .map(|(_, (p, g))| p - g as f64),
    );

    let crop = crop_rows(h);
    let size = Equirect::new(h, w);
    let rows = crop..h.saturating_sub(crop).max(crop);
    let depth_errors = rows.flat_map(|r| {
        let theta = size.theta(r as f64);
        let span = r * w..(r + 1) * w;
        let pixels = pred.data[span.clone()].iter().zip(&gt.data[span.clone()]).zip(span);
        pixels.filter_map(move |((&p, &g), i)| {
            let gt_depth = eq1_depth(theta, g as f64, baseline);
            // A masked-out pixel has no depth either (Python: `dvalid &= valid[rows]`).
            let inside = ValidMask::at(valid, i).unwrap_or(true);
            (gt_depth > 0.0 && inside).then(|| eq1_depth(theta, p as f64, baseline) - gt_depth)
        })
    });
    let (depth_mae, depth_rmse, depth_pixels) = mae_rmse(depth_errors);
    Ok(ImageMetrics {
        metrics: Metrics { disp_mae, disp_rmse, depth_mae, depth_rmse },
        disparity_pixels,
        depth_pixels,
        crop_rows: crop,
    })
}

/// Mean of per-image metrics, each metric over the images where it is not NaN (Python's
/// `MetricAverager`: an image without valid depth still counts for disparity, and vice versa).
#[derive(Debug, Clone, Default)]
pub struct MetricAverager {
    sums: [f64; 4],
    counts: [usize; 4],
}

impl MetricAverager {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn add(&mut self, m: &Metrics) {
        for (k, v) in m.values().into_iter().enumerate() {
            if !v.is_nan() {
                self.sums[k] += v;
                self.counts[k] += 1;
            }
        }
    }

    /// Means (NaN where no image had the metric).
    pub fn mean(&self) -> Metrics {
        let mut v = [f64::NAN; 4];
        for k in 0..4 {
            if self.counts[k] > 0 {
                v[k] = self.sums[k] / self.counts[k] as f64;
            }
        }
        Metrics::from_values(v)
    }

    /// Images behind each mean, in [`METRIC_NAMES`] order.
    pub fn counts(&self) -> [usize; 4] {
        self.counts
    }

    /// Python's `images` field: the largest of the counts.
    pub fn images(&self) -> usize {
        self.counts.into_iter().max().unwrap_or(0)
    }
}

/// `|pred − gt|` in degrees where the ground truth counts for the disparity metrics, else `None`.
pub fn disparity_error(pred: &ScalarMap, gt: &ScalarMap, valid: Option<&ValidMask>) -> Vec<Option<f32>> {
    check_sizes(pred, gt, valid).expect("error map of maps of one size");
    let pixels = pred.data.iter().zip(&gt.data).enumerate();
    pixels.map(|(i, (&p, &g))| disparity_valid(g, ValidMask::at(valid, i)).then(|| (p - g).abs())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn map(h: usize, w: usize, v: &[f64]) -> ScalarMap {
        ScalarMap::new(h, w, v.iter().map(|&x| x as f32).collect())
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-12 * b.abs().max(1.0)
    }

    #[test]
    fn crop_rows_follow_pythons_round() {
        assert_eq!(crop_rows(512), 26);
        assert_eq!(crop_rows(256), 13);
        assert_eq!(crop_rows(64), 3);
        assert_eq!(crop_rows(40), 2);
        assert_eq!(crop_rows(4), 0);
        // Ties go to even, as Python's round: 0.5 -> 0, 1.5 -> 2, 2.5 -> 2.
        assert_eq!(crop_rows(10), 0);
        assert_eq!(crop_rows(30), 2);
        assert_eq!(crop_rows(50), 2);
    }

    /// The example of python-export/tests/test_metrics.py, by hand: H = 4 (no crop), W = 2.
    #[test]
    fn hand_computed_2x4_example() {
        let gt = map(4, 2, &[0.0, 10.0, 20.0, 70.0, 30.0, 40.0, 5.0, 0.0]);
        let pred = map(4, 2, &[9.0, 11.0, 18.0, 1.0, 30.5, 40.0, 6.0, 3.0]);
        let m = image_metrics(&pred, &gt, 0.2, None).unwrap();
        // Errors at (0,1) (1,0) (2,0) (2,1) (3,0): 1, -2, 0.5, 0, 1; gt 0 and 70 (>= 68) ignored.
        assert_eq!(m.disparity_pixels, 5);
        assert!(close(m.metrics.disp_mae, 4.5 / 5.0));
        assert!(close(m.metrics.disp_rmse, (6.25f64 / 5.0).sqrt()));
        let depth = |d: f64, r: usize| {
            let th = PI - (r as f64 + 0.5) * PI / 4.0;
            0.2 * (th.sin() / d.to_radians().tan() + th.cos())
        };
        // 70° at row 1 gives a negative gt depth: excluded from depth (it is not from disparity
        // for the same reason, >= 68). The other valid gt pixels are the same five.
        assert!(depth(70.0, 1) < 0.0);
        let pix = [(0, 1), (1, 0), (2, 0), (2, 1), (3, 0)];
        let derr: Vec<f64> = pix
            .iter()
            .map(|&(r, c)| depth(pred.get(r, c) as f64, r) - depth(gt.get(r, c) as f64, r))
            .collect();
        assert_eq!(m.depth_pixels, 5);
        let mae = derr.iter().map(|e| e.abs()).sum::<f64>() / 5.0;
        let rmse = (derr.iter().map(|e| e * e).sum::<f64>() / 5.0).sqrt();
        assert!(close(m.metrics.depth_mae, mae), "{} {mae}", m.metrics.depth_mae);
        assert!(close(m.metrics.depth_rmse, rmse));
    }

    fn mask(h: usize, w: usize, v: &[u8]) -> ValidMask {
        ValidMask::new(h, w, v.iter().map(|&x| x == 1).collect())
    }

    /// The 2x4 example with a mask that marks the two zero-disparity pixels valid (sky) and drops
    /// (1,0): disparity then counts gt 0, depth does not (sky has no depth), by hand.
    #[test]
    fn a_mask_counts_zero_disparity_for_disparity_only() {
        let gt = map(4, 2, &[0.0, 10.0, 20.0, 70.0, 30.0, 40.0, 5.0, 0.0]);
        let pred = map(4, 2, &[9.0, 11.0, 18.0, 1.0, 30.5, 40.0, 6.0, 3.0]);
        let valid = mask(4, 2, &[1, 1, 0, 1, 1, 1, 1, 1]);
        let m = image_metrics(&pred, &gt, 0.2, Some(&valid)).unwrap();
        // Errors at (0,0) (0,1) (2,0) (2,1) (3,0) (3,1): 9, 1, 0.5, 0, 1, 3; (1,0) is masked out
        // and (1,1) is 70 >= 68 although masked in.
        assert_eq!(m.disparity_pixels, 6);
        assert!(close(m.metrics.disp_mae, 14.5 / 6.0), "{}", m.metrics.disp_mae);
        assert!(close(m.metrics.disp_rmse, (92.25f64 / 6.0).sqrt()));
        // Against no mask (5 pixels, |errors| 4.5): the two sky pixels add 9 + 3, (1,0) takes 2.
        let plain = image_metrics(&pred, &gt, 0.2, None).unwrap();
        assert!(close(m.metrics.disp_mae * 6.0 - plain.metrics.disp_mae * 5.0, 9.0 + 3.0 - 2.0));
        // Depth: the unmasked positive depths less the masked-out (1,0); the sky adds nothing.
        let th = |r: usize| PI - (r as f64 + 0.5) * PI / 4.0;
        let derr: Vec<f64> = [(0, 1), (2, 0), (2, 1), (3, 0)]
            .iter()
            .map(|&(r, c)| {
                eq1_depth(th(r), pred.get(r, c) as f64, 0.2) - eq1_depth(th(r), gt.get(r, c) as f64, 0.2)
            })
            .collect();
        assert_eq!(m.depth_pixels, 4);
        assert!(close(m.metrics.depth_mae, derr.iter().map(|e| e.abs()).sum::<f64>() / 4.0));
        assert!(close(m.metrics.depth_rmse, (derr.iter().map(|e| e * e).sum::<f64>() / 4.0).sqrt()));
        // The error map follows the mask too.
        let e = disparity_error(&pred, &gt, Some(&valid));
        assert_eq!((e[0], e[2], e[3], e[7]), (Some(9.0), None, None, Some(3.0)));
    }

    #[test]
    fn a_mask_of_the_positive_disparities_changes_nothing() {
        let gt = map(4, 2, &[0.0, 10.0, 20.0, 70.0, 30.0, 40.0, 5.0, 0.0]);
        let pred = map(4, 2, &[9.0, 11.0, 18.0, 1.0, 30.5, 40.0, 6.0, 3.0]);
        let valid = ValidMask::new(4, 2, gt.data.iter().map(|&g| g > 0.0).collect());
        assert_eq!(
            image_metrics(&pred, &gt, 0.2, Some(&valid)).unwrap(),
            image_metrics(&pred, &gt, 0.2, None).unwrap()
        );
        // A sky-only image: disparity defined (|pred| of the sky), depth NaN.
        let sky =
            image_metrics(&map(4, 2, &[0.5; 8]), &map(4, 2, &[0.0; 8]), 0.2, Some(&mask(4, 2, &[1; 8])))
                .unwrap();
        assert_eq!((sky.metrics.disp_mae, sky.disparity_pixels, sky.depth_pixels), (0.5, 8, 0));
        assert!(sky.metrics.depth_mae.is_nan() && sky.metrics.depth_rmse.is_nan());
        let e = image_metrics(&pred, &gt, 0.2, Some(&mask(2, 4, &[1; 8]))).unwrap_err().to_string();
        assert!(e.contains("valid mask 4x2"), "{e}");
    }

    #[test]
    fn depth_drops_the_crop_rows_and_disparity_does_not() {
        // 20x40: crop_rows(20) = 1. Only the cropped rows 0 and 19 are wrong.
        let (h, w) = (20, 40);
        let gt = ScalarMap::new(h, w, vec![10.0; h * w]);
        let mut p = vec![10.0f32; h * w];
        p[..w].fill(12.0);
        p[(h - 1) * w..].fill(7.0);
        let pred = ScalarMap::new(h, w, p.clone());
        let m = image_metrics(&pred, &gt, 0.2, None).unwrap();
        assert_eq!(m.crop_rows, 1);
        assert_eq!(m.depth_pixels, (h - 2) * w);
        assert_eq!((m.metrics.depth_mae, m.metrics.depth_rmse), (0.0, 0.0));
        assert!(close(m.metrics.disp_mae, (2.0 + 3.0) * w as f64 / (h * w) as f64));
        assert!(close(m.metrics.disp_rmse, ((4.0 + 9.0) * w as f64 / (h * w) as f64).sqrt()));
        // One wrong pixel inside the kept rows moves depth.
        p[w + 3] = 11.0;
        let m = image_metrics(&ScalarMap::new(h, w, p), &gt, 0.2, None).unwrap();
        let th = PI - 1.5 * PI / h as f64;
        let e = eq1_depth(th, 11.0, 0.2) - eq1_depth(th, 10.0, 0.2);
        assert!(close(m.metrics.depth_mae, e.abs() / ((h - 2) * w) as f64));
    }

    #[test]
    fn negative_predicted_depth_counts_as_in_python() {
        // Row 0 of a 4-row image: θ = 157.5°, cos θ < 0. A large predicted disparity gives a
        // negative Eq. 1 depth, which the metric keeps (geometry::disparity_to_depth would give 0).
        let th = PI - 0.5 * PI / 4.0;
        assert!(eq1_depth(th, 60.0, 0.2) < 0.0 && eq1_depth(th, 5.0, 0.2) > 0.0);
        let gt = map(4, 2, &[5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let pred = map(4, 2, &[60.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let m = image_metrics(&pred, &gt, 0.2, None).unwrap();
        let e = eq1_depth(th, 60.0, 0.2) - eq1_depth(th, 5.0, 0.2);
        assert!(close(m.metrics.depth_mae, e.abs()));
        // A zero prediction has depth 0, an error of the whole gt depth.
        let m = image_metrics(&map(4, 2, &[0.0; 8]), &gt, 0.2, None).unwrap();
        assert!(close(m.metrics.depth_mae, eq1_depth(th, 5.0, 0.2)));
    }

    #[test]
    fn images_without_valid_pixels_are_nan_and_skipped_by_the_mean() {
        let empty = image_metrics(&map(4, 2, &[1.0; 8]), &map(4, 2, &[0.0; 8]), 0.2, None).unwrap();
        assert!(empty.metrics.values().iter().all(|v| v.is_nan()));
        assert_eq!((empty.disparity_pixels, empty.depth_pixels), (0, 0));
        // Only gt >= 68 (and positive depth): disparity NaN, depth defined. Row 3 of 4 rows:
        // θ = 22.5°, so Eq. 1 is positive for any d < 90°.
        let gt = map(4, 2, &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 70.0, 0.0]);
        let only_depth = image_metrics(&map(4, 2, &[69.0; 8]), &gt, 0.2, None).unwrap();
        assert!(only_depth.metrics.disp_mae.is_nan() && !only_depth.metrics.depth_mae.is_nan());

        let mut avg = MetricAverager::new();
        avg.add(&Metrics::from_values([1.0, 2.0, 3.0, 4.0]));
        avg.add(&empty.metrics);
        avg.add(&Metrics::from_values([3.0, 4.0, f64::NAN, f64::NAN]));
        let mean = avg.mean();
        assert_eq!(mean.values(), [2.0, 3.0, 3.0, 4.0]);
        assert_eq!(avg.counts(), [2, 2, 1, 1]);
        assert_eq!(avg.images(), 2);
        assert!(MetricAverager::new().mean().values().iter().all(|v| v.is_nan()));
    }

    #[test]
    fn error_map_is_absolute_and_masked() {
        let gt = map(1, 4, &[10.0, 0.0, 70.0, 5.0]);
        let pred = map(1, 4, &[12.5, 3.0, 1.0, 4.0]);
        assert_eq!(disparity_error(&pred, &gt, None), vec![Some(2.5), None, None, Some(1.0)]);
        assert!(image_metrics(&map(2, 4, &[0.0; 8]), &gt, 0.2, None).is_err());
    }
}
