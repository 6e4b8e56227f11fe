//! Which model runs: a file given with --model, or the default one built into the binary.

use anyhow::Result;
use sd360_core::model::Model;
use std::path::Path;

/// The shipped default model, trained by python-export on `sd360 synth` data (see the README).
pub(crate) static DEFAULT_MODEL: &[u8] = include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/sd360-default.onnx"));

pub fn load(path: Option<&Path>) -> Result<Model> {
    Ok(match path {
        Some(p) => Model::from_path(p)?,
        None => Model::from_bytes(Path::new("<built-in default model>"), DEFAULT_MODEL)?,
    })
}
