//! The one place every input file is opened. Before anything is read it must be a regular file
//! (a FIFO or `/dev/zero` would block or never end) of a length bounded for its kind; reading stops
//! at that bound even if the file grows meanwhile. Decoders then see bytes, never paths.

use super::limits::max_pixels;
use crate::error::{Error, Result};
use std::io::Read;
use std::path::Path;

/// What an input file holds; each kind has its own length bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputKind {
    /// PNG or JPEG. Bound: a 16-bit RGBA image of `--max-pixels` stored without compression.
    Image,
    /// Depth, disparity or ground truth (.npy, .exr, 16-bit .png). Bound: float64 with up to four
    /// channels at `--max-pixels`.
    Map,
    /// An ONNX model: protobuf cannot exceed 2 GiB (larger models need external data files,
    /// which we do not read).
    Model,
    /// rig.json, calibration YAML/JSON, dataset metadata.
    Text,
}

const SLACK: u64 = 64 << 20;

impl InputKind {
    /// The longest file of this kind we read, in bytes.
    pub fn max_len(self) -> u64 {
        match self {
            InputKind::Image => max_pixels().saturating_mul(8).saturating_add(SLACK),
            InputKind::Map => max_pixels().saturating_mul(32).saturating_add(SLACK),
            InputKind::Model => 2 << 30,
            InputKind::Text => 16 << 20,
        }
    }

    fn noun(self) -> &'static str {
        match self {
            InputKind::Image => "an image",
            InputKind::Map => "a map",
            InputKind::Model => "a model",
            InputKind::Text => "a text file",
        }
    }
}

/// Opens `path` for reading once it is a non-empty regular file within the bound of `kind`;
/// returns the file and its length.
pub fn open(path: &Path, kind: InputKind) -> Result<(std::fs::File, u64)> {
    let bad = |m: String| Error::data(path, m);
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(bad(format!("is a directory, not {}", kind.noun())));
    }
    if !meta.is_file() {
        return Err(bad(format!("is not a regular file (a device, pipe or socket), not {}", kind.noun())));
    }
    let len = meta.len();
    if len == 0 {
        return Err(bad(format!("is empty, not {}", kind.noun())));
    }
    let max = kind.max_len();
    if len > max {
        return Err(bad(format!(
            "is {len} bytes, more than {} can be ({max} bytes{})",
            kind.noun(),
            if matches!(kind, InputKind::Image | InputKind::Map) { " at --max-pixels" } else { "" }
        )));
    }
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    Ok((file, len))
}

/// The whole file, checked as [`open`] does.
pub fn read(path: &Path, kind: InputKind) -> Result<Vec<u8>> {
    let (file, len) = open(path, kind)?;
    let max = kind.max_len();
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max + 1).read_to_end(&mut bytes).map_err(|e| Error::io(path, e))?;
    if bytes.len() as u64 > max {
        return Err(Error::data(path, format!("grew past {max} bytes while being read")));
    }
    Ok(bytes)
}

/// The whole file as UTF-8 text.
pub fn read_text(path: &Path, kind: InputKind) -> Result<String> {
    String::from_utf8(read(path, kind)?).map_err(|e| {
        Error::data(path, format!("is not UTF-8 text (byte {} is not valid UTF-8)", e.utf8_error().valid_up_to()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_bounded_regular_files_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let e = read(dir.path(), InputKind::Image).unwrap_err().to_string();
        assert!(e.contains("is a directory"), "{e}");
        let empty = dir.path().join("empty.png");
        std::fs::write(&empty, b"").unwrap();
        let e = read(&empty, InputKind::Image).unwrap_err().to_string();
        assert!(e.contains("empty.png") && e.contains("is empty"), "{e}");
        let e = read(&dir.path().join("none.onnx"), InputKind::Model).unwrap_err().to_string();
        assert!(e.contains("not found"), "{e}");
        let big = dir.path().join("big.json");
        let f = std::fs::File::create(&big).unwrap();
        f.set_len(InputKind::Text.max_len() + 1).unwrap();
        let e = read(&big, InputKind::Text).unwrap_err().to_string();
        assert!(e.contains("big.json") && e.contains("more than a text file can be"), "{e}");
        let ok = dir.path().join("ok.json");
        std::fs::write(&ok, "{}").unwrap();
        assert_eq!(read_text(&ok, InputKind::Text).unwrap(), "{}");
        std::fs::write(&ok, b"\xff\xfe").unwrap();
        assert!(read_text(&ok, InputKind::Text).unwrap_err().to_string().contains("not UTF-8"));
    }

    #[cfg(unix)]
    #[test]
    fn devices_and_pipes_are_refused_without_blocking() {
        let e = read(Path::new("/dev/zero"), InputKind::Image).unwrap_err().to_string();
        assert!(e.contains("/dev/zero") && e.contains("not a regular file"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("pipe.png");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if made.is_ok_and(|s| s.success()) {
            let e = read(&fifo, InputKind::Image).unwrap_err().to_string();
            assert!(e.contains("not a regular file"), "{e}");
        }
    }
}
