//! Reading an ONNX model file: its protobuf, its `sd360.*` metadata.

use super::info::ModelInfo;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};
use tract_onnx::pb::ModelProto;
use tract_onnx::prelude::Framework;

/// A parsed model file, not yet bound to a backend.
#[derive(Debug, Clone)]
pub struct Model {
    /// Where it came from, for messages ("<embedded default>" for the shipped model).
    pub source: PathBuf,
    pub info: ModelInfo,
    pub proto: ModelProto,
}

impl Model {
    pub fn from_path(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(path, &bytes)
    }

    /// `source` names the bytes in messages.
    pub fn from_bytes(source: &Path, bytes: &[u8]) -> Result<Self> {
        let proto = tract_onnx::onnx()
            .proto_model_for_read(&mut &bytes[..])
            .map_err(|e| Error::data(source, format!("not an ONNX model: {e}")))?;
        let props = proto
            .metadata_props
            .iter()
            .map(|p| (p.key.clone(), p.value.clone()))
            .collect();
        let info = ModelInfo::from_properties(source, &props)?;
        Ok(Self {
            source: source.to_owned(),
            info,
            proto,
        })
    }
}
