//! `sd360 bench`: per-pair inference time and peak memory of our backends next to PyTorch and
//! onnxruntime on the same model, in one run, as ratios against PyTorch fp32 of the same size.
//!
//! The models come from python-export (`python -m sd360_torch bench --prepare-only`: the full
//! paper model with seeded, tamed random weights, exported into a cache), or from `--model`.
//! Every backend x model runs in a child process (this executable's hidden `bench-worker`), so
//! each reports its own peak resident memory (VmHWM); the Python engines do the same in their own
//! children (`python -m sd360_torch bench`).

use super::has_extension;
use crate::args::{BenchArgs, BenchBackend, BenchWorkerArgs};
use anyhow::{anyhow, bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use sd360_core::backend::{self, Backend};
use sd360_core::io::color::ColorImage;
use sd360_core::model::Model;
use sd360_core::pipeline::Estimator;
use sd360_core::preprocess::{self, Padding};
use sd360_core::serde_json::{self, json, Value};
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const REPORT_FORMAT: &str = "sd360-bench-v1";
/// The Python engines, in table order, with their labels; the first is the baseline.
/// `torch_cuda` appears only where PyTorch sees a CUDA device (the reference for the wgpu backend).
const PYTHON_ENGINES: [(&str, &str); 4] = [
    ("torch_fp32", "PyTorch fp32"),
    ("torch_bf16", "PyTorch bf16 autocast"),
    ("onnxruntime", "onnxruntime"),
    ("torch_cuda", "PyTorch CUDA fp32"),
];
/// The bar for our CPU path at 512 rows (the paper's 512x1024), MiB.
const MEMORY_BAR_MIB: f64 = 1024.0;

// ---------------------------------------------------------------------------------------------
// The worker: one backend on one model in this process, JSON on stdout, progress on stderr.

pub fn worker(a: &BenchWorkerArgs) -> Result<()> {
    if a.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let start = Instant::now();
    let model = Model::from_path(&a.model)?;
    let info = model.info.clone();
    if is_matcher(a.backend) {
        drop(model);
        return sgm_worker(a, &info);
    }
    let mut extra = json!({});
    let backend: Box<dyn Backend> = match a.backend {
        BenchBackend::Cpu | BenchBackend::CpuAvx2 | BenchBackend::CpuF2 | BenchBackend::CpuDirect | BenchBackend::CpuBf16 | BenchBackend::CpuTractConv | BenchBackend::CpuPlain | BenchBackend::Fused => {
            Box::new(backend::tract::TractBackend::with_options(&model, &tract_options(a))?)
        }
        BenchBackend::Sgm | BenchBackend::SgmOne => unreachable!("handled above"),
        BenchBackend::Gpu => {
            let options = backend::wgpu::GpuOptions { allow_software: true, ..Default::default() };
            let gpu = backend::wgpu::WgpuBackend::new(&model, &options)?;
            extra = json!({
                "gpu_activation_mib": gpu.activation_bytes() as f64 / MIB,
                "gpu_dispatches": gpu.dispatches(),
                "gpu_software": gpu.gpu().is_software(),
            });
            Box::new(gpu)
        }
    };
    drop(model);
    let load_s = start.elapsed().as_secs_f64();
    let mut backend = backend;
    let (top, bottom) = synthetic_pair(info.trained_height, info.trained_width);
    let input = preprocess::prepare(&top, &bottom, &info, Padding::Wrap);
    let rss_setup = vm_hwm_mib();
    let heap_setup = crate::heap::now() as f64 / MIB;
    crate::heap::take_peak();

    let mut disparity = Vec::new();
    for i in 0..a.warmup {
        let t = Instant::now();
        disparity = backend.run(&input)?.disparity;
        eprintln!("warm-up {}/{}: {:.2} s", i + 1, a.warmup, t.elapsed().as_secs_f64());
    }
    let mut network = Vec::with_capacity(a.runs);
    for i in 0..a.runs {
        let t = Instant::now();
        disparity = std::hint::black_box(backend.run(&input)?).disparity;
        network.push(t.elapsed().as_secs_f64());
        eprintln!("network {}/{}: {:.2} s", i + 1, a.runs, network[i]);
    }
    let peak_network = vm_hwm_mib();
    let heap_peak_network = crate::heap::take_peak() as f64 / MIB;
    let mut estimator = if a.backend == BenchBackend::Fused {
        Estimator::fused(info.clone(), backend, Padding::Wrap, sd360_core::sgm::SgmParams::default(), a.threads)?
    } else {
        Estimator::new(info.clone(), backend, Padding::Wrap)
    };
    let describe = estimator.describe();
    let estimate = time_estimates(a.runs, &mut estimator, &top, &bottom)?;
    let peak = vm_hwm_mib();
    drop(estimator); // so that the profile's heap holds one plan, as the timed runs did
    let (mean, std) = mean_std(&disparity);
    if a.profile {
        extra["tract_profile"] = tract_profile(a, &input)?;
    }
    let mut report = json!({
        "backend": backend_name(a.backend),
        "describe": describe,
        "model": a.model.display().to_string(),
        "image_hw": [info.trained_height, info.trained_width],
        "input_hw": [info.input_height, info.input_width],
        "threads": a.threads,
        "warmup": a.warmup,
        "load_s": load_s,
        "network": summary(&network),
        "estimate": summary(&estimate),
        "rss_setup_mib": rss_setup,
        "peak_network_mib": peak_network,
        "heap_setup_mib": heap_setup,
        "heap_peak_network_mib": heap_peak_network,
        "peak_mib": peak,
        "disparity": {"mean_deg": mean, "std_deg": std, "finite": disparity.iter().all(|v| v.is_finite())},
    });
    if let (Value::Object(r), Value::Object(e)) = (&mut report, extra) {
        r.extend(e);
    }
    println!("{report}");
    Ok(())
}

const MIB: f64 = 1024.0 * 1024.0;

/// Seconds of each of `runs` whole estimates of the pair (progress on stderr).
fn time_estimates(runs: usize, estimator: &mut Estimator, top: &ColorImage, bottom: &ColorImage) -> Result<Vec<f64>> {
    let mut seconds = Vec::with_capacity(runs);
    for i in 0..runs {
        let t = Instant::now();
        std::hint::black_box(estimator.estimate(top, bottom, None)?);
        seconds.push(t.elapsed().as_secs_f64());
        eprintln!("estimate {}/{}: {:.2} s", i + 1, runs, seconds[i]);
    }
    Ok(seconds)
}

/// Semi-global matching at the model's size: the matcher alone (`network` in the report, so
/// that the table lines it up with the backends) and the whole estimate with depth.
fn sgm_worker(a: &BenchWorkerArgs, info: &sd360_core::model::ModelInfo) -> Result<()> {
    use sd360_core::sgm::{self, Isa, SgmParams};
    let (top, bottom) = synthetic_pair(info.trained_height, info.trained_width);
    let mut params = SgmParams::default();
    if a.backend == BenchBackend::SgmOne {
        params.coarse_from_rows = None;
    }
    let mut estimator = Estimator::sgm(params.clone(), a.threads)?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(a.threads).build()?;
    let rss_setup = vm_hwm_mib();
    crate::heap::take_peak();
    let mut disparity = Vec::new();
    for i in 0..a.warmup {
        let t = Instant::now();
        disparity = pool.install(|| sgm::estimate(&top, &bottom, &params, Isa::detect()))?.disparity.data;
        eprintln!("warm-up {}/{}: {:.2} s", i + 1, a.warmup, t.elapsed().as_secs_f64());
    }
    let mut matcher = Vec::with_capacity(a.runs);
    for i in 0..a.runs {
        let t = Instant::now();
        disparity = std::hint::black_box(pool.install(|| sgm::estimate(&top, &bottom, &params, Isa::detect()))?)
            .disparity
            .data;
        matcher.push(t.elapsed().as_secs_f64());
        eprintln!("matcher {}/{}: {:.2} s", i + 1, a.runs, matcher[i]);
    }
    let peak_matcher = vm_hwm_mib();
    let heap_peak = crate::heap::take_peak() as f64 / MIB;
    let estimate = time_estimates(a.runs, &mut estimator, &top, &bottom)?;
    let (mean, std) = mean_std(&disparity);
    let report = json!({
        "backend": backend_name(a.backend),
        "describe": estimator.describe(),
        "image_hw": [info.trained_height, info.trained_width],
        "input_hw": [info.trained_height, info.trained_width],
        "threads": a.threads,
        "warmup": a.warmup,
        "load_s": 0.0,
        "network": summary(&matcher),
        "estimate": summary(&estimate),
        "rss_setup_mib": rss_setup,
        "peak_network_mib": peak_matcher,
        "heap_peak_network_mib": heap_peak,
        "peak_mib": vm_hwm_mib(),
        "disparity": {"mean_deg": mean, "std_deg": std, "finite": disparity.iter().all(|v| v.is_finite())},
    });
    println!("{report}");
    Ok(())
}

/// `cpu` is tract with our graph rewrites and kernels, `cpu-avx2` the same on the AVX2 kernels,
/// `cpu-f2` with F(2, 3) tiles only, `cpu-direct` without Winograd, `cpu-bf16` with bf16 products
/// on the 2-D layers, `cpu-tract-conv` the rewrites on tract's convolutions, `cpu-plain` the
/// export as it is.
fn tract_options(a: &BenchWorkerArgs) -> backend::tract::TractOptions {
    use backend::tract::{Isa, Precision, Tiles, TractOptions};
    let kernel = match a.backend {
        BenchBackend::Cpu | BenchBackend::CpuF2 | BenchBackend::CpuDirect | BenchBackend::CpuBf16 | BenchBackend::Fused => TractOptions::default().kernel,
        BenchBackend::CpuAvx2 => Some(Isa::Avx2),
        _ => None,
    };
    let precision = if a.backend == BenchBackend::CpuBf16 { Precision::Bf16 } else { Precision::Fp32 };
    let winograd = match a.backend {
        BenchBackend::CpuDirect => None,
        BenchBackend::CpuF2 => Some(Tiles::F2),
        _ => Some(Tiles::Chosen),
    };
    TractOptions { threads: a.threads, rewrite: a.backend != BenchBackend::CpuPlain, kernel, winograd, precision }
}

/// One more run of a freshly planned tract backend (after the memory peaks were read), timing
/// every node: seconds per operator kind, and the slowest nodes.
fn tract_profile(a: &BenchWorkerArgs, input: &preprocess::NetworkInput) -> Result<Value> {
    let tract = backend::tract::TractBackend::with_options(&Model::from_path(&a.model)?, &tract_options(a))?;
    let mut nodes = tract.profile_with_heap(input, Some(&crate::heap::take_peak))?;
    let total: f64 = nodes.iter().map(|n| n.seconds).sum();
    let mut by_op: Vec<(String, f64, usize)> = Vec::new();
    for n in &nodes {
        match by_op.iter_mut().find(|(op, _, _)| *op == n.op) {
            Some(e) => {
                e.1 += n.seconds;
                e.2 += 1;
            }
            None => by_op.push((n.op.clone(), n.seconds, 1)),
        }
    }
    by_op.sort_by(|x, y| y.1.total_cmp(&x.1));
    // The same per layer kind (operator and what it says of itself): where the nodes of one
    // shape add up, which is what a kernel change attacks.
    let mut by_layer: Vec<(&str, &str, f64, usize)> = Vec::new();
    for n in nodes.iter().filter(|n| !n.detail.is_empty()) {
        match by_layer.iter_mut().find(|(op, detail, _, _)| *op == n.op && *detail == n.detail) {
            Some(e) => {
                e.2 += n.seconds;
                e.3 += 1;
            }
            None => by_layer.push((&n.op, &n.detail, n.seconds, 1)),
        }
    }
    by_layer.sort_by(|x, y| y.2.total_cmp(&x.2));
    let by_layer: Vec<Value> = by_layer.iter().take(16).map(|(op, detail, s, n)| json!({"op": op, "detail": detail, "seconds": s, "nodes": n})).collect();
    let mib = |b: u64| b as f64 / MIB;
    // Where the tensors alive at once weigh most (what bounds the peak memory), with the
    // largest single outputs: the order in which to attack the memory.
    let peak = nodes.iter().max_by_key(|n| n.live_bytes).map(|n| json!({"op": n.op, "name": n.name, "live_mib": mib(n.live_bytes)}));
    // Where the counted heap stood highest: the nodes to look at first for the memory bar.
    let mut by_heap: Vec<&backend::tract::NodeTime> = nodes.iter().filter(|n| n.heap_peak_bytes.is_some()).collect();
    by_heap.sort_by_key(|n| std::cmp::Reverse(n.heap_peak_bytes));
    let heap_peaks: Vec<Value> = by_heap.iter().take(8).map(|n| json!({"op": n.op, "name": n.name, "heap_mib": mib(n.heap_peak_bytes.unwrap_or(0))})).collect();
    let mut largest: Vec<&backend::tract::NodeTime> = nodes.iter().collect();
    largest.sort_by_key(|n| std::cmp::Reverse(n.output_bytes));
    let largest: Vec<Value> = largest.iter().take(8).map(|n| json!({"op": n.op, "name": n.name, "output_mib": mib(n.output_bytes)})).collect();
    nodes.sort_by(|x, y| y.seconds.total_cmp(&x.seconds));
    Ok(json!({
        "total_s": total,
        "tensor_peak": peak,
        "heap_peaks": heap_peaks,
        "largest_outputs": largest,
        "by_layer": by_layer,
        "by_op": by_op.iter().map(|(op, s, n)| json!({"op": op, "seconds": s, "nodes": n})).collect::<Vec<_>>(),
        "slowest": nodes.iter().take(12).map(|n| json!({"op": n.op, "name": n.name, "detail": n.detail, "seconds": n.seconds})).collect::<Vec<_>>(),
    }))
}

fn print_profiles(report: &Value) {
    for w in report["workers"].as_array().into_iter().flatten() {
        let p = &w["tract_profile"];
        let Some(total) = p["total_s"].as_f64() else { continue };
        println!(
            "\nwhere tract's time goes, {} ({:?}), one profiled run of {total:.2} s:",
            w["backend"].as_str().unwrap_or("?"),
            w["input_hw"]
        );
        for e in p["by_op"].as_array().into_iter().flatten().take(10) {
            let s = e["seconds"].as_f64().unwrap_or(0.0);
            println!("  {:<28} {:>8.3} s {:>5.1} %  ({} nodes)", e["op"].as_str().unwrap_or(""), s, 100.0 * s / total, e["nodes"]);
        }
        println!("  by layer kind:");
        for e in p["by_layer"].as_array().into_iter().flatten().take(10) {
            let s = e["seconds"].as_f64().unwrap_or(0.0);
            println!("    {:<24} {:>8.3} s {:>5.1} %  {} x {}", e["op"].as_str().unwrap_or(""), s, 100.0 * s / total, e["nodes"], e["detail"].as_str().unwrap_or(""));
        }
        println!("  slowest nodes:");
        for e in p["slowest"].as_array().into_iter().flatten().take(6) {
            println!("    {:<24} {:>8.3} s  {}  ({})", e["op"].as_str().unwrap_or(""), e["seconds"].as_f64().unwrap_or(0.0), e["name"].as_str().unwrap_or(""), e["detail"].as_str().unwrap_or(""));
        }
        let peak = &p["tensor_peak"];
        println!(
            "  tensors alive at once: at most {:.0} MiB, while {} ran ({}); largest outputs:",
            peak["live_mib"].as_f64().unwrap_or(0.0),
            peak["name"].as_str().unwrap_or("?"),
            peak["op"].as_str().unwrap_or("?")
        );
        for e in p["largest_outputs"].as_array().into_iter().flatten().take(4) {
            println!("    {:<24} {:>8.1} MiB  {}", e["op"].as_str().unwrap_or(""), e["output_mib"].as_f64().unwrap_or(0.0), e["name"].as_str().unwrap_or(""));
        }
        let heap = &p["heap_peaks"][0];
        if let Some(m) = heap["heap_mib"].as_f64() {
            println!(
                "  heap (counted): {:.0} MiB held before the run (the plan, the input), at most {m:.0} MiB, while {} ran ({})",
                w["heap_setup_mib"].as_f64().unwrap_or(f64::NAN),
                heap["name"].as_str().unwrap_or("?"),
                heap["op"].as_str().unwrap_or("?")
            );
        }
    }
}

/// The engines that run semi-global matching instead of the network.
fn is_matcher(b: BenchBackend) -> bool {
    matches!(b, BenchBackend::Sgm | BenchBackend::SgmOne)
}

fn backend_name(b: BenchBackend) -> &'static str {
    match b {
        BenchBackend::Cpu => "cpu",
        BenchBackend::CpuAvx2 => "cpu-avx2",
        BenchBackend::CpuDirect => "cpu-direct",
        BenchBackend::CpuF2 => "cpu-f2",
        BenchBackend::CpuBf16 => "cpu-bf16",
        BenchBackend::CpuTractConv => "cpu-tract-conv",
        BenchBackend::CpuPlain => "cpu-plain",
        BenchBackend::Gpu => "gpu",
        BenchBackend::Sgm => "sgm",
        BenchBackend::SgmOne => "sgm-one",
        BenchBackend::Fused => "fused",
    }
}

/// A smooth, textured top/bottom pair at the model's own size (so no resizing is timed), the
/// bottom view shifted up by a few rows. Timings do not depend on the pixel values.
fn synthetic_pair(h: usize, w: usize) -> (ColorImage, ColorImage) {
    let image = |shift: f32| {
        let mut data = Vec::with_capacity(h * w * 3);
        for r in 0..h {
            for c in 0..w {
                let (y, x) = ((r as f32 + shift) / h as f32, c as f32 / w as f32);
                let t = std::f32::consts::TAU;
                for k in 0..3 {
                    let k = k as f32;
                    let v = 0.5
                        + 0.2 * (t * (3.0 + k) * x + 5.0 * y).sin()
                        + 0.15 * (t * (11.0 + 2.0 * k) * y + 3.0 * (t * 2.0 * x).sin()).sin()
                        + 0.1 * (t * (23.0 * x + 17.0 * y + k)).sin();
                    data.push(v.clamp(0.0, 1.0));
                }
            }
        }
        ColorImage { height: h, width: w, data }
    };
    (image(0.0), image(4.0))
}

fn mean_std(v: &[f32]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = v.len() as f64;
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

fn summary(times: &[f64]) -> Value {
    json!({
        "times_s": times,
        "median_s": sd360_core::eval::report::median(times),
        "min_s": times.iter().copied().fold(f64::INFINITY, f64::min),
        "max_s": times.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    })
}

/// Peak resident memory of this process so far (Linux `VmHWM`), MiB.
fn vm_hwm_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

fn load_average() -> Option<[f64; 3]> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    let v: Vec<f64> = text.split_whitespace().take(3).filter_map(|s| s.parse().ok()).collect();
    v.try_into().ok()
}

fn cpu_model() -> Option<String> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("model name"))?;
    Some(line.split_once(':')?.1.trim().to_owned())
}

// ---------------------------------------------------------------------------------------------
// The command.

/// One model to time: where it is and what it takes.
struct BenchModel {
    path: PathBuf,
    image_hw: [usize; 2],
    input_hw: [usize; 2],
}

/// One table row.
struct Row {
    image_hw: [usize; 2],
    input_hw: [usize; 2],
    engine: String,
    /// `None` when it failed.
    median: Option<f64>,
    min: f64,
    max: f64,
    peak_mib: Option<f64>,
    error: Option<String>,
}

pub fn bench(a: &BenchArgs) -> Result<()> {
    check_args(a)?;
    let wall = Instant::now();
    let load_before = load_average();
    let root = repo_root();
    let cache = match (&a.cache, &root) {
        (Some(c), _) => Some(c.clone()),
        (None, Some(r)) => Some(r.join("target/bench")),
        (None, None) => None,
    };
    let use_python = !a.no_python && a.model.is_none();
    let mut notes: Vec<String> = Vec::new();
    if a.model.is_some() && !a.no_python {
        notes.push(
            "--model: PyTorch and onnxruntime not timed (a model file holds no PyTorch weights), so no ratios".into(),
        );
    }
    let backends = choose_backends(a, &mut notes);
    let python = a.python.clone().unwrap_or_else(|| match &root {
        Some(r) if r.join(".venv/bin/python").is_file() => r.join(".venv/bin/python"),
        _ => PathBuf::from("python3"),
    });
    let models_needed = a.model.as_ref().map_or(a.sizes.len(), |_| 1);
    let steps = usize::from(use_python) * (1 + models_needed) + models_needed * backends.len();
    let bar = ProgressBar::new(steps as u64).with_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} [{elapsed_precise}] {prefix} {wide_msg}")
            .expect("progress template"),
    );
    bar.enable_steady_tick(Duration::from_millis(250));

    // The models.
    let mut python_models = Value::Null;
    let model_paths: Vec<PathBuf> = if let Some(m) = &a.model {
        vec![m.clone()]
    } else {
        let cache = cache.as_ref().ok_or_else(|| {
            anyhow!("cannot find python-export/ (run from the repository, or pass --cache, or --model FILE)")
        })?;
        if use_python {
            bar.set_prefix("exporting the models (python)");
            let report = run_python(a, &a.sizes, &python, root.as_deref(), cache, true, &bar).context(
                "python-export could not build the benchmark models (--model FILE --no-python runs without Python)",
            )?;
            bar.inc(1);
            python_models = report["models"].clone();
            let paths: Option<Vec<PathBuf>> = report["models"]
                .as_array()
                .map(|v| v.iter().filter_map(|m| m["onnx"].as_str().map(PathBuf::from)).collect());
            paths
                .filter(|p| p.len() == a.sizes.len())
                .ok_or_else(|| anyhow!("python-export's report lists no models"))?
        } else {
            a.sizes
                .iter()
                .map(|&h| {
                    let p = cache.join(format!("paper-h{h}-seed{}", a.seed)).join("model.onnx");
                    if p.is_file() {
                        Ok(p)
                    } else {
                        Err(anyhow!("{}: not exported yet; run once without --no-python, or give --model", p.display()))
                    }
                })
                .collect::<Result<_>>()?
        }
    };
    let mut models = Vec::new();
    for path in model_paths {
        let m = Model::from_path(&path)?;
        models.push(BenchModel {
            path,
            image_hw: [m.info.trained_height, m.info.trained_width],
            input_hw: [m.info.input_height, m.info.input_width],
        });
    }

    // Our backends, each model in its own process.
    // On Linux, /proc/self/exe runs this very binary even if a build replaces the file meanwhile.
    let exe = match Path::new("/proc/self/exe") {
        p if p.exists() => p.to_owned(),
        _ => std::env::current_exe().context("cannot find this executable to run the workers")?,
    };
    let mut workers = Vec::new();
    let mut rows = Vec::new();
    let mut failures = 0;
    let mut python_reports: Vec<Value> = Vec::new();
    for m in &models {
        // PyTorch and onnxruntime on this size first, each engine in its own process, so the
        // baseline is measured next to our backends (the load of these machines drifts).
        if use_python {
            bar.set_prefix(format!("{}x{} PyTorch and onnxruntime (python)", m.image_hw[0], m.image_hw[1]));
            bar.set_message("");
            let cache = cache.as_deref().expect("checked above");
            match run_python(a, &[m.image_hw[0]], &python, root.as_deref(), cache, false, &bar) {
                Ok(report) => {
                    for r in report["results"].as_array().into_iter().flatten() {
                        let name = r["engine"].as_str().unwrap_or("?");
                        let engine =
                            PYTHON_ENGINES.iter().find(|(k, _)| *k == name).map_or(name, |(_, l)| l).to_owned();
                        let error = r["error"].as_str().map(str::to_owned);
                        failures += usize::from(error.is_some());
                        rows.push(Row {
                            image_hw: m.image_hw,
                            input_hw: m.input_hw,
                            engine,
                            median: r["median_s"].as_f64(),
                            min: r["min_s"].as_f64().unwrap_or(f64::NAN),
                            max: r["max_s"].as_f64().unwrap_or(f64::NAN),
                            peak_mib: r["peak_mib"].as_f64(),
                            error,
                        });
                        bar.suspend(|| {
                            eprintln!(
                                "sd360 bench: {}x{} {name}: median {:.3} s, peak {:.0} MiB",
                                m.image_hw[0],
                                m.image_hw[1],
                                r["median_s"].as_f64().unwrap_or(f64::NAN),
                                r["peak_mib"].as_f64().unwrap_or(f64::NAN)
                            )
                        });
                    }
                    for sk in report["skipped"].as_array().into_iter().flatten() {
                        let note = format!(
                            "{} not timed: {}",
                            sk["engine"].as_str().unwrap_or("?"),
                            sk["reason"].as_str().unwrap_or("?")
                        );
                        if !notes.contains(&note) {
                            notes.push(note);
                        }
                    }
                    python_reports.push(report);
                }
                Err(e) => {
                    failures += 1;
                    let message = format!("{e:#}");
                    bar.suspend(|| eprintln!("sd360 bench: the Python timings failed: {message}"));
                    notes.push(format!("Python timings at {} rows failed: {message}", m.image_hw[0]));
                }
            }
            bar.inc(1);
        }
        for &b in &backends {
            let label = format!("{}x{} {}", m.image_hw[0], m.image_hw[1], backend_name(b));
            bar.set_prefix(label.clone());
            bar.set_message("");
            let mut cmd = Command::new(&exe);
            cmd.arg("bench-worker")
                .arg("--model")
                .arg(&m.path)
                .arg("--backend")
                .arg(backend_name(b))
                .args(["--runs", &a.runs.to_string(), "--warmup", &a.warmup.to_string()])
                .args(["--threads", &a.threads.to_string()]);
            if a.profile && !(b == BenchBackend::Gpu || is_matcher(b)) {
                cmd.arg("--profile");
            }
            let result = run_child(cmd, &bar).and_then(|out| {
                let last = out.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("");
                serde_json::from_str::<Value>(last).with_context(|| format!("worker output is not JSON: {last:?}"))
            });
            bar.inc(1);
            match result {
                Ok(w) => {
                    let first = if is_matcher(b) { "matcher" } else { "network" };
                    for (kind, key, peak_key) in
                        [(first, "network", "peak_network_mib"), ("estimate", "estimate", "peak_mib")]
                    {
                        let s = &w[key];
                        rows.push(Row {
                            image_hw: m.image_hw,
                            input_hw: m.input_hw,
                            engine: format!("sd360 {} {kind}", backend_name(b)),
                            median: s["median_s"].as_f64(),
                            min: s["min_s"].as_f64().unwrap_or(f64::NAN),
                            max: s["max_s"].as_f64().unwrap_or(f64::NAN),
                            peak_mib: w[peak_key].as_f64(),
                            error: None,
                        });
                    }
                    let r = rows.last().unwrap();
                    bar.suspend(|| {
                        eprintln!(
                            "sd360 bench: {label}: network median {:.3} s, peak {:.0} MiB",
                            w["network"]["median_s"].as_f64().unwrap_or(f64::NAN),
                            r.peak_mib.unwrap_or(f64::NAN)
                        )
                    });
                    workers.push(w);
                }
                Err(e) => {
                    failures += 1;
                    let message = format!("{e:#}");
                    bar.suspend(|| eprintln!("sd360 bench: {label} failed: {message}"));
                    workers.push(
                        json!({"backend": backend_name(b), "model": m.path.display().to_string(), "error": message}),
                    );
                    rows.push(Row {
                        image_hw: m.image_hw,
                        input_hw: m.input_hw,
                        engine: format!("sd360 {}", backend_name(b)),
                        median: None,
                        min: f64::NAN,
                        max: f64::NAN,
                        peak_mib: None,
                        error: Some(message),
                    });
                }
            }
        }
    }

    bar.set_prefix("rig re-projection (one thread)");
    let rig = super::bench_rig::time_reprojection(a.runs)?;
    bar.finish_and_clear();
    let load_after = load_average();

    // Ratios against PyTorch fp32 of the same size, sorted by size.
    rows.sort_by_key(|r| r.image_hw[0]);
    let baseline = |r: &Row| {
        rows.iter().find(|b| b.image_hw == r.image_hw && b.engine == PYTHON_ENGINES[0].1 && b.median.is_some())
    };
    let ratios: Vec<(Option<f64>, Option<f64>)> = rows
        .iter()
        .map(|r| match (baseline(r), r.median) {
            (Some(b), Some(t)) => (Some(t / b.median.unwrap()), r.peak_mib.zip(b.peak_mib).map(|(p, q)| p / q)),
            _ => (None, None),
        })
        .collect();
    let verdict = verdict(&rows, &ratios);
    let report = json!({
        "format": REPORT_FORMAT,
        "command": std::env::args().collect::<Vec<_>>(),
        "profile": if cfg!(debug_assertions) { "dev" } else { "release" },
        "machine": {
            "cpus": std::thread::available_parallelism().map_or(1, |n| n.get()),
            "cpu_model": cpu_model(),
            "load_average_before": load_before,
            "load_average_after": load_after,
        },
        "settings": {
            "sizes": a.model.is_none().then_some(&a.sizes), "runs": a.runs, "warmup": a.warmup, "threads": a.threads, "seed": a.seed,
            "backends": backends.iter().map(|&b| backend_name(b)).collect::<Vec<_>>(),
            "python": use_python.then(|| python.display().to_string()),
            "model": a.model.as_ref().map(|p| p.display().to_string()),
        },
        "baseline": PYTHON_ENGINES[0].0,
        "rows": rows.iter().zip(&ratios).map(|(r, (t, p))| json!({
            "image_hw": r.image_hw, "input_hw": r.input_hw, "engine": r.engine,
            "median_s": r.median, "min_s": r.median.map(|_| r.min), "max_s": r.median.map(|_| r.max),
            "peak_mib": r.peak_mib, "time_ratio": t, "peak_ratio": p, "error": r.error,
        })).collect::<Vec<_>>(),
        "verdict": verdict,
        "rig_reprojection": rig,
        "workers": workers,
        "python_models": python_models,
        "python": python_reports,
        "notes": notes,
        "wall_s": wall.elapsed().as_secs_f64(),
    });
    if let Some(p) = &a.json {
        let text = serde_json::to_string_pretty(&report).expect("serialisable") + "\n";
        sd360_core::io::write_atomic(p, |w| w.write_all(text.as_bytes()))?;
    }
    print_table(a, &rows, &ratios, &report);
    super::bench_rig::print(&report["rig_reprojection"]);
    print_profiles(&report);
    if failures > 0 {
        bail!("{failures} of the measurements failed (see above)");
    }
    Ok(())
}

fn check_args(a: &BenchArgs) -> Result<()> {
    if a.runs == 0 {
        bail!("--runs must be at least 1");
    }
    if a.model.is_none() {
        if a.sizes.is_empty() {
            bail!("--sizes needs at least one height");
        }
        if let Some(h) = a.sizes.iter().find(|&&h| h == 0 || h % 16 != 0) {
            bail!("--sizes: {h} is not a positive multiple of 16");
        }
    }
    if let Some(p) = &a.json {
        if !has_extension(p, "json") {
            bail!("{}: expected a .json file", p.display());
        }
        let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        if !dir.is_dir() {
            bail!("{}: output directory {} does not exist", p.display(), dir.display());
        }
    }
    if let Some(m) = &a.model {
        if !m.is_file() {
            bail!("{}: no such model file", m.display());
        }
    }
    Ok(())
}

/// `--backends`, or cpu plus gpu when a hardware adapter exists (a software one would take hours
/// on the 512-row model: lavapipe runs about 1-2 GFLOP/s, the model is 1.66 TFLOP).
fn choose_backends(a: &BenchArgs, notes: &mut Vec<String>) -> Vec<BenchBackend> {
    if let Some(b) = &a.backends {
        let mut v = b.clone();
        v.dedup();
        return v;
    }
    let adapters = backend::wgpu::context::adapters();
    let infos: Vec<_> = adapters.iter().map(|a| a.get_info()).collect();
    if infos.iter().any(|i| !backend::wgpu::context::is_software(i)) {
        vec![BenchBackend::Cpu, BenchBackend::Gpu, BenchBackend::Sgm]
    } else {
        let names: Vec<String> = infos.iter().map(backend::wgpu::context::describe_adapter).collect();
        notes.push(if names.is_empty() {
            "gpu not timed: no GPU adapter".into()
        } else {
            format!("gpu not timed: only software adapters ({}); --backends gpu forces it", names.join(", "))
        });
        vec![BenchBackend::Cpu, BenchBackend::Sgm]
    }
}

/// The repository (for python-export/, .venv and target/bench): from the current directory up,
/// else where this binary was built from.
fn repo_root() -> Option<PathBuf> {
    let is_root = |d: &Path| d.join("python-export/sd360_torch/__init__.py").is_file();
    if let Ok(cwd) = std::env::current_dir() {
        if let Some(d) = cwd.ancestors().find(|d| is_root(d)) {
            return Some(d.to_owned());
        }
    }
    let built = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    is_root(&built).then(|| built.canonicalize().unwrap_or(built))
}

/// `python -m sd360_torch bench` at `sizes` (only the export with `prepare_only`); its JSON report.
fn run_python(
    a: &BenchArgs,
    sizes: &[usize],
    python: &Path,
    root: Option<&Path>,
    cache: &Path,
    prepare_only: bool,
    bar: &ProgressBar,
) -> Result<Value> {
    let root = root.ok_or_else(|| anyhow!("cannot find python-export/ (run sd360 bench from the repository)"))?;
    std::fs::create_dir_all(cache).with_context(|| format!("{}: cannot create", cache.display()))?;
    let cache = cache.canonicalize().unwrap_or_else(|_| cache.to_owned());
    let out = cache.join(format!(".python-report-{}.json", std::process::id()));
    let sizes: Vec<String> = sizes.iter().map(|h| h.to_string()).collect();
    let mut cmd = Command::new(python);
    let pythonpath = match std::env::var_os("PYTHONPATH") {
        Some(p) if !p.is_empty() => {
            let mut v = root.join("python-export").into_os_string();
            v.push(":");
            v.push(p);
            v
        }
        _ => root.join("python-export").into_os_string(),
    };
    cmd.env("PYTHONPATH", pythonpath).args(["-m", "sd360_torch"]);
    if a.threads > 0 {
        cmd.args(["--threads", &a.threads.to_string()]);
    }
    cmd.arg("bench")
        .args(["--sizes", &sizes.join(","), "--seed", &a.seed.to_string()])
        .args(["--runs", &a.runs.to_string(), "--warmup", &a.warmup.to_string()])
        .arg("--cache")
        .arg(&cache)
        .arg("--json")
        .arg(&out);
    if prepare_only {
        cmd.arg("--prepare-only");
    }
    let result =
        run_child(cmd, bar).with_context(|| format!("{} -m sd360_torch bench", python.display())).and_then(|_| {
            let text = std::fs::read_to_string(&out).with_context(|| format!("{}: no report", out.display()))?;
            serde_json::from_str::<Value>(&text).with_context(|| format!("{}: not JSON", out.display()))
        });
    let _ = std::fs::remove_file(&out);
    result
}

/// Runs a child with stdout collected and stderr shown, line by line, as the bar's message;
/// on failure the error carries the last lines of its stderr.
fn run_child(mut cmd: Command, bar: &ProgressBar) -> Result<String> {
    let program = cmd.get_program().to_string_lossy().into_owned();
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot run {program}"))?;
    let stderr = child.stderr.take().expect("piped");
    let mut stdout = child.stdout.take().expect("piped");
    let (out, tail) = std::thread::scope(|s| {
        let reader = s.spawn(move || {
            let mut tail: Vec<String> = Vec::new();
            for line in BufReader::new(stderr).lines().map_while(|l| l.ok()) {
                bar.set_message(line.trim().to_owned());
                tail.push(line);
                if tail.len() > 20 {
                    tail.remove(0);
                }
            }
            tail
        });
        let mut out = String::new();
        let _ = stdout.read_to_string(&mut out);
        (out, reader.join().unwrap_or_default())
    });
    let status = child.wait().with_context(|| format!("waiting for {program}"))?;
    if !status.success() {
        bail!("{program} exited with {status}:\n{}", tail.join("\n"));
    }
    Ok(out)
}

/// The bar for the CPU path at 512 rows: faster than PyTorch fp32, under 1 GiB peak.
fn verdict(rows: &[Row], ratios: &[(Option<f64>, Option<f64>)]) -> Value {
    let Some(i) =
        rows.iter().position(|r| r.image_hw[0] == 512 && r.engine == "sd360 cpu network" && r.median.is_some())
    else {
        return Value::Null;
    };
    json!({
        "size": "512x1024",
        "time_ratio_vs_torch_fp32": ratios[i].0,
        "ahead_of_pytorch": ratios[i].0.map(|t| t < 1.0),
        "peak_mib": rows[i].peak_mib,
        "under_1_gib": rows[i].peak_mib.map(|p| p < MEMORY_BAR_MIB),
    })
}

/// 5306215 -> "5,306,215".
fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i) % 3 == 0 {
            out.push(',');
        }
        out.push(c);
    }
    out
}

fn print_table(a: &BenchArgs, rows: &[Row], ratios: &[(Option<f64>, Option<f64>)], report: &Value) {
    let models = &report["python_models"];
    let what = match (a.model.as_ref(), models.get(0)) {
        (Some(m), _) => format!("model {}", m.display()),
        (None, Some(m)) => format!(
            "full 360SD-Net ({} parameters), seeded random weights (seed {}, BatchNorm tamed)",
            m["parameters"].as_u64().map_or("?".to_owned(), thousands),
            a.seed
        ),
        (None, None) => format!("full 360SD-Net from the cache (seed {})", a.seed),
    };
    println!("sd360 bench: {what}; {} timed runs after {} warm-up; per pair, seconds", a.runs, a.warmup);
    println!(
        "{:<9} {:<9} {:<24} {:>9} {:>17} {:>9} {:>10} {:>10}",
        "image", "graph", "engine", "median s", "min-max s", "peak MiB", "time/PT32", "peak/PT32"
    );
    let ratio = |v: Option<f64>| v.map_or("-".to_owned(), |v| format!("{v:.2}"));
    for (r, (t, p)) in rows.iter().zip(ratios) {
        let hw = |v: [usize; 2]| format!("{}x{}", v[0], v[1]);
        match (&r.error, r.median) {
            (None, Some(m)) => println!(
                "{:<9} {:<9} {:<24} {:>9.3} {:>17} {:>9} {:>10} {:>10}",
                hw(r.image_hw),
                hw(r.input_hw),
                r.engine,
                m,
                format!("{:.3}-{:.3}", r.min, r.max),
                r.peak_mib.map_or("-".to_owned(), |p| format!("{p:.0}")),
                ratio(*t),
                ratio(*p)
            ),
            (e, _) => println!(
                "{:<9} {:<9} {:<24} failed: {}",
                hw(r.image_hw),
                hw(r.input_hw),
                r.engine,
                e.as_deref().unwrap_or("no timing").lines().next().unwrap_or("")
            ),
        }
    }
    println!("PT32 = PyTorch fp32 of the same size, this run (ratio < 1: faster / smaller). \"network\" times");
    println!("Backend::run on a prepared input; \"estimate\" the whole pair (pre/post-processing too).");
    println!("peak = the measuring process's peak resident memory (VmHWM), model loading included.");
    let mut engines: Vec<String> = Vec::new();
    for w in report["workers"].as_array().into_iter().flatten() {
        if let Some(d) = w["describe"].as_str() {
            let mut line = format!("sd360 {}: {d}", w["backend"].as_str().unwrap_or("?"));
            if let Some(mib) = w["gpu_activation_mib"].as_f64() {
                line += &format!(
                    " ({:.0} MiB of GPU activation buffers at {}x{}, not in peak)",
                    mib, w["input_hw"][0], w["input_hw"][1]
                );
            }
            if !engines.contains(&line) {
                engines.push(line);
            }
        }
    }
    let python = report["python"].as_array().into_iter().flatten();
    for r in python.flat_map(|p| p["results"].as_array().into_iter().flatten()) {
        if let Some(l) = r["label"].as_str() {
            let line = l.to_owned();
            if !engines.contains(&line) {
                engines.push(line);
            }
        }
    }
    for e in engines {
        println!("  {e}");
    }
    let load = |v: &Value| {
        v.as_array().map_or("n/a".to_owned(), |v| {
            v.iter().map(|x| format!("{:.2}", x.as_f64().unwrap_or(f64::NAN))).collect::<Vec<_>>().join(" ")
        })
    };
    println!(
        "machine: {} CPUs ({}); load average (1/5/15 min) before {}, after {}; sd360 built with the {} profile",
        report["machine"]["cpus"],
        report["machine"]["cpu_model"].as_str().unwrap_or("unknown CPU"),
        load(&report["machine"]["load_average_before"]),
        load(&report["machine"]["load_average_after"]),
        report["profile"].as_str().unwrap_or("?"),
    );
    let v = &report["verdict"];
    if !v.is_null() {
        let yes = |b: &Value| match b.as_bool() {
            Some(true) => "yes",
            Some(false) => "no",
            None => "n/a",
        };
        println!(
            "bar at 512x1024, sd360 cpu network: ahead of PyTorch fp32: {} (time ratio {}); under 1 GiB peak: {} ({} MiB)",
            yes(&v["ahead_of_pytorch"]),
            ratio(v["time_ratio_vs_torch_fp32"].as_f64()),
            yes(&v["under_1_gib"]),
            v["peak_mib"].as_f64().map_or("-".to_owned(), |p| format!("{p:.0}"))
        );
    }
    for n in report["notes"].as_array().into_iter().flatten() {
        println!("note: {}", n.as_str().unwrap_or(""));
    }
    if let Some(p) = &a.json {
        println!("report: {}", p.display());
    }
}
