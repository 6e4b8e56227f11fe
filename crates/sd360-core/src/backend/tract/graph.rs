//! ONNX graph helpers that every rewrite pass shares ([`super::rewrite`], [`super::direct_conv`],
//! [`super::direct_regression`], [`super::schedule`]): lookups of nodes, attributes, initializers
//! and recorded shapes, builders of nodes, attributes and tensors, and splicing new nodes in. They
//! sit below the passes, so no pass imports another pass's module for them.

use tract_onnx::pb;
use tract_onnx::pb::attribute_proto::AttributeType;
use tract_onnx::pb::tensor_proto::DataType;

/// Replaces the nodes at `remove` by `new`, inserted at index `at` (which must keep the list
/// topologically sorted), adds `inits`, and drops the value infos of the removed outputs except
/// `out`, which the new nodes produce again.
pub(super) fn splice(g: &mut pb::GraphProto, remove: &[usize], at: usize, new: Vec<pb::NodeProto>, inits: Vec<pb::TensorProto>, out: &str) {
    let removed: Vec<String> = remove.iter().flat_map(|&i| g.node[i].output.clone()).collect();
    g.value_info.retain(|v| !removed.contains(&v.name) || v.name == out);
    reinsert(g, remove, at, new);
    g.initializer.extend(inits);
}

/// Drops the nodes at `remove` and puts `new` at index `at` (of the old list).
pub(super) fn reinsert(g: &mut pb::GraphProto, remove: &[usize], at: usize, mut new: Vec<pb::NodeProto>) {
    let mut kept: Vec<pb::NodeProto> = Vec::with_capacity(g.node.len() + new.len());
    for (i, nd) in std::mem::take(&mut g.node).into_iter().enumerate() {
        if i == at {
            kept.append(&mut new);
        }
        if !remove.contains(&i) {
            kept.push(nd);
        }
    }
    g.node = kept;
}

/// A 3x3x3 kernel `[dims[0], dims[1], 3, 3, 3]` and its optional bias.
pub(super) struct Kernel3 {
    pub dims: [usize; 2],
    pub weight: Vec<f32>,
    pub bias: Option<Vec<f32>>,
}

/// A (transposed) convolution's 3x3x3 kernel and optional bias, both initializers; the bias must
/// have as many values as axis `bias_axis` (0 or 1) of the kernel.
pub(super) fn kernel_3x3x3(g: &pb::GraphProto, nd: &pb::NodeProto, bias_axis: usize) -> Option<Kernel3> {
    let (wdims, weight) = initializer_f32(g, nd.input.get(1)?)?;
    let [a, b, 3, 3, 3] = <[i64; 5]>::try_from(wdims).ok()? else { return None };
    let dims = [usize::try_from(a).ok()?, usize::try_from(b).ok()?];
    let bias = match nd.input.get(2).filter(|b| !b.is_empty()) {
        Some(name) => Some(initializer_f32(g, name).filter(|(d, _)| d == &[dims[bias_axis] as i64])?.1),
        None => None,
    };
    Some(Kernel3 { dims, weight, bias })
}

/// Index of the node that outputs `name`.
pub(super) fn producer(g: &pb::GraphProto, name: &str) -> Option<usize> {
    g.node.iter().position(|nd| nd.output.iter().any(|o| o == name))
}

/// Whether exactly one node reads `name` and it is not a graph output (so a rewrite may drop it).
pub(super) fn single_use(g: &pb::GraphProto, name: &str) -> bool {
    let uses = g.node.iter().flat_map(|nd| &nd.input).filter(|i| *i == name).count();
    uses == 1 && !g.output.iter().any(|o| o.name == name)
}

pub(super) fn attr<'a>(n: &'a pb::NodeProto, name: &str) -> Option<&'a pb::AttributeProto> {
    n.attribute.iter().find(|a| a.name == name)
}

pub(super) fn initializer<'a>(g: &'a pb::GraphProto, name: &str) -> Option<&'a pb::TensorProto> {
    g.initializer.iter().find(|t| t.name == name)
}

pub(super) fn initializer_dims(g: &pb::GraphProto, name: &str) -> Option<Vec<i64>> {
    initializer(g, name).map(|t| t.dims.clone())
}

pub(super) fn initializer_f32(g: &pb::GraphProto, name: &str) -> Option<(Vec<i64>, Vec<f32>)> {
    let t = initializer(g, name)?;
    if t.data_type != DataType::Float as i32 {
        return None;
    }
    let values = if t.raw_data.is_empty() {
        t.float_data.clone()
    } else {
        t.raw_data.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect()
    };
    Some((t.dims.clone(), values))
}

pub(super) fn initializer_i64(g: &pb::GraphProto, name: &str) -> Option<Vec<i64>> {
    let t = initializer(g, name)?;
    if t.data_type != DataType::Int64 as i32 {
        return None;
    }
    Some(if t.raw_data.is_empty() {
        t.int64_data.clone()
    } else {
        t.raw_data.chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap())).collect()
    })
}

/// The fully static shape the exporter recorded for a value (graph output or value_info).
pub(super) fn static_shape(g: &pb::GraphProto, name: &str) -> Option<Vec<usize>> {
    use pb::tensor_shape_proto::dimension::Value;
    use pb::type_proto::Value as Type;
    let info = g.output.iter().chain(&g.value_info).find(|v| v.name == name)?;
    let Some(Type::TensorType(t)) = info.r#type.as_ref()?.value.as_ref() else { return None };
    t.shape
        .as_ref()?
        .dim
        .iter()
        .map(|d| match d.value {
            Some(Value::DimValue(v)) => usize::try_from(v).ok(),
            _ => None,
        })
        .collect()
}

pub(super) fn f32_tensor(name: &str, dims: &[usize], data: Vec<f32>) -> pb::TensorProto {
    tensor(name, dims, DataType::Float, data.iter().flat_map(|v| v.to_le_bytes()).collect())
}

pub(super) fn i64_tensor(name: &str, dims: &[usize], data: &[i64]) -> pb::TensorProto {
    tensor(name, dims, DataType::Int64, data.iter().flat_map(|v| v.to_le_bytes()).collect())
}

fn tensor(name: &str, dims: &[usize], data_type: DataType, raw_data: Vec<u8>) -> pb::TensorProto {
    pb::TensorProto {
        name: name.into(),
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: data_type as i32,
        raw_data,
        ..Default::default()
    }
}

pub(super) fn node(op: &str, inputs: &[&str], outputs: &[&str], attribute: Vec<pb::AttributeProto>) -> pb::NodeProto {
    pb::NodeProto {
        name: format!("{}:{op}", outputs[0]),
        op_type: op.into(),
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: outputs.iter().map(|s| s.to_string()).collect(),
        attribute,
        ..Default::default()
    }
}

pub(super) fn attr_int(name: &str, i: i64) -> pb::AttributeProto {
    pb::AttributeProto { name: name.into(), r#type: AttributeType::Int as i32, i, ..Default::default() }
}

pub(super) fn attr_ints(name: &str, ints: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto { name: name.into(), r#type: AttributeType::Ints as i32, ints: ints.to_vec(), ..Default::default() }
}

pub(super) fn attr_string(name: &str, s: &str) -> pb::AttributeProto {
    pb::AttributeProto { name: name.into(), r#type: AttributeType::String as i32, s: s.as_bytes().to_vec(), ..Default::default() }
}

pub(super) fn attr_float(name: &str, floats: &[f32]) -> pb::AttributeProto {
    pb::AttributeProto { name: name.into(), r#type: AttributeType::Floats as i32, floats: floats.to_vec(), ..Default::default() }
}
