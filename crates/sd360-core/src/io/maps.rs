//! Depth and disparity maps on disk, format chosen by extension:
//! - `.exr`: single-channel float32 OpenEXR, channel `Y` (the name OpenCV reads and writes), 0 = invalid.
//! - `.png`: 16-bit grey, depth in millimetres or disparity × 256, 0 = invalid; values beyond
//!   65535 units saturate, valid values never round down to the invalid 0.
//! - `.npy`: float32 `H x W`, 0 = invalid (float64 is accepted on read, as datasets use both).

use super::{extension, write_atomic, write_atomic_seek};
use crate::error::{Error, Result};
use crate::map::{MapKind, ScalarMap};
use exr::prelude::*;
use image::ImageEncoder;
use ndarray::Array2;
use ndarray_npy::{ReadNpyExt, WriteNpyExt};
use std::path::Path;

pub const MAP_EXTENSIONS: &str = ".exr, .png (16-bit), .npy";

/// Fails early, before any work, when `path` has an extension no map writer handles.
pub fn check_map_path(path: &Path) -> Result<()> {
    match extension(path).as_str() {
        "exr" | "png" | "npy" => Ok(()),
        ext => Err(Error::UnsupportedFormat {
            path: path.to_owned(),
            extension: ext.to_owned(),
            expected: MAP_EXTENSIONS,
        }),
    }
}

pub fn write_map(path: &Path, map: &ScalarMap, kind: MapKind) -> Result<()> {
    check_map_path(path)?;
    match extension(path).as_str() {
        "exr" => write_exr(path, map),
        "png" => write_png16(path, map, kind),
        _ => write_npy(path, map),
    }
}

pub fn read_map(path: &Path, kind: MapKind) -> Result<ScalarMap> {
    check_map_path(path)?;
    let bytes = super::input::read(path, super::input::InputKind::Map)?;
    decode_map(path, bytes, kind)
}

/// A map file's bytes, the format taken from `path`'s extension (which names them in errors).
pub fn decode_map(path: &Path, bytes: Vec<u8>, kind: MapKind) -> Result<ScalarMap> {
    check_map_path(path)?;
    match extension(path).as_str() {
        "exr" => read_exr(path, bytes),
        "png" => read_png16(path, &bytes, kind),
        _ => decode_npy(path, &bytes),
    }
}

fn write_npy(path: &Path, map: &ScalarMap) -> Result<()> {
    let array = Array2::from_shape_vec((map.height, map.width), map.data.clone())
        .expect("map data matches its size");
    write_atomic(path, |w| array.write_npy(w).map_err(std::io::Error::other))
}

/// The shape an .npy header claims, checked against the bytes that follow it before anything is
/// allocated (a 100-byte file claiming 100000x200000 floats made the reader abort), and against
/// emptiness (a 0x0 map made later steps panic).
pub(crate) fn check_npy_shape(path: &Path, bytes: &[u8]) -> Result<()> {
    let bad = |m: String| Error::data(path, m);
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy array (no \\x93NUMPY magic)".into()));
    }
    let (prefix, len) = match bytes[6] {
        1 => (10, u16::from_le_bytes([bytes[8], bytes[9]]) as usize),
        _ if bytes.len() >= 12 => (12, u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize),
        _ => return Err(bad("truncated .npy header".into())),
    };
    let header = bytes.get(prefix..prefix + len).ok_or_else(|| bad("truncated .npy header".into()))?;
    let header = String::from_utf8_lossy(header);
    let shape = header
        .split("'shape':")
        .nth(1)
        .and_then(|r| r.split_once('(').map(|(_, t)| t))
        .and_then(|t| t.split_once(')').map(|(dims, _)| dims))
        .ok_or_else(|| bad(format!("no shape in the .npy header {:?}", header.trim())))?;
    let dims: Vec<u64> = shape
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .map(|d| d.trim_end_matches('L').parse::<u64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad(format!("unreadable shape ({shape}) in the .npy header")))?;
    if dims.contains(&0) {
        return Err(bad(format!("an empty map (shape {dims:?})")));
    }
    let item = if header.contains("f8") { 8 } else { 4 };
    let need = dims.iter().try_fold(item as u64, |a, &d| a.checked_mul(d));
    let have = (bytes.len() - prefix - len) as u64;
    if need.is_none_or(|n| n > have) {
        return Err(bad(format!("its header claims shape {dims:?}, but the file holds only {have} bytes of data")));
    }
    Ok(())
}

/// A float32 or float64 `H x W` .npy file's bytes as a map; `path` names it in errors.
pub(crate) fn decode_npy(path: &Path, bytes: &[u8]) -> Result<ScalarMap> {
    check_npy_shape(path, bytes)?;
    let array = match Array2::<f32>::read_npy(bytes) {
        Ok(a) => a,
        Err(first) => Array2::<f64>::read_npy(bytes)
            .map(|a| a.mapv(|v| v as f32))
            .map_err(|_| {
                Error::data(path, format!("not a 2-D float32/float64 .npy array ({first})"))
            })?,
    };
    let (h, w) = array.dim();
    Ok(ScalarMap::new(h, w, array.iter().copied().collect()))
}

fn write_exr(path: &Path, map: &ScalarMap) -> Result<()> {
    let channel = AnyChannel::new("Y", FlatSamples::F32(map.data.clone()));
    let layer = Layer::new(
        (map.width, map.height),
        LayerAttributes::default(),
        Encoding::SMALL_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(vec![channel])),
    );
    let image = Image::from_layer(layer);
    write_atomic_seek(path, |file| {
        image
            .write()
            .to_buffered(std::io::BufWriter::new(file))
            .map_err(std::io::Error::other)
    })
}

fn read_exr(path: &Path, bytes: Vec<u8>) -> Result<ScalarMap> {
    let unreadable = |e: exr::error::Error| Error::data(path, format!("cannot read OpenEXR: {e}"));
    // The headers first: the pixel limit holds before the decoder allocates what they claim.
    let meta = exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(&bytes[..]), false).map_err(unreadable)?;
    for header in &meta.headers {
        super::limits::check_pixels(path, header.layer_size.width() as u64, header.layer_size.height() as u64)?;
    }
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .from_buffered(std::io::Cursor::new(bytes))
        .map_err(unreadable)?;
    let layer = image.layer_data;
    let channels = &layer.channel_data.list;
    let named = |n: &str| channels.iter().find(|c| c.name.to_string() == n);
    let channel = named("Y")
        .or_else(|| named("Z"))
        .or_else(|| named("R"))
        .or_else(|| (channels.len() == 1).then(|| &channels[0]))
        .ok_or_else(|| {
            let names: Vec<String> = channels.iter().map(|c| c.name.to_string()).collect();
            Error::data(path, format!("no Y, Z or R channel among {names:?}"))
        })?;
    let size = layer.size;
    let data: Vec<f32> = channel.sample_data.values_as_f32().collect();
    Ok(ScalarMap::new(size.height(), size.width(), data))
}

fn write_png16(path: &Path, map: &ScalarMap, kind: MapKind) -> Result<()> {
    let scale = kind.png_scale();
    let mut bytes = Vec::with_capacity(2 * map.data.len());
    for &v in &map.data {
        let q = if v > 0.0 {
            (v * scale).round().clamp(1.0, 65535.0) as u16
        } else {
            0
        };
        // The encoder takes samples in native order and does the PNG big-endian swap itself.
        bytes.extend_from_slice(&q.to_ne_bytes());
    }
    write_atomic(path, |w| {
        image::codecs::png::PngEncoder::new(w)
            .write_image(
                &bytes,
                map.width as u32,
                map.height as u32,
                image::ExtendedColorType::L16,
            )
            .map_err(std::io::Error::other)
    })
}

fn read_png16(path: &Path, bytes: &[u8], kind: MapKind) -> Result<ScalarMap> {
    let decoded = super::color::decode_image(path, bytes)?;
    let image::DynamicImage::ImageLuma16(grey) = decoded else {
        return Err(Error::data(
            path,
            format!("expected a 16-bit grey PNG, found {:?}", decoded.color()),
        ));
    };
    let scale = kind.png_scale();
    let (w, h) = grey.dimensions();
    let data = grey.into_raw().into_iter().map(|q| q as f32 / scale).collect();
    Ok(ScalarMap::new(h as usize, w as usize, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> ScalarMap {
        ScalarMap::new(2, 4, vec![0.0, 1.5, 2.25, 70.0, 0.0001, 0.333, 12.0, 100.0])
    }

    #[test]
    fn npy_and_exr_round_trip_exactly() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["m.npy", "m.exr"] {
            let p = dir.path().join(name);
            write_map(&p, &sample(), MapKind::Depth).unwrap();
            assert_eq!(read_map(&p, MapKind::Depth).unwrap(), sample(), "{name}");
        }
    }

    #[test]
    fn npy_claims_are_checked_before_reading() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.npy");
        let npy = |shape: &str, data: usize| {
            let mut h = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}");
            while (10 + h.len() + 1) % 64 != 0 {
                h.push(' ');
            }
            h.push('\n');
            let mut v = b"\x93NUMPY\x01\x00".to_vec();
            v.extend((h.len() as u16).to_le_bytes());
            v.extend(h.as_bytes());
            v.extend(vec![0u8; data]);
            v
        };
        for (shape, data, needle) in [
            ("(0, 0)", 0, "empty map"),
            ("(100000, 200000)", 100, "only 100 bytes"),
            ("(18446744073709551615, 2)", 8, "only 8 bytes"),
        ] {
            std::fs::write(&p, npy(shape, data)).unwrap();
            let e = read_map(&p, MapKind::Disparity).unwrap_err().to_string();
            assert!(e.contains("m.npy") && e.contains(needle), "{shape}: {e}");
        }
        std::fs::write(&p, npy("(2, 3)", 24)).unwrap();
        assert_eq!(read_map(&p, MapKind::Disparity).unwrap().width, 3);
    }

    #[test]
    fn png16_quantises_by_kind() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        write_map(&p, &sample(), MapKind::Depth).unwrap();
        let back = read_map(&p, MapKind::Depth).unwrap();
        // 0.0001 m rounds to 0 mm but stays valid (1 mm); 70 and 100 m saturate at 65.535 m.
        assert_eq!(back.data, vec![0.0, 1.5, 2.25, 65.535, 0.001, 0.333, 12.0, 65.535]);
        write_map(&p, &sample(), MapKind::Disparity).unwrap();
        let back = read_map(&p, MapKind::Disparity).unwrap();
        assert!((back.data[5] - 0.333).abs() <= 0.5 / 256.0);
        assert_eq!(back.data[7], 100.0);
    }

    #[test]
    fn rejects_unknown_extensions_and_bad_files() {
        let dir = tempfile::tempdir().unwrap();
        let e = write_map(&dir.path().join("d.tiff"), &sample(), MapKind::Depth).unwrap_err();
        assert!(e.to_string().contains(".exr, .png"), "{e}");
        let bad = dir.path().join("bad.npy");
        std::fs::write(&bad, b"not numpy").unwrap();
        let e = read_map(&bad, MapKind::Depth).unwrap_err().to_string();
        assert!(e.contains("bad.npy") && e.contains(".npy array"), "{e}");
        let bad = dir.path().join("bad.exr");
        std::fs::write(&bad, b"not exr").unwrap();
        let e = read_map(&bad, MapKind::Depth).unwrap_err().to_string();
        assert!(e.contains("bad.exr") && e.contains("OpenEXR"), "{e}");
    }
}
