use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    #[error("{0}")]
    Config(String),

    #[error(transparent)]
    Core(#[from] sd360_core::Error),

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    #[error(
        "{path}: this split was rendered with {field} = {existing}, not {requested}; \
         use another output folder or the same settings"
    )]
    Mismatch {
        path: PathBuf,
        field: String,
        existing: String,
        requested: String,
    },

    #[error("{path}: unreadable meta.json: {message}")]
    Meta { path: PathBuf, message: String },
}

pub type Result<T, E = SynthError> = std::result::Result<T, E>;
