//! The files a user's `--textures` / `--furniture` arguments name: files as given, folders
//! searched recursively in sorted order (so a library's order, and the indices drawn into it, are
//! the same on every machine); and the entries of the zip archives among them.

use crate::error::{Result, SynthError};
use std::path::{Path, PathBuf};

fn io_err(path: &Path, source: std::io::Error) -> SynthError {
    SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// The files of `sources`: each file as given, and from each folder the files `keep` accepts.
/// Symlinked folders are not followed (a loop would recurse forever). A source that does not exist
/// is an error naming it and `what` it should have been.
pub fn files_of(
    sources: &[PathBuf],
    keep: impl Fn(&Path) -> bool,
    what: &str,
) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for src in sources {
        if src.is_dir() {
            walk(src, &keep, &mut out)?;
        } else if src.is_file() {
            out.push(src.clone());
        } else {
            return Err(SynthError::Config(format!(
                "{}: no such {what}",
                src.display()
            )));
        }
    }
    Ok(out)
}

fn walk(dir: &Path, keep: &impl Fn(&Path) -> bool, out: &mut Vec<PathBuf>) -> Result<()> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| io_err(dir, e))?
        .map(|e| e.map(|e| e.path()).map_err(|err| io_err(dir, err)))
        .collect::<Result<_>>()?;
    entries.sort();
    for p in entries {
        let link = std::fs::symlink_metadata(&p).is_ok_and(|m| m.file_type().is_symlink());
        if p.is_dir() && !link {
            walk(&p, keep, out)?;
        } else if p.is_file() && keep(&p) {
            out.push(p);
        }
    }
    Ok(())
}

/// The bytes of entry `name` of a zip archive (a leading `/` is ignored), refused when it is
/// larger than `limit` bytes: a damaged archive could claim anything.
pub fn zip_entry<R: std::io::Read + std::io::Seek>(
    zip: &mut zip::ZipArchive<R>,
    name: &str,
    limit: u64,
) -> std::result::Result<Vec<u8>, String> {
    use std::io::Read;
    let mut entry = zip
        .by_name(name.trim_start_matches('/'))
        .map_err(|e| e.to_string())?;
    if entry.size() > limit {
        return Err(format!("{} bytes, over {limit}", entry.size()));
    }
    let mut bytes = Vec::with_capacity(entry.size() as usize);
    entry
        .by_ref()
        .take(limit)
        .read_to_end(&mut bytes)
        .map_err(|e| e.to_string())?;
    Ok(bytes)
}

/// FNV-1a's starting value: libraries fingerprint what they loaded with [`fnv1a`].
pub const FNV_START: u64 = 0xcbf2_9ce4_8422_2325;

/// FNV-1a of `bytes` continued from `h`.
pub fn fnv1a(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}
