//! Reading an ONNX model file: its protobuf (our own subset of the schema, no backend needed) and
//! its `sd360.*` metadata. The file's bytes are kept for backends that parse the graph themselves.

use super::info::ModelInfo;
use super::proto::{self, GraphProto, ModelProto};
use super::weights::Weights;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A parsed model file, not yet bound to a backend.
#[derive(Debug, Clone)]
pub struct Model {
    /// Where it came from, for messages ("<built-in default model>" for the shipped one).
    pub source: PathBuf,
    pub info: ModelInfo,
    pub proto: ModelProto,
    pub bytes: Arc<[u8]>,
}

impl Model {
    pub fn from_path(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::from_bytes(path, &bytes)
    }

    /// `source` names the bytes in messages.
    pub fn from_bytes(source: &Path, bytes: &[u8]) -> Result<Self> {
        let proto = proto::decode(bytes).map_err(|e| Error::data(source, format!("not an ONNX model: {e}")))?;
        if proto.graph.as_ref().is_none_or(|g| g.node.is_empty()) {
            return Err(Error::data(source, "not an ONNX model: it holds no graph"));
        }
        let props = proto
            .metadata_props
            .iter()
            .filter_map(|p| Some((p.key.clone()?, p.value.clone().unwrap_or_default())))
            .collect();
        let info = ModelInfo::from_properties(source, &props)?;
        Ok(Self { source: source.to_owned(), info, proto, bytes: bytes.into() })
    }

    pub fn graph(&self) -> &GraphProto {
        self.proto.graph.as_ref().expect("checked in from_bytes")
    }

    /// The weights of the graph, BatchNorms folded into their convolutions on request.
    pub fn weights(&self) -> Weights<'_> {
        Weights::new(&self.source, self.graph())
    }
}
