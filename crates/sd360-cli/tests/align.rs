//! `sd360 align` and `--rig` end to end on rendered pairs with a known rig error: the rotation is
//! found, depth through the rig is as good as the perfectly built rig's, bad pairs are refused.

use sd360_core::io::color::{read_color, write_rgb8_png};
use sd360_core::serde_json;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn sd360<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sd360")).args(args).output().expect("run sd360")
}

fn ok(o: &Output) -> String {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn fails(o: &Output) -> String {
    assert_eq!(o.status.code(), Some(1), "stdout: {}", String::from_utf8_lossy(&o.stdout));
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    let errors: Vec<&str> = e.lines().filter(|l| l.starts_with("sd360: error:")).collect();
    assert_eq!(errors.len(), 1, "not one error line: {e}");
    errors[0].to_owned()
}

/// The same two rooms rendered at 512 rows with the bottom camera tilted 0.5° and turned 3°
/// (`mis`) and with a perfectly built rig (`perfect`).
fn renders() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        for (name, tilt, yaw) in [("mis", "0.5", "3"), ("perfect", "0", "0")] {
            let out = dir.path().join(name);
            ok(&sd360(&[
                "synth", "--out", out.to_str().unwrap(), "--count", "2", "--height", "512", "--split", "test",
                "--seed", "5", "--misalign-tilt", tilt, "--misalign-yaw", yaw,
            ]));
        }
        dir
    })
    .path()
}

fn image(split: &str, side: &str, n: usize) -> PathBuf {
    renders().join(split).join("test").join(side).join(format!("{n}.png"))
}

fn matrix(v: &serde_json::Value) -> [[f64; 3]; 3] {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    std::array::from_fn(|i| std::array::from_fn(|j| rows[i][j]))
}

/// Angle between two rotations, degrees.
fn angle(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> f64 {
    // trace(a·bᵀ)
    let t: f64 = (0..3).map(|i| (0..3).map(|k| a[i][k] * b[i][k]).sum::<f64>()).sum();
    ((t - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn truth() -> [[f64; 3]; 3] {
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(renders().join("mis/test/meta.json")).unwrap()).unwrap();
    matrix(&meta["misalign"]["bottom_to_top"])
}

fn estimated(rig: &Path) -> [[f64; 3]; 3] {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(rig).unwrap()).unwrap();
    assert_eq!(v["format"], "sd360-rig");
    matrix(&v["bottom_to_top"]["matrix"])
}

fn rig_of_both_pairs() -> &'static Path {
    static RIG: OnceLock<PathBuf> = OnceLock::new();
    RIG.get_or_init(|| {
        let rig = renders().join("rig.json");
        let (t0, b0, t1, b1) = (image("mis", "image_up", 0), image("mis", "image_down", 0), image("mis", "image_up", 1), image("mis", "image_down", 1));
        let out = ok(&sd360(&[
            "align".as_ref(), t0.as_os_str(), b0.as_os_str(), t1.as_os_str(), b1.as_os_str(),
            "-o".as_ref(), rig.as_os_str(), "--baseline".as_ref(), "0.2".as_ref(),
        ]));
        assert!(out.contains("over 2 pairs"), "{out}");
        rig
    })
}

#[test]
fn the_rotation_is_found_from_one_pair_and_better_from_two() {
    let dir = tempfile::tempdir().unwrap();
    let one = dir.path().join("one.json");
    ok(&sd360(&[
        "align".as_ref(), image("mis", "image_up", 0).as_os_str(), image("mis", "image_down", 0).as_os_str(),
        "-o".as_ref(), one.as_os_str(),
    ]));
    let e1 = angle(estimated(&one), truth());
    let e2 = angle(estimated(rig_of_both_pairs()), truth());
    // Measured 0.045° and 0.02°; 0.1° and 0.05° leave room for other CPUs' rounding.
    assert!(e1 < 0.1, "one pair: {e1}°");
    assert!(e2 < 0.05, "two pairs: {e2}°");
    // A perfect rig is found perfect.
    let p = dir.path().join("perfect.json");
    ok(&sd360(&[
        "align".as_ref(), image("perfect", "image_up", 0).as_os_str(), image("perfect", "image_down", 0).as_os_str(),
        "-o".as_ref(), p.as_os_str(),
    ]));
    let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    assert!(angle(estimated(&p), id) < 0.05);
}

fn disparity_mae(data: &Path, rig: Option<&Path>) -> f64 {
    let dir = tempfile::tempdir().unwrap();
    let report = dir.path().join("r.json");
    let mut args: Vec<&std::ffi::OsStr> = vec!["eval".as_ref(), "--data".as_ref(), data.as_os_str(), "--report".as_ref(), report.as_os_str()];
    if let Some(r) = rig {
        args.extend(["--rig".as_ref(), r.as_os_str()]);
    }
    ok(&sd360(&args));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(report).unwrap()).unwrap();
    v["overall"]["disp_mae"].as_f64().unwrap()
}

#[test]
fn depth_through_the_rig_is_as_good_as_the_perfect_rigs() {
    let perfect = disparity_mae(&renders().join("perfect/test"), None);
    let raw = disparity_mae(&renders().join("mis/test"), None);
    let aligned = disparity_mae(&renders().join("mis/test"), Some(rig_of_both_pairs()));
    assert!(raw > 2.0 * perfect, "misalignment should hurt: {raw} vs {perfect}");
    assert!(aligned < 1.1 * perfect, "aligned {aligned} vs perfect {perfect} (raw {raw})");
    // Each pair aligned by the rig found in it alone.
    let auto = disparity_mae(&renders().join("mis/test"), Some(Path::new("auto")));
    assert!(auto < 1.1 * perfect, "per pair {auto} vs perfect {perfect} (raw {raw})");
}

#[test]
fn infer_writes_in_the_top_frame_or_the_rig_frame() {
    let dir = tempfile::tempdir().unwrap();
    let rig = rig_of_both_pairs();
    let (t, b) = (image("mis", "image_up", 0), image("mis", "image_down", 0));
    for frame in ["top", "rig"] {
        let ply = dir.path().join(format!("{frame}.ply"));
        let depth = dir.path().join(format!("{frame}.npy"));
        ok(&sd360(&[
            "infer".as_ref(), t.as_os_str(), b.as_os_str(), "--rig".as_ref(), rig.as_os_str(), "--frame".as_ref(),
            frame.as_ref(), "--ply".as_ref(), ply.as_os_str(), "-o".as_ref(), depth.as_os_str(),
        ]));
        let head = std::fs::read(&ply).unwrap();
        let head = String::from_utf8_lossy(&head[..200]);
        let want = if frame == "top" { "top camera frame" } else { "rig frame" };
        assert!(head.contains(want), "{head}");
    }
    // Directory mode through the rig gives the single pair's depth.
    let out = dir.path().join("out");
    let (up, down) = (renders().join("mis/test/image_up"), renders().join("mis/test/image_down"));
    ok(&sd360(&[
        "infer".as_ref(), "--top-dir".as_ref(), up.as_os_str(), "--bottom-dir".as_ref(), down.as_os_str(),
        "--out-dir".as_ref(), out.as_os_str(), "--outputs".as_ref(), "depth".as_ref(), "--format".as_ref(),
        "npy".as_ref(), "--rig".as_ref(), rig.as_os_str(),
    ]));
    let single = std::fs::read(dir.path().join("top.npy")).unwrap();
    assert_eq!(std::fs::read(out.join("0.depth.npy")).unwrap(), single);
}

#[test]
fn bad_pairs_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rig.json");
    // Two different rooms.
    let e = fails(&sd360(&[
        "align".as_ref(), image("mis", "image_up", 0).as_os_str(), image("mis", "image_down", 1).as_os_str(),
        "-o".as_ref(), out.as_os_str(),
    ]));
    assert!(e.contains("one rig"), "{e}");
    // A mirrored bottom image.
    let b = read_color(&image("mis", "image_down", 0)).unwrap();
    let mut rgb = b.to_rgb8();
    for row in rgb.chunks_exact_mut(3 * b.width) {
        let px: Vec<[u8; 3]> = row.chunks_exact(3).rev().map(|p| [p[0], p[1], p[2]]).collect();
        row.copy_from_slice(px.concat().as_slice());
    }
    let mirrored = dir.path().join("mirrored.png");
    write_rgb8_png(&mirrored, b.width, b.height, &rgb).unwrap();
    let e = fails(&sd360(&[
        "align".as_ref(), image("mis", "image_up", 0).as_os_str(), mirrored.as_os_str(), "-o".as_ref(), out.as_os_str(),
    ]));
    assert!(e.contains("mirrored"), "{e}");
    // Vertical stripes: the columns agree, but nothing fixes a tilt (no corners at all).
    let (h, w) = (128usize, 256usize);
    let stripes: Vec<u8> = (0..h * w).flat_map(|i| [if (i % w) % 16 < 8 { 40u8 } else { 220 }; 3]).collect();
    let flat = dir.path().join("stripes.png");
    write_rgb8_png(&flat, w, h, &stripes).unwrap();
    let e = fails(&sd360(&["align".as_ref(), flat.as_os_str(), flat.as_os_str(), "-o".as_ref(), out.as_os_str()]));
    assert!(e.contains("too few matches"), "{e}");
    // An odd number of files, and the wrong output type.
    let e = fails(&sd360(&[
        "align".as_ref(), image("mis", "image_up", 0).as_os_str(), image("mis", "image_down", 0).as_os_str(),
        image("mis", "image_up", 1).as_os_str(), "-o".as_ref(), out.as_os_str(),
    ]));
    assert!(e.contains("odd number"), "{e}");
    let e = fails(&sd360(&["align", "a.png", "b.png", "-o", "rig.txt"]));
    assert!(e.contains("rig.txt") && e.contains(".json"), "{e}");
    assert!(!out.exists());
    // A rig file that is not one is named.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{}").unwrap();
    let e = fails(&sd360(&[
        "infer".as_ref(), image("mis", "image_up", 0).as_os_str(), image("mis", "image_down", 0).as_os_str(),
        "--rig".as_ref(), bad.as_os_str(), "-o".as_ref(), dir.path().join("d.npy").as_os_str(),
    ]));
    assert!(e.contains("bad.json") && e.contains("not an sd360 rig file"), "{e}");
}

#[test]
fn calibration_files_are_imported() {
    let dir = tempfile::tempdir().unwrap();
    // Kalibr: the bottom camera 0.2 m below the top one (optical y points down), turned 2° about
    // the optical y axis (the vertical).
    let (s, c) = 2f64.to_radians().sin_cos();
    let yaml = format!(
        "cam0:\n  camera_model: omni\ncam1:\n  T_cn_cnm1:\n  - [{c}, 0.0, {s}, 0.0]\n  - [0.0, 1.0, 0.0, -0.2]\n  - [{}, 0.0, {c}, 0.0]\n  - [0.0, 0.0, 0.0, 1.0]\n",
        -s
    );
    let chain = dir.path().join("camchain.yaml");
    std::fs::write(&chain, yaml).unwrap();
    let rig = dir.path().join("rig.json");
    let out = ok(&sd360(&["align".as_ref(), "--import".as_ref(), chain.as_os_str(), "-o".as_ref(), rig.as_os_str()]));
    assert!(out.contains("tilted 0.000°") && out.contains("turned") && out.contains("0.2000 m"), "{out}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&rig).unwrap()).unwrap();
    assert!((v["baseline_m"].as_f64().unwrap() - 0.2).abs() < 1e-12);
    assert!((v["bottom_to_top"]["angle_deg"].as_f64().unwrap() - 2.0).abs() < 1e-9);
    let e = fails(&sd360(&[
        "align".as_ref(), "--import".as_ref(), chain.as_os_str(), "--cameras".as_ref(), "cam0,cam3".as_ref(),
        "-o".as_ref(), rig.as_os_str(),
    ]));
    assert!(e.contains("camchain.yaml") && e.contains("cam3"), "{e}");
}

/// A JPEG copy of `png` carrying GPano pose tags.
fn jpeg_with_tags(png: &Path, out: &Path, pitch: f64, roll: f64) {
    let img = read_color(png).unwrap();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
        .encode(&img.to_rgb8(), img.width as u32, img.height as u32, image::ExtendedColorType::Rgb8)
        .unwrap();
    let xmp = format!(
        r#"<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description xmlns:GPano="http://ns.google.com/photos/1.0/panorama/" GPano:PosePitchDegrees="{pitch}" GPano:PoseRollDegrees="{roll}"/></rdf:RDF></x:xmpmeta>"#
    );
    let mut segment = b"http://ns.adobe.com/xap/1.0/\0".to_vec();
    segment.extend(xmp.as_bytes());
    let mut file = jpeg[..2].to_vec();
    file.extend([0xFF, 0xE1]);
    file.extend(((segment.len() + 2) as u16).to_be_bytes());
    file.extend(segment);
    file.extend(&jpeg[2..]);
    std::fs::write(out, file).unwrap();
}

#[test]
fn pose_tags_level_the_cameras_without_matching() {
    use glam::DMat3;
    let dir = tempfile::tempdir().unwrap();
    // The bottom camera's rendered error is a tilt after a turn; its tags hold the tilt as pitch
    // and roll (Google's convention: camera to level = Ry(−pitch)·Rx(roll)), the turn is left to
    // the images.
    let t = truth();
    let m = DMat3::from_cols_array_2d(&t).transpose();
    let tilt_only = DMat3::from_rotation_z(-3f64.to_radians()) * m;
    // Ry(−p)·Rx(r) = tilt_only, read off its third row and column.
    let pitch = (tilt_only.x_axis.z).asin().to_degrees();
    let roll = (tilt_only.y_axis.z / tilt_only.z_axis.z).atan().to_degrees();
    let (top, bottom) = (dir.path().join("top.jpg"), dir.path().join("bottom.jpg"));
    jpeg_with_tags(&image("mis", "image_up", 0), &top, 0.0, 0.0);
    jpeg_with_tags(&image("mis", "image_down", 0), &bottom, pitch, roll);
    let rig = dir.path().join("rig.json");
    let out = ok(&sd360(&[
        "align".as_ref(), top.as_os_str(), bottom.as_os_str(), "--pose-tags".as_ref(), "--no-matching".as_ref(),
        "-o".as_ref(), rig.as_os_str(),
    ]));
    assert!(out.contains("from the pose tags"), "{out}");
    let err = angle(estimated(&rig), t);
    assert!(err < 0.15, "{err}° ({out})");
    // Without tags the flag is refused, naming the file.
    let plain = image("mis", "image_up", 0);
    let e = fails(&sd360(&[
        "align".as_ref(), plain.as_os_str(), bottom.as_os_str(), "--pose-tags".as_ref(), "-o".as_ref(), rig.as_os_str(),
    ]));
    assert!(e.contains("0.png") && e.contains("GPano"), "{e}");
}
