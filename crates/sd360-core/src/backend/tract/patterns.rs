//! Subgraphs of the exported network that more than one pass recognises: the regression tail
//! (the tract rewrite of [`super::rewrite::regression`] and our fused kernel in
//! [`super::direct_regression`]) and the stride-2 3x3x3 transposed convolution (split by parity
//! for tract, or run on our kernel by [`super::direct_conv`]).

use super::graph::{attr, initializer_dims, initializer_f32, initializer_i64, kernel_3x3x3, producer, single_use, static_shape, Kernel3};
use tract_onnx::pb;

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

pub(super) fn find_regression(g: &pb::GraphProto) -> Option<RegressionMatch> {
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

/// `[n_out][n_in]` weights of 1-D linear interpolation with half-pixel centres, edges clamped
/// (ONNX `Resize` linear/half_pixel, PyTorch `align_corners=False`).
pub(super) fn linear_weights(n_out: usize, n_in: usize) -> Vec<f32> {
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
}
