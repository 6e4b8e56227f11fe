//! The fuzz targets of `sd360_core::fuzz` in `cargo test`: every file of the kept corpus
//! (`tests/fuzz/<target>/`: seeds and every crasher ever found) is replayed, then mutations of it
//! run for a bounded time (`SD360_FUZZ_SECS` per target, 3 by default; `SD360_FUZZ_SEED` repeats a
//! run). A panic, a broken promise or an input slower than `SLOW` fails the test and leaves the
//! input in the temporary folder, named in the message, to be kept in the corpus once fixed.
//! Coverage-guided runs with libFuzzer: `scripts/fuzz.sh`.

use rand::{Rng, SeedableRng};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const SLOW: Duration = Duration::from_secs(5);

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The kept corpus of a target; the model target's seed is the test fixture model as well.
fn corpus(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = repo().join("tests/fuzz").join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file() && p.file_name().is_some_and(|n| n != "README.md"))
        .collect();
    if target == "model" {
        files.push(repo().join("tests/fixtures/tiny.onnx"));
    }
    files.sort();
    files.into_iter().map(|p| { let b = std::fs::read(&p).unwrap(); (p, b) }).collect()
}

/// Runs one input; on a panic or a slow run, keeps it and fails naming it.
fn run_one(target: &str, f: fn(&[u8]), input: &[u8], origin: &str) {
    let start = Instant::now();
    let outcome = std::panic::catch_unwind(|| f(input));
    let took = start.elapsed();
    if outcome.is_err() || took > SLOW {
        let hash = input.iter().fold(0xcbf29ce484222325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100000001b3));
        let kept = std::env::temp_dir().join(format!("sd360-fuzz-{target}-{hash:016x}"));
        std::fs::write(&kept, input).unwrap();
        let what = if outcome.is_err() { "panicked".to_string() } else { format!("took {took:?}") };
        panic!("fuzz target {target} {what} on {} ({origin}); fix it and keep it in tests/fuzz/{target}/", kept.display());
    }
}

/// Byte-level mutations, biased to the first 64 bytes, where every format keeps its header.
fn mutate(rng: &mut rand_pcg::Pcg64, seed: &[u8], others: &[&[u8]]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        if v.is_empty() {
            v.push(rng.random());
        }
        let len = v.len();
        let pos = if rng.random_bool(0.5) { rng.random_range(0..len.min(64)) } else { rng.random_range(0..len) };
        match rng.random_range(0..8) {
            0 => v[pos] ^= 1 << rng.random_range(0..8),
            1 => v[pos] = rng.random(),
            2 => {
                const INTERESTING: [u32; 9] = [0, 1, 0x7F, 0x80, 0xFF, 0xFFFF, 0x7FFF_FFFF, 0xFFFF_FFFF, 0x0001_0000];
                let x = INTERESTING[rng.random_range(0..INTERESTING.len())];
                let bytes = if rng.random_bool(0.5) { x.to_be_bytes() } else { x.to_le_bytes() };
                let n = [1, 2, 4][rng.random_range(0..3)];
                for (i, b) in bytes[4 - n..].iter().enumerate() {
                    if pos + i < len {
                        v[pos + i] = *b;
                    }
                }
            }
            3 => v.truncate(rng.random_range(0..len)),
            4 => {
                let end = (pos + rng.random_range(1..=64)).min(len);
                v.drain(pos..end);
            }
            5 => {
                let end = (pos + rng.random_range(1..=64)).min(len);
                let chunk = v[pos..end].to_vec();
                let at = rng.random_range(0..=len);
                v.splice(at..at, chunk);
            }
            6 => {
                let other = others[rng.random_range(0..others.len())];
                if !other.is_empty() {
                    let from = rng.random_range(0..other.len());
                    v.truncate(pos);
                    v.extend_from_slice(&other[from..]);
                }
            }
            _ => {
                let n = rng.random_range(1..=16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                v.splice(pos..pos, bytes);
            }
        }
    }
    v
}

fn fuzz(target: &str) {
    let f = sd360_core::fuzz::TARGETS.iter().find(|(n, _)| *n == target).expect("a target").1;
    let files = corpus(target);
    assert!(!files.is_empty(), "no corpus for {target}");
    for (path, bytes) in &files {
        run_one(target, f, bytes, &path.display().to_string());
    }
    let secs: f64 = std::env::var("SD360_FUZZ_SECS").ok().and_then(|s| s.parse().ok()).unwrap_or(3.0);
    let seed: u64 = std::env::var("SD360_FUZZ_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    });
    let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
    let seeds: Vec<&[u8]> = files.iter().map(|(_, b)| b.as_slice()).collect();
    let end = Instant::now() + Duration::from_secs_f64(secs);
    let mut runs = 0u64;
    while Instant::now() < end {
        let base = seeds[rng.random_range(0..seeds.len())];
        let input = mutate(&mut rng, base, &seeds);
        run_one(target, f, &input, &format!("SD360_FUZZ_SEED={seed}, run {runs}"));
        runs += 1;
    }
    eprintln!("fuzz {target}: {} corpus files and {runs} mutations in {secs} s without a finding (SD360_FUZZ_SEED={seed})", files.len());
}

#[test]
fn fuzz_image_readers() {
    fuzz("image");
}

#[test]
fn fuzz_map_readers() {
    fuzz("map");
}

#[test]
fn fuzz_model_loader() {
    fuzz("model");
}

#[test]
fn fuzz_text_readers() {
    fuzz("text");
}

/// Each target rejects some mutations and accepts others: a target whose reader failed on every
/// seed would fuzz nothing but the error path.
#[test]
fn the_seeds_are_valid_files() {
    use sd360_core::{io, MapKind};
    for (p, b) in corpus("image").iter().filter(|(p, _)| name(p).starts_with("seed-")) {
        assert!(io::color::decode_color(p, b).is_ok(), "{}", p.display());
    }
    for (p, b) in corpus("map").iter().filter(|(p, _)| name(p).starts_with("seed-")) {
        let ext = ["npy", "exr", "png"][b[0] as usize % 3];
        let path = PathBuf::from(format!("seed.{ext}"));
        let ok = io::maps::decode_map(&path, b[1..].to_vec(), MapKind::Depth).is_ok()
            || sd360_core::eval::dataset::decode_ground_truth(&path, &b[1..]).is_ok();
        assert!(ok, "{}", p.display());
    }
    for (p, b) in corpus("model").iter().filter(|(p, _)| name(p) == "tiny.onnx") {
        assert!(sd360_core::model::Model::from_bytes(p, b).is_ok(), "{}", p.display());
    }
    let text = corpus("text");
    let parsed = |p: &Path, t: &str| {
        use sd360_core::rig::import::{parse_kalibr, parse_stereo_json, Frames};
        sd360_core::rig::Rig::parse(p, t).is_ok()
            || parse_kalibr(p, t, "cam0", "cam1", Frames::Optical).is_ok()
            || parse_stereo_json(p, t, Frames::Sd360).is_ok()
            || sd360_core::rig::pose_tags::parse_xmp(t).is_ok_and(|x| x.is_some())
    };
    for (p, b) in text.iter().filter(|(p, _)| name(p).starts_with("seed-")) {
        assert!(parsed(p, std::str::from_utf8(b).unwrap()), "{}", p.display());
    }
}

fn name(p: &Path) -> String {
    p.file_name().unwrap().to_string_lossy().into_owned()
}

/// Writes the generated seeds of the image and map corpora (`cargo test --test fuzz -- --ignored`
/// re-makes them; the text seeds are written by hand).
#[test]
#[ignore]
fn write_seeds() {
    use image::{ImageBuffer, Luma, Rgb, Rgba};
    use sd360_core::{io, MapKind, ScalarMap};
    let dir = repo().join("tests/fuzz");
    let img = dir.join("image");
    let (w, h) = (64u32, 32u32);
    ImageBuffer::<Rgb<u8>, _>::from_fn(w, h, |x, y| Rgb([(x * 4) as u8, (y * 8) as u8, ((x ^ y) * 3) as u8]))
        .save(img.join("seed-rgb8.png"))
        .unwrap();
    ImageBuffer::<Rgba<u8>, _>::from_fn(w, h, |x, y| Rgba([(x * 4) as u8, 9, (y * 8) as u8, 200]))
        .save(img.join("seed-rgba8.png"))
        .unwrap();
    ImageBuffer::<Luma<u8>, _>::from_fn(w, h, |x, _| Luma([if x < 32 { 255 } else { 0 }]))
        .save(img.join("seed-mask.png"))
        .unwrap();
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| ((i * 37) % 251) as u8).collect();
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 80)
        .encode(&rgb, w, h, image::ExtendedColorType::Rgb8)
        .unwrap();
    std::fs::write(img.join("seed-rgb.jpg"), &jpeg).unwrap();
    // EXIF orientation 6 and an XMP packet with pose tags, as 360° cameras write them.
    let mut exif = b"Exif\0\0II*\0\x08\0\0\0\x01\0".to_vec();
    exif.extend([0x12, 0x01, 3, 0, 1, 0, 0, 0, 6, 0, 0, 0, 0, 0, 0, 0]);
    let xmp = br#"http://ns.adobe.com/xap/1.0/\0<x:xmpmeta xmlns:x="adobe:ns:meta/"><rdf:RDF xmlns:rdf="http://www.w3.org/1999/02/22-rdf-syntax-ns#"><rdf:Description xmlns:GPano="http://ns.google.com/photos/1.0/panorama/" GPano:PosePitchDegrees="0.4" GPano:PoseRollDegrees="-1.25"/></rdf:RDF></x:xmpmeta>"#;
    let xmp = String::from_utf8_lossy(xmp).replace("\\0", "\0").into_bytes();
    let mut tagged = jpeg[..2].to_vec();
    for app1 in [exif, xmp] {
        tagged.extend([0xFF, 0xE1]);
        tagged.extend(((app1.len() + 2) as u16).to_be_bytes());
        tagged.extend(app1);
    }
    tagged.extend(&jpeg[2..]);
    std::fs::write(img.join("seed-tagged.jpg"), tagged).unwrap();

    // Maps: the first byte picks the reader (0 .npy, 1 .exr, 2 .png).
    let maps = dir.join("map");
    let tmp = tempfile::tempdir().unwrap();
    let map = ScalarMap::new(16, 32, (0..512).map(|i| if i % 7 == 0 { 0.0 } else { 0.5 + i as f32 / 100.0 }).collect());
    for (pick, ext) in [(0u8, "npy"), (1, "exr"), (2, "png")] {
        let p = tmp.path().join(format!("m.{ext}"));
        io::maps::write_map(&p, &map, MapKind::Depth).unwrap();
        let mut bytes = vec![pick];
        bytes.extend(std::fs::read(&p).unwrap());
        std::fs::write(maps.join(format!("seed-depth-{ext}")), bytes).unwrap();
    }
    // float64 H x W x 2 ground truth, as datasets store it.
    let a = ndarray::Array3::<f64>::from_shape_fn((8, 16, 2), |(r, c, k)| (r * 16 + c + k) as f64 / 10.0);
    let mut bytes = vec![0u8];
    ndarray_npy::WriteNpyExt::write_npy(&a, &mut bytes).unwrap();
    std::fs::write(maps.join("seed-gt-f64-3d-npy"), bytes).unwrap();

    let rig = sd360_core::rig::Rig {
        bottom_to_top: sd360_core::rig::from_euler_zyx(0.05, 0.004, -0.003),
        top_to_rig: sd360_core::rig::from_euler_zyx(0.0, 0.01, 0.002),
        baseline: Some(0.2),
    };
    rig.write(&dir.join("text/seed-rig.json"), Some(sd360_core::serde_json::json!({"pairs": 4}))).unwrap();
}
