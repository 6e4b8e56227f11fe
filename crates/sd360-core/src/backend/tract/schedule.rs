//! Side branches first: a memory rewrite that changes when, not what, the graph computes.
//!
//! Each hourglass output `out_k` (a full 1/4-resolution volume, 217 MiB at 512x1024) feeds two
//! convolutions: the next hourglass and its classifier `classif_k` (conv, BN, ReLU, conv to one
//! channel). The export computes the three classifiers at the end, so tract keeps `out_1` and
//! `out_2` alive through the later hourglasses: two volumes more at the run's peak. Here the
//! next hourglass's input becomes `After(out_k, cost_k)`, which forwards `out_k` once the
//! classifier's one-channel result exists, so the classifier runs, and `out_k` dies, first.

use tract_onnx::model::ParsingContext;
use tract_onnx::pb;
use tract_onnx::tract_hir::internal::*;

use super::direct_conv::OP_TYPE as DIRECT_CONV;
use super::graph::{attr, initializer, node, reinsert};

/// The ONNX op type of the ordering node (not a standard op: only our loader knows it).
pub const OP_TYPE: &str = "Sd360After";

/// Longest classifier chain looked for (conv, BN, ReLU, conv, unfused).
const MAX_SIDE_CHAIN: usize = 6;

pub fn register(onnx: &mut tract_onnx::model::Onnx) {
    onnx.op_register.insert(OP_TYPE, build);
}

/// Puts every classifier-like side branch before the main branch it shares an input with;
/// returns how many.
pub fn side_branches_first(g: &mut pb::GraphProto) -> usize {
    let mut count = 0;
    let names: Vec<String> = g.node.iter().flat_map(|nd| nd.output.clone()).collect();
    for t in names {
        let readers: Vec<usize> = (0..g.node.len()).filter(|&i| g.node[i].input.contains(&t)).collect();
        let [a, b] = readers[..] else { continue };
        let (main, chain) = match (side_chain(g, a), side_chain(g, b)) {
            (None, Some(c)) => (a, c),
            (Some(c), None) => (b, c),
            _ => continue,
        };
        let end = g.node[*chain.last().unwrap()].output[0].clone();
        let forwarded = format!("{t}/after_side_branch");
        let after = node(OP_TYPE, &[&t, &end], &[&forwarded], vec![]);
        for x in g.node[main].input.iter_mut().filter(|x| **x == t) {
            *x = forwarded.clone();
        }
        // the chain (which reads only `t` and weights) and the ordering node go just before the
        // main reader, keeping the node list topologically sorted
        let mut moved: Vec<pb::NodeProto> = chain.iter().map(|&i| g.node[i].clone()).collect();
        moved.push(after);
        reinsert(g, &chain, main, moved);
        count += 1;
    }
    count
}

/// The nodes of a classifier starting at node `i`: a chain of single-reader convolutions,
/// BatchNormalizations and ReLUs ending in a one-channel convolution that comes after node `i`
/// in the list (so moving the chain up keeps the order valid).
fn side_chain(g: &pb::GraphProto, i: usize) -> Option<Vec<usize>> {
    let mut chain = vec![i];
    loop {
        let nd = &g.node[*chain.last()?];
        if !matches!(nd.op_type.as_str(), "Conv" | "BatchNormalization" | "Relu") && nd.op_type != DIRECT_CONV {
            return None;
        }
        if nd.output.len() != 1 || nd.input.iter().skip(1).any(|x| initializer(g, x).is_none()) {
            return None;
        }
        if output_channels(g, nd) == Some(1) {
            return Some(chain);
        }
        let out = &nd.output[0];
        let readers: Vec<usize> = (0..g.node.len()).filter(|&j| g.node[j].input.iter().any(|x| x == out)).collect();
        let [next] = readers[..] else { return None };
        if next < i || chain.len() == MAX_SIDE_CHAIN || g.output.iter().any(|o| o.name == *out) {
            return None;
        }
        chain.push(next);
    }
}

fn output_channels(g: &pb::GraphProto, nd: &pb::NodeProto) -> Option<i64> {
    match nd.op_type.as_str() {
        "Conv" => initializer(g, nd.input.get(1)?).and_then(|t| t.dims.first().copied()),
        op if op == DIRECT_CONV => attr(nd, "kernel_shape").and_then(|a| a.ints.first().copied()),
        _ => None,
    }
}

fn build(_ctx: &ParsingContext, _nd: &pb::NodeProto) -> TractResult<(Box<dyn InferenceOp>, Vec<String>)> {
    Ok((expand(After), vec![]))
}

/// Forwards input 0 once input 1 exists (no copy: the same tensor).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct After;

impl Expansion for After {
    fn name(&self) -> StaticName {
        OP_TYPE.into()
    }

    fn rules<'r, 'p: 'r, 's: 'r>(&'s self, s: &mut Solver<'r>, inputs: &'p [TensorProxy], outputs: &'p [TensorProxy]) -> InferenceResult {
        check_input_arity(inputs, 2)?;
        check_output_arity(outputs, 1)?;
        s.equals(&inputs[0].datum_type, &outputs[0].datum_type)?;
        s.equals(&inputs[0].shape, &outputs[0].shape)
    }

    fn wire(&self, prefix: &str, model: &mut TypedModel, inputs: &[OutletId]) -> TractResult<TVec<OutletId>> {
        model.wire_node(prefix, self.clone(), inputs)
    }
}

impl Op for After {
    fn name(&self) -> StaticName {
        OP_TYPE.into()
    }

    op_as_typed_op!();
}

impl EvalOp for After {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, mut inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        inputs.truncate(1);
        Ok(inputs)
    }

    fn forwards_input(&self) -> Option<usize> {
        Some(0)
    }
}

impl TypedOp for After {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        Ok(tvec!(inputs[0].without_value()))
    }

    as_op!();
}
