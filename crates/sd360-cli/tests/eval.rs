//! `sd360 eval` through the CLI on a small `sd360 synth` dataset and the fixture model: the report
//! and CSV, `--limit`, the split folder given directly, error maps, `valid_up` masks, and bad input.
//! (Agreement with the Python trainer's numbers is tests/python/test_eval.py.)

use sd360_core::serde_json::{self, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

fn sd360<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sd360")).args(args).output().expect("run sd360")
}

fn ok(o: &Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// An error run: exit status 1, nothing on stdout, and one error line on stderr (after the lines
/// naming the model when the error came during the run), returned.
fn fails(o: &Output) -> String {
    assert_eq!(o.status.code(), Some(1), "stdout: {}", String::from_utf8_lossy(&o.stdout));
    assert!(o.stdout.is_empty(), "{}", String::from_utf8_lossy(&o.stdout));
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    let errors: Vec<&str> = e.lines().filter(|l| l.starts_with("sd360: error:")).collect();
    assert_eq!(errors.len(), 1, "not one error line: {e}");
    assert!(e.lines().all(|l| l.starts_with("sd360: ")), "{e}");
    errors[0].to_owned()
}

/// Three 64-row pairs of the test split, rendered once for all tests.
fn dataset() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().to_str().unwrap();
        ok(&sd360(&[
            "synth",
            "--out",
            d,
            "--count",
            "3",
            "--height",
            "64",
            "--split",
            "test",
            "--samples",
            "1",
        ]));
        dir
    })
    .path()
}

/// A private copy of the dataset that a test may break.
fn copy_dataset(to: &Path) -> PathBuf {
    let split = to.join("test");
    for d in ["image_up", "image_down", "disp_up"] {
        std::fs::create_dir_all(split.join(d)).unwrap();
        for e in std::fs::read_dir(dataset().join("test").join(d)).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, split.join(d).join(p.file_name().unwrap())).unwrap();
        }
    }
    to.to_owned()
}

fn tiny() -> String {
    repo("tests/fixtures/tiny.onnx").display().to_string()
}

fn eval_args<'a>(data: &'a str, model: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec!["eval", "--data", data, "--model", model, "--threads", "1"];
    v.extend_from_slice(extra);
    v
}

#[test]
fn report_csv_and_error_maps_are_written_and_well_formed() {
    let out = tempfile::tempdir().unwrap();
    let (report, csv, maps) = (out.path().join("r.json"), out.path().join("r.csv"), out.path().join("maps"));
    let (d, m) = (dataset().to_str().unwrap(), tiny());
    let (r, c, e) = (report.to_str().unwrap(), csv.to_str().unwrap(), maps.to_str().unwrap());
    let stdout =
        ok(&sd360(&eval_args(d, &m, &["--limit", "2", "--report", r, "--csv", c, "--error-maps", e])));

    let j: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(j["format"], "sd360-eval-v1");
    assert_eq!(j["dataset"]["split"], "test");
    assert_eq!(j["dataset"]["images"], 2);
    assert_eq!(j["dataset"]["limit"], 2);
    assert_eq!(j["dataset"]["meta"]["height"], 64, "synth's meta.json is carried");
    assert_eq!(j["model"]["trained_size"], serde_json::json!([64, 128]));
    assert!(j["backend"].as_str().unwrap().contains("tract"));
    assert_eq!(j["evaluation"]["resized"], false);
    assert_eq!(j["evaluation"]["masks"], false, "procedural splits have no valid_up");
    assert_eq!(j["evaluation"]["depth_crop_rows"], 3);
    assert_eq!(j["evaluation"]["baseline_m"], 0.2);
    assert!(j["provenance"]["created_utc"].as_str().unwrap().ends_with('Z'));

    let names = ["disp_mae", "disp_rmse", "depth_mae", "depth_rmse"];
    let images = j["images"].as_array().unwrap();
    assert_eq!(images.iter().map(|i| i["name"].as_str().unwrap()).collect::<Vec<_>>(), ["0", "1"]);
    for k in names {
        let v: Vec<f64> = images.iter().map(|i| i[k].as_f64().unwrap()).collect();
        assert!(v.iter().all(|x| x.is_finite() && *x > 0.0), "{k}: {v:?}");
        // Overall = mean of the per-image figures.
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        assert!((j["overall"][k].as_f64().unwrap() - mean).abs() < 1e-12, "{k}");
    }
    for i in images {
        assert_eq!((i["height"].as_u64(), i["width"].as_u64()), (Some(64), Some(128)));
        assert!(i["disparity_pixels"].as_u64().unwrap() > 0 && i["depth_pixels"].as_u64().unwrap() > 0);
        assert!(i["seconds"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(j["overall"]["images"], 2);
    assert!(j["timing"]["median_s_per_pair"].as_f64().unwrap() > 0.0);

    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3);
    assert!(lines[0].starts_with("name,height,width,disp_mae,disp_rmse,depth_mae,depth_rmse"));
    let first: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(first[3].parse::<f64>().unwrap(), images[0]["disp_mae"].as_f64().unwrap());

    for n in ["0", "1"] {
        let img = sd360_core::io::color::read_color(&maps.join(format!("{n}.disp_error.png"))).unwrap();
        assert_eq!((img.width, img.height), (128, 64));
    }
    assert!(!maps.join("2.disp_error.png").exists(), "--limit 2 evaluates two images");
    assert!(stdout.contains("mean of 2") && stdout.contains("disp MAE"), "{stdout}");
}

#[test]
fn the_split_folder_itself_gives_the_same_numbers() {
    let out = tempfile::tempdir().unwrap();
    let (a, b) = (out.path().join("a.json"), out.path().join("b.json"));
    let m = tiny();
    let root = dataset().to_str().unwrap().to_owned();
    let split = dataset().join("test").to_str().unwrap().to_owned();
    ok(&sd360(&eval_args(&root, &m, &["--limit", "1", "--report", a.to_str().unwrap()])));
    ok(&sd360(&eval_args(&split, &m, &["--limit", "1", "--report", b.to_str().unwrap()])));
    let read = |p: &Path| -> Value { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    let (a, b) = (read(&a), read(&b));
    assert_eq!(a["images"][0]["disp_mae"], b["images"][0]["disp_mae"]);
    assert_eq!(b["dataset"]["given_split_dir"], true);
    assert_eq!(b["dataset"]["split"], "test");
    // The split folder asked for as another split is ambiguous.
    let e = fails(&sd360(&eval_args(&split, &m, &["--split", "val"])));
    assert!(e.contains("split folder") && e.contains("\"val\""), "{e}");
}

#[test]
fn valid_up_masks_are_used_reported_and_must_be_complete() {
    use sd360_core::eval::dataset::{read_ground_truth, write_valid_mask};
    use sd360_core::eval::ValidMask;
    let tmp = tempfile::tempdir().unwrap();
    let data = copy_dataset(tmp.path());
    let split = data.join("test");
    // Every pixel marked valid: disparity then also counts the zeros, depth is unchanged.
    std::fs::create_dir(split.join("valid_up")).unwrap();
    let mut below_max = Vec::new();
    for n in ["0", "1", "2"] {
        let gt = read_ground_truth(&split.join(format!("disp_up/{n}.npy"))).unwrap();
        below_max.push(gt.data.iter().filter(|&&g| g < 68.0).count() as u64);
        let all = ValidMask::new(gt.height, gt.width, vec![true; gt.data.len()]);
        write_valid_mask(&split.join(format!("valid_up/{n}.png")), &all).unwrap();
    }
    let (m, d) = (tiny(), data.to_str().unwrap().to_owned());
    let (masked, plain) = (tmp.path().join("masked.json"), tmp.path().join("plain.json"));
    let stdout = ok(&sd360(&eval_args(&d, &m, &["--report", masked.to_str().unwrap()])));
    assert!(stdout.contains("valid_up masks"), "{stdout}");
    let root = dataset().to_str().unwrap().to_owned();
    ok(&sd360(&eval_args(&root, &m, &["--report", plain.to_str().unwrap()])));
    let read = |p: &Path| -> Value { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    let (masked, plain) = (read(&masked), read(&plain));
    assert_eq!(masked["evaluation"]["masks"], true);
    assert!(masked["evaluation"]["valid_pixels"].as_str().unwrap().contains("0 <= gt < 68"));
    for (i, n) in below_max.iter().enumerate() {
        let (a, b) = (&masked["images"][i], &plain["images"][i]);
        assert_eq!(a["disparity_pixels"].as_u64(), Some(*n));
        assert!(b["disparity_pixels"].as_u64().unwrap() <= *n);
        assert_eq!(a["depth_pixels"], b["depth_pixels"]);
        assert_eq!(a["depth_mae"], b["depth_mae"]);
    }
    // A partial folder is refused, naming the missing mask.
    std::fs::remove_file(split.join("valid_up/2.png")).unwrap();
    let e = fails(&sd360(&eval_args(&d, &m, &[])));
    assert!(e.contains("valid_up/2.png") && e.contains("not found"), "{e}");
}

#[test]
fn bad_input_is_named_in_one_line_and_leaves_no_report() {
    let out = tempfile::tempdir().unwrap();
    let report = out.path().join("r.json");
    let r = report.to_str().unwrap().to_owned();
    let m = tiny();
    let root = dataset().to_str().unwrap().to_owned();

    let e = fails(&sd360(&eval_args(&root, &m, &["--split", "val", "--report", &r])));
    assert!(e.contains("val/image_up") && e.contains("not found"), "{e}");
    let e = fails(&sd360(&eval_args("/nonexistent-sd360-data", &m, &["--report", &r])));
    assert!(e.contains("/nonexistent-sd360-data"), "{e}");
    let e = fails(&sd360(&eval_args(&root, &m, &["--report", "/nonexistent-sd360-dir/r.json"])));
    assert!(e.contains("/nonexistent-sd360-dir"), "{e}");
    let e = fails(&sd360(&eval_args(&root, &m, &["--report", "r.txt"])));
    assert!(e.contains("r.txt") && e.contains(".json"), "{e}");
    let e = fails(&sd360(&eval_args(&root, &m, &["--limit", "0"])));
    assert!(e.contains("--limit"), "{e}");

    let broken = tempfile::tempdir().unwrap();
    let data = copy_dataset(broken.path());
    let d = data.to_str().unwrap().to_owned();
    let disp = data.join("test/disp_up/1.npy");
    // Ground truth of another size.
    std::fs::copy(repo("tests/fixtures/polar.npy"), &disp).unwrap(); // [1, 1, 64, 128]: 4-D
    let e = fails(&sd360(&eval_args(&d, &m, &["--report", &r])));
    assert!(e.contains("disp_up/1.npy") && e.contains(".npy array"), "{e}");
    let small = sd360_core::ScalarMap::new(32, 64, vec![1.0; 32 * 64]);
    sd360_core::io::maps::write_map(&disp, &small, sd360_core::MapKind::Disparity).unwrap();
    let e = fails(&sd360(&eval_args(&d, &m, &["--report", &r])));
    assert!(e.contains("disp_up/1.npy") && e.contains("64x32") && e.contains("128x64"), "{e}");
    // Unreadable ground truth.
    std::fs::write(&disp, b"\x93NUMPY garbage").unwrap();
    let e = fails(&sd360(&eval_args(&d, &m, &["--report", &r])));
    assert!(e.contains("disp_up/1.npy"), "{e}");
    std::fs::remove_file(&disp).unwrap();
    let e = fails(&sd360(&eval_args(&d, &m, &["--report", &r])));
    assert!(e.contains("disp_up/1.npy") && e.contains("not found"), "{e}");
    std::fs::copy(dataset().join("test/disp_up/1.npy"), &disp).unwrap();

    // Ground truth invalid everywhere: nothing to measure is an error, not a report of NaNs.
    let all_invalid = tempfile::tempdir().unwrap();
    let none = copy_dataset(all_invalid.path());
    for n in 0..3 {
        let zero = sd360_core::ScalarMap::new(64, 128, vec![0.0; 64 * 128]);
        sd360_core::io::maps::write_map(&none.join(format!("test/disp_up/{n}.npy")), &zero, sd360_core::MapKind::Disparity).unwrap();
    }
    let e = fails(&sd360(&eval_args(none.to_str().unwrap(), &m, &["--report", &r])));
    assert!(e.contains("no pixel of the 3 images has valid ground truth"), "{e}");
    assert!(!report.exists());

    // A bottom image whose header is fine but whose pixels are cut off passes the checks and
    // fails during the run, after image 0 has been scored: still no report, no temporary file.
    let bottom = data.join("test/image_down/1.png");
    let bytes = std::fs::read(&bottom).unwrap();
    std::fs::write(&bottom, &bytes[..bytes.len() / 2]).unwrap();
    let e = fails(&sd360(&eval_args(
        &d,
        &m,
        &["--report", &r, "--csv", out.path().join("r.csv").to_str().unwrap()],
    )));
    assert!(e.contains("image_down/1.png"), "{e}");
    assert_eq!(std::fs::read_dir(out.path()).unwrap().count(), 0, "nothing may be written");
}

#[test]
fn sgm_is_evaluated_like_a_model_with_figures_over_its_confident_pixels() {
    let out = tempfile::tempdir().unwrap();
    let report = out.path().join("r.json");
    let d = dataset().to_str().unwrap();
    let stdout = ok(&sd360(&[
        "eval",
        "--data",
        d,
        "--method",
        "sgm",
        "--report",
        report.to_str().unwrap(),
        "--min-confidence",
        "0.4",
    ]));
    let j: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(j["method"], "sgm");
    assert!(j["model"].is_null());
    assert_eq!(j["sgm"]["paths"], "eight");
    assert_eq!(j["evaluation"]["resolution"], serde_json::json!([64, 128]));
    assert!(j["backend"].as_str().unwrap().contains("semi-global matching"));
    let all = j["overall"]["disp_mae"].as_f64().unwrap();
    let sure = &j["overall"]["confident"];
    assert_eq!(sure["min_confidence"], 0.4);
    let kept = sure["kept"].as_f64().unwrap();
    assert!(all.is_finite() && all < 5.0, "disparity MAE {all}°");
    assert!(kept > 0.0 && kept <= 1.0 && sure["disp_mae"].as_f64().unwrap().is_finite(), "{sure}");
    for i in j["images"].as_array().unwrap() {
        let c = &i["confident"];
        assert!(c["disparity_pixels"].as_u64().unwrap() <= i["disparity_pixels"].as_u64().unwrap());
    }
    assert!(stdout.contains("confidence >= 0.4") && stdout.contains("pixels kept"), "{stdout}");

    let e = fails(&sd360(&["eval", "--data", d, "--method", "sgm", "--min-confidence", "1.5"]));
    assert!(e.contains("--min-confidence must be in [0, 1]"), "{e}");
}

#[test]
fn fused_is_evaluated_at_the_pairs_size_with_both_parts_in_the_report() {
    let out = tempfile::tempdir().unwrap();
    let report = out.path().join("r.json");
    let d = dataset().to_str().unwrap();
    ok(&sd360(&["eval", "--data", d, "--method", "fused", "--report", report.to_str().unwrap()]));
    let j: Value = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(j["method"], "fused");
    assert_eq!(j["model"]["trained_size"], serde_json::json!([256, 512]), "the default model");
    assert_eq!(j["sgm"]["paths"], "eight");
    // The network resizes its input itself; the matcher gets the pair's own pixels (the network
    // alone is evaluated at its trained size).
    assert_eq!(j["evaluation"]["resolution"], serde_json::json!([64, 128]));
    let all = j["overall"]["disp_mae"].as_f64().unwrap();
    assert!(all.is_finite() && all < 5.0, "disparity MAE {all}°");
    assert!(j["overall"]["confident"]["kept"].as_f64().unwrap() > 0.0);
}
