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
use super::graph::{attr, attr_int, attr_ints, f32_tensor, i64_tensor, initializer_i64, kernel_3x3x3, node, producer, single_use, splice, static_shape, Kernel3};
use super::isa::Isa;
use super::patterns::{deconv_3x3x3_stride_2, find_regression, linear_weights, Deconv3, RegressionMatch};
use super::precision::Precision;

/// Elements of one band of the upsampled volume (rows x W x bins): 8 Mi floats, 32 MiB.
const BAND_ELEMENTS: usize = 8 << 20;

/// Names of the spatial axes 2, 3, 4 of a 5-D volume, for the nodes a rewrite makes per axis.
const SPATIAL: [&str; 3] = ["d", "h", "w"];

/// Applies every rewrite; returns a line per rewrite that fired. `kernel`: fuse convolutions and
/// the regression into sd360's kernels on that instruction set (a vector one the CPU runs:
/// [`super::direct_conv`]); `None`: tract's convolutions. `winograd` and `precision`: how the
/// stride-1 3x3(x3) convolutions run on it (`None`: on the direct kernel).
pub fn apply(proto: &mut pb::ModelProto, kernel: Option<Isa>, winograd: Option<super::Tiles>, precision: Precision) -> Result<Vec<String>, String> {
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
            applied.push(format!("deconvolution: {n} stride-2 transposed convolutions as 8 convolutions each on sd360's {isa} kernel, their column parities interleaved row by row"));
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
            let how = winograd.map_or("Winograd", |t| t.describe(precision));
            applied.push(format!("direct convolution: {n} convolutions (with their BatchNorm/ReLU) on sd360's {isa} kernel, {w} of them as {how}"));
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

fn transpose(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    (0..cols).flat_map(|c| (0..rows).map(move |r| m[r * cols + c])).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_swaps_axes() {
        assert_eq!(transpose(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 2, 3), vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
    }
}
