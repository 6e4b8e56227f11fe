//! Convolutions and stride-2 transposed convolutions on our own kernel
//! ([`super::direct_conv_kernel`]) instead of tract's.
//!
//! - **The rewrite** ([`direct_convs`]): every ONNX `Conv` that is 2-D or 3-D, of one group,
//!   stride 1 or 2 along rows, with initializer weights becomes one
//!   `Sd360DirectConv` node, together with the `BatchNormalization` (initializer statistics) and
//!   `Relu` that follow it when nothing else reads their inputs. The weights and the folded
//!   per-channel scale and shift travel as the node's attributes, and so does the instruction
//!   set it runs on (`isa`: AVX-512 or AVX2, [`Isa`]). The backend applies it only where a vector
//!   kernel runs; elsewhere tract's convolution is faster than the portable loops.
//! - **Transposed convolutions** ([`direct_deconvs`]): a stride-2, 3x3x3, pad-1 `ConvTranspose`
//!   (and its BatchNormalization/ReLU) becomes one `Sd360DirectDeconv` node: eight parity
//!   convolutions, the two column parities of each output row interleaved as it is written.
//! - **The op** ([`register`]): tract-onnx builds the node into [`DirectConvOp`], a tract op
//!   whose rows run on the plan's thread pool.

use std::sync::Arc;

use tract_onnx::model::ParsingContext;
use tract_onnx::pb;
use tract_onnx::tract_hir::internal::*;

use super::direct_conv_kernel::{DirectConv, DirectDeconv, MAX_PLANE_TAPS, MAX_ROW_TAPS};
use super::isa::Isa;
use super::precision::Precision;
use super::winograd::{Tiles, Winograd};
use super::graph::{attr, attr_float, attr_int, attr_ints, attr_string, initializer_f32, node, single_use};
use super::patterns::{deconv_3x3x3_stride_2, Deconv3};

/// The ONNX op type of the fused node (not a standard op: only our loader knows it).
pub const OP_TYPE: &str = "Sd360DirectConv";

/// The ONNX op type of a fused stride-2 transposed convolution.
pub const DECONV_OP_TYPE: &str = "Sd360DirectDeconv";

/// Teaches tract-onnx to build [`OP_TYPE`] and [`DECONV_OP_TYPE`] nodes.
pub fn register(onnx: &mut tract_onnx::model::Onnx) {
    onnx.op_register.insert(OP_TYPE, build);
    onnx.op_register.insert(DECONV_OP_TYPE, build_deconv);
}

/// Fuses every eligible convolution (with its BatchNormalization and ReLU) into a node that runs
/// on `isa` (a vector one: elsewhere tract's convolution is faster than the portable loops);
/// returns how many, and how many of them run as Winograd convolutions (`winograd`: those that
/// [`Winograd::fits`], recorded in the node's `algorithm` attribute).
pub fn direct_convs(g: &mut pb::GraphProto, isa: Isa, winograd: Option<Tiles>, precision: Precision) -> (usize, usize) {
    let n = replace_nodes(g, |g, i| fuse(g, i, winograd, precision), isa);
    let w = g.node.iter().filter(|nd| nd.op_type == OP_TYPE && algorithm(nd).ok() == Some(WINOGRAD)).count();
    (n, w)
}

/// The `algorithm` attribute's value for a Winograd convolution (the direct kernel's is `direct`,
/// also when the attribute is missing).
pub const WINOGRAD: &str = "winograd";

fn algorithm(nd: &pb::NodeProto) -> TractResult<&str> {
    Ok(nd.get_attr_opt::<&str>("algorithm")?.unwrap_or("direct"))
}

/// The attribute that names a fused node's instruction set.
pub(super) fn isa_attr(isa: Isa) -> pb::AttributeProto {
    attr_string("isa", isa.name())
}

/// A fused node's instruction set (the best this CPU has when the node names none); an error
/// when this CPU cannot run it.
pub(super) fn node_isa(nd: &pb::NodeProto) -> TractResult<Isa> {
    let isa = match nd.get_attr_opt::<&str>("isa")? {
        Some(name) => name.parse::<Isa>(),
        None => Ok(Isa::detect()),
    };
    isa.and_then(Isa::require).map_err(|m| format_err!("{} {}: {m}", nd.op_type, nd.name))
}

/// Replaces every node `fuse` accepts (and the nodes it absorbs) by its fused node on `isa`;
/// returns how many.
fn replace_nodes(g: &mut pb::GraphProto, fuse: impl Fn(&pb::GraphProto, usize) -> Option<Fused>, isa: Isa) -> usize {
    let mut fused = Vec::new();
    for i in 0..g.node.len() {
        if let Some(mut f) = fuse(g, i) {
            f.node.attribute.push(isa_attr(isa));
            fused.push(f);
        }
    }
    let count = fused.len();
    let removed: Vec<usize> = fused.iter().flat_map(|f| f.absorbed.clone()).collect();
    let mut replacement: Vec<Option<pb::NodeProto>> = vec![None; g.node.len()];
    for f in fused {
        replacement[f.conv] = Some(f.node);
    }
    let nodes = std::mem::take(&mut g.node);
    g.node = nodes
        .into_iter()
        .enumerate()
        .filter(|(i, _)| !removed.contains(i))
        .map(|(i, nd)| replacement[i].take().unwrap_or(nd))
        .collect();
    // the weights now live in the fused nodes' attributes
    let used: std::collections::HashSet<&String> = g.node.iter().flat_map(|nd| &nd.input).collect();
    g.initializer.retain(|t| used.contains(&t.name));
    count
}

/// A convolution node to replace (at its index, so the graph stays topologically sorted) and
/// the nodes after it that the replacement absorbs.
struct Fused {
    conv: usize,
    absorbed: Vec<usize>,
    node: pb::NodeProto,
}

fn fuse(g: &pb::GraphProto, i: usize, winograd: Option<Tiles>, precision: Precision) -> Option<Fused> {
    let nd = &g.node[i];
    if nd.op_type != "Conv" || nd.input.len() < 2 || nd.output.len() != 1 {
        return None;
    }
    let (wdims, weight) = initializer_f32(g, &nd.input[1])?;
    let wdims: Vec<usize> = wdims.iter().map(|&d| usize::try_from(d).ok()).collect::<Option<_>>()?;
    let spatial = wdims.len().checked_sub(2).filter(|s| (2..=3).contains(s))?;
    let ints = |name: &str, default: i64, n: usize| -> Option<Vec<usize>> {
        let v = attr(nd, name).map_or_else(|| vec![default; n], |a| a.ints.clone());
        (v.len() == n).then_some(())?;
        v.iter().map(|&x| usize::try_from(x).ok()).collect()
    };
    let group = attr(nd, "group").map_or(1, |a| a.i);
    let auto_pad = attr(nd, "auto_pad").map_or(&b"NOTSET"[..], |a| &a.s[..]);
    if group != 1 || auto_pad != b"NOTSET" {
        return None;
    }
    let (c_out, c_in) = (wdims[0], wdims[1]);
    // a 2-D convolution is a 3-D one of depth 1
    let lift = |v: &[usize], one: usize| -> [usize; 3] { if spatial == 2 { [one, v[0], v[1]] } else { [v[0], v[1], v[2]] } };
    let kernel = lift(&wdims[2..], 1);
    let dilation = lift(&ints("dilations", 1, spatial)?, 1);
    let stride = lift(&ints("strides", 1, spatial)?, 1);
    let pads = ints("pads", 0, 2 * spatial)?;
    let (pad_begin, pad_end) = (lift(&pads[..spatial], 0), lift(&pads[spatial..], 0));
    if kernel[0] * kernel[1] > MAX_PLANE_TAPS || kernel[2] > MAX_ROW_TAPS {
        return None;
    }
    let bias = match nd.input.get(2).filter(|b| !b.is_empty()) {
        Some(name) => initializer_f32(g, name).filter(|(d, _)| d == &[c_out as i64])?.1,
        None => vec![0.0; c_out],
    };

    let tail = Epilogue::after(g, &nd.output[0], c_out);
    let conv = DirectConv::new(&weight, c_out, c_in, kernel, pad_begin, pad_end, dilation, bias.clone(), tail.scale.clone(), tail.shift.clone(), tail.relu);
    conv.and_then(|c| c.strided(stride)).ok()?; // the kernel's own checks, before the graph commits to it
    let mut attrs = vec![
        attr_ints("kernel_shape", &as_i64(&wdims)),
        attr_ints("pads", &as_i64(&[pad_begin, pad_end].concat())),
        attr_ints("dilations", &as_i64(&dilation)),
        attr_ints("strides", &as_i64(&stride)),
        attr_float("weight", &weight),
        attr_float("bias", &bias),
    ];
    // The cost model: F(2, 3) needs 8/27 (2-D 4/9) of the products wherever it applies, F(4, 3)
    // fewer (`Tiles::choose`); the 1-channel heads, which fill a fraction of the product's
    // channel block, and dilations above `winograd::MAX_DILATION` (phases too small for the
    // tiles) stay direct.
    let winograd = winograd.filter(|_| Winograd::fits(c_out, kernel, pad_begin, pad_end, dilation, stride));
    if let Some(tiles) = winograd {
        let (tile, precision) = tiles.choose(kernel[0] == 3, precision);
        attrs.push(attr_string("algorithm", WINOGRAD));
        attrs.push(attr_ints("tile", &as_i64(&tile)));
        if precision != Precision::Fp32 {
            attrs.push(attr_string("precision", precision.name()));
        }
    }
    Some(tail.into_fused(i, nd, OP_TYPE, attrs))
}

fn as_i64(v: &[usize]) -> Vec<i64> {
    v.iter().map(|&x| x as i64).collect()
}

/// The BatchNormalization and ReLU after a convolution that its node absorbs.
struct Epilogue {
    absorbed: Vec<usize>,
    out: String,
    scale: Vec<f32>,
    shift: Vec<f32>,
    relu: bool,
}

impl Epilogue {
    fn after(g: &pb::GraphProto, conv_out: &str, c_out: usize) -> Self {
        let mut tail = Self { absorbed: Vec::new(), out: conv_out.to_owned(), scale: vec![1.0; c_out], shift: vec![0.0; c_out], relu: false };
        if let Some((j, s, t)) = consumer(g, conv_out, "BatchNormalization").and_then(|j| batch_norm(g, j, c_out).map(|(s, t)| (j, s, t))) {
            (tail.scale, tail.shift) = (s, t);
            tail.absorbed.push(j);
            tail.out = g.node[j].output[0].clone();
        }
        if let Some(j) = consumer(g, &tail.out, "Relu") {
            tail.relu = true;
            tail.absorbed.push(j);
            tail.out = g.node[j].output[0].clone();
        }
        tail
    }

    /// The node of type `op` that replaces node `i` (`nd`) and the absorbed ones.
    fn into_fused(self, i: usize, nd: &pb::NodeProto, op: &str, mut attrs: Vec<pb::AttributeProto>) -> Fused {
        attrs.extend([attr_float("scale", &self.scale), attr_float("shift", &self.shift), attr_int("relu", self.relu as i64)]);
        let mut fused = node(op, &[&nd.input[0]], &[&self.out], attrs);
        fused.name = format!("{}+direct", nd.name);
        Fused { conv: i, absorbed: self.absorbed, node: fused }
    }
}

/// Fuses every stride-2, 3x3x3, pad-1 `ConvTranspose` (with its BatchNormalization and ReLU)
/// into one [`DECONV_OP_TYPE`] node on `isa`; returns how many.
pub fn direct_deconvs(g: &mut pb::GraphProto, isa: Isa) -> usize {
    replace_nodes(g, fuse_deconv, isa)
}

fn fuse_deconv(g: &pb::GraphProto, i: usize) -> Option<Fused> {
    let nd = &g.node[i];
    let Deconv3 { c_in, c_out, weight, bias, output_padding } = deconv_3x3x3_stride_2(g, nd)?;
    let bias = bias.unwrap_or_else(|| vec![0.0; c_out]);
    let tail = Epilogue::after(g, &nd.output[0], c_out);
    DirectDeconv::new(&weight, c_in, c_out, output_padding, bias.clone(), tail.scale.clone(), tail.shift.clone(), tail.relu).ok()?;
    let attrs = vec![
        attr_ints("kernel_shape", &[c_in as i64, c_out as i64, 3, 3, 3]),
        attr_ints("output_padding", &as_i64(&output_padding)),
        attr_float("weight", &weight),
        attr_float("bias", &bias),
    ];
    Some(tail.into_fused(i, nd, DECONV_OP_TYPE, attrs))
}

/// The node of type `op` that is the only reader of `name`, if so.
fn consumer(g: &pb::GraphProto, name: &str, op: &str) -> Option<usize> {
    if !single_use(g, name) {
        return None;
    }
    g.node.iter().position(|nd| nd.op_type == op && nd.input.first().is_some_and(|i| i == name) && nd.output.len() == 1)
}

/// Inference-mode BatchNormalization `j` as a per-channel scale and shift:
/// `(x - mean) / sqrt(var + eps) * gamma + beta = x * s + (beta - mean * s)`.
fn batch_norm(g: &pb::GraphProto, j: usize, c: usize) -> Option<(Vec<f32>, Vec<f32>)> {
    let nd = &g.node[j];
    if nd.input.len() != 5 || attr(nd, "training_mode").is_some_and(|a| a.i != 0) {
        return None;
    }
    let eps = attr(nd, "epsilon").map_or(1e-5, |a| a.f);
    let p: Vec<Vec<f32>> = nd.input[1..]
        .iter()
        .map(|name| initializer_f32(g, name).filter(|(d, _)| d == &[c as i64]).map(|(_, v)| v))
        .collect::<Option<_>>()?;
    let (gamma, beta, mean, var) = (&p[0], &p[1], &p[2], &p[3]);
    let scale: Vec<f32> = (0..c).map(|k| gamma[k] / (var[k] + eps).sqrt()).collect();
    let shift = (0..c).map(|k| beta[k] - mean[k] * scale[k]).collect();
    Some((scale, shift))
}

fn build(_ctx: &ParsingContext, nd: &pb::NodeProto) -> TractResult<(Box<dyn InferenceOp>, Vec<String>)> {
    let wdims: Vec<usize> = nd.get_attr_vec("kernel_shape")?;
    let spatial = wdims.len().checked_sub(2).filter(|s| (2..=3).contains(s)).context("kernel_shape")?;
    let pads: Vec<usize> = nd.get_attr_vec("pads")?;
    let dilation: Vec<usize> = nd.get_attr_vec("dilations")?;
    let stride: Vec<usize> = nd.get_attr_vec("strides")?;
    ensure!(pads.len() == 6 && dilation.len() == 3 && stride.len() == 3, "{OP_TYPE}: pads, dilations and strides are 3-D");
    let kernel = if spatial == 2 { [1, wdims[2], wdims[3]] } else { [wdims[2], wdims[3], wdims[4]] };
    let [bias, scale, shift] = epilogue_attrs(nd)?;
    let isa = node_isa(nd)?;
    let relu = nd.get_attr::<i64>("relu")? != 0;
    match algorithm(nd)? {
        "direct" => {}
        WINOGRAD => {
            let (p0, p1) = ([pads[0], pads[1], pads[2]], [pads[3], pads[4], pads[5]]);
            let s = [stride[0], stride[1], stride[2]];
            ensure!(Winograd::fits(wdims[0], kernel, p0, p1, [dilation[0], dilation[1], dilation[2]], s), "{OP_TYPE} {}: Winograd for a convolution it does not compute", nd.name);
            let precision: Precision = nd.get_attr_opt::<&str>("precision")?.unwrap_or("fp32").parse().map_err(|m: String| format_err!("{OP_TYPE} {}: {m}", nd.name))?;
            let tile: Vec<usize> = nd.get_attr_vec("tile")?;
            let tile = <[usize; 2]>::try_from(tile).map_err(|t| format_err!("{OP_TYPE} {}: tile {t:?} is not [planes, rows]", nd.name))?;
            let conv = Winograd::new(nd.get_attr_slice::<f32>("weight")?, wdims[0], wdims[1], kernel[0] == 3, tile, bias, scale, shift, relu)
                .and_then(|c| c.dilated(dilation[1]))
                .and_then(|c| c.with_isa(isa))
                .and_then(|c| c.with_precision(precision))
                .map_err(|m| format_err!("{OP_TYPE} {}: {m}", nd.name))?;
            return Ok((expand(DirectConvOp { kernel: Arc::new(Kernel::Winograd(conv)), spatial }), vec![]));
        }
        other => bail!("{OP_TYPE} {}: unknown algorithm {other:?}", nd.name),
    }
    let conv = DirectConv::new(
        nd.get_attr_slice::<f32>("weight")?,
        wdims[0],
        wdims[1],
        kernel,
        [pads[0], pads[1], pads[2]],
        [pads[3], pads[4], pads[5]],
        [dilation[0], dilation[1], dilation[2]],
        bias,
        scale,
        shift,
        relu,
    )
    .and_then(|c| c.strided([stride[0], stride[1], stride[2]]))
    .and_then(|c| c.with_isa(isa))
    .map_err(|m| format_err!("{OP_TYPE} {}: {m}", nd.name))?;
    Ok((expand(DirectConvOp { kernel: Arc::new(Kernel::Conv(conv)), spatial }), vec![]))
}

fn build_deconv(_ctx: &ParsingContext, nd: &pb::NodeProto) -> TractResult<(Box<dyn InferenceOp>, Vec<String>)> {
    let wdims: Vec<usize> = nd.get_attr_vec("kernel_shape")?;
    let output_padding: Vec<usize> = nd.get_attr_vec("output_padding")?;
    ensure!(wdims.len() == 5 && output_padding.len() == 3, "{DECONV_OP_TYPE}: a 3-D kernel");
    let [bias, scale, shift] = epilogue_attrs(nd)?;
    let relu = nd.get_attr::<i64>("relu")? != 0;
    let op = [output_padding[0], output_padding[1], output_padding[2]];
    let isa = node_isa(nd)?;
    let deconv = DirectDeconv::new(nd.get_attr_slice::<f32>("weight")?, wdims[0], wdims[1], op, bias, scale, shift, relu)
        .and_then(|d| d.with_isa(isa))
        .map_err(|m| format_err!("{DECONV_OP_TYPE} {}: {m}", nd.name))?;
    Ok((expand(DirectConvOp { kernel: Arc::new(Kernel::Deconv(deconv)), spatial: 3 }), vec![]))
}

fn epilogue_attrs(nd: &pb::NodeProto) -> TractResult<[Vec<f32>; 3]> {
    let floats = |name: &str| -> TractResult<Vec<f32>> { Ok(nd.get_attr_slice::<f32>(name)?.to_vec()) };
    Ok([floats("bias")?, floats("scale")?, floats("shift")?])
}

/// Runs `f` with the thread pool of the plan running this op (none when single-threaded).
pub(super) fn with_plan_pool<R>(f: impl FnOnce(Option<&rayon::ThreadPool>) -> R) -> R {
    let executor = tract_linalg::multithread::current_tract_executor();
    match &executor {
        tract_linalg::multithread::Executor::MultiThread(pool) => f(Some(pool)),
        _ => f(None),
    }
}

/// What a fused node computes.
#[derive(Debug, Clone, PartialEq)]
enum Kernel {
    Conv(DirectConv),
    Deconv(DirectDeconv),
    Winograd(Winograd),
}

impl Kernel {
    fn channels(&self) -> (usize, usize) {
        match self {
            Kernel::Conv(c) => (c.c_in, c.c_out),
            Kernel::Deconv(d) => (d.c_in, d.c_out),
            Kernel::Winograd(c) => (c.c_in, c.c_out),
        }
    }

    fn output_dims(&self, input: [usize; 3]) -> Option<[usize; 3]> {
        match self {
            Kernel::Conv(c) => c.output_dims(input),
            Kernel::Deconv(d) => d.output_dims(input),
            Kernel::Winograd(c) => c.output_dims(input),
        }
    }

    fn macs(&self, input: [usize; 3]) -> usize {
        match self {
            Kernel::Conv(c) => c.macs(input),
            Kernel::Deconv(d) => d.macs(input),
            Kernel::Winograd(c) => c.macs(input),
        }
    }

    fn run(&self, x: &[f32], input: [usize; 3], y: &mut [f32], pool: Option<&rayon::ThreadPool>) -> Result<(), String> {
        match self {
            Kernel::Conv(c) => c.run(x, input, y, pool),
            Kernel::Deconv(d) => d.run(x, input, y, pool),
            Kernel::Winograd(c) => c.run(x, input, y, pool),
        }
    }

    fn op_type(&self) -> &'static str {
        match self {
            Kernel::Conv(_) | Kernel::Winograd(_) => OP_TYPE,
            Kernel::Deconv(_) => DECONV_OP_TYPE,
        }
    }
}

/// A fused (transposed) convolution as a tract op; `spatial` is 2 (NCHW) or 3 (NCDHW).
#[derive(Debug, Clone)]
pub struct DirectConvOp {
    kernel: Arc<Kernel>,
    spatial: usize,
}

// tract compares ops to merge duplicates: the same kernel, or equal weights
impl PartialEq for DirectConvOp {
    fn eq(&self, other: &Self) -> bool {
        self.spatial == other.spatial && (Arc::ptr_eq(&self.kernel, &other.kernel) || self.kernel == other.kernel)
    }
}
impl Eq for DirectConvOp {}

impl DirectConvOp {
    /// The ONNX op type, except that profiles tell Winograd nodes from direct ones.
    fn op_name(&self) -> StaticName {
        match &*self.kernel {
            Kernel::Winograd(_) => "Sd360Winograd".into(),
            _ => self.kernel.op_type().into(),
        }
    }

    /// (depth, height, width) of an input shape.
    fn volume(&self, shape: &[usize]) -> [usize; 3] {
        if self.spatial == 2 { [1, shape[2], shape[3]] } else { [shape[2], shape[3], shape[4]] }
    }

    fn output_shape(&self, shape: &[usize]) -> TractResult<Vec<usize>> {
        let (c_in, c_out) = self.kernel.channels();
        let op = self.kernel.op_type();
        ensure!(shape.len() == 2 + self.spatial && shape[1] == c_in, "{op}: input shape {shape:?}");
        let out = self.kernel.output_dims(self.volume(shape)).with_context(|| format!("{op}: input {shape:?} smaller than the kernel"))?;
        let spatial = if self.spatial == 2 { &out[1..] } else { &out[..] };
        Ok([&[shape[0], c_out][..], spatial].concat())
    }
}

impl Expansion for DirectConvOp {
    fn name(&self) -> StaticName {
        self.op_name()
    }

    fn rules<'r, 'p: 'r, 's: 'r>(&'s self, s: &mut Solver<'r>, inputs: &'p [TensorProxy], outputs: &'p [TensorProxy]) -> InferenceResult {
        check_input_arity(inputs, 1)?;
        check_output_arity(outputs, 1)?;
        s.equals(&inputs[0].datum_type, f32::datum_type())?;
        s.equals(&outputs[0].datum_type, f32::datum_type())?;
        s.equals(&inputs[0].rank, (2 + self.spatial) as i64)?;
        s.equals(&outputs[0].rank, (2 + self.spatial) as i64)?;
        s.given(&inputs[0].shape, move |s, shape| {
            if let Some(dims) = shape.iter().map(|d| d.to_usize().ok()).collect::<Option<Vec<_>>>() {
                let out = self.output_shape(&dims)?;
                s.equals(&outputs[0].shape, ShapeFactoid::from(out.iter().map(|&d| d.to_dim()).collect::<TVec<_>>()))?;
            }
            Ok(())
        })
    }

    fn wire(&self, prefix: &str, model: &mut TypedModel, inputs: &[OutletId]) -> TractResult<TVec<OutletId>> {
        model.wire_node(prefix, self.clone(), inputs)
    }
}

impl Op for DirectConvOp {
    fn name(&self) -> StaticName {
        self.op_name()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![match &*self.kernel {
            Kernel::Conv(c) => format!("{}->{} kernel {:?} stride {:?} dilation {:?} relu {}", c.c_in, c.c_out, c.kernel, c.stride, c.dilation, c.relu),
            Kernel::Deconv(d) => format!("{}->{} transposed, stride 2, output padding {:?}", d.c_in, d.c_out, d.output_padding),
            Kernel::Winograd(c) => {
                let phases = if c.dilation > 1 { format!(", dilation {0} as {0}x{0} phases", c.dilation) } else { String::new() };
                let tile = if c.three_d { format!("F({}x{}x2, 3)", c.tile[0], c.tile[1]) } else { format!("F({}x2, 3)", c.tile[1]) };
                format!("{}->{} kernel {} Winograd {tile}{phases}, {} products, relu {}", c.c_in, c.c_out, if c.three_d { "3x3x3" } else { "3x3" }, c.precision(), c.relu)
            }
        }])
    }

    op_as_typed_op!();
}

impl EvalOp for DirectConvOp {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = args_1!(inputs);
        let shape = x.shape().to_vec();
        let out_shape = self.output_shape(&shape)?;
        let (input, output) = (self.volume(&shape), self.volume(&out_shape));
        let (c_in, c_out) = self.kernel.channels();
        let (in_len, out_len) = (c_in * input.iter().product::<usize>(), c_out * output.iter().product::<usize>());
        // SAFETY: the kernels write every element (each output row of each channel; each parity
        // of a transposed convolution).
        let mut y = unsafe { Tensor::uninitialized::<f32>(&out_shape)? };
        {
            let xs = x.try_as_plain_ram()?;
            let xs = xs.as_slice::<f32>()?;
            let mut yv = y.try_as_plain_ram_mut()?;
            let ys = yv.as_slice_mut::<f32>()?;
            with_plan_pool(|pool| {
                for (xn, yn) in xs.chunks_exact(in_len).zip(ys.chunks_exact_mut(out_len)) {
                    self.kernel.run(xn, input, yn, pool).map_err(|m| format_err!("{}: {m}", self.kernel.op_type()))?;
                }
                TractResult::Ok(())
            })?;
        }
        Ok(tvec!(y.into_tvalue()))
    }
}

impl TypedOp for DirectConvOp {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let shape = inputs[0].shape.as_concrete().with_context(|| format!("{}: needs a static input shape", self.kernel.op_type()))?;
        Ok(tvec!(f32::fact(self.output_shape(shape)?)))
    }

    fn cost(&self, inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        let shape = inputs[0].shape.as_concrete().context("static shape")?;
        Ok(tvec!((Cost::FMA(f32::datum_type()), (shape[0] * self.kernel.macs(self.volume(shape))).to_dim())))
    }

    as_op!();
}
