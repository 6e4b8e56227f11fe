//! One error type for the library. Every variant names the file it is about, so the CLI can print
//! a one-line reason without context from the caller.

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: file not found")]
    NotFound { path: PathBuf },

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error("{path}: cannot decode image: {message}")]
    Decode { path: PathBuf, message: String },

    #[error("{path}: unsupported file type {extension:?} (expected one of {expected})")]
    UnsupportedFormat {
        path: PathBuf,
        extension: String,
        expected: &'static str,
    },

    #[error(
        "{path}: image is {width}x{height}, but an equirectangular image must be twice as wide as it is high"
    )]
    Aspect {
        path: PathBuf,
        width: usize,
        height: usize,
    },

    #[error("{second}: size {second_size} differs from {first} ({first_size}); the two must match")]
    SizeMismatch {
        first: PathBuf,
        first_size: String,
        second: PathBuf,
        second_size: String,
    },

    #[error("{path}: {message}")]
    InvalidData { path: PathBuf, message: String },

    #[error("{0}")]
    Invalid(String),
}

impl Error {
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        let path = path.into();
        if source.kind() == std::io::ErrorKind::NotFound {
            Error::NotFound { path }
        } else {
            Error::Io { path, source }
        }
    }

    pub(crate) fn data(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Error::InvalidData {
            path: path.into(),
            message: message.into(),
        }
    }
}
