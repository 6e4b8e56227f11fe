//! Measuring a model on a dataset split the way the paper (SPEC section 5) and the Python trainer's
//! validation (`python-export/sd360_torch/evaluate.py`) do.
//!
//! Agreement with the trainer holds by construction:
//! - the same samples in the same order ([`dataset`]);
//! - the same resolution: the metrics are computed at the model's trained size. Images of another
//!   size are resized to it (the triangle filter `sd360 infer` uses; the trainer uses PIL's
//!   bilinear on 8-bit images, so inputs then differ by up to about half a grey level) and the
//!   ground truth and its mask by nearest neighbour with PIL's sampling positions (the matcher
//!   and the fusion are measured at each pair's own size instead, as they run);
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
use crate::rig::aligner::Aligner;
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
    /// The metrics over the confident pixels only, where the method gives a confidence.
    pub confident: Option<ConfidentMetrics>,
}

/// Metrics over the pixels whose confidence reaches a threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConfidentMetrics {
    pub metrics: ImageMetrics,
    /// Of the pixels the disparity metrics count, the fraction kept.
    pub kept: f64,
}

/// [`image_metrics`] over the pixels that count anyway (the split's mask, else a valid ground
/// truth) and whose `confidence` is at least `threshold`.
pub fn confident_metrics(
    pred: &ScalarMap,
    gt: &ScalarMap,
    baseline: f64,
    valid: Option<&ValidMask>,
    confidence: &ScalarMap,
    threshold: f32,
) -> Result<ConfidentMetrics> {
    let counts = |i: usize| metrics::disparity_valid(gt.data[i], valid.map(|m| m.data[i]));
    let keep: Vec<bool> = (0..gt.data.len())
        .map(|i| valid.map_or(gt.data[i] > 0.0, |m| m.data[i]) && confidence.data[i] >= threshold)
        .collect();
    let total = (0..gt.data.len()).filter(|&i| counts(i)).count();
    let mask = ValidMask::new(gt.height, gt.width, keep);
    let m = image_metrics(pred, gt, baseline, Some(&mask))?;
    let kept = if total > 0 { m.disparity_pixels as f64 / total as f64 } else { f64::NAN };
    Ok(ConfidentMetrics { metrics: m, kept })
}

impl SampleResult {
    pub fn resized(&self) -> bool {
        self.source_size != (self.prediction.height, self.prediction.width)
    }
}

/// Reads one sample, brings it to the estimator's evaluation size (a network's trained size),
/// runs the estimator and scores the disparity (depth by Eq. 1 with `baseline` metres); where the
/// estimator gives a confidence, also over the pixels of at least `min_confidence`.
/// With `aligner`, both images are first turned onto the rig's axis and the estimate turned back
/// into the top camera's frame, where the ground truth is.
pub fn evaluate_sample(
    estimator: &mut Estimator,
    aligner: Option<&mut Aligner>,
    sample: &Sample,
    baseline: f64,
    min_confidence: f32,
) -> Result<SampleResult> {
    let LoadedSample { top, bottom, disparity, valid } = sample.load()?;
    let source_size = (top.height, top.width);
    let (h, w) = estimator.eval_size(top.height, top.width);
    let mut top = preprocess::resize_color(&top, h, w);
    let mut bottom = preprocess::resize_color(&bottom, h, w);
    let mut aligner = aligner;
    if let Some(al) = aligner.as_deref_mut() {
        (top, bottom) = al.align(&top, &bottom);
    }
    let gt = dataset::resize_nearest(&disparity, h, w);
    let valid = valid.map(|m| dataset::resize_mask(&m, h, w));
    let start = Instant::now();
    let mut estimate = estimator
        .estimate(&top, &bottom, Some(baseline))
        .map_err(|e| Error::data(&sample.top, format!("inference failed: {e}")))?;
    if let Some(al) = aligner {
        estimate = al.to_top_frame(&estimate);
    }
    let seconds = start.elapsed().as_secs_f64();
    let metrics = image_metrics(&estimate.disparity, &gt, baseline, valid.as_ref())?;
    let confident = match &estimate.confidence {
        Some(conf) => Some(confident_metrics(&estimate.disparity, &gt, baseline, valid.as_ref(), conf, min_confidence)?),
        None => None,
    };
    Ok(SampleResult {
        confident,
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
