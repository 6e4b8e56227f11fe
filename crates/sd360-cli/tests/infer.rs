//! `sd360 infer` end to end: the fixture model through the CLI on each backend, and the built-in
//! default model on the example pair.

use sd360_core::io::maps;
use sd360_core::MapKind;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

fn sd360(args: &[&Path]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sd360")).args(args).output().expect("run sd360")
}

fn p(s: &str) -> &Path {
    Path::new(s)
}

/// `sd360 infer` of the fixture pair with the fixture model, and `flags`.
fn fixture_infer(flags: &[&Path]) -> Output {
    let (top, bottom, model) = (repo("tests/fixtures/top.png"), repo("tests/fixtures/bottom.png"), repo("tests/fixtures/tiny.onnx"));
    let mut args = vec![p("infer"), &top, &bottom, p("--model"), &model];
    args.extend_from_slice(flags);
    sd360(&args)
}

/// Runs the fixture pair through the CLI on `backend` and returns the disparity's 99.9 % quantile
/// of |CLI − PyTorch| and the stderr.
fn fixture_through_the_cli(backend: &str) -> (f32, String) {
    // The fixture pair was pre-processed exactly as the CLI does (mode "ours", no padding), so the
    // CLI's disparity must match PyTorch's `disparity.npy` to fp32 accuracy, apart from 8-bit PNG
    // input (the PNGs are what the .npy inputs were made from).
    let dir = tempfile::tempdir().unwrap();
    let disp = dir.path().join("disp.npy");
    let depth = dir.path().join("depth.exr");
    let o = fixture_infer(&[p("-o"), &depth, p("--disparity"), &disp, p("--threads"), p("2"), p("--backend"), p(backend)]);
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{stderr}");
    let got = maps::read_map(&disp, MapKind::Disparity).unwrap();
    let file = std::fs::File::open(repo("tests/fixtures/disparity.npy")).unwrap();
    let want: ndarray::ArrayD<f32> = ndarray_npy::ReadNpyExt::read_npy(file).unwrap();
    let mut diffs: Vec<f32> = got.data.iter().zip(want.iter()).map(|(a, b)| (a - b).abs()).collect();
    assert_eq!(diffs.len(), want.len());
    diffs.sort_unstable_by(f32::total_cmp);
    let q999 = diffs[(diffs.len() - 1) * 999 / 1000];
    let depth = maps::read_map(&depth, MapKind::Depth).unwrap();
    assert_eq!(depth, got.disparity_to_depth(0.2));
    (q999, stderr)
}

#[test]
fn fixture_model_through_the_cli_matches_pytorch_on_the_cpu() {
    let (q999, stderr) = fixture_through_the_cli("cpu");
    assert!(q999 < 1e-3, "99.9 % quantile {q999}");
    assert!(stderr.contains("running on tract"), "{stderr}");
    // on a CPU with our kernels, the 3x3(x3) convolutions run as Winograd unless asked not to
    let vector = sd360_core::backend::tract::Isa::detect().is_vector();
    assert_eq!(stderr.contains("Winograd F(4, 3) on planes and rows where it applies"), vector, "{stderr}");
    let (q999, stderr) = fixture_through_the_cli("cpu-direct");
    assert!(q999 < 1e-3, "direct kernel: 99.9 % quantile {q999}");
    assert!(stderr.contains("running on tract") && !stderr.contains("Winograd"), "{stderr}");
}

/// `--precision bf16` runs the Winograd products in bf16 where the CPU has AVX512-BF16, says so,
/// and elsewhere fails before writing anything; it is refused for the GPU. (Model files get fp32
/// under `auto`: the test above sees fp32 Winograd without bf16.)
#[test]
fn precision_bf16_runs_where_the_cpu_has_it() {
    let dir = tempfile::tempdir().unwrap();
    let disp = dir.path().join("disp.npy");
    let run = |backend: &str| {
        let o = fixture_infer(&[p("--disparity"), &disp, p("--precision"), p("bf16"), p("--backend"), p(backend)]);
        (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let (ok, stderr) = run("cpu");
    if sd360_core::backend::tract::bf16_available() {
        assert!(ok && stderr.contains("F(2, 3) with bf16 products on the 2-D ones where it applies"), "{stderr}");
        let got = maps::read_map(&disp, MapKind::Disparity).unwrap();
        assert!(got.data.iter().all(|v| v.is_finite()));
        std::fs::remove_file(&disp).unwrap();
    } else {
        assert!(!ok && stderr.contains("AVX512-BF16"), "{stderr}");
        assert!(!disp.exists());
    }
    let (ok, stderr) = run("gpu");
    assert!(!ok && stderr.contains("not --backend gpu"), "{stderr}");
    assert!(!disp.exists());
}

#[test]
fn fixture_model_through_the_cli_matches_pytorch_on_the_gpu() {
    if std::env::var_os("SD360_SKIP_GPU_TESTS").is_some() {
        return;
    }
    let (q999, stderr) = fixture_through_the_cli("gpu");
    assert!(q999 < 1e-3, "99.9 % quantile {q999}");
    assert!(stderr.contains("running on wgpu"), "{stderr}");
}

/// `auto` takes a hardware GPU when there is one and says why when it falls back to the CPU.
#[test]
fn auto_backend_says_what_runs_and_why() {
    let (q999, stderr) = fixture_through_the_cli("auto");
    assert!(q999 < 1e-3, "99.9 % quantile {q999}");
    let on_cpu = stderr.contains("running on tract");
    assert!(on_cpu || stderr.contains("running on wgpu"), "{stderr}");
    if on_cpu {
        assert!(stderr.contains("GPU backend unavailable ("), "no reason given for the CPU: {stderr}");
    }
}

#[test]
fn bad_inputs_are_reported_without_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("depth.exr");
    let small = dir.path().join("small.png");
    sd360_core::io::color::write_rgb8_png(&small, 32, 16, &[9; 32 * 16 * 3]).unwrap();
    let o = sd360(&[p("infer"), &repo("tests/fixtures/top.png"), &small, p("-o"), &out]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("small.png") && e.contains("32x16"), "{e}");
    assert!(!out.exists());

    let notmodel = dir.path().join("model.onnx");
    std::fs::write(&notmodel, b"nope").unwrap();
    let o = sd360(&[
        p("infer"),
        &repo("tests/fixtures/top.png"),
        &repo("tests/fixtures/bottom.png"),
        p("--model"),
        &notmodel,
        p("-o"),
        &out,
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("model.onnx") && e.contains("not an ONNX model"), "{e}");
}

#[test]
fn directory_mode_reports_bad_pairs_and_continues() {
    let dir = tempfile::tempdir().unwrap();
    let (up, down, out) = (dir.path().join("up"), dir.path().join("down"), dir.path().join("out"));
    std::fs::create_dir_all(&up).unwrap();
    std::fs::create_dir_all(&down).unwrap();
    for name in ["a.png", "b.png"] {
        std::fs::copy(repo("tests/fixtures/top.png"), up.join(name)).unwrap();
    }
    std::fs::copy(repo("tests/fixtures/bottom.png"), down.join("a.png")).unwrap();
    let o = sd360(&[
        p("infer"),
        p("--top-dir"),
        &up,
        p("--bottom-dir"),
        &down,
        p("--out-dir"),
        &out,
        p("--model"),
        &repo("tests/fixtures/tiny.onnx"),
        p("--outputs"),
        p("depth,disparity,preview,ply"),
        p("--format"),
        p("npy"),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("b.png") && e.contains("no bottom image") && e.contains("1 of 2 pairs"), "{e}");
    for f in ["a.depth.npy", "a.disparity.npy", "a.preview.png", "a.cloud.ply"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(!out.join("b.depth.npy").exists());
}

#[test]
fn outputs_never_overwrite_an_input_or_each_other() {
    let dir = tempfile::tempdir().unwrap();
    let (top, bottom) = (dir.path().join("top.png"), dir.path().join("bottom.png"));
    std::fs::copy(repo("tests/fixtures/top.png"), &top).unwrap();
    std::fs::copy(repo("tests/fixtures/bottom.png"), &bottom).unwrap();
    let before = std::fs::read(&top).unwrap();
    let model = repo("tests/fixtures/tiny.onnx");
    // The same file through another spelling of its folder.
    let sneaky = dir.path().join(".").join("top.png");
    let o = sd360(&[p("infer"), &top, &bottom, p("--model"), &model, p("--preview"), &sneaky]);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("overwrite the input"), "{e}");
    assert_eq!(std::fs::read(&top).unwrap(), before);
    let d = dir.path().join("d.png");
    let o = sd360(&[p("infer"), &top, &bottom, p("--model"), &model, p("-o"), &d, p("--disparity"), &d]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("two outputs on one path"));
    assert!(!d.exists());
}

#[test]
fn directory_mode_refuses_two_images_with_one_stem_and_reports_lone_bottoms() {
    let dir = tempfile::tempdir().unwrap();
    let (up, down, out) = (dir.path().join("up"), dir.path().join("down"), dir.path().join("out"));
    std::fs::create_dir_all(&up).unwrap();
    std::fs::create_dir_all(&down).unwrap();
    std::fs::copy(repo("tests/fixtures/top.png"), up.join("a.png")).unwrap();
    std::fs::copy(repo("tests/fixtures/bottom.png"), down.join("a.png")).unwrap();
    std::fs::copy(repo("tests/fixtures/bottom.png"), down.join("lonely.png")).unwrap();
    let run = |up: &Path| {
        sd360(&[
            p("infer"), p("--top-dir"), up, p("--bottom-dir"), &down, p("--out-dir"), &out, p("--model"),
            &repo("tests/fixtures/tiny.onnx"), p("--outputs"), p("depth"), p("--format"), p("npy"),
        ])
    };
    let o = run(&up);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(e.contains("lonely.png") && e.contains("without a top image"), "{e}");
    // a.png and a.jpg would both write a.depth.npy.
    let img = sd360_core::io::color::read_color(&repo("tests/fixtures/top.png")).unwrap();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new(&mut jpeg)
        .encode(&img.to_rgb8(), img.width as u32, img.height as u32, image::ExtendedColorType::Rgb8)
        .unwrap();
    std::fs::write(up.join("a.jpg"), jpeg).unwrap();
    let o = run(&up);
    assert_eq!(o.status.code(), Some(1));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("a.jpg") && e.contains("a.png") && e.contains("same outputs"), "{e}");
}

#[test]
fn default_model_on_the_example_pair() {
    // The main job of the README: the built-in model, the shipped example pair (a synthetic room
    // from the test seed, never trained on), all outputs.
    let dir = tempfile::tempdir().unwrap();
    let (depth, ply, preview) = (dir.path().join("d.exr"), dir.path().join("c.ply"), dir.path().join("p.png"));
    let o = sd360(&[
        p("infer"),
        &repo("examples/top.png"),
        &repo("examples/bottom.png"),
        p("-o"),
        &depth,
        p("--ply"),
        &ply,
        p("--preview"),
        &preview,
    ]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("built-in default model") && stderr.contains("tract"), "{stderr}");
    let d = maps::read_map(&depth, MapKind::Depth).unwrap();
    assert_eq!((d.height, d.width), (512, 1024));
    // Rows away from the poles: depth must be valid for nearly every pixel and inside a room.
    let rows = 26..486;
    let band: Vec<f32> = rows.flat_map(|r| (0..1024).map(move |c| (r, c))).map(|(r, c)| d.get(r, c)).collect();
    let valid: Vec<f32> = band.iter().copied().filter(|v| *v > 0.0).collect();
    assert!(valid.len() as f64 > 0.95 * band.len() as f64, "{} of {} valid", valid.len(), band.len());
    assert!(valid.iter().all(|v| v.is_finite() && *v < 1000.0));
    let mut sorted = valid.clone();
    sorted.sort_unstable_by(f32::total_cmp);
    let median = sorted[sorted.len() / 2];
    assert!((0.3..30.0).contains(&median), "median depth {median} m is not a room's");
    assert!(ply.is_file() && preview.is_file());
}

#[test]
fn sgm_on_the_example_pair_beats_chance_and_its_confidence_means_something() {
    let dir = tempfile::tempdir().unwrap();
    let (disp, conf) = (dir.path().join("d.npy"), dir.path().join("c.exr"));
    let o = sgm_on_the_example(&[p("--disparity"), &disp, p("--confidence"), &conf, p("--photometric")]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("semi-global matching"), "{stderr}");
    // The photometric line: the map explains more than the best constant disparity.
    let stdout = String::from_utf8_lossy(&o.stdout);
    let numbers: Vec<f64> = stdout
        .split(|ch: char| !(ch.is_ascii_digit() || ch == '.'))
        .filter_map(|t| t.parse().ok())
        .collect();
    assert!(stdout.contains("photometric ratio") && numbers.len() >= 3, "{stdout}");
    let (ratio, best_constant) = (numbers[numbers.len() - 3], numbers[numbers.len() - 1]);
    assert!(ratio < best_constant, "{stdout}");

    let c = maps::read_map(&conf, MapKind::Confidence).unwrap();
    assert!(c.data.iter().all(|v| (0.0..=1.0).contains(v)));
    let (mae, sure_mae, kept) = sgm_errors(&disp, &c.data);
    // Measured 2026-12-22: 0.39° over all pixels (0.51° before the propagation, 0.40° with the
    // previous one's weighted mean), 0.13° over the 40 % of confidence >= 0.5. 2026-12-25, with
    // the half-height check this 512-row pair now gets: 0.35° (0.36° without), 0.12° on 65 %.
    assert!(mae < 0.6, "disparity MAE {mae}°");
    assert!(sure_mae < 0.5 * mae && kept > 0.3, "confident: {sure_mae}° on {kept} of the pixels");

    // Without the propagation the map is the checked and filled matches: worse (0.51°).
    let raw = dir.path().join("raw.npy");
    let o = sgm_on_the_example(&[p("--sgm-propagation"), p("0"), p("--disparity"), &raw]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success() && stderr.contains("no propagation"), "{stderr}");
    let (raw_mae, _, _) = sgm_errors(&raw, &c.data);
    assert!(mae < 0.9 * raw_mae, "propagated {mae}° against {raw_mae}° without");
}

#[test]
fn fused_takes_the_matcher_where_it_is_confident_and_the_network_elsewhere() {
    let dir = tempfile::tempdir().unwrap();
    let f = |name: &str| dir.path().join(name);
    let (top, bottom) = (repo("examples/top.png"), repo("examples/bottom.png"));
    let run = |extra: &[&Path]| {
        let mut args: Vec<&Path> = vec![p("infer"), top.as_path(), bottom.as_path()];
        args.extend_from_slice(extra);
        let o = sd360(&args);
        let stderr = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(o.status.success(), "{stderr}");
        stderr
    };
    run(&[p("--disparity"), &f("net.npy")]);
    run(&[p("--method"), p("sgm"), p("--disparity"), &f("sgm.npy"), p("--confidence"), &f("sgm_c.npy")]);
    let said = run(&[p("--method"), p("fused"), p("--disparity"), &f("fused.npy"), p("--confidence"), &f("fused_c.npy")]);
    assert!(said.contains("the network on") && said.contains("semi-global matching"), "{said}");
    let read = |name: &str, kind| maps::read_map(&f(name), kind).unwrap().data;
    let (net, sgm, conf) = (read("net.npy", MapKind::Disparity), read("sgm.npy", MapKind::Disparity), read("sgm_c.npy", MapKind::Confidence));
    let (fused, fused_conf) = (read("fused.npy", MapKind::Disparity), read("fused_c.npy", MapKind::Confidence));
    assert_eq!(fused_conf, conf, "the fusion's confidence is the matcher's");
    let mut from_matcher = 0;
    for i in 0..fused.len() {
        let matcher = conf[i] >= sd360_core::fuse::MIN_CONFIDENCE && sgm[i] > 0.0;
        let want = if matcher { sgm[i] } else { net[i] };
        from_matcher += matcher as usize;
        // Each run is its own process; the network's threads may sum in another order.
        assert!((fused[i] - want).abs() <= 1e-4 * want.abs().max(1.0), "pixel {i}: {} against {want}", fused[i]);
    }
    let share = from_matcher as f64 / fused.len() as f64;
    assert!((0.2..0.95).contains(&share), "{share} of the pixels from the matcher");
    // Measured 2026-12-25 (default model a968633): network 0.393°, matcher 0.35°, fused 0.370°
    // disparity MAE.
    let (net_mae, _, _) = sgm_errors(&f("net.npy"), &conf);
    let (fused_mae, _, _) = sgm_errors(&f("fused.npy"), &conf);
    assert!(fused_mae < net_mae, "fused {fused_mae}° against the network's {net_mae}°");
}

fn sgm_on_the_example(extra: &[&Path]) -> std::process::Output {
    let (top, bottom) = (repo("examples/top.png"), repo("examples/bottom.png"));
    let mut args: Vec<&Path> = vec![p("infer"), top.as_path(), bottom.as_path(), p("--method"), p("sgm")];
    args.extend_from_slice(extra);
    sd360(&args)
}

/// Disparity MAE of a map against the example pair's ground truth: over all pixels, over those of
/// confidence >= 0.5, and the fraction of those.
fn sgm_errors(disp: &Path, confidence: &[f32]) -> (f64, f64, f64) {
    let d = maps::read_map(disp, MapKind::Disparity).unwrap();
    let file = std::fs::File::open(repo("examples/disparity_gt.npy")).unwrap();
    let gt: ndarray::ArrayD<f32> = ndarray_npy::ReadNpyExt::read_npy(file).unwrap();
    let (mut all, mut n, mut sure, mut m) = (0.0f64, 0usize, 0.0f64, 0usize);
    for ((&p, &g), &k) in d.data.iter().zip(gt.iter()).zip(confidence) {
        if g > 0.0 {
            let e = (p - g).abs() as f64;
            (all, n) = (all + e, n + 1);
            if k >= 0.5 {
                (sure, m) = (sure + e, m + 1);
            }
        }
    }
    (all / n as f64, sure / m as f64, m as f64 / n as f64)
}

#[test]
fn confidence_needs_the_matcher_and_model_flags_the_network() {
    let dir = tempfile::tempdir().unwrap();
    let conf = dir.path().join("c.exr");
    let args = |extra: &[&Path]| {
        let mut v: Vec<&Path> = vec![p("infer"), p("examples/top.png"), p("examples/bottom.png")];
        v.extend_from_slice(extra);
        v.iter().map(|x| x.to_path_buf()).collect::<Vec<_>>()
    };
    for (extra, message) in [
        (args(&[p("--confidence"), &conf]), "add --method sgm"),
        (args(&[p("--method"), p("sgm"), p("--model"), p("m.onnx"), p("-o"), &conf]), "semi-global matching has no weights"),
        (args(&[p("--sgm-p1"), p("5"), p("-o"), &conf]), "--sgm-* settings are for --method sgm"),
        (args(&[p("--method"), p("fused"), p("--sgm-p1"), p("200"), p("-o"), &conf]), "P1 < P2"),
        (args(&[p("--method"), p("fused"), p("--model"), p("missing.onnx"), p("-o"), &conf]), "missing.onnx"),
        (args(&[p("--method"), p("sgm"), p("--sgm-p1"), p("200"), p("-o"), &conf]), "P1 < P2"),
        (args(&[p("--method"), p("sgm"), p("--sgm-propagation=-1"), p("-o"), &conf]), "propagation's reach must be in (0, 360]"),
        (args(&[p("--method"), p("sgm"), p("--sgm-coarse-from"), p("20"), p("-o"), &conf]), "half-height pass needs a matching height of at least 32 rows"),
    ] {
        let refs: Vec<&Path> = extra.iter().map(|x| x.as_path()).collect();
        let o = Command::new(env!("CARGO_BIN_EXE_sd360")).current_dir(repo("")).args(&refs).output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{stderr}");
        assert!(stderr.contains(message), "{stderr}");
        assert!(!conf.exists());
    }
}

/// `pairs` copies of the fixture pair in `dir/up` and `dir/down`, and where their outputs go.
fn fixture_pairs(dir: &Path, pairs: usize) -> (PathBuf, PathBuf, PathBuf) {
    let (up, down, out) = (dir.join("up"), dir.join("down"), dir.join("out"));
    std::fs::create_dir_all(&up).unwrap();
    std::fs::create_dir_all(&down).unwrap();
    for n in 0..pairs {
        std::fs::copy(repo("tests/fixtures/top.png"), up.join(format!("{n:03}.png"))).unwrap();
        std::fs::copy(repo("tests/fixtures/bottom.png"), down.join(format!("{n:03}.png"))).unwrap();
    }
    (up, down, out)
}

#[test]
fn directory_mode_stops_cleanly_on_a_signal_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = 200;
    let (up, down, out) = fixture_pairs(dir.path(), pairs);
    let args = |extra: &[&str]| {
        let mut v: Vec<std::ffi::OsString> = ["infer", "--top-dir"].map(Into::into).to_vec();
        v.extend([up.clone().into_os_string(), "--bottom-dir".into(), down.clone().into_os_string()]);
        v.extend(["--out-dir".into(), out.clone().into_os_string(), "--model".into(), repo("tests/fixtures/tiny.onnx").into_os_string()]);
        v.extend(["--outputs", "depth,preview", "--format", "npy", "--threads", "1"].map(Into::into));
        v.extend(extra.iter().map(Into::into));
        v
    };
    let child = Command::new(env!("CARGO_BIN_EXE_sd360"))
        .args(args(&[]))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !out.join("000.preview.png").exists() {
        assert!(start.elapsed().as_secs() < 60, "no output after a minute");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    let o = child.wait_with_output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("stopped by a signal") && e.contains("--skip-existing"), "{e}");
    // Every pair is whole or absent; no temporary file is left.
    let names: Vec<String> = std::fs::read_dir(&out).unwrap().map(|f| f.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    let depths = names.iter().filter(|n| n.ends_with(".depth.npy")).count();
    let previews = names.iter().filter(|n| n.ends_with(".preview.png")).count();
    assert_eq!(depths, previews, "a pair with only some outputs");
    assert!(depths > 0 && depths < pairs, "{depths} of {pairs} written");
    // The summary says as much: what was written before the signal, counted on disk.
    assert!(e.contains(&format!("{depths} of {pairs} pairs written")) && e.contains(&format!("{depths} pairs complete there")), "{e}");
    // Resumed, the written pairs are left alone and the rest are done.
    let o = Command::new(env!("CARGO_BIN_EXE_sd360")).args(args(&["--skip-existing"])).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(e.contains(&format!("{} of {pairs} pairs written", pairs - depths)) && e.contains(&format!("({depths} already there)")), "{e}");
    assert!(e.contains(&format!("{pairs} pairs complete there")), "{e}");
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[test]
fn a_second_signal_stops_at_once_and_leaves_no_partial_pair() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = 20;
    let (up, down, out) = fixture_pairs(dir.path(), pairs);
    // At 1024x2048 a pair (outputs at that size) takes a good part of a second, so the second
    // signal lands while one is in flight.
    for d in [&up, &down] {
        for n in 0..pairs {
            let p = d.join(format!("{n:03}.png"));
            let img = sd360_core::io::color::read_color(&p).unwrap();
            let rgb = image::RgbImage::from_raw(img.width as u32, img.height as u32, img.to_rgb8()).unwrap();
            image::imageops::resize(&rgb, 2048, 1024, image::imageops::FilterType::Triangle).save(&p).unwrap();
        }
    }
    // The pair in flight may finish before the second signal arrives (then the run stops as after
    // one signal, exit 1): try again, the first signal later into the next pair.
    let mut attempt = 0;
    let (status, e) = loop {
        let _ = std::fs::remove_dir_all(&out);
        let child = Command::new(env!("CARGO_BIN_EXE_sd360"))
            .args(["infer", "--top-dir"])
            .args([&up, Path::new("--bottom-dir"), &down, Path::new("--out-dir"), &out, Path::new("--model")])
            .arg(repo("tests/fixtures/tiny.onnx"))
            .args(["--outputs", "depth,disparity,preview,ply", "--format", "exr", "--threads", "1"])
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let start = std::time::Instant::now();
        while !out.join("000.cloud.ply").exists() {
            assert!(start.elapsed().as_secs() < 60, "no output after a minute");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        std::thread::sleep(std::time::Duration::from_millis(100 << attempt));
        // The second signal only once the first is handled: two sent at once may merge into one
        // (signals do not queue) when the child is not scheduled in between.
        let mut child = child;
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let reader = std::thread::spawn(move || {
            use std::io::BufRead;
            let mut all = String::new();
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line.clone());
                all += &line;
                all.push('\n');
            }
            all
        });
        let kill = || assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) }, 0);
        kill();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        while !rx.recv_timeout(std::time::Duration::from_secs(30)).unwrap().contains("stopping after the pair in flight") {
            assert!(std::time::Instant::now() < deadline, "the first signal was not acknowledged");
        }
        kill();
        let status = child.wait().unwrap();
        let e = reader.join().unwrap();
        attempt += 1;
        if status.code() != Some(1) || attempt == 4 {
            break (status, e);
        }
    };
    let o = std::process::Output { status, stdout: Vec::new(), stderr: e.clone().into_bytes() };
    assert_eq!(o.status.code(), Some(130), "{e}");
    assert!(e.contains("second signal") && e.contains("--skip-existing"), "{e}");
    let names: Vec<String> = std::fs::read_dir(&out).unwrap().map(|f| f.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    let count = |suffix: &str| names.iter().filter(|n| n.ends_with(suffix)).count();
    let clouds = count(".cloud.ply");
    assert!(clouds > 0 && clouds < pairs, "{clouds} of {pairs}");
    assert!(e.contains(&format!("{clouds} pairs complete there")) || e.contains("second signal"), "{e}");
    for kind in [".depth.exr", ".disparity.exr", ".preview.png"] {
        assert_eq!(count(kind), clouds, "a pair with only some outputs: {names:?}");
    }
}
