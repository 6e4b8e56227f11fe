//! The evaluation report: per-image figures, their means, timing, the model, the settings and where
//! the numbers come from, as JSON (NaN written as `null`) and as CSV (per image). Both files are
//! written atomically, once every image has been scored.

use super::metrics::{crop_rows, MetricAverager, Metrics, CROP_FRACTION, MAX_DISPARITY_DEG, METRIC_NAMES};
use super::{Dataset, SampleResult};
use crate::error::Result;
use crate::io::write_atomic;
use crate::model::ModelInfo;
use crate::pipeline::{Estimator, Method};
use crate::sgm::SgmParams;
use crate::preprocess::Padding;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// Identifies the JSON layout below.
pub const REPORT_FORMAT: &str = "sd360-eval-v1";

/// One image's line.
#[derive(Debug, Clone, Serialize)]
pub struct ImageRecord {
    pub name: String,
    /// The image's own size (the metrics are at the evaluation resolution).
    pub height: usize,
    pub width: usize,
    #[serde(flatten)]
    pub metrics: Metrics,
    pub disparity_pixels: usize,
    pub depth_pixels: usize,
    /// Seconds for the pair (pre-processing, network, post-processing; no file I/O).
    pub seconds: f64,
    /// Over the confident pixels, where the method gives a confidence.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confident: Option<ConfidentRecord>,
}

/// Metrics over the pixels of at least the threshold confidence.
#[derive(Debug, Clone, Serialize)]
pub struct ConfidentRecord {
    #[serde(flatten)]
    pub metrics: Metrics,
    pub disparity_pixels: usize,
    /// Fraction of the disparity metrics' pixels kept.
    pub kept: f64,
}

/// Dataset means (of per-image figures, NaN images skipped per metric).
#[derive(Debug, Clone, Serialize)]
pub struct Overall {
    #[serde(flatten)]
    pub metrics: Metrics,
    /// The largest of `images_per_metric` (Python's `images`).
    pub images: usize,
    /// Images behind each mean: those where the metric is defined.
    pub images_per_metric: BTreeMap<&'static str, usize>,
    /// Means over the confident pixels, where the method gives a confidence.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confident: Option<ConfidentOverall>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ConfidentOverall {
    #[serde(flatten)]
    pub metrics: Metrics,
    /// Mean over the images of the fraction of pixels kept.
    pub kept: f64,
    pub min_confidence: f32,
}

#[derive(Debug, Clone, Serialize)]
pub struct Timing {
    pub pairs: usize,
    pub median_s_per_pair: f64,
    pub mean_s_per_pair: f64,
    /// Sum of the per-pair seconds.
    pub total_s: f64,
    /// The whole run, file reading and checks included (model loading excluded).
    pub wall_s: f64,
}

/// Images scored so far.
#[derive(Debug, Clone, Default)]
pub struct Evaluation {
    pub images: Vec<ImageRecord>,
    averager: MetricAverager,
    confident: MetricAverager,
    kept: Vec<f64>,
    min_confidence: f32,
}

impl Evaluation {
    /// `min_confidence` is the threshold behind the confident figures (reported with them).
    pub fn new(min_confidence: f32) -> Self {
        Self { min_confidence, ..Self::default() }
    }

    pub fn add(&mut self, r: &SampleResult) {
        self.averager.add(&r.metrics.metrics);
        if let Some(c) = &r.confident {
            self.confident.add(&c.metrics.metrics);
            if c.kept.is_finite() {
                self.kept.push(c.kept);
            }
        }
        self.images.push(ImageRecord {
            name: r.name.clone(),
            height: r.source_size.0,
            width: r.source_size.1,
            metrics: r.metrics.metrics,
            disparity_pixels: r.metrics.disparity_pixels,
            depth_pixels: r.metrics.depth_pixels,
            seconds: r.seconds,
            confident: r.confident.map(|c| ConfidentRecord {
                metrics: c.metrics.metrics,
                disparity_pixels: c.metrics.disparity_pixels,
                kept: c.kept,
            }),
        });
    }

    pub fn overall(&self) -> Overall {
        Overall {
            metrics: self.averager.mean(),
            images: self.averager.images(),
            images_per_metric: METRIC_NAMES.into_iter().zip(self.averager.counts()).collect(),
            confident: (self.confident.images() > 0).then(|| ConfidentOverall {
                metrics: self.confident.mean(),
                kept: if self.kept.is_empty() {
                    f64::NAN
                } else {
                    self.kept.iter().sum::<f64>() / self.kept.len() as f64
                },
                min_confidence: self.min_confidence,
            }),
        }
    }

    pub fn timing(&self, wall_s: f64) -> Timing {
        let s: Vec<f64> = self.images.iter().map(|i| i.seconds).collect();
        let n = s.len();
        let median = median(&s);
        let total: f64 = s.iter().sum();
        Timing {
            pairs: n,
            median_s_per_pair: median,
            mean_s_per_pair: if n > 0 { total / n as f64 } else { f64::NAN },
            total_s: total,
            wall_s,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct DatasetSummary {
    /// The folder given on the command line.
    pub path: String,
    /// The folder the images were read from.
    pub split_dir: String,
    pub split: String,
    /// True when the folder given was the split folder itself.
    pub given_split_dir: bool,
    /// Images evaluated (after `limit`).
    pub images: usize,
    pub limit: Option<usize>,
    /// Distinct image sizes `[height, width]`.
    pub sizes: Vec<[usize; 2]>,
    /// The split's `meta.json`, if it has one.
    pub meta: Option<serde_json::Value>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ModelSummary {
    pub source: String,
    pub summary: String,
    pub trained_size: [usize; 2],
    pub input_size: [usize; 2],
    pub wrap_pad: usize,
    pub preprocess: &'static str,
    pub baseline_m: f64,
    pub config: serde_json::Value,
    pub provenance: serde_json::Value,
}

impl ModelSummary {
    pub fn new(source: &Path, info: &ModelInfo) -> Self {
        Self {
            source: source.display().to_string(),
            summary: info.summary(),
            trained_size: [info.trained_height, info.trained_width],
            input_size: [info.input_height, info.input_width],
            wrap_pad: info.wrap_pad,
            preprocess: info.preprocess.name(),
            baseline_m: info.baseline_m,
            config: info.config.clone(),
            provenance: info.provenance.clone(),
        }
    }
}

/// How the numbers were computed.
#[derive(Debug, Clone, Serialize)]
pub struct Settings {
    /// `[height, width]` the metrics are computed at: the model's trained size.
    pub resolution: [usize; 2],
    /// Whether any image had to be resized to it.
    pub resized: bool,
    pub resize_note: Option<String>,
    /// `wrap` (columns from the other side of the panorama) or `edge` (`--no-wrap`).
    pub padding: &'static str,
    /// Columns added on each side (the model's `wrap_pad`).
    pub pad_columns: usize,
    pub baseline_m: f64,
    /// `model`, `--baseline`, or `default` (the matcher alone).
    pub baseline_from: &'static str,
    pub max_disparity_deg: f64,
    pub depth_crop_fraction: f64,
    /// Rows dropped at each pole for the depth metrics.
    pub depth_crop_rows: usize,
    /// Whether the split's `valid_up` masks chose the pixels that count (as in the trainer).
    pub masks: bool,
    /// Which pixels each metric counts.
    pub valid_pixels: &'static str,
    pub precision: &'static str,
    /// The Python evaluation of the same weights that gives the same numbers (up to fp32
    /// round-off), when there is one.
    pub python_equivalent: Option<String>,
}

impl Settings {
    /// `sizes` are the dataset's distinct `(height, width)`; `baseline` is the one used, with
    /// `from_flag` when it overrides the model's.
    pub fn new(
        estimator: &Estimator,
        dataset: &Dataset,
        sizes: &[(usize, usize)],
        padding: Padding,
        baseline: f64,
        from_flag: bool,
    ) -> Self {
        // The network's baseline, alone or in the fusion, is its model's.
        let baseline_from = match (from_flag, estimator.info()) {
            (true, _) => "--baseline",
            (false, Some(_)) => "model",
            (false, None) => "default",
        };
        let info = match estimator.info() {
            Some(info) if estimator.method() == Method::Network => info,
            _ => return Self::for_matcher(dataset, sizes, baseline, baseline_from),
        };
        let (h, w) = (info.trained_height, info.trained_width);
        let other: Vec<String> =
            sizes.iter().filter(|&&s| s != (h, w)).map(|(sh, sw)| format!("{sw}x{sh}")).collect();
        let resized = !other.is_empty();
        let resize_note = resized.then(|| {
            format!(
                "images of {} resized to the model's {w}x{h} (triangle filter), ground truth{} by \
                 nearest neighbour; metrics at {w}x{h}, as the trainer's validation computes them",
                other.join(", "),
                if dataset.masks { " and valid_up masks" } else { "" }
            )
        });
        // Python takes the dataset root and the split's name.
        let root = match dataset.split_dir.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.display().to_string(),
            _ => ".".into(),
        };
        let python_equivalent = (padding == Padding::Wrap).then(|| {
            format!(
                "PYTHONPATH=python-export python -m sd360_torch eval --weights <this model's weights .pt> \
                 --data {root} --split {} --wrap-pad {}{}",
                dataset.split,
                info.wrap_pad,
                if from_flag { format!(" --baseline {baseline}") } else { String::new() }
            )
        });
        Self {
            resolution: [h, w],
            resized,
            resize_note,
            padding: match padding {
                Padding::Wrap => "wrap",
                Padding::Edge => "edge",
            },
            pad_columns: info.wrap_pad,
            baseline_m: baseline,
            baseline_from,
            max_disparity_deg: MAX_DISPARITY_DEG,
            depth_crop_fraction: CROP_FRACTION,
            depth_crop_rows: crop_rows(h),
            masks: dataset.masks,
            valid_pixels: valid_pixels(dataset.masks),
            precision: "fp32",
            python_equivalent,
        }
    }
}

impl Settings {
    /// Semi-global matching, alone or fused with the network, runs at each pair's own size (its
    /// own height cap aside: it resizes internally and back), with wrap-around paths and no
    /// padding (the network inside the fusion resizes and pads its own input).
    fn for_matcher(dataset: &Dataset, sizes: &[(usize, usize)], baseline: f64, baseline_from: &'static str) -> Self {
        let (h, w) = sizes.first().copied().unwrap_or((0, 0));
        Self {
            resolution: [h, w],
            resized: false,
            resize_note: (sizes.len() > 1).then(|| "images of several sizes, each evaluated at its own".to_string()),
            padding: "wrap",
            pad_columns: 0,
            baseline_m: baseline,
            baseline_from,
            max_disparity_deg: MAX_DISPARITY_DEG,
            depth_crop_fraction: CROP_FRACTION,
            depth_crop_rows: crop_rows(h),
            masks: dataset.masks,
            valid_pixels: valid_pixels(dataset.masks),
            precision: "integer costs, fp32 refinement",
            python_equivalent: None,
        }
    }
}

/// The rule of [`super::metrics::disparity_valid`] and the depth metrics, in words.
pub fn valid_pixels(masks: bool) -> &'static str {
    if masks {
        "disparity: inside the valid_up mask with 0 <= gt < 68 (sky at 0 counts); depth: inside \
         the mask with a positive ground-truth depth, pole rows cropped"
    } else {
        "disparity: 0 < gt < 68; depth: positive ground-truth depth, pole rows cropped"
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Provenance {
    pub sd360_version: &'static str,
    pub command: Vec<String>,
    pub created_unix_s: u64,
    pub created_utc: String,
}

impl Provenance {
    pub fn now(command: Vec<String>) -> Self {
        let secs =
            std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        Self {
            sd360_version: env!("CARGO_PKG_VERSION"),
            command,
            created_unix_s: secs,
            created_utc: utc_string(secs),
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub format: &'static str,
    pub dataset: DatasetSummary,
    /// `network` or `sgm`.
    pub method: &'static str,
    /// The network's model (absent for semi-global matching).
    pub model: Option<ModelSummary>,
    /// The matcher's settings (semi-global matching only).
    pub sgm: Option<SgmParams>,
    pub evaluation: Settings,
    /// Which device and library ran the network.
    pub backend: String,
    pub overall: Overall,
    pub timing: Timing,
    pub images: Vec<ImageRecord>,
    pub provenance: Provenance,
}

impl Report {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a report serialises") + "\n"
    }

    pub fn write_json(&self, path: &Path) -> Result<()> {
        let text = self.to_json();
        write_atomic(path, |w| w.write_all(text.as_bytes()))
    }
}

/// Header of the CSV file, one line per image after it.
pub const CSV_HEADER: &str =
    "name,height,width,disp_mae,disp_rmse,depth_mae,depth_rmse,disparity_pixels,depth_pixels,seconds";

/// Per-image CSV (full precision; NaN as `NaN`).
pub fn csv_text(images: &[ImageRecord]) -> String {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    for i in images {
        let m = &i.metrics;
        s += &format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            csv_field(&i.name),
            i.height,
            i.width,
            m.disp_mae,
            m.disp_rmse,
            m.depth_mae,
            m.depth_rmse,
            i.disparity_pixels,
            i.depth_pixels,
            i.seconds
        );
    }
    s
}

pub fn write_csv(path: &Path, images: &[ImageRecord]) -> Result<()> {
    let text = csv_text(images);
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

/// The median (mean of the middle two for an even count); NaN for no values.
pub fn median(values: &[f64]) -> f64 {
    let mut s = values.to_vec();
    s.sort_unstable_by(f64::total_cmp);
    let n = s.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => s[n / 2],
        _ => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

/// `YYYY-MM-DDTHH:MM:SSZ` of a Unix time (proleptic Gregorian calendar).
fn utc_string(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Howard Hinnant's civil_from_days.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(name: &str, v: [f64; 4], seconds: f64) -> ImageRecord {
        ImageRecord {
            name: name.into(),
            height: 4,
            width: 8,
            metrics: Metrics::from_values(v),
            disparity_pixels: 1,
            depth_pixels: 1,
            seconds,
            confident: None,
        }
    }

    #[test]
    fn utc_dates() {
        assert_eq!(utc_string(0), "1970-01-01T00:00:00Z");
        assert_eq!(utc_string(951_782_400 + 3661), "2000-02-29T01:01:01Z");
        assert_eq!(utc_string(1_798_761_599), "2026-12-31T23:59:59Z");
    }

    #[test]
    fn csv_quotes_and_keeps_nan() {
        let text = csv_text(&[record("a,b", [1.5, f64::NAN, 0.25, 2.0], 0.5)]);
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(CSV_HEADER));
        assert_eq!(lines.next(), Some("\"a,b\",4,8,1.5,NaN,0.25,2,1,1,0.5"));
    }

    #[test]
    fn nan_is_null_in_json_and_timing_takes_the_median() {
        let mut e = Evaluation::new(0.5);
        e.images = vec![record("0", [1.0; 4], 3.0), record("1", [1.0; 4], 1.0)];
        let t = e.timing(9.0);
        assert_eq!((t.median_s_per_pair, t.total_s, t.pairs), (2.0, 4.0, 2));
        let json = serde_json::to_value(record("x", [f64::NAN, 1.0, 2.0, 3.0], 0.1)).unwrap();
        assert!(json["disp_mae"].is_null() && json["disp_rmse"] == 1.0);
    }
}
