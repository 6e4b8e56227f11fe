//! The trained weights of a model file, read from its ONNX graph: float tensors held as initializers
//! or `Constant` nodes, and each convolution with the BatchNormalization that follows it folded in.
//!
//! Layers are found by their PyTorch parameter name (`feature.colour.stem.0.conv.weight`), then by
//! walking the graph from the node that consumes the weight. The BatchNorm's own inputs are taken
//! from the node, never by name: the exporter deduplicates equal tensors (every untrained
//! BatchNorm's ones and zeros share one name), and sometimes folds a BatchNorm into the Conv's bias
//! itself, so both shapes of graph must give the same folded layer.

use super::proto::{GraphProto, NodeProto, TensorProto, DATA_TYPE_FLOAT};
use crate::error::{Error, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A dense float tensor, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub dims: Vec<usize>,
    pub data: Vec<f32>,
}

/// Convolution or transposed convolution with its bias (BatchNorm folded in).
#[derive(Debug, Clone, PartialEq)]
pub struct ConvLayer {
    pub name: String,
    pub transposed: bool,
    /// Conv: `[O, I, k...]`; ConvTranspose: `[I, O, k...]` (ONNX layouts, kept as stored).
    pub weight: Tensor,
    /// One per output channel; zeros when the graph has neither a bias nor a BatchNorm.
    pub bias: Vec<f32>,
    pub strides: Vec<usize>,
    /// ONNX order: all begins, then all ends.
    pub pads: Vec<usize>,
    pub dilations: Vec<usize>,
    pub output_padding: Vec<usize>,
    pub group: usize,
}

impl ConvLayer {
    pub fn out_channels(&self) -> usize {
        let d = &self.weight.dims;
        if self.transposed { d[1] * self.group } else { d[0] }
    }

    pub fn in_channels(&self) -> usize {
        let d = &self.weight.dims;
        if self.transposed { d[0] } else { d[1] * self.group }
    }

    pub fn kernel(&self) -> &[usize] {
        &self.weight.dims[2..]
    }
}

pub struct Weights<'g> {
    source: PathBuf,
    graph: &'g GraphProto,
    tensors: HashMap<&'g str, &'g TensorProto>,
    consumers: HashMap<&'g str, Vec<&'g NodeProto>>,
}

impl<'g> Weights<'g> {
    pub fn new(source: &Path, graph: &'g GraphProto) -> Self {
        let mut tensors: HashMap<&str, &TensorProto> = HashMap::new();
        for t in &graph.initializer {
            if let Some(name) = t.name.as_deref() {
                tensors.insert(name, t);
            }
        }
        let mut consumers: HashMap<&str, Vec<&NodeProto>> = HashMap::new();
        for node in &graph.node {
            if node.op() == "Constant" {
                if let (Some(out), Some(t)) = (node.output.first(), node.attribute("value").and_then(|a| a.t.as_ref())) {
                    tensors.insert(out.as_str(), t);
                }
            }
            for input in &node.input {
                consumers.entry(input.as_str()).or_default().push(node);
            }
        }
        Self { source: source.to_owned(), graph, tensors, consumers }
    }

    fn error(&self, message: String) -> Error {
        Error::data(&self.source, message)
    }

    /// The stored name of a parameter: exported models prefix module paths with `model.`.
    fn resolve(&self, name: &str) -> Option<&'g str> {
        let prefixed = format!("model.{name}");
        let found = [prefixed.as_str(), name].into_iter().find_map(|n| self.tensors.get_key_value(n).map(|(k, _)| *k));
        found
    }

    /// Whether the model has a parameter of this name.
    pub fn has(&self, name: &str) -> bool {
        self.resolve(name).is_some()
    }

    /// The stored name of a parameter that must exist.
    fn stored(&self, name: &str) -> Result<&'g str> {
        self.resolve(name)
            .ok_or_else(|| self.error(format!("model has no weight {name}: not an sd360 network of this layout")))
    }

    /// A float tensor by parameter name.
    pub fn tensor(&self, name: &str) -> Result<Tensor> {
        self.read(self.stored(name)?)
    }

    fn read(&self, stored: &str) -> Result<Tensor> {
        let t = self.tensors.get(stored).ok_or_else(|| self.error(format!("tensor {stored} is missing")))?;
        if t.data_type.unwrap_or(0) != DATA_TYPE_FLOAT {
            return Err(self.error(format!("tensor {stored} is not float32 (ONNX type {:?})", t.data_type)));
        }
        if !t.external_data.is_empty() {
            return Err(self.error(format!("tensor {stored} is stored in an external file; export a self-contained model")));
        }
        let dims: Vec<usize> = t.dims.iter().map(|&d| d.max(0) as usize).collect();
        let count = dims.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        let data = t.floats();
        if count != Some(data.len()) {
            return Err(self.error(format!("tensor {stored} holds {} values for shape {dims:?}", data.len())));
        }
        Ok(Tensor { dims, data })
    }

    fn only_consumer(&self, value: &str, op: &str) -> Option<&'g NodeProto> {
        match self.consumers.get(value).map(Vec::as_slice) {
            Some([node]) if node.op() == op => Some(node),
            _ => None,
        }
    }

    /// The convolution whose weight is the parameter `name`, with a following BatchNorm folded in.
    pub fn conv(&self, name: &str) -> Result<ConvLayer> {
        let stored = self.stored(name)?;
        let node = self
            .consumers
            .get(stored)
            .and_then(|c| c.iter().find(|n| matches!(n.op(), "Conv" | "ConvTranspose") && n.input.get(1).map(String::as_str) == Some(stored)))
            .ok_or_else(|| self.error(format!("weight {name} does not feed a convolution")))?;
        let transposed = node.op() == "ConvTranspose";
        let weight = self.read(stored)?;
        let spatial = weight.dims.len().saturating_sub(2);
        if spatial == 0 {
            return Err(self.error(format!("weight {name} has shape {:?}, not a convolution kernel", weight.dims)));
        }
        let ints = |key: &str, default: usize| -> Vec<usize> {
            match node.attribute(key) {
                Some(a) if !a.ints.is_empty() => a.ints.iter().map(|&v| v.max(0) as usize).collect(),
                _ => vec![default; if key == "pads" { 2 * spatial } else { spatial }],
            }
        };
        // A string attribute; "NOTSET" (what the exporter writes) means the explicit pads hold.
        if node.attribute("auto_pad").and_then(|a| a.s.as_deref()).is_some_and(|v| !v.is_empty() && v != b"NOTSET") {
            return Err(self.error(format!("convolution {name} uses auto_pad, which sd360 graphs never do")));
        }
        let group = node.attribute("group").and_then(|a| a.i).unwrap_or(1).max(1) as usize;
        if transposed && group != 1 {
            return Err(self.error(format!("transposed convolution {name} is grouped, which sd360 graphs never are")));
        }
        let mut layer = ConvLayer {
            name: name.to_string(),
            transposed,
            bias: Vec::new(),
            strides: ints("strides", 1),
            pads: ints("pads", 0),
            dilations: ints("dilations", 1),
            output_padding: if transposed { ints("output_padding", 0) } else { vec![0; spatial] },
            group,
            weight,
        };
        let out = layer.out_channels();
        layer.bias = match node.input.get(2).filter(|s| !s.is_empty()) {
            Some(b) => self.read(b)?.data,
            None => vec![0.0; out],
        };
        if layer.bias.len() != out {
            return Err(self.error(format!("bias of {name} has {} values for {out} channels", layer.bias.len())));
        }
        if let Some(bn) = node.output.first().and_then(|o| self.only_consumer(o, "BatchNormalization")) {
            self.fold_batchnorm(&mut layer, bn)?;
        }
        Ok(layer)
    }

    fn fold_batchnorm(&self, layer: &mut ConvLayer, bn: &NodeProto) -> Result<()> {
        let input = |i: usize| -> Result<Vec<f32>> {
            let name = bn.input.get(i).ok_or_else(|| self.error(format!("BatchNorm after {} lacks input {i}", layer.name)))?;
            Ok(self.read(name)?.data)
        };
        let (gamma, beta, mean, var) = (input(1)?, input(2)?, input(3)?, input(4)?);
        let eps = bn.attribute("epsilon").and_then(|a| a.f).unwrap_or(1e-5);
        let out = layer.out_channels();
        if [&gamma, &beta, &mean, &var].iter().any(|v| v.len() != out) {
            return Err(self.error(format!("BatchNorm after {} does not have {out} channels", layer.name)));
        }
        let scale: Vec<f32> = (0..out).map(|o| gamma[o] / (var[o] + eps).sqrt()).collect();
        let dims = layer.weight.dims.clone();
        let inner: usize = dims[2..].iter().product();
        if layer.transposed {
            // [I, O, k...]: output channel o is every O-th kernel.
            for (index, chunk) in layer.weight.data.chunks_exact_mut(inner).enumerate() {
                chunk.iter_mut().for_each(|w| *w *= scale[index % out]);
            }
        } else {
            for (o, chunk) in layer.weight.data.chunks_exact_mut(dims[1] * inner).enumerate() {
                chunk.iter_mut().for_each(|w| *w *= scale[o]);
            }
        }
        for o in 0..out {
            layer.bias[o] = (layer.bias[o] - mean[o]) * scale[o] + beta[o];
        }
        Ok(())
    }

    /// Every node of the graph, for checks of its structure.
    pub fn nodes(&self) -> &'g [NodeProto] {
        &self.graph.node
    }
}

impl Weights<'_> {
    /// The learnable cost volume's 7-tap shift filter. PyTorch stores it as `lcv.weight`
    /// `[1, 1, 7, 1]`; the exporter folds the per-channel repetition into a constant `[C, 1, 7, 1]`
    /// under a generated name, so the filter is also found as the weight of the depthwise 7x1 Conv
    /// (every channel must hold the same taps).
    pub fn lcv_filter(&self) -> Result<Vec<f32>> {
        if self.resolve("lcv.weight").is_some() {
            let t = self.tensor("lcv.weight")?;
            if t.data.len() != 7 {
                return Err(self.error(format!("lcv.weight has shape {:?}, not 7 taps", t.dims)));
            }
            return Ok(t.data);
        }
        let node = self
            .graph
            .node
            .iter()
            .find(|n| n.op() == "Conv" && n.attribute("group").and_then(|a| a.i).unwrap_or(1) > 1)
            .ok_or_else(|| self.error("model has no learnable cost volume (no depthwise shift convolution)".to_string()))?;
        let t = self.read(&node.input[1])?;
        if t.dims.len() != 4 || t.dims[1] != 1 || t.dims[2] != 7 || t.dims[3] != 1 {
            return Err(self.error(format!("shift filter has shape {:?}, expected [C, 1, 7, 1]", t.dims)));
        }
        let taps = t.data[..7].to_vec();
        if t.data.chunks_exact(7).any(|c| c != taps.as_slice()) {
            return Err(self.error("shift filter differs between channels; the LCV shares one filter".to_string()));
        }
        Ok(taps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::proto::AttributeProto;

    fn tensor(name: &str, dims: &[i64], data: &[f32]) -> TensorProto {
        TensorProto {
            dims: dims.to_vec(),
            data_type: Some(DATA_TYPE_FLOAT),
            float_data: data.to_vec(),
            name: Some(name.into()),
            ..Default::default()
        }
    }

    fn node(op: &str, inputs: &[&str], output: &str, attribute: Vec<AttributeProto>) -> NodeProto {
        NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.into()],
            op_type: Some(op.into()),
            attribute,
            ..Default::default()
        }
    }

    /// Conv `[2, 1, 1, 1]` (weights 1 and 2) followed by BatchNorm (γ, β, mean, var, ε = 0).
    fn graph(conv_attributes: Vec<AttributeProto>) -> GraphProto {
        let eps = AttributeProto { name: Some("epsilon".into()), f: Some(0.0), ..Default::default() };
        GraphProto {
            node: vec![
                node("Conv", &["x", "model.c.weight"], "y", conv_attributes),
                node("BatchNormalization", &["y", "g", "b", "m", "v"], "z", vec![eps]),
            ],
            initializer: vec![
                tensor("model.c.weight", &[2, 1, 1, 1], &[1.0, 2.0]),
                tensor("g", &[2], &[2.0, 3.0]),
                tensor("b", &[2], &[0.5, -1.0]),
                tensor("m", &[2], &[1.0, 0.0]),
                tensor("v", &[2], &[4.0, 9.0]),
            ],
        }
    }

    #[test]
    fn folds_the_following_batchnorm() {
        let g = graph(Vec::new());
        let layer = Weights::new(Path::new("m.onnx"), &g).conv("c.weight").unwrap();
        // scale = γ/√var = [1, 1]; w' = w·scale; b' = (0 − mean)·scale + β.
        assert_eq!(layer.weight.data, vec![1.0, 2.0]);
        assert_eq!(layer.bias, vec![-0.5, -1.0]);
        assert_eq!((layer.strides.clone(), layer.pads.clone()), (vec![1, 1], vec![0; 4]));
    }

    #[test]
    fn refuses_auto_pad_but_accepts_notset() {
        let auto = |v: &[u8]| vec![AttributeProto { name: Some("auto_pad".into()), s: Some(v.to_vec()), ..Default::default() }];
        let g = graph(auto(b"NOTSET"));
        assert!(Weights::new(Path::new("m.onnx"), &g).conv("c.weight").is_ok());
        let g = graph(auto(b"SAME_UPPER"));
        let e = Weights::new(Path::new("m.onnx"), &g).conv("c.weight").unwrap_err().to_string();
        assert!(e.contains("m.onnx") && e.contains("auto_pad"), "{e}");
    }
}
