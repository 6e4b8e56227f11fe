//! `sd360 eval`: a model's paper metrics on a dataset split (the work is in `sd360_core::eval`).

use super::{estimator, has_extension};
use crate::args::EvalArgs;
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use sd360_core::eval::report::{DatasetSummary, Evaluation, ModelSummary, Provenance, Report, Settings};
use sd360_core::eval::{self, Dataset, Metrics};
use sd360_core::rig::{align::AlignParams, aligner::Aligner, Rig};
use sd360_core::pipeline::Estimator;
use sd360_core::preprocess::Padding;
use std::time::Instant;

/// Per-image lines are printed without --per-image up to this many images.
const FEW_IMAGES: usize = 20;

pub fn eval(a: &EvalArgs) -> Result<()> {
    check_args(a)?;
    sd360_core::io::limits::set_max_pixels(a.run.max_pixels);
    let mut dataset = Dataset::open(&a.data, a.split.as_deref())?;
    if let Some(n) = a.limit {
        dataset.truncate(n);
    }
    // Every file is checked before the first inference: a bad sample fails the run at once.
    let mut sizes: Vec<(usize, usize)> = Vec::new();
    for s in &dataset.samples {
        let hw = s.check()?;
        if !sizes.contains(&hw) {
            sizes.push(hw);
        }
    }
    let (mut estimator, source) = estimator::build(&a.run)?;
    let baseline = a.run.baseline.unwrap_or(estimator.default_baseline());
    let whose = if estimator.info().is_some() { "the model's" } else { "the default" };
    if let Some(b) = dataset.meta_baseline() {
        if (b - baseline).abs() > 1e-9 {
            eprintln!(
                "sd360: warning: {} records a {b} m baseline; the depth metrics use {baseline} m{}",
                dataset.split_dir.join("meta.json").display(),
                if a.run.baseline.is_some() { String::new() } else { format!(" ({whose}; --baseline to change)") }
            );
        }
    }
    let padding = if a.run.no_wrap { Padding::Edge } else { Padding::Wrap };
    let settings = Settings::new(&estimator, &dataset, &sizes, padding, baseline, a.run.baseline.is_some());
    if let Some(note) = &settings.resize_note {
        eprintln!("sd360: {note}");
    }
    if let Some(dir) = &a.error_maps {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    }

    let start = Instant::now();
    let evaluation = run(a, &mut estimator, &dataset, baseline)?;
    if evaluation.images.iter().all(|r| r.disparity_pixels == 0) {
        bail!(
            "{}: no pixel of the {} images has valid ground truth (disparity in [0, 68) inside the mask): \
             nothing to measure",
            dataset.split_dir.display(),
            evaluation.images.len()
        );
    }
    let timing = evaluation.timing(start.elapsed().as_secs_f64());
    let report = Report {
        format: eval::report::REPORT_FORMAT,
        dataset: DatasetSummary {
            path: a.data.display().to_string(),
            split_dir: dataset.split_dir.display().to_string(),
            split: dataset.split.clone(),
            given_split_dir: dataset.given_split_dir,
            images: dataset.samples.len(),
            limit: a.limit,
            sizes: sizes.iter().map(|&(h, w)| [h, w]).collect(),
            meta: dataset.meta.clone(),
        },
        method: estimator.method().name(),
        model: source.as_ref().zip(estimator.info()).map(|(s, info)| ModelSummary::new(s, info)),
        sgm: estimator.sgm_params().cloned(),
        evaluation: settings,
        backend: estimator.describe(),
        overall: evaluation.overall(),
        timing,
        images: evaluation.images,
        provenance: Provenance::now(std::env::args().collect()),
    };
    if let Some(p) = &a.report {
        report.write_json(p)?;
    }
    if let Some(p) = &a.csv {
        eval::report::write_csv(p, &report.images)?;
    }
    print_summary(a, &report);
    Ok(())
}

fn check_args(a: &EvalArgs) -> Result<()> {
    if a.limit == Some(0) {
        bail!("--limit must be at least 1");
    }
    if !(a.min_confidence.is_finite() && (0.0..=1.0).contains(&a.min_confidence)) {
        bail!("--min-confidence must be in [0, 1], got {}", a.min_confidence);
    }
    if !(a.error_max.is_finite() && a.error_max > 0.0) {
        bail!("--error-max must be a positive number of degrees, got {}", a.error_max);
    }
    // Output paths are checked now rather than after a long run.
    for (path, ext) in [(&a.report, "json"), (&a.csv, "csv")] {
        if let Some(p) = path {
            if !has_extension(p, ext) {
                bail!("{}: expected a .{ext} file", p.display());
            }
            sd360_core::io::check_writable(p)?;
        }
    }
    Ok(())
}

fn run(a: &EvalArgs, estimator: &mut Estimator, dataset: &Dataset, baseline: f64) -> Result<Evaluation> {
    let mut aligner = match &a.rig {
        Some(p) if p.as_os_str() == "auto" => Some(Aligner::per_pair(AlignParams::default())),
        Some(p) => Some(Aligner::new(Rig::read(p)?)),
        None => None,
    };
    let bar = ProgressBar::new(dataset.samples.len() as u64).with_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} pairs, {elapsed} elapsed, eta {eta} {msg}")
            .expect("progress template"),
    );
    let mut evaluation = Evaluation::new(a.min_confidence);
    let result = (|| -> Result<()> {
        for sample in &dataset.samples {
            bar.set_message(sample.name.clone());
            let r = eval::evaluate_sample(estimator, aligner.as_mut(), sample, baseline, a.min_confidence)?;
            if let Some(dir) = &a.error_maps {
                let path = dir.join(format!("{}.disp_error.png", sample.name));
                eval::write_error_map(&path, &r.prediction, &r.ground_truth, r.valid.as_ref(), a.error_max)?;
            }
            evaluation.add(&r);
            bar.inc(1);
        }
        Ok(())
    })();
    bar.finish_and_clear();
    result.map(|()| evaluation)
}

fn number(v: f64, width: usize) -> String {
    if v.is_nan() {
        format!("{:>width$}", "n/a")
    } else {
        format!("{v:>width$.4}")
    }
}

fn metric_columns(m: &Metrics) -> String {
    m.values().iter().map(|&v| number(v, 13)).collect::<Vec<_>>().join(" ")
}

fn print_summary(a: &EvalArgs, r: &Report) {
    let s = &r.evaluation;
    let sizes: Vec<String> = r.dataset.sizes.iter().map(|[h, w]| format!("{w}x{h}")).collect();
    println!(
        "sd360 eval: {} images of {} ({}), metrics at {}x{}, {} padding of {} columns, baseline {} m",
        r.dataset.images,
        r.dataset.split_dir,
        sizes.join(", "),
        s.resolution[1],
        s.resolution[0],
        s.padding,
        s.pad_columns,
        s.baseline_m
    );
    if s.masks {
        println!("valid pixels: the split's valid_up masks ({})", s.valid_pixels);
    }
    let name_width = r.images.iter().map(|i| i.name.chars().count()).max().unwrap_or(0).clamp(10, 40);
    println!(
        "{:<name_width$} {:>13} {:>13} {:>13} {:>13} {:>9}",
        "image", "disp MAE °", "disp RMSE °", "depth MAE m", "depth RMSE m", "seconds"
    );
    if a.per_image || r.images.len() <= FEW_IMAGES {
        for i in &r.images {
            println!("{:<name_width$} {} {:>9.3}", i.name, metric_columns(&i.metrics), i.seconds);
        }
    }
    let mean = format!("mean of {}", r.overall.images);
    println!("{mean:<name_width$} {}", metric_columns(&r.overall.metrics));
    if let Some(c) = &r.overall.confident {
        let label = format!("confidence >= {}", c.min_confidence);
        println!("{label:<name_width$} {}", metric_columns(&c.metrics));
        println!("pixels kept at confidence >= {}: {:.1} % (mean over the images)", c.min_confidence, 100.0 * c.kept);
    }
    let counts = &r.overall.images_per_metric;
    if counts.values().any(|&c| c != r.dataset.images) {
        let list: Vec<String> = counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
        println!("images with valid pixels per metric: {}", list.join(", "));
    }
    println!(
        "time per pair: median {:.3} s, total {:.2} s ({}); wall {:.2} s",
        r.timing.median_s_per_pair, r.timing.total_s, r.backend, r.timing.wall_s
    );
    if let Some(note) = &s.resize_note {
        println!("note: {note}");
    }
    for (what, path) in [("report", &a.report), ("CSV", &a.csv)] {
        if let Some(p) = path {
            println!("{what}: {}", p.display());
        }
    }
    if let Some(p) = &a.error_maps {
        println!(
            "error maps: {} (|pred - gt| disparity, turbo from 0° blue to {}° red, invalid black)",
            p.display(),
            a.error_max
        );
    }
}
