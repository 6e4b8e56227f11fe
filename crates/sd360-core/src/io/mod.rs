//! File I/O. Inputs: colour images, maps, models, rig files, every one opened by [`input`]. Outputs:
//! maps, previews, point clouds. Every writer goes through [`write_atomic`], so a failure never
//! leaves a truncated file behind.

pub mod color;
pub mod input;
pub mod limits;
pub mod maps;
pub mod ply;
pub mod preview;

use crate::error::{Error, Result};
use std::io::{BufWriter, Write};
use std::path::Path;

/// Writes a file through a temporary file in the same directory, renamed into place on success.
pub fn write_atomic(
    path: &Path,
    f: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    write_atomic_seek(path, |file| {
        let mut w = BufWriter::new(file);
        f(&mut w)?;
        w.flush()
    })
}

/// The folder a file at `path` goes into (`.` for a bare name).
pub fn output_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// Whether a file could be written at `path` now: its folder exists and takes a new file (tried
/// with a temporary file, removed at once). For checking every output before long work starts.
pub fn check_writable(path: &Path) -> Result<()> {
    let dir = output_dir(path);
    let fail = |message: String| Error::Io {
        path: path.to_owned(),
        source: std::io::Error::new(std::io::ErrorKind::PermissionDenied, message),
    };
    if !dir.is_dir() {
        return Err(fail(format!("output directory {} does not exist", dir.display())));
    }
    if path.is_dir() {
        return Err(fail("is a directory".into()));
    }
    // The very temporary file the writer will make: this also finds a name too long for it.
    let name = path.file_name().map(|n| n.to_string_lossy()).unwrap_or_default();
    let prefix = temp_prefix(path);
    temp_builder(&prefix)
        .tempfile_in(dir)
        .map(drop)
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::InvalidFilename => fail(format!(
                "the name is too long: outputs are written through a temporary file named .{name}.XXXXXX.tmp, \
                 over the file system's limit on names (usually 255 bytes)"
            )),
            _ => fail(format!("cannot write into {}: {e}", dir.display())),
        })
}

/// Temporary files beside an output: `.<name>.<random>.tmp`, created 0666 less the umask (tempfile
/// makes private 0600 files) so the renamed output has the usual permissions.
fn temp_builder(prefix: &str) -> tempfile::Builder<'_, 'static> {
    let mut builder = tempfile::Builder::new();
    builder.prefix(prefix).suffix(TEMP_SUFFIX);
    #[cfg(unix)]
    builder.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
    builder
}

const TEMP_SUFFIX: &str = ".tmp";

/// The start of the names of `path`'s temporary files: `.<name>.`.
fn temp_prefix(path: &Path) -> String {
    format!(".{}.", path.file_name().map(|n| n.to_string_lossy()).unwrap_or_default())
}

/// Removes the temporary files a writer of `path` has left beside it (a process stopped mid-write).
pub fn remove_temporaries(path: &Path) {
    let prefix = temp_prefix(path);
    let Ok(entries) = std::fs::read_dir(output_dir(path)) else { return };
    for e in entries.flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with(&prefix) && n.ends_with(TEMP_SUFFIX) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Like [`write_atomic`] for encoders that need to seek (OpenEXR).
pub(crate) fn write_atomic_seek(
    path: &Path,
    f: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>,
) -> Result<()> {
    let dir = output_dir(path);
    if !dir.is_dir() {
        return Err(Error::Io {
            path: path.to_owned(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                format!("output directory {} does not exist", dir.display()),
            ),
        });
    }
    let prefix = temp_prefix(path);
    let mut tmp = temp_builder(&prefix)
        .tempfile_in(dir)
        .map_err(|e| Error::io(path, e))?;
    f(tmp.as_file_mut()).map_err(|e| Error::io(path, e))?;
    tmp.as_file().sync_all().map_err(|e| Error::io(path, e))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// Lower-case extension of a path, or "" when it has none.
pub(crate) fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_write_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.bin");
        let err = write_atomic(&path, |w| {
            w.write_all(b"partial")?;
            Err(std::io::Error::other("encoder failed"))
        })
        .unwrap_err();
        assert!(err.to_string().contains("encoder failed"), "{err}");
        assert!(!path.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "temp file left behind");
    }

    #[test]
    fn write_replaces_the_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.bin");
        std::fs::write(&path, b"a much longer old content").unwrap();
        write_atomic(&path, |w| w.write_all(b"new")).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
    }

    #[cfg(unix)]
    #[test]
    fn outputs_are_readable_by_others() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.bin");
        write_atomic(&path, |w| w.write_all(b"x")).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_ne!(mode & 0o044, 0, "mode {mode:o}: group/other cannot read");
    }

    #[test]
    fn writability_is_checked_before_any_work() {
        let dir = tempfile::tempdir().unwrap();
        assert!(check_writable(&dir.path().join("out.exr")).is_ok());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "the probe file stays behind");
        let e = check_writable(&dir.path().join("missing/out.exr")).unwrap_err().to_string();
        assert!(e.contains("out.exr") && e.contains("does not exist"), "{e}");
        let e = check_writable(dir.path()).unwrap_err().to_string();
        assert!(e.contains("is a directory"), "{e}");
        // 250 bytes is a legal name, but its temporary file's is not.
        let long = dir.path().join(format!("{}.exr", "d".repeat(246)));
        let e = check_writable(&long).unwrap_err().to_string();
        assert!(e.contains("name is too long") && e.contains(".XXXXXX.tmp"), "{e}");
        assert!(check_writable(&dir.path().join(format!("{}.exr", "d".repeat(230)))).is_ok());
    }

    #[test]
    fn missing_output_directory_is_named() {
        let err = write_atomic(Path::new("/nonexistent-dir-sd360/x.npy"), |_| Ok(())).unwrap_err();
        assert!(err.to_string().contains("/nonexistent-dir-sd360"), "{err}");
    }
}
