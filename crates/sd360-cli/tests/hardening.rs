//! The hostile inputs of the hardening issue, one test each, through the binary: the exit status,
//! one line naming the file and the problem, and a folder left exactly as it was (no file created,
//! changed or removed). Rows tested elsewhere: two outputs on one path and an output over an
//! input (`infer.rs` outputs_never_overwrite_an_input_or_each_other), one stem twice and lone
//! bottom images (`infer.rs` directory_mode_refuses_two_images_with_one_stem...), signals (`infer.rs`
//! directory_mode_stops_cleanly... and a_second_signal...), flags out of range (`cli.rs`
//! numeric_flags_out_of_range...), ground truth invalid everywhere (`eval.rs`), synth resuming
//! over cut files (`sd360-synth` dataset tests); the readers themselves are fuzzed
//! (`sd360-core/tests/fuzz.rs`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(rel)
}

/// Every file under `dir` with its bytes (a link: where it points).
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut files = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let kind = std::fs::symlink_metadata(&p).unwrap().file_type();
            if kind.is_dir() {
                stack.push(p);
            } else if kind.is_symlink() {
                files.insert(p.clone(), std::fs::read_link(&p).unwrap().into_os_string().into_encoded_bytes());
            } else {
                files.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    files
}

/// Runs `sd360 args` in `dir` and checks what every refusal must be: `code`, a single line
/// (`sd360: error: ...` for status 1) holding every needle, and `dir` unchanged.
fn refused(dir: &Path, args: &[&str], code: i32, needles: &[&str]) -> String {
    let before = snapshot(dir);
    let o: Output = Command::new(env!("CARGO_BIN_EXE_sd360")).current_dir(dir).args(args).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(code), "{args:?}: {e}");
    if code == 1 {
        assert_eq!(e.trim_end().lines().count(), 1, "{args:?}: not one line: {e}");
        assert!(e.starts_with("sd360: error: "), "{e}");
    }
    for n in needles {
        assert!(e.contains(n), "{args:?}: no {n:?} in {e}");
    }
    let after = snapshot(dir);
    assert_eq!(before.keys().collect::<Vec<_>>(), after.keys().collect::<Vec<_>>(), "{args:?} created or removed files");
    assert!(before == after, "{args:?} changed a file");
    e
}

/// A folder holding the fixture pair as `top.png`/`bottom.png` and the tiny model as `m.onnx`.
fn workdir() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for (from, to) in [("tests/fixtures/top.png", "top.png"), ("tests/fixtures/bottom.png", "bottom.png"), ("tests/fixtures/tiny.onnx", "m.onnx")] {
        std::fs::copy(repo(from), dir.path().join(to)).unwrap();
    }
    dir
}

fn jpeg_of(png: &Path) -> Vec<u8> {
    let img = sd360_core::io::color::read_color(png).unwrap();
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode(&img.to_rgb8(), img.width as u32, img.height as u32, image::ExtendedColorType::Rgb8)
        .unwrap();
    out
}

fn npy_with_header(shape: &str, data: usize) -> Vec<u8> {
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut v = b"\x93NUMPY\x01\x00".to_vec();
    v.extend((header.len() as u16).to_le_bytes());
    v.extend(header.as_bytes());
    v.extend(vec![0u8; data]);
    v
}

#[test]
fn an_empty_npy_map_is_refused() {
    let dir = workdir();
    std::fs::write(dir.path().join("z.npy"), npy_with_header("(0, 0)", 0)).unwrap();
    refused(dir.path(), &["depth", "z.npy", "-o", "d.exr"], 1, &["z.npy", "empty map"]);
}

#[test]
fn an_npy_claiming_more_than_it_holds_is_refused_without_allocating() {
    let dir = workdir();
    std::fs::write(dir.path().join("huge.npy"), npy_with_header("(100000, 200000)", 100)).unwrap();
    refused(dir.path(), &["depth", "huge.npy", "-o", "d.exr"], 1, &["huge.npy", "claims", "100 bytes"]);
}

#[test]
fn a_truncated_jpeg_is_refused() {
    let dir = workdir();
    let jpeg = jpeg_of(&dir.path().join("top.png"));
    std::fs::write(dir.path().join("half.jpg"), &jpeg[..jpeg.len() / 2]).unwrap();
    refused(dir.path(), &["infer", "half.jpg", "bottom.png", "--model", "m.onnx", "-o", "d.exr"], 1, &["half.jpg", "truncated"]);
}

#[test]
fn a_small_jpeg_claiming_a_large_image_is_refused() {
    let dir = workdir();
    let mut jpeg = jpeg_of(&dir.path().join("top.png"));
    let sof = jpeg.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
    jpeg[sof + 5..sof + 9].copy_from_slice(&[0x07, 0xD0, 0x0F, 0xA0]); // 2000 rows, 4000 columns
    std::fs::write(dir.path().join("claims.jpg"), &jpeg).unwrap();
    refused(
        dir.path(),
        &["infer", "claims.jpg", "claims.jpg", "--model", "m.onnx", "-o", "d.exr"],
        1,
        &["claims.jpg", "4000x2000", "bytes of image data"],
    );
}

/// PNG's CRC-32 (ISO 3309), for patching a header.
fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

#[test]
fn images_over_the_pixel_limit_are_refused_with_what_they_would_take() {
    let dir = workdir();
    // A 1 KB PNG whose header claims 40000x20000 (its data is the fixture's).
    let mut png = std::fs::read(dir.path().join("top.png")).unwrap();
    png[16..24].copy_from_slice(&[0, 0, 0x9C, 0x40, 0, 0, 0x4E, 0x20]);
    let crc = crc32(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    std::fs::write(dir.path().join("big.png"), &png).unwrap();
    let e = refused(dir.path(), &["infer", "big.png", "big.png", "--model", "m.onnx", "-o", "d.exr"], 1, &["big.png", "40000x20000", "--max-pixels"]);
    assert!(e.contains("GiB"), "{e}");
    // The limit is the user's: a real pair over a lowered one.
    refused(dir.path(), &["infer", "top.png", "bottom.png", "--model", "m.onnx", "-o", "d.exr", "--max-pixels", "1000"], 1, &["top.png", "over the limit of 1000"]);
}

#[test]
fn a_model_with_nan_weights_is_refused() {
    let dir = workdir();
    let model = sd360_core::model::Model::from_path(&dir.path().join("m.onnx")).unwrap();
    let t = model.graph().initializer.iter().find(|t| t.raw_data.as_ref().is_some_and(|r| r.len() >= 64)).unwrap();
    let raw = t.raw_data.as_ref().unwrap();
    let mut bytes = std::fs::read(dir.path().join("m.onnx")).unwrap();
    let at = bytes.windows(64).position(|w| w == &raw[..64]).expect("the tensor's bytes in the file");
    bytes[at + 8..at + 12].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(dir.path().join("nan.onnx"), bytes).unwrap();
    refused(dir.path(), &["infer", "top.png", "bottom.png", "--model", "nan.onnx", "-o", "d.exr"], 1, &["nan.onnx", "NaN"]);
}

#[test]
fn an_output_over_an_input_is_refused() {
    let dir = workdir();
    refused(dir.path(), &["infer", "top.png", "bottom.png", "--model", "m.onnx", "-o", "top.png"], 1, &["top.png"]);
}

#[test]
fn inputs_that_are_not_files_are_refused() {
    let dir = workdir();
    std::fs::create_dir(dir.path().join("adir.png")).unwrap();
    refused(dir.path(), &["infer", "adir.png", "bottom.png", "--model", "m.onnx", "-o", "d.exr"], 1, &["adir.png", "directory"]);
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink("/dev/zero", dir.path().join("zero.png")).unwrap();
        refused(dir.path(), &["infer", "zero.png", "bottom.png", "--model", "m.onnx", "-o", "d.exr"], 1, &["zero.png", "not a regular file"]);
    }
    std::fs::write(dir.path().join("empty.png"), b"").unwrap();
    refused(dir.path(), &["infer", "empty.png", "bottom.png", "--model", "m.onnx", "-o", "d.exr"], 1, &["empty.png", "empty"]);
    refused(dir.path(), &["infer", "top.png", "bottom.png", "--model", "adir.png", "-o", "d.exr"], 1, &["adir.png", "directory"]);
}

#[test]
fn outputs_that_cannot_be_written_are_refused_before_any_work() {
    let dir = workdir();
    refused(dir.path(), &["infer", "top.png", "bottom.png", "--model", "m.onnx", "-o", "missing/d.exr"], 1, &["missing", "does not exist"]);
    let long = format!("{}.exr", "d".repeat(246));
    refused(dir.path(), &["infer", "top.png", "bottom.png", "--model", "m.onnx", "-o", &long], 1, &["name is too long"]);
    refused(dir.path(), &["infer", "top.png", "bottom.png", "--model", "m.onnx", "-o", "d.exr", "--max-range=-3"], 2, &["max-range", "positive number of metres"]);
}

/// EXIF orientation: a pair stored turned by 90° and tagged so (orientation 8), as cameras mounted
/// sideways write it, gives the same depth as the upright pair.
#[test]
fn exif_orientation_is_applied_to_the_pair() {
    let dir = workdir();
    let run = |top: &str, bottom: &str, out: &str| {
        let o = Command::new(env!("CARGO_BIN_EXE_sd360"))
            .current_dir(dir.path())
            .args(["infer", top, bottom, "--model", "m.onnx", "--disparity", out])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        sd360_core::io::maps::read_map(&dir.path().join(out), sd360_core::MapKind::Disparity).unwrap()
    };
    for name in ["top", "bottom"] {
        let img = sd360_core::io::color::read_color(&dir.path().join(format!("{name}.png"))).unwrap();
        let upright = image::RgbImage::from_raw(img.width as u32, img.height as u32, img.to_rgb8()).unwrap();
        // Stored turned clockwise; orientation 8 tells viewers to turn it back (270° clockwise).
        let stored = image::imageops::rotate90(&upright);
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 100)
            .encode(stored.as_raw(), stored.width(), stored.height(), image::ExtendedColorType::Rgb8)
            .unwrap();
        let mut exif = b"Exif\0\0II*\0\x08\0\0\0\x01\0".to_vec();
        exif.extend([0x12, 0x01, 3, 0, 1, 0, 0, 0, 8, 0, 0, 0, 0, 0, 0, 0]);
        let mut tagged = jpeg[..2].to_vec();
        tagged.extend([0xFF, 0xE1]);
        tagged.extend(((exif.len() + 2) as u16).to_be_bytes());
        tagged.extend(exif);
        tagged.extend(&jpeg[2..]);
        std::fs::write(dir.path().join(format!("{name}_turned.jpg")), tagged).unwrap();
        // The same pixels upright, through the same JPEG round trip, for the comparison.
        let back = sd360_core::io::color::read_color(&dir.path().join(format!("{name}_turned.jpg"))).unwrap();
        assert_eq!((back.width, back.height), (img.width, img.height));
        sd360_core::io::color::write_rgb8_png(&dir.path().join(format!("{name}_back.png")), back.width, back.height, &back.to_rgb8())
            .unwrap();
    }
    let turned = run("top_turned.jpg", "bottom_turned.jpg", "turned.npy");
    let upright = run("top_back.png", "bottom_back.png", "upright.npy");
    assert_eq!(turned.data, upright.data, "the turned pair gives other depth than the same pair upright");
}

#[test]
fn eval_outputs_that_cannot_be_written_are_refused_before_evaluating() {
    let dir = workdir();
    let split = dir.path().join("data/test");
    for (from, to) in [("tests/fixtures/top.png", "image_up/0.png"), ("tests/fixtures/bottom.png", "image_down/0.png"), ("tests/fixtures/gt_disparity.npy", "disp_up/0.npy")] {
        std::fs::create_dir_all(split.join(to).parent().unwrap()).unwrap();
        std::fs::copy(repo(from), split.join(to)).unwrap();
    }
    let eval = ["eval", "--data", "data", "--split", "test", "--model", "m.onnx"];
    refused(dir.path(), &[&eval[..], &["--report", "missing/r.json"]].concat(), 1, &["missing", "does not exist"]);
    refused(dir.path(), &[&eval[..], &["--csv", "missing/images.csv"]].concat(), 1, &["missing", "does not exist"]);
}

#[test]
fn synth_refuses_a_count_it_could_never_render() {
    let dir = workdir();
    refused(dir.path(), &["synth", "--out", "s", "--count", "18446744073709551615"], 2, &["count"]);
}
