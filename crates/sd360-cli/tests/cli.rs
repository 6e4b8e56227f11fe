//! The binary as a user runs it: exit codes, one-line errors, no partial outputs.

use sd360_core::io::maps;
use sd360_core::{MapKind, ScalarMap};
use std::path::Path;
use std::process::{Command, Output};

fn sd360(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sd360")).args(args).output().expect("run sd360")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn disparity_file(dir: &Path) -> std::path::PathBuf {
    let p = dir.join("disp.npy");
    let data = (0..8 * 16).map(|i| if i % 7 == 0 { 0.0 } else { 0.5 + (i % 13) as f32 }).collect();
    maps::write_map(&p, &ScalarMap::new(8, 16, data), MapKind::Disparity).unwrap();
    p
}

#[test]
fn help_lists_commands_with_examples() {
    let o = sd360(&["--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("depth") && text.contains("pointcloud"), "{text}");
    let o = sd360(&["depth", "--help"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("Examples:"));
}

#[test]
fn depth_then_pointcloud() {
    let dir = tempfile::tempdir().unwrap();
    let disp = disparity_file(dir.path());
    let depth_path = dir.path().join("depth.exr");
    let preview = dir.path().join("preview.png");
    let o = sd360(&[
        "depth",
        disp.to_str().unwrap(),
        "-o",
        depth_path.to_str().unwrap(),
        "--baseline",
        "0.3",
        "--preview",
        preview.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let input = maps::read_map(&disp, MapKind::Disparity).unwrap();
    let depth = maps::read_map(&depth_path, MapKind::Depth).unwrap();
    assert_eq!(depth, input.disparity_to_depth(0.3));
    assert!(preview.exists());

    let ply = dir.path().join("cloud.ply");
    let o = sd360(&["pointcloud", depth_path.to_str().unwrap(), "-o", ply.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let valid = depth.valid().count();
    assert!(stderr(&o).contains(&format!("wrote {valid} points")), "{}", stderr(&o));
}

#[test]
fn errors_are_one_line_and_leave_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("depth.exr");
    let missing = dir.path().join("nope.npy");
    let o = sd360(&["depth", missing.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert_eq!(e.trim_end().lines().count(), 1, "{e}");
    assert!(e.starts_with("sd360: error: ") && e.contains("nope.npy") && e.contains("not found"), "{e}");
    assert!(!out.exists());

    let disp = disparity_file(dir.path());
    let o = sd360(&["depth", disp.to_str().unwrap(), "-o", dir.path().join("d.jpg").to_str().unwrap()]);
    assert!(stderr(&o).contains("unsupported file type"), "{}", stderr(&o));

    let color = dir.path().join("small.png");
    sd360_core::io::color::write_rgb8_png(&color, 2, 1, &[0; 6]).unwrap();
    let ply = dir.path().join("c.ply");
    let o = sd360(&[
        "pointcloud",
        disp.to_str().unwrap(),
        "--color",
        color.to_str().unwrap(),
        "-o",
        ply.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("2x1") && stderr(&o).contains("16x8"), "{}", stderr(&o));
    assert!(!ply.exists());
}

#[test]
fn synth_renders_photographic_pairs_from_a_folder_and_refuses_one_without_images() {
    let dir = tempfile::tempdir().unwrap();
    let tex = dir.path().join("tex");
    std::fs::create_dir(&tex).unwrap();
    for (k, name) in ["a.png", "b.png"].iter().enumerate() {
        let rgb: Vec<u8> = (0..64 * 64 * 3).map(|i| ((i * (7 + k)) % 251) as u8).collect();
        sd360_core::io::color::write_rgb8_png(&tex.join(name), 64, 64, &rgb).unwrap();
    }
    let out = dir.path().join("d");
    let (o_s, t_s) = (out.to_str().unwrap(), tex.to_str().unwrap());
    let o = sd360(&["synth", "--out", o_s, "--count", "2", "--height", "32", "--textures", t_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("2 textures"), "{}", stderr(&o));
    let meta = std::fs::read_to_string(out.join("train/meta.json")).unwrap();
    assert!(meta.contains("\"style\": \"photographic\""), "{meta}");
    assert!(out.join("train/valid_up/1.png").is_file());

    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let out2 = dir.path().join("d2");
    let o = sd360(&[
        "synth", "--out", out2.to_str().unwrap(), "--count", "1", "--height", "32", "--textures",
        empty.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert_eq!(e.trim_end().lines().count(), 1, "{e}");
    assert!(e.contains("no usable texture") && e.contains("empty"), "{e}");
    assert!(!out2.exists(), "nothing may be written before the textures load");

    // Pictures and furniture belong to the photographic style.
    let o = sd360(&["synth", "--out", o_s, "--count", "1", "--pictures", t_s]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn numeric_flags_out_of_range_are_refused_before_any_work() {
    for (args, needle) in [
        (vec!["infer", "t.png", "b.png", "-o", "d.exr", "--threads", "100000"], "threads on"),
        (vec!["infer", "t.png", "b.png", "-o", "d.exr", "--pole-crop", "NaN"], "fraction of the rows"),
        (vec!["infer", "t.png", "b.png", "-o", "d.exr", "--pole-crop=-0.1"], "fraction of the rows"),
        (vec!["infer", "t.png", "b.png", "-o", "d.exr", "--baseline", "1e300"], "at most 100 metres"),
        (vec!["infer", "t.png", "b.png", "-o", "d.exr", "--max-range", "0"], "positive number of metres"),
        (vec!["depth", "d.npy", "-o", "x.exr", "--baseline=-1"], "baseline must be above 0"),
        (vec!["pointcloud", "d.npy", "-o", "x.ply", "--pole-crop", "1"], "fraction of the rows"),
    ] {
        let o = sd360(&args);
        assert!(!o.status.success(), "{args:?} was accepted");
        let e = stderr(&o);
        assert!(e.contains(needle), "{args:?}: {e}");
    }
}
