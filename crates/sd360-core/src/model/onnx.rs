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
        let bytes = crate::io::input::read(path, crate::io::input::InputKind::Model)?;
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
        let model = Self { source: source.to_owned(), info, proto, bytes: bytes.into() };
        model.check_finite()?;
        Ok(model)
    }

    /// Refuses weights with NaN or infinities (a diverged training run): every backend would turn
    /// them into plausible-looking finite depth after the clamps of post-processing.
    fn check_finite(&self) -> Result<()> {
        for t in &self.graph().initializer {
            if t.data_type.unwrap_or(0) != proto::DATA_TYPE_FLOAT {
                continue;
            }
            let bad = t.floats().iter().filter(|v| !v.is_finite()).count();
            if bad > 0 {
                return Err(Error::data(
                    &self.source,
                    format!(
                        "weight {} holds {bad} NaN or infinite values: the model is broken (a diverged training run?)",
                        t.name.as_deref().unwrap_or("(unnamed)")
                    ),
                ));
            }
        }
        Ok(())
    }

    pub fn graph(&self) -> &GraphProto {
        self.proto.graph.as_ref().expect("checked in from_bytes")
    }

    /// The weights of the graph, BatchNorms folded into their convolutions on request.
    pub fn weights(&self) -> Weights<'_> {
        Weights::new(&self.source, self.graph())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn weights_with_nan_are_refused_naming_the_tensor() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny.onnx");
        let bytes = std::fs::read(&path).unwrap();
        assert!(Model::from_bytes(&path, &bytes).is_ok());
        let mut proto = proto::decode(&bytes).unwrap();
        let graph = proto.graph.as_mut().unwrap();
        let t = graph
            .initializer
            .iter_mut()
            .find(|t| t.data_type == Some(proto::DATA_TYPE_FLOAT) && t.raw_data.as_ref().is_some_and(|r| r.len() >= 8))
            .expect("a float initializer");
        let name = t.name.clone().unwrap();
        t.raw_data.as_mut().unwrap()[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        let broken = proto.encode_to_vec();
        let e = Model::from_bytes(Path::new("broken.onnx"), &broken).unwrap_err().to_string();
        assert!(e.contains("broken.onnx") && e.contains(&name) && e.contains("1 NaN"), "{e}");
    }
}
