//! The fuzz targets: every reader of a file a user hands us, fed arbitrary bytes. Each target
//! checks what its reader promises beyond not panicking (a decoded image has the size it reports
//! and values in [0, 1], a map is non-empty and matches its shape, ...). The same functions run
//! under libFuzzer (`fuzz/`, coverage-guided) and in `cargo test` (`tests/fuzz.rs`: the kept
//! corpus and crashers, then mutations of valid files for a bounded time).

use crate::map::MapKind;
use std::path::Path;

/// The targets by name, as `fuzz/` and the tests call them.
pub const TARGETS: [(&str, fn(&[u8])); 4] = [("image", image), ("map", map), ("model", model), ("text", text)];

/// PNG and JPEG through every image reader: colour input, the pose tags, a 16-bit map, a mask.
pub fn image(bytes: &[u8]) {
    let path = Path::new("fuzz-input");
    if let Ok(img) = crate::io::color::decode_color(path, bytes) {
        assert!(img.height > 0 && img.width > 0, "decoded an empty image");
        assert_eq!(img.data.len(), 3 * img.height * img.width, "data does not match {}x{}", img.width, img.height);
        assert!(img.data.iter().all(|v| (0.0..=1.0).contains(v)), "colour outside [0, 1]");
    }
    let _ = crate::rig::pose_tags::from_image_bytes(path, bytes.to_vec());
    check_map(crate::io::maps::decode_map(Path::new("fuzz-input.png"), bytes.to_vec(), MapKind::Depth));
    if let Ok(mask) = crate::eval::dataset::decode_valid_mask(path, bytes) {
        assert_eq!(mask.data.len(), mask.height * mask.width);
    }
}

/// Depth, disparity and ground-truth maps: the first byte picks the format, the rest is the file.
pub fn map(bytes: &[u8]) {
    let Some((&pick, file)) = bytes.split_first() else { return };
    let ext = ["npy", "exr", "png"][pick as usize % 3];
    let kind = if pick & 0x80 == 0 { MapKind::Depth } else { MapKind::Disparity };
    check_map(crate::io::maps::decode_map(Path::new(&format!("fuzz-input.{ext}")), file.to_vec(), kind));
    if ext == "npy" {
        if let Ok(gt) = crate::eval::dataset::decode_raw_ground_truth(Path::new("fuzz-input.npy"), file) {
            assert!(gt.nrows() > 0 && gt.ncols() > 0, "an empty ground truth was accepted");
        }
    }
}

fn check_map(map: crate::Result<crate::ScalarMap>) {
    if let Ok(m) = map {
        assert!(m.height > 0 && m.width > 0, "an empty map was accepted");
        assert_eq!(m.data.len(), m.height * m.width, "data does not match {}x{}", m.width, m.height);
    }
}

/// ONNX model files: the protobuf, the `sd360.*` metadata, and every weight read as a backend
/// reads it (tensors, convolutions with their BatchNorms folded, the cost-volume filter).
pub fn model(bytes: &[u8]) {
    let Ok(model) = crate::model::Model::from_bytes(Path::new("fuzz-input.onnx"), bytes) else { return };
    let weights = model.weights();
    for t in &model.graph().initializer {
        if let Some(name) = t.name.as_deref() {
            if let Ok(tensor) = weights.tensor(name) {
                assert_eq!(tensor.data.len(), tensor.dims.iter().product::<usize>());
            }
        }
    }
    for node in weights.nodes() {
        if node.op() == "Conv" {
            if let Some(w) = node.input.get(1) {
                let _ = weights.conv(w);
            }
        }
    }
    let _ = weights.lcv_filter();
    let _ = model.info.summary();
}

/// Text inputs: rig.json, Kalibr camchains, stereo calibration JSON, XMP pose tags. Every
/// accepted rig must hold proper rotations.
pub fn text(bytes: &[u8]) {
    use crate::rig::import::{parse_kalibr, parse_stereo_json, Frames};
    let path = Path::new("fuzz-input");
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    let rigs = [
        crate::rig::Rig::parse(path, text),
        parse_kalibr(path, text, "cam0", "cam1", Frames::Optical),
        parse_stereo_json(path, text, Frames::Sd360),
    ];
    for rig in rigs.into_iter().flatten() {
        for m in [rig.bottom_to_top, rig.top_to_rig] {
            // Loose: chains of rotations each checked to 1e-6 compose to a little more.
            let off = crate::rig::orthogonality_error(m);
            assert!(off < 1e-4 && m.determinant() > 0.0, "accepted a rig with a rotation that is not one: {m:?}");
        }
        assert!(rig.baseline.is_none_or(|b| b.is_finite() && b > 0.0), "accepted baseline {:?}", rig.baseline);
    }
    if let Ok(Some(tags)) = crate::rig::pose_tags::parse_xmp(text) {
        assert!(tags.pitch_deg.is_finite() && tags.roll_deg.is_finite());
    }
}
