//! Measuring a model on a dataset split the way the paper (SPEC section 5) and the Python trainer's
//! validation (`python-export/sd360_torch/evaluate.py`) do.
//!
//! Agreement with the trainer holds by construction:
//! - the same samples in the same order ([`dataset`]);
//! - the same resolution: the metrics are computed at the model's trained size. Images of another
//!   size are resized to it (the triangle filter `sd360 infer` uses; the trainer uses PIL's
//!   bilinear on 8-bit images, so inputs then differ by up to about half a grey level) and the
//!   ground truth and its mask by nearest neighbour with PIL's sampling positions;
//! - the same valid pixels: the split's `valid_up` masks where it has them (a partial folder is
//!   refused, as the trainer refuses it), else `0 < gt < 68`;
//! - the same padding: the `wrap_pad` columns recorded in the model file, which the trainer's
//!   `val_wrap_pad` (default 32) and the export's `--wrap-pad` (default 32) set;
//! - the same metrics, NaN handling and averaging ([`metrics`]).
//!
//! What differs: the backends run fp32, while a run trained with `--bf16` also validates in bf16.

pub mod dataset;
pub mod metrics;
pub mod report;

pub use dataset::{Dataset, LoadedSample, Sample};
pub use metrics::{image_metrics, ImageMetrics, MetricAverager, Metrics, ValidMask};

use crate::error::{Error, Result};
use crate::io::color::write_rgb8_png;
use crate::io::preview;
use crate::map::ScalarMap;
use crate::pipeline::Estimator;
use crate::preprocess;
use std::path::Path;
use std::time::Instant;

/// What one sample gives.
#[derive(Debug, Clone)]
pub struct SampleResult {
    pub name: String,
    /// The images' own `(height, width)`.
    pub source_size: (usize, usize),
    pub metrics: ImageMetrics,
    /// Seconds of [`Estimator::estimate`] (pre-processing, network, post-processing), not file I/O.
    pub seconds: f64,
    /// Predicted disparity at the evaluation (model) size, degrees.
    pub prediction: ScalarMap,
    /// Ground truth at the evaluation size, degrees.
    pub ground_truth: ScalarMap,
    /// The sample's mask at the evaluation size, where the split has masks.
    pub valid: Option<ValidMask>,
}

impl SampleResult {
    pub fn resized(&self) -> bool {
        self.source_size != (self.prediction.height, self.prediction.width)
    }
}

/// Reads one sample, brings it to the model's size, runs the estimator and scores the disparity
/// (depth by Eq. 1 with `baseline` metres).
pub fn evaluate_sample(estimator: &mut Estimator, sample: &Sample, baseline: f64) -> Result<SampleResult> {
    let LoadedSample { top, bottom, disparity, valid } = sample.load()?;
    let (h, w) = (estimator.info.trained_height, estimator.info.trained_width);
    let source_size = (top.height, top.width);
    let top = preprocess::resize_color(&top, h, w);
    let bottom = preprocess::resize_color(&bottom, h, w);
    let gt = dataset::resize_nearest(&disparity, h, w);
    let valid = valid.map(|m| dataset::resize_mask(&m, h, w));
    let start = Instant::now();
    let estimate = estimator
        .estimate(&top, &bottom, Some(baseline))
        .map_err(|e| Error::data(&sample.top, format!("inference failed: {e}")))?;
    let seconds = start.elapsed().as_secs_f64();
    let metrics = image_metrics(&estimate.disparity, &gt, baseline, valid.as_ref())?;
    Ok(SampleResult {
        name: sample.name.clone(),
        source_size,
        metrics,
        seconds,
        prediction: estimate.disparity,
        ground_truth: gt,
        valid,
    })
}

/// `|pred − gt|` disparity as a turbo PNG on the fixed scale 0 (blue) ..= `max_deg` (red, and
/// above), black where the ground truth does not count (0 without a mask, masked out, or ≥ 68°).
pub fn write_error_map(
    path: &Path,
    pred: &ScalarMap,
    gt: &ScalarMap,
    valid: Option<&ValidMask>,
    max_deg: f32,
) -> Result<()> {
    let err = metrics::disparity_error(pred, gt, valid);
    write_rgb8_png(path, gt.width, gt.height, &preview::colorize_fixed(&err, 0.0, max_deg))
}
