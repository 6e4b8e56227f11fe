//! Exact rewrites of the exported ONNX graph before tract plans it: the same function as the
//! network of SPEC section 2, computed in an order that costs the CPU less time and memory.
//!
//! - **Regression** ([`regression`]; with our kernel, [`super::direct_regression`] instead). The exported tail is `Resize` (5-D, linear, half_pixel) →
//!   `Gather` (the singleton channel) → `Softmax` over the 204 bins → `Mul` by the bin values →
//!   `ReduceSum`. It materialises the `[204, H, W]` volume several times (about 0.45 GB each at
//!   512x1024) and runs a generic 5-D resize. Trilinear interpolation is three 1-D
//!   interpolations, i.e. products with constant matrices; applied bins-last and band of output
//!   rows by band of output rows, each band's softmax and expectation follow at once, so no more
//!   than one band of the volume ever exists and the work is three matrix products.
//!
//! - **Transposed convolutions** ([`deconvolutions`]). tract runs a `ConvTranspose` as a matrix
//!   product and a scatter-add (`DeconvSum`) that took a quarter of a CPU run. A stride-2,
//!   3x3x3, pad-1 transposed convolution is eight ordinary convolutions, one per parity of the
//!   output coordinates (1 tap on even, 2 taps on odd positions per axis; 27 taps in all, no
//!   multiplications by inserted zeros). All eight read one zero-padded copy of the input, and
//!   their outputs interleave into the result by concatenation along unit axes (no transpose).
//!
//! - **The cost volume's top half** ([`top_half`]). Level i of the learnable cost volume is
//!   `concat(top, S^i(bottom))`: its top-image half is the same at every level. The first 3-D
//!   convolution of the aggregation applied to that half is therefore a 2-D convolution of the
//!   top features with the kernel summed over its depth taps (over the taps that stay inside the
//!   volume: the first and last levels miss one under zero padding), computed once instead of at
//!   every level. What remains is a 3-D convolution of the bottom half alone, and the 64-channel
//!   volume is never built: half the FLOPs of the network's costliest layer and two volumes of
//!   memory fewer.
//!
//! - **Direct convolutions** ([`super::direct_conv`]): convolutions, fused with the
//!   BatchNormalization and ReLU after them, on our own kernel, which reads the unpadded input.
//!
//! - **Schedule** ([`super::schedule`]): each classifier runs as soon as its hourglass output
//!   exists, not at the end, so that volume is freed before the next hourglasses run.
//!
//! A rewrite that does not find its pattern leaves the graph as it is; the parity tests compare
//! the rewritten graph with the plain one (`TractOptions::rewrite`).

use tract_onnx::pb;
use tract_onnx::pb::attribute_proto::AttributeType;
use tract_onnx::pb::tensor_proto::DataType;
use super::isa::Isa;
use super::precision::Precision;

/// Elements of one band of the upsampled volume (rows x W x bins): 8 Mi floats, 32 MiB.
const BAND_ELEMENTS: usize = 8 << 20;

/// Names of the spatial axes 2, 3, 4 of a 5-D volume, for the nodes a rewrite makes per axis.
const SPATIAL: [&str; 3] = ["d", "h", "w"];

/// Applies every rewrite; returns a line per rewrite that fired. `kernel`: fuse convolutions and
/// the regression into sd360's kernels on that instruction set (a vector one the CPU runs:
/// [`super::direct_conv`]); `None`: tract's convolutions. `winograd` and `precision`: how the
/// stride-1 3x3(x3) convolutions run on it.
pub fn apply(proto: &mut pb::ModelProto, kernel: Option<Isa>, winograd: bool, precision: Precision) -> Result<Vec<String>, String> {
    let graph = proto.graph.as_mut().ok_or("the model has no graph")?;
    let mut applied = Vec::new();
    if let Some(isa) = kernel {
        if let Some(m) = find_regression(graph) {
            applied.push(super::direct_regression::fused_regression(graph, m, isa));
        }
    } else if let Some(note) = regression(graph, BAND_ELEMENTS)? {
        applied.push(note);
    }
    if let Some(note) = top_half(graph) {
        applied.push(note);
    }
    if let Some(isa) = kernel {
        let n = super::direct_conv::direct_deconvs(graph, isa);
        if n > 0 {
            applied.push(format!("deconvolution: {n} stride-2 transposed convolutions as 8 convolutions each, written in place by sd360's {isa} kernel"));
        }
    } else {
        let n = deconvolutions(graph);
        if n > 0 {
            applied.push(format!("deconvolution: {n} stride-2 transposed convolutions as 8 convolutions each"));
        }
    }
    // last: the convolutions the rewrites above made are candidates too
    if let Some(isa) = kernel {
        let (n, w) = super::direct_conv::direct_convs(graph, isa, winograd, precision);
        if n > 0 {
            let products = if precision == Precision::Bf16 && w > 0 { " with bf16 products" } else { "" };
            applied.push(format!("direct convolution: {n} convolutions (with their BatchNorm/ReLU) on sd360's {isa} kernel, {w} of them as Winograd F(2, 3){products}"));
        }
    }
    let n = super::schedule::side_branches_first(graph);
    if n > 0 {
        applied.push(format!("schedule: {n} classifier branches run before the hourglass after them (their input volume freed sooner)"));
    }
    Ok(applied)
}

/// The fused, banded regression; `None` when the graph does not end in the exported pattern.
pub fn regression(g: &mut pb::GraphProto, band_elements: usize) -> Result<Option<String>, String> {
    let Some(m) = find_regression(g) else { return Ok(None) };
    let RegressionMatch { nodes, cost, bins, n, d, h, w, k, out_h, out_w } = m;
    let out = g.node[nodes[4]].output[0].clone();
    let p = "sd360_regression";
    let name = |s: &str| format!("{p}/{s}");

    let mut inits = vec![
        f32_tensor(&name("depth_t"), &[d, k], transpose(&linear_weights(k, d), k, d)),
        f32_tensor(&name("width"), &[out_w, w], linear_weights(out_w, w)),
        f32_tensor(&name("bins"), &[k, 1], bins),
        i64_tensor(&name("flat_shape"), &[4], &[n as i64, 1, h as i64, (out_w * k) as i64]),
    ];
    let mut new = vec![
        node("Transpose", &[&cost], &[&name("bins_last")], vec![attr_ints("perm", &[0, 1, 3, 4, 2])]),
        node("MatMul", &[&name("bins_last"), &name("depth_t")], &[&name("up_depth")], vec![]),
        node("MatMul", &[&name("width"), &name("up_depth")], &[&name("up_width")], vec![]),
        node("Reshape", &[&name("up_width"), &name("flat_shape")], &[&name("flat")], vec![]),
    ];
    let height = linear_weights(out_h, h);
    let rows_per_band = (band_elements / (out_w * k).max(1)).clamp(1, out_h);
    let mut bands = Vec::new();
    for (b, r0) in (0..out_h).step_by(rows_per_band).enumerate() {
        let rows = rows_per_band.min(out_h - r0);
        let t = |s: &str| name(&format!("band{b}/{s}"));
        inits.push(f32_tensor(&t("height"), &[rows, h], height[r0 * h..(r0 + rows) * h].to_vec()));
        inits.push(i64_tensor(&t("shape"), &[5], &[n as i64, 1, rows as i64, out_w as i64, k as i64]));
        inits.push(i64_tensor(&t("out_shape"), &[3], &[n as i64, rows as i64, out_w as i64]));
        new.push(node("MatMul", &[&t("height"), &name("flat")], &[&t("up")], vec![]));
        new.push(node("Reshape", &[&t("up"), &t("shape")], &[&t("volume")], vec![]));
        new.push(node("Softmax", &[&t("volume")], &[&t("prob")], vec![attr_int("axis", -1)]));
        new.push(node("MatMul", &[&t("prob"), &name("bins")], &[&t("expect")], vec![]));
        new.push(node("Reshape", &[&t("expect"), &t("out_shape")], &[&t("disparity")], vec![]));
        bands.push(t("disparity"));
    }
    let band_refs: Vec<&str> = bands.iter().map(String::as_str).collect();
    new.push(node("Concat", &band_refs, &[&out], vec![attr_int("axis", 1)]));

    // The new nodes go where the resize was, which keeps the node list topologically sorted.
    splice(g, &nodes, nodes[0], new, inits, &out);
    Ok(Some(format!(
        "regression: trilinear resize, softmax and expectation as matrix products in {} bands of {} rows \
         (no {k}x{out_h}x{out_w} volume)",
        bands.len(),
        rows_per_band
    )))
}

pub(super) struct RegressionMatch {
    /// Resize, Gather, Softmax, Mul, ReduceSum: indices into the node list.
    pub nodes: [usize; 5],
    pub cost: String,
    pub bins: Vec<f32>,
    pub n: usize,
    pub d: usize,
    pub h: usize,
    pub w: usize,
    pub k: usize,
    pub out_h: usize,
    pub out_w: usize,
}

fn find_regression(g: &pb::GraphProto) -> Option<RegressionMatch> {
    let producer = |name: &str| producer(g, name);
    let single_use = |name: &str| single_use(g, name);
    let out = g.output.iter().find(|o| o.name == "disparity")?;
    let rs = producer(&out.name)?;
    let reduce = &g.node[rs];
    if reduce.op_type != "ReduceSum" || attr(reduce, "keepdims").map_or(1, |a| a.i) != 0 {
        return None;
    }
    if initializer_i64(g, reduce.input.get(1)?)? != [1] {
        return None;
    }
    let mu = producer(&reduce.input[0])?;
    let mul = &g.node[mu];
    if mul.op_type != "Mul" || !single_use(&reduce.input[0]) {
        return None;
    }
    // Mul(softmax, bins) in either order.
    let (sm_out, (bins_dims, bins)) = mul.input.iter().enumerate().find_map(|(i, name)| {
        initializer_f32(g, name).map(|b| (mul.input[1 - i].clone(), b))
    })?;
    let sm = producer(&sm_out)?;
    let softmax = &g.node[sm];
    if softmax.op_type != "Softmax" || attr(softmax, "axis")?.i != 1 || !single_use(&sm_out) {
        return None;
    }
    let ga = producer(&softmax.input[0])?;
    let gather = &g.node[ga];
    if gather.op_type != "Gather" || attr(gather, "axis")?.i != 1 || !single_use(&softmax.input[0]) {
        return None;
    }
    let index = initializer_i64(g, gather.input.get(1)?)?;
    if index != [0] || !initializer_dims(g, &gather.input[1])?.is_empty() {
        return None; // a scalar 0: the singleton channel, dropped
    }
    let rz = producer(&gather.input[0])?;
    let resize = &g.node[rz];
    let text = |n: &pb::NodeProto, a: &str| attr(n, a).map(|a| String::from_utf8_lossy(&a.s).into_owned());
    if resize.op_type != "Resize"
        || text(resize, "mode")? != "linear"
        || text(resize, "coordinate_transformation_mode")? != "half_pixel"
        || attr(resize, "exclude_outside").is_some_and(|a| a.i != 0)
        || !single_use(&gather.input[0])
    {
        return None;
    }
    let sizes = initializer_i64(g, resize.input.get(3)?)?;
    let cost = resize.input[0].clone();
    let shape = static_shape(g, &cost)?;
    let [n, one, d, h, w] = <[usize; 5]>::try_from(shape).ok()?;
    let sizes: Vec<usize> = sizes.iter().map(|&s| usize::try_from(s).ok()).collect::<Option<_>>()?;
    let [sn, s1, k, out_h, out_w] = <[usize; 5]>::try_from(sizes).ok()?;
    // The bins lie along the (post-gather) bin axis.
    if (sn, s1, one) != (n, 1, 1) || bins.len() != k || bins_dims != [1, k as i64, 1, 1] {
        return None;
    }
    Some(RegressionMatch { nodes: [rz, ga, sm, mu, rs], cost, bins, n, d, h, w, k, out_h, out_w })
}

/// The first aggregation convolution split into a once-per-tap 2-D convolution of the top
/// features and a 3-D convolution of the bottom-feature volume; `None` when the pattern is absent.
pub fn top_half(g: &mut pb::GraphProto) -> Option<String> {
    let m = find_top_half(g)?;
    let TopHalfMatch { conv, remove, top, top_first, bottoms, axes, co, c, weight, bias } = m;
    let levels = bottoms.len();
    let p = "sd360_top_half";
    let name = |s: &str| format!("{p}/{s}");
    let out = g.node[conv].output[0].clone();
    let cin = 2 * c;
    // weight[o][ci][kd][kh][kw], the top half at channels `top0..top0 + c`.
    let top0 = if top_first { 0 } else { c };
    let bottom0 = c - top0;
    let at = |o: usize, ci: usize, kd: usize, k2: usize| weight[((o * cin + ci) * 3 + kd) * 9 + k2];
    let mut bottom_w = Vec::with_capacity(co * c * 27);
    for o in 0..co {
        for ci in 0..c {
            for kd in 0..3 {
                bottom_w.extend((0..9).map(|k2| at(o, bottom0 + ci, kd, k2)));
            }
        }
    }
    // The depth taps a level sees under zero padding: the first level has no level above it
    // (tap 0 reads level -1), the last none below (tap 2 reads level L).
    let summed = |taps: &[usize]| -> Vec<f32> {
        let mut w = Vec::with_capacity(co * c * 9);
        for o in 0..co {
            for ci in 0..c {
                w.extend((0..9).map(|k2| taps.iter().map(|&kd| at(o, top0 + ci, kd, k2) as f64).sum::<f64>() as f32));
            }
        }
        w
    };
    let mut inits = vec![
        f32_tensor(&name("bottom_weight"), &[co, c, 3, 3, 3], bottom_w),
        i64_tensor(&name("axes"), &[1], &[axes]),
    ];
    let mut new = Vec::new();
    let unsqueezed: Vec<String> = (0..levels).map(|i| name(&format!("level{i}"))).collect();
    for (b, u) in bottoms.iter().zip(&unsqueezed) {
        new.push(node("Unsqueeze", &[b, &name("axes")], &[u], vec![]));
    }
    let refs: Vec<&str> = unsqueezed.iter().map(String::as_str).collect();
    new.push(node("Concat", &refs, &[&name("bottom_volume")], vec![attr_int("axis", 2)]));
    let mut inputs = vec![name("bottom_volume"), name("bottom_weight")];
    if let Some(b) = bias {
        inits.push(f32_tensor(&name("bias"), &[co], b));
        inputs.push(name("bias"));
    }
    let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
    let conv3 = vec![attr_ints("kernel_shape", &[3, 3, 3]), attr_ints("pads", &[1; 6])];
    new.push(node("Conv", &refs, &[&name("bottom_conv")], conv3));
    let mut parts = Vec::new();
    for (part, taps) in [("first", &[1, 2][..]), ("middle", &[0, 1, 2]), ("last", &[0, 1])] {
        let t = |s: &str| name(&format!("{part}/{s}"));
        inits.push(f32_tensor(&t("weight"), &[co, c, 3, 3], summed(taps)));
        let conv2 = vec![attr_ints("kernel_shape", &[3, 3]), attr_ints("pads", &[1; 4])];
        new.push(node("Conv", &[&top, &t("weight")], &[&t("conv")], conv2));
        new.push(node("Unsqueeze", &[&t("conv"), &name("axes")], &[&t("level")], vec![]));
        parts.push(t("level"));
    }
    // Level d takes the first, a middle or the last of the three: one gather writes the volume
    // (an expand of the middle and a concatenation took four times as long in tract).
    let refs: Vec<&str> = parts.iter().map(String::as_str).collect();
    new.push(node("Concat", &refs, &[&name("three_levels")], vec![attr_int("axis", 2)]));
    let pick: Vec<i64> = (0..levels).map(|d| if d == 0 { 0 } else if d + 1 == levels { 2 } else { 1 }).collect();
    inits.push(i64_tensor(&name("pick"), &[levels], &pick));
    new.push(node("Gather", &[&name("three_levels"), &name("pick")], &[&name("top_volume")], vec![attr_int("axis", 2)]));
    new.push(node("Add", &[&name("bottom_conv"), &name("top_volume")], &[&out], vec![]));

    // The new nodes go where the first removed node was: everything they read is made before it.
    splice(g, &remove, *remove.iter().min()?, new, inits, &out);
    Some(format!(
        "cost volume: the first 3-D convolution's top-image half as three 2-D convolutions, \
         its {c}-channel bottom half over {levels} levels (no {cin}-channel volume)"
    ))
}

struct TopHalfMatch {
    /// The 3-D convolution, and every node the rewrite replaces (the convolution included).
    conv: usize,
    remove: Vec<usize>,
    top: String,
    /// Whether the top features come first in each level's concatenation.
    top_first: bool,
    bottoms: Vec<String>,
    axes: i64,
    co: usize,
    c: usize,
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
}

fn find_top_half(g: &pb::GraphProto) -> Option<TopHalfMatch> {
    let producer = |name: &str| producer(g, name);
    let single_use = |name: &str| single_use(g, name);
    // The first 3-D convolution whose input is a stack of level concatenations.
    g.node.iter().enumerate().find_map(|(ci, nd)| {
        if nd.op_type != "Conv" || nd.input.len() < 2 || nd.output.len() != 1 {
            return None;
        }
        let ints = |a: &str| attr(nd, a).map(|a| a.ints.clone());
        let is = |a: &str, v: &[i64]| ints(a).is_none_or(|x| x == v);
        if attr(nd, "group").is_some_and(|a| a.i != 1)
            || attr(nd, "auto_pad").is_some_and(|a| !a.s.is_empty() && a.s != b"NOTSET")
            || ints("pads")? != [1; 6]
            || !is("kernel_shape", &[3, 3, 3])
            || !is("strides", &[1, 1, 1])
            || !is("dilations", &[1, 1, 1])
        {
            return None;
        }
        let Kernel3 { dims: [co, cin], weight, bias } = kernel_3x3x3(g, nd, 0)?;
        let si = producer(&nd.input[0])?;
        let stack = &g.node[si];
        if stack.op_type != "Concat" || attr(stack, "axis")?.i != 2 || !single_use(&nd.input[0]) {
            return None;
        }
        let levels = stack.input.len();
        if levels < 3 || cin % 2 != 0 {
            return None;
        }
        let c = cin / 2;
        let mut remove = vec![ci, si];
        let mut pairs = Vec::with_capacity(levels);
        let mut axes = None;
        for s in &stack.input {
            let ui = producer(s)?;
            let un = &g.node[ui];
            let ax = initializer_i64(g, un.input.get(1)?)?;
            if un.op_type != "Unsqueeze" || !matches!(ax[..], [2] | [-3]) || !single_use(s) {
                return None;
            }
            axes.get_or_insert(ax[0]);
            let ki = producer(&un.input[0])?;
            let cat = &g.node[ki];
            if cat.op_type != "Concat" || attr(cat, "axis")?.i != 1 || cat.input.len() != 2 {
                return None;
            }
            remove.push(ui);
            if single_use(&un.input[0]) {
                remove.push(ki);
            }
            pairs.push((cat.input[0].clone(), cat.input[1].clone()));
        }
        let top_first = pairs.iter().all(|p| p.0 == pairs[0].0);
        if !top_first && !pairs.iter().all(|p| p.1 == pairs[0].1) {
            return None;
        }
        let (top, bottoms): (String, Vec<String>) = if top_first {
            (pairs[0].0.clone(), pairs.iter().map(|p| p.1.clone()).collect())
        } else {
            (pairs[0].1.clone(), pairs.iter().map(|p| p.0.clone()).collect())
        };
        // Both halves 4-D with c channels: a volume whose level is [top, bottom_i].
        let channels = |v: &str| static_shape(g, v).filter(|s| s.len() == 4).map(|s| s[1]);
        if channels(&top)? != c || bottoms.iter().any(|b| channels(b) != Some(c)) {
            return None;
        }
        Some(TopHalfMatch { conv: ci, remove, top, top_first, bottoms, axes: axes?, co, c, weight, bias })
    })
}

/// Rewrites every stride-2, 3x3x3, pad-1 `ConvTranspose` with initializer weights; returns how many.
pub fn deconvolutions(g: &mut pb::GraphProto) -> usize {
    let mut count = 0;
    let mut nodes = Vec::with_capacity(g.node.len());
    let mut inits = Vec::new();
    for (i, nd) in std::mem::take(&mut g.node).into_iter().enumerate() {
        match deconv_as_convs(g, &nd, &format!("sd360_deconv{i}")) {
            Some((mut new, mut t)) => {
                nodes.append(&mut new);
                inits.append(&mut t);
                count += 1;
            }
            None => nodes.push(nd),
        }
    }
    g.node = nodes;
    g.initializer.extend(inits);
    count
}

/// A stride-2, 3x3x3, pad-1 transposed convolution with initializer weights
/// (`[c_in][c_out][3][3][3]`), its optional bias and output padding (0 or 1).
pub(super) struct Deconv3 {
    pub c_in: usize,
    pub c_out: usize,
    pub weight: Vec<f32>,
    pub bias: Option<Vec<f32>>,
    pub output_padding: [usize; 3],
}

pub(super) fn deconv_3x3x3_stride_2(g: &pb::GraphProto, nd: &pb::NodeProto) -> Option<Deconv3> {
    if nd.op_type != "ConvTranspose" || nd.input.len() < 2 || nd.output.len() != 1 {
        return None;
    }
    let ints = |a: &str| attr(nd, a).map(|a| a.ints.clone());
    let is = |a: &str, v: &[i64]| ints(a).is_none_or(|x| x == v);
    if attr(nd, "group").is_some_and(|a| a.i != 1)
        || attr(nd, "output_shape").is_some()
        || attr(nd, "auto_pad").is_some_and(|a| !a.s.is_empty() && a.s != b"NOTSET")
        || ints("strides")? != [2, 2, 2]
        || ints("kernel_shape").is_some_and(|k| k != [3, 3, 3])
        || ints("pads")? != [1; 6]
        || !is("dilations", &[1, 1, 1])
    {
        return None;
    }
    let out_pad = ints("output_padding").unwrap_or_else(|| vec![0; 3]);
    if out_pad.len() != 3 || out_pad.iter().any(|&v| v != 0 && v != 1) {
        return None;
    }
    let Kernel3 { dims: [c_in, c_out], weight, bias } = kernel_3x3x3(g, nd, 1)?;
    Some(Deconv3 {
        c_in,
        c_out,
        weight,
        bias,
        output_padding: [0, 1, 2].map(|a| out_pad[a] as usize),
    })
}

fn deconv_as_convs(g: &pb::GraphProto, nd: &pb::NodeProto, p: &str) -> Option<(Vec<pb::NodeProto>, Vec<pb::TensorProto>)> {
    let Deconv3 { c_in: cin, c_out: cout, weight: w, bias, output_padding } = deconv_3x3x3_stride_2(g, nd)?;
    let out_pad = output_padding.map(|v| v as i64);
    let shape = static_shape(g, &nd.input[0])?;
    let [n, c, ld, lh, lw] = <[usize; 5]>::try_from(shape).ok()?;
    if c != cin {
        return None;
    }
    let name = |s: &str| format!("{p}/{s}");
    let (mut nodes, mut inits) = (Vec::new(), Vec::new());
    if let Some(b) = &bias {
        inits.push(f32_tensor(&name("bias"), &[cout], b.clone()));
    }
    // The odd parities read x[m + 1], one past the end at m = L - 1. Each convolution padding its
    // own input would make tract copy the input seven times, and its planner makes all seven
    // copies before the first product (the run's memory peak at 512x1024). So the input is
    // padded once, by concatenating zeros (a `Pad` tract would fold back into every
    // convolution), and every parity reads that copy unpadded.
    let mut padded = nd.input[0].clone();
    let mut dims = vec![n, c, ld, lh, lw];
    for axis in 2..5 {
        let mut zeros = dims.clone();
        zeros[axis] = 1;
        dims[axis] += 1;
        let level = SPATIAL[axis - 2];
        inits.push(f32_tensor(&name(&format!("pad_{level}/zeros")), &zeros, vec![0.0; zeros.iter().product()]));
        nodes.push(node("Concat", &[&padded, &name(&format!("pad_{level}/zeros"))], &[&name(&format!("pad_{level}"))], vec![attr_int("axis", axis as i64)]));
        padded = name(&format!("pad_{level}"));
    }
    let mut parts = Vec::new();
    for parity in 0..8 {
        let (k, kernel) = super::direct_conv_kernel::parity_kernel(&w, cin, cout, parity);
        let t = |s: &str| name(&format!("p{parity}/{s}"));
        inits.push(f32_tensor(&t("weight"), &[cout, cin, kernel[0], kernel[1], kernel[2]], k));
        let mut inputs = vec![padded.clone(), t("weight")];
        if bias.is_some() {
            inputs.push(name("bias"));
        }
        let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        let kernel = kernel.map(|k| k as i64);
        nodes.push(node("Conv", &refs, &[&t("conv")], vec![attr_ints("kernel_shape", &kernel)]));
        if parity == 7 {
            parts.push(t("conv"));
            continue;
        }
        // A single tap on an even axis also reaches the padding: L + 1 outputs there, one too many.
        let even: Vec<i64> = (0..3).filter(|&a| (parity >> (2 - a)) & 1 == 0).map(|a| a as i64 + 2).collect();
        let ends: Vec<i64> = even.iter().map(|&a| [ld, lh, lw][a as usize - 2] as i64).collect();
        inits.push(i64_tensor(&t("starts"), &[even.len()], &vec![0; even.len()]));
        inits.push(i64_tensor(&t("ends"), &[even.len()], &ends));
        inits.push(i64_tensor(&t("axes"), &[even.len()], &even));
        nodes.push(node("Slice", &[&t("conv"), &t("starts"), &t("ends"), &t("axes")], &[&t("out")], vec![]));
        parts.push(t("out"));
    }
    // Interleave W, then H, then D: at each level the even and odd halves gain a unit axis just
    // after the one they interleave on, are concatenated along it and merged into it, a reshape
    // that moves no data. Three copies in all, and no transpose (8-D transposes took 3-9 % of a
    // 512x1024 run).
    dims = vec![n, cout, ld, lh, lw];
    for axis in [4, 3, 2] {
        let mut unit = dims.clone();
        unit.insert(axis + 1, 1);
        dims[axis] *= 2;
        let level = SPATIAL[axis - 2];
        inits.push(i64_tensor(&name(&format!("{level}/unit")), &[6], &unit.iter().map(|&v| v as i64).collect::<Vec<_>>()));
        inits.push(i64_tensor(&name(&format!("{level}/merged")), &[5], &dims.iter().map(|&v| v as i64).collect::<Vec<_>>()));
        let mut merged = Vec::new();
        for (pair, halves) in parts.chunks(2).enumerate() {
            let u = |s: &str| name(&format!("{level}{pair}/{s}"));
            for (half, part) in halves.iter().enumerate() {
                nodes.push(node("Reshape", &[part.as_str(), &name(&format!("{level}/unit"))], &[&u(&format!("unit{half}"))], vec![]));
            }
            nodes.push(node("Concat", &[&u("unit0"), &u("unit1")], &[&u("pair")], vec![attr_int("axis", axis as i64 + 1)]));
            nodes.push(node("Reshape", &[&u("pair"), &name(&format!("{level}/merged"))], &[&u("out")], vec![]));
            merged.push(u("out"));
        }
        parts = merged;
    }
    let [full] = <[String; 1]>::try_from(parts).ok()?;
    let out = nd.output[0].as_str();
    if out_pad == [1, 1, 1] {
        nodes.push(node("Identity", &[&full], &[out], vec![]));
    } else {
        // output_padding 0 on an axis: the result has 2L - 1 positions there, the last odd one cut.
        let ends: Vec<i64> = [ld, lh, lw].iter().zip(&out_pad).map(|(&l, &o)| (2 * l) as i64 - 1 + o).collect();
        inits.push(i64_tensor(&name("starts"), &[3], &[0, 0, 0]));
        inits.push(i64_tensor(&name("ends"), &[3], &ends));
        inits.push(i64_tensor(&name("axes"), &[3], &[2, 3, 4]));
        nodes.push(node("Slice", &[&full, &name("starts"), &name("ends"), &name("axes")], &[out], vec![]));
    }
    Some((nodes, inits))
}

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
struct Kernel3 {
    dims: [usize; 2],
    weight: Vec<f32>,
    bias: Option<Vec<f32>>,
}

/// A (transposed) convolution's 3x3x3 kernel and optional bias, both initializers; the bias must
/// have as many values as axis `bias_axis` (0 or 1) of the kernel.
fn kernel_3x3x3(g: &pb::GraphProto, nd: &pb::NodeProto, bias_axis: usize) -> Option<Kernel3> {
    let (wdims, weight) = initializer_f32(g, nd.input.get(1)?)?;
    let [a, b, 3, 3, 3] = <[i64; 5]>::try_from(wdims).ok()? else { return None };
    let dims = [usize::try_from(a).ok()?, usize::try_from(b).ok()?];
    let bias = match nd.input.get(2).filter(|b| !b.is_empty()) {
        Some(name) => Some(initializer_f32(g, name).filter(|(d, _)| d == &[dims[bias_axis] as i64])?.1),
        None => None,
    };
    Some(Kernel3 { dims, weight, bias })
}

/// `[n_out][n_in]` weights of 1-D linear interpolation with half-pixel centres, edges clamped
/// (ONNX `Resize` linear/half_pixel, PyTorch `align_corners=False`).
pub fn linear_weights(n_out: usize, n_in: usize) -> Vec<f32> {
    let mut m = vec![0.0f64; n_out * n_in];
    let scale = n_in as f64 / n_out as f64;
    for o in 0..n_out {
        let src = ((o as f64 + 0.5) * scale - 0.5).clamp(0.0, (n_in - 1) as f64);
        let i0 = src.floor() as usize;
        let i1 = (i0 + 1).min(n_in - 1);
        let frac = src - i0 as f64;
        m[o * n_in + i0] += 1.0 - frac;
        m[o * n_in + i1] += frac;
    }
    m.into_iter().map(|v| v as f32).collect()
}

fn transpose(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    (0..cols).flat_map(|c| (0..rows).map(move |r| m[r * cols + c])).collect()
}

/// Index of the node that outputs `name`.
fn producer(g: &pb::GraphProto, name: &str) -> Option<usize> {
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

fn initializer_dims(g: &pb::GraphProto, name: &str) -> Option<Vec<i64>> {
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

fn initializer_i64(g: &pb::GraphProto, name: &str) -> Option<Vec<i64>> {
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
fn static_shape(g: &pb::GraphProto, name: &str) -> Option<Vec<usize>> {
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

fn f32_tensor(name: &str, dims: &[usize], data: Vec<f32>) -> pb::TensorProto {
    tensor(name, dims, DataType::Float, data.iter().flat_map(|v| v.to_le_bytes()).collect())
}

fn i64_tensor(name: &str, dims: &[usize], data: &[i64]) -> pb::TensorProto {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_weights_match_half_pixel_resizing() {
        // Upsampling 2 -> 4: output centres at input coordinates -0.25, 0.25, 0.75, 1.25.
        let m = linear_weights(4, 2);
        assert_eq!(m, vec![1.0, 0.0, 0.75, 0.25, 0.25, 0.75, 0.0, 1.0]);
        // Every row sums to one, at non-integer scales too.
        for (o, i) in [(204, 51), (9, 7), (5, 5), (3, 8)] {
            let m = linear_weights(o, i);
            for r in m.chunks(i) {
                assert!((r.iter().sum::<f32>() - 1.0).abs() < 1e-6, "{o}x{i}");
            }
        }
        assert_eq!(linear_weights(5, 5), (0..25).map(|j| if j % 6 == 0 { 1.0 } else { 0.0 }).collect::<Vec<_>>());
    }

    #[test]
    fn transpose_swaps_axes() {
        assert_eq!(transpose(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3), vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
    }
}
