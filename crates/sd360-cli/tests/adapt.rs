//! `sd360 adapt` through the binary: the Python adaptation run end to end on the tiny model, and
//! a clear message when no Python with torch is found.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

/// Whether the checkout has the Python trainer (else the test says it is skipped).
fn have_venv() -> bool {
    let there = repo(".venv/bin/python").is_file();
    if !there {
        eprintln!("skipped: no .venv (bash scripts/setup.sh makes it)");
    }
    there
}

/// `n` pairs at a constant disparity of 4 rows: windows of one tall smooth-noise texture.
fn pairs(dir: &Path, n: usize) -> (PathBuf, PathBuf) {
    let (up, down) = (dir.join("up"), dir.join("down"));
    std::fs::create_dir_all(&up).unwrap();
    std::fs::create_dir_all(&down).unwrap();
    let (h, w, rows) = (64u32, 128u32, 4u32);
    for i in 0..n {
        let mut seed = 0x9E37_79B9u32.wrapping_mul(i as u32 + 1);
        let mut noise = || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            (seed >> 24) as f32
        };
        let raw: Vec<f32> = (0..(h + rows + 4) * (w + 4) * 3).map(|_| noise()).collect();
        let tall = image::RgbImage::from_fn(w, h + rows, |x, y| {
            let mut c = [0f32; 3];
            for dy in 0..5 {
                for dx in 0..5 {
                    for (k, v) in c.iter_mut().enumerate() {
                        *v += raw[(((y + dy) * (w + 4) + x + dx) * 3) as usize + k] / 25.0;
                    }
                }
            }
            image::Rgb(c.map(|v| v as u8))
        });
        image::imageops::crop_imm(&tall, 0, 0, w, h).to_image().save(up.join(format!("{i}.png"))).unwrap();
        image::imageops::crop_imm(&tall, 0, rows, w, h).to_image().save(down.join(format!("{i}.png"))).unwrap();
    }
    (up, down)
}

/// `sd360 adapt` of the tiny model on 3 pairs in `dir` (2 threads) with `extra` flags; it must
/// succeed. Its stdout and stderr.
fn adapt_tiny(dir: &Path, out: &Path, extra: &[&str]) -> (String, String) {
    let (up, down) = pairs(dir, 3);
    let o = Command::new(env!("CARGO_BIN_EXE_sd360"))
        .arg("adapt")
        .args([Path::new("--top-dir"), &up, Path::new("--bottom-dir"), &down, Path::new("-o"), out])
        .arg("--model")
        .arg(repo("tests/fixtures/tiny.onnx"))
        .args(["--threads", "2"])
        .args(extra)
        .output()
        .unwrap();
    let (so, se) = (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned());
    assert!(o.status.success(), "{so}\n{se}");
    (so, se)
}

#[test]
fn adapt_runs_the_python_trainer_and_writes_a_model() {
    if !have_venv() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("my-rig.onnx");
    let (so, _) = adapt_tiny(dir.path(), &out, &["--steps", "3", "--baseline", "0.3"]);
    assert!(so.contains("adapted in 3 steps") && so.contains("on 1 held-back pairs"), "{so}");
    let model = sd360_core::model::Model::from_path(&out).unwrap();
    assert!((model.info.baseline_m - 0.3).abs() < 1e-9, "{}", model.info.baseline_m);
    assert!(dir.path().join("my-rig.adapt/adapt.pt").is_file());
    assert!(!dir.path().join("my-rig.adapt/adapted.onnx").exists(), "the export was moved into place");
}

#[test]
fn adapt_with_the_matcher_matches_the_pairs_first_and_trains_on_its_maps() {
    if !have_venv() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rig.onnx");
    let (so, se) = adapt_tiny(dir.path(), &out, &["--steps", "2", "--matcher"]);
    assert!(so.contains("adapted in 2 steps"), "{so}");
    let run = dir.path().join("rig.adapt");
    for i in 0..3 {
        for kind in ["disparity", "confidence"] {
            assert!(run.join(format!("matcher/{i}.{kind}.npy")).is_file(), "{i} {kind}\n{se}");
        }
    }
    // The Python run read them: its steps log the matcher's term.
    let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
    assert!(log.lines().filter(|l| l.contains("\"matched\"")).count() == 2, "{log}");
}

#[test]
fn adapt_with_labelled_auto_renders_rooms_at_the_models_size_and_fits_them() {
    if !have_venv() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rig.onnx");
    let (so, se) = adapt_tiny(dir.path(), &out, &["--steps", "2", "--labelled", "auto", "--bf16"]);
    assert!(so.contains("adapted in 2 steps"), "{so}");
    let run = dir.path().join("rig.adapt");
    let disp = run.join("labelled/train/disp_up/0.npy");
    let header = std::fs::read(&disp).unwrap_or_else(|e| panic!("{}: {e}\n{se}", disp.display()));
    assert!(String::from_utf8_lossy(&header[..128]).contains("(64, 128)"), "the tiny model's size");
    let rooms = std::fs::read_dir(run.join("labelled/train/image_up")).unwrap().count();
    assert_eq!(rooms, 200);
    let log = std::fs::read_to_string(run.join("log.jsonl")).unwrap();
    assert!(log.lines().filter(|l| l.contains("\"labelled\"")).count() == 2, "{log}");
}

#[test]
fn adapt_names_a_labelled_folder_without_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (up, down) = pairs(dir.path(), 2);
    let o = Command::new(env!("CARGO_BIN_EXE_sd360"))
        .arg("adapt")
        .args([Path::new("--top-dir"), &up, Path::new("--bottom-dir"), &down])
        .args(["-o", dir.path().join("x.onnx").to_str().unwrap(), "--labelled"])
        .arg(dir.path())
        .output()
        .unwrap();
    let se = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && se.contains("no train/disp_up"), "{se}");
}

#[test]
fn adapt_says_what_to_install_without_python() {
    let dir = tempfile::tempdir().unwrap();
    let (up, down) = pairs(dir.path(), 2);
    let out = dir.path().join("m.onnx");
    let o = Command::new(env!("CARGO_BIN_EXE_sd360"))
        .arg("adapt")
        .args([Path::new("--top-dir"), &up, Path::new("--bottom-dir"), &down, Path::new("-o"), &out])
        .args(["--python", "/nonexistent/python3"])
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("/nonexistent/python3") && e.contains("requirements.txt") && e.contains("scripts/setup.sh"), "{e}");
    assert!(!out.exists());
    let o = Command::new(env!("CARGO_BIN_EXE_sd360"))
        .arg("adapt")
        .args([Path::new("--top-dir"), &up, Path::new("--bottom-dir"), &down, Path::new("-o"), &dir.path().join("m.pt")])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("written as .onnx"));
}
