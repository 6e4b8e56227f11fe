//! 2D convolution (`shaders/conv2d.wgsl`): every Conv2d of the feature extractor (SPEC section 2),
//! any kernel size, stride, dilation and (possibly asymmetric) zero padding, group 1.
//!
//! The kernel is an implicit GEMM over tiles of 128 output pixels x 32 output channels with a
//! 16-deep reduction chunk staged through workgroup memory; see the shader's header. The output is
//! written into a channel range of a map, so concatenations (ASPP, the final fusion) cost nothing.

use super::super::plan::{Binding, Plan};
use super::super::tensor::MapView;
use crate::error::{Error, Result};
use crate::model::weights::ConvLayer;
use std::sync::Arc;

const SHADER: &str = "conv2d";
/// Output pixels per workgroup (the shader's `TILE_M`).
const TILE_PIXELS: usize = 128;
/// Output channels per workgroup (`TILE_N`); weights and bias are padded to a multiple of it.
const TILE_CHANNELS: usize = 32;
/// Reduction depth per chunk (`TILE_K`); the weight matrix's K is padded to a multiple of it.
const TILE_K: usize = 16;
/// Geometry beyond this is certainly a corrupt model and would overflow the shader's i32 maths.
const MAX_GEOMETRY: usize = 1 << 15;

/// Mirrors `Params` in the shader (all 4-byte fields, 96 bytes).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    in_h: i32,
    in_w: i32,
    out_w: u32,
    out_plane: u32,
    cin: u32,
    cout: u32,
    kh: u32,
    kw: u32,
    stride_h: i32,
    stride_w: i32,
    dil_h: i32,
    dil_w: i32,
    pad_top: i32,
    pad_left: i32,
    chunks: u32,
    out_vec4: u32,
    tiles: u32,
    tiles_x: u32,
    relu: u32,
    in_base: u32,
    out_base: u32,
    res_base: u32,
    _pad0: u32,
    _pad1: u32,
}

/// A 2D convolution with its weights on the device.
pub struct Conv2d {
    name: String,
    cin: usize,
    cout: usize,
    /// (height, width).
    kernel: [usize; 2],
    stride: [usize; 2],
    dilation: [usize; 2],
    /// top, left, bottom, right.
    pads: [usize; 4],
    /// `[k_padded][out_padded]`, K-major.
    weights: Arc<wgpu::Buffer>,
    bias: Arc<wgpu::Buffer>,
    k_padded: usize,
    out_padded: usize,
}

fn invalid(message: String) -> Error {
    Error::Invalid(message)
}

impl Conv2d {
    /// From a folded Conv layer (2D kernel, group 1; any k, stride, dilation, symmetric or
    /// asymmetric pads as ONNX gives).
    pub fn new(plan: &mut Plan, layer: &ConvLayer) -> Result<Self> {
        let name = &layer.name;
        if layer.transposed {
            return Err(invalid(format!("conv2d {name}: a transposed convolution is not a Conv2d")));
        }
        if layer.group != 1 {
            return Err(invalid(format!(
                "conv2d {name}: grouped convolution (group {}) is not supported; the kernel handles group 1 only",
                layer.group
            )));
        }
        let dims = &layer.weight.dims;
        if dims.len() != 4 {
            return Err(invalid(format!("conv2d {name}: weight has shape {dims:?}, expected [O, I, kh, kw]")));
        }
        let (cout, cin, kh, kw) = (dims[0], dims[1], dims[2], dims[3]);
        if [cout, cin, kh, kw].contains(&0) {
            return Err(invalid(format!("conv2d {name}: weight has an empty dimension {dims:?}")));
        }
        if layer.weight.data.len() != cout * cin * kh * kw {
            return Err(invalid(format!("conv2d {name}: weight holds {} values for shape {dims:?}", layer.weight.data.len())));
        }
        if layer.bias.len() != cout {
            return Err(invalid(format!("conv2d {name}: bias has {} values for {cout} output channels", layer.bias.len())));
        }
        let pair = |v: &[usize], what: &str| -> Result<[usize; 2]> {
            match v {
                [a, b] if *a >= 1 && *b >= 1 => Ok([*a, *b]),
                _ => Err(invalid(format!("conv2d {name}: {what} {v:?} must be two values >= 1"))),
            }
        };
        let stride = pair(&layer.strides, "strides")?;
        let dilation = pair(&layer.dilations, "dilations")?;
        let pads: [usize; 4] = layer
            .pads
            .as_slice()
            .try_into()
            .map_err(|_| invalid(format!("conv2d {name}: pads {:?} must be 4 values (top, left, bottom, right)", layer.pads)))?;
        if [cin, kh, kw].iter().chain(&stride).chain(&dilation).chain(&pads).any(|&v| v > MAX_GEOMETRY)
            || dilation[0] * (kh - 1) > MAX_GEOMETRY
            || dilation[1] * (kw - 1) > MAX_GEOMETRY
        {
            return Err(invalid(format!(
                "conv2d {name}: geometry out of range (kernel {kh}x{kw}, strides {stride:?}, dilations {dilation:?}, pads {pads:?})"
            )));
        }

        // Transpose [O][K] to K-major [K][O] so a workgroup's 32 channels of one k are 8 vec4s,
        // and zero-pad both ways so the shader needs no bounds checks on weights.
        let k_len = cin * kh * kw;
        let k_padded = k_len.next_multiple_of(TILE_K);
        let out_padded = cout.next_multiple_of(TILE_CHANNELS);
        let mut transposed = vec![0.0f32; k_padded * out_padded];
        for o in 0..cout {
            for k in 0..k_len {
                transposed[k * out_padded + o] = layer.weight.data[o * k_len + k];
            }
        }
        let mut bias = vec![0.0f32; out_padded];
        bias[..cout].copy_from_slice(&layer.bias);
        let weights = plan.constant(&format!("{name} weights"), &transposed)?;
        let bias = plan.constant(&format!("{name} bias"), &bias)?;
        Ok(Self {
            name: name.clone(),
            cin,
            cout,
            kernel: [kh, kw],
            stride,
            dilation,
            pads,
            weights,
            bias,
            k_padded,
            out_padded,
        })
    }

    pub fn in_channels(&self) -> usize {
        self.cin
    }

    pub fn out_channels(&self) -> usize {
        self.cout
    }

    /// Output (height, width) for an input of (height, width) (standard conv arithmetic); a
    /// dimension is 0 when the padded input is smaller than the dilated kernel.
    pub fn output_size(&self, height: usize, width: usize) -> (usize, usize) {
        let dim = |size: usize, pad0: usize, pad1: usize, k: usize, d: usize, s: usize| {
            let padded = size + pad0 + pad1;
            let reach = d * (k - 1) + 1;
            if padded < reach { 0 } else { (padded - reach) / s + 1 }
        };
        (
            dim(height, self.pads[0], self.pads[2], self.kernel[0], self.dilation[0], self.stride[0]),
            dim(width, self.pads[1], self.pads[3], self.kernel[1], self.dilation[1], self.stride[1]),
        )
    }

    /// out = [ReLU](conv(input) + bias [+ residual]), written into `output`'s channel range.
    /// `output` may not share a buffer with `input` or `residual` (a buffer cannot be bound both
    /// read-only and writable in one dispatch).
    pub fn record(&self, plan: &mut Plan, label: &str, input: &MapView, output: &MapView, residual: Option<&MapView>, relu: bool) -> Result<()> {
        let fail = |message: String| Err(invalid(format!("{label} ({}): {message}", self.name)));
        for (what, view) in [("input", Some(input)), ("output", Some(output)), ("residual", residual)] {
            if let Some(v) = view {
                if v.tensor.dims[0] != 1 || v.channel_offset + v.channels > v.tensor.channels() {
                    return fail(format!(
                        "{what} view (channels {}+{} of {:?}) is not a channel range of a 2D map",
                        v.channel_offset, v.channels, v.tensor.dims
                    ));
                }
            }
        }
        if input.channels != self.cin {
            return fail(format!("input has {} channels, the convolution takes {}", input.channels, self.cin));
        }
        let (h, w) = (input.height(), input.width());
        let (oh, ow) = self.output_size(h, w);
        if oh == 0 || ow == 0 {
            return fail(format!(
                "input {h}x{w} is smaller than the {}x{} kernel with dilations {:?} and pads {:?}",
                self.kernel[0], self.kernel[1], self.dilation, self.pads
            ));
        }
        if output.channels != self.cout || output.height() != oh || output.width() != ow {
            return fail(format!(
                "output is {}x{}x{}, expected {}x{oh}x{ow} for a {h}x{w} input",
                output.channels,
                output.height(),
                output.width(),
                self.cout
            ));
        }
        if Arc::ptr_eq(&input.tensor.buffer, &output.tensor.buffer) {
            return fail("output and input share a buffer".into());
        }
        if let Some(r) = residual {
            if r.channels != self.cout || r.height() != oh || r.width() != ow {
                return fail(format!("residual is {}x{}x{}, expected {}x{oh}x{ow}", r.channels, r.height(), r.width(), self.cout));
            }
            if Arc::ptr_eq(&r.tensor.buffer, &output.tensor.buffer) {
                return fail("output and residual share a buffer".into());
            }
        }
        let range = |v: &MapView| plan.storage_range(v.offset(), v.len()).map_err(|e| invalid(format!("{label} ({}): {e}", self.name)));
        let (_, _, in_base) = range(input)?;
        let (_, _, out_base) = range(output)?;
        let res_base = match residual {
            Some(r) => range(r)?.2,
            None => 0,
        };
        plan.storage_range(0, self.k_padded * self.out_padded).map_err(|e| invalid(format!("{label} ({}) weights: {e}", self.name)))?;

        let plane = oh * ow;
        let tiles = plane.div_ceil(TILE_PIXELS);
        let max_groups = plan.gpu.limits.max_compute_workgroups_per_dimension as usize;
        let tiles_x = tiles.min(max_groups);
        let tiles_z = tiles.div_ceil(tiles_x);
        if plane > u32::MAX as usize / 2 || tiles_z > max_groups {
            return fail(format!("output of {oh}x{ow} pixels is too large for one dispatch"));
        }
        let params = Params {
            in_h: h as i32,
            in_w: w as i32,
            out_w: ow as u32,
            out_plane: plane as u32,
            cin: self.cin as u32,
            cout: self.cout as u32,
            kh: self.kernel[0] as u32,
            kw: self.kernel[1] as u32,
            stride_h: self.stride[0] as i32,
            stride_w: self.stride[1] as i32,
            dil_h: self.dilation[0] as i32,
            dil_w: self.dilation[1] as i32,
            pad_top: self.pads[0] as i32,
            pad_left: self.pads[1] as i32,
            chunks: (self.k_padded / TILE_K) as u32,
            out_vec4: (self.out_padded / 4) as u32,
            tiles: tiles as u32,
            tiles_x: tiles_x as u32,
            relu: relu as u32,
            in_base,
            out_base,
            res_base,
            _pad0: 0,
            _pad1: 0,
        };
        fn storage(v: &MapView) -> Binding<'_> {
            Binding::Storage { buffer: v.tensor.buffer.as_ref(), offset: v.offset(), len: v.len() }
        }
        let mut bindings = vec![
            Binding::Uniform(bytemuck::bytes_of(&params)),
            storage(input),
            Binding::Storage { buffer: &self.weights, offset: 0, len: self.k_padded * self.out_padded },
            Binding::Storage { buffer: &self.bias, offset: 0, len: self.out_padded },
            storage(output),
        ];
        let entry = match residual {
            Some(r) => {
                bindings.push(storage(r));
                "conv2d_residual"
            }
            None => "conv2d",
        };
        let groups = [tiles_x as u32, (self.out_padded / TILE_CHANNELS) as u32, tiles_z as u32];
        plan.dispatch(label, SHADER, entry, &bindings, groups)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{assert_close, gpu, gpu_with, random, run_and_read, upload};
    use super::*;
    use crate::model::weights::Tensor;

    /// Relative tolerance: f32 sums of up to ~2000 products of values in [-1, 1).
    const TOL: f32 = 1e-4;

    struct Geometry {
        k: [usize; 2],
        stride: [usize; 2],
        dilation: [usize; 2],
        pads: [usize; 4],
    }

    fn square(k: usize, stride: usize, dilation: usize, pad: usize) -> Geometry {
        Geometry { k: [k, k], stride: [stride; 2], dilation: [dilation; 2], pads: [pad; 4] }
    }

    fn layer(cin: usize, cout: usize, g: &Geometry, seed: u64) -> ConvLayer {
        let dims = vec![cout, cin, g.k[0], g.k[1]];
        ConvLayer {
            name: format!("test conv {cin}->{cout}"),
            transposed: false,
            weight: Tensor { data: random(dims.iter().product(), seed), dims },
            bias: random(cout, seed + 1),
            strides: g.stride.to_vec(),
            pads: g.pads.to_vec(),
            dilations: g.dilation.to_vec(),
            output_padding: vec![0, 0],
            group: 1,
        }
    }

    /// Straightforward f64 convolution, ONNX semantics.
    fn reference(x: &[f32], h: usize, w: usize, l: &ConvLayer, residual: Option<&[f32]>, relu: bool) -> (Vec<f32>, usize, usize) {
        let [cout, cin, kh, kw] = [l.weight.dims[0], l.weight.dims[1], l.weight.dims[2], l.weight.dims[3]];
        let (s, d, p) = (&l.strides, &l.dilations, &l.pads);
        let oh = (h + p[0] + p[2] - d[0] * (kh - 1) - 1) / s[0] + 1;
        let ow = (w + p[1] + p[3] - d[1] * (kw - 1) - 1) / s[1] + 1;
        let mut out = vec![0.0f32; cout * oh * ow];
        for o in 0..cout {
            for oy in 0..oh {
                for ox in 0..ow {
                    let mut sum = l.bias[o] as f64;
                    for c in 0..cin {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let iy = (oy * s[0] + ky * d[0]) as isize - p[0] as isize;
                                let ix = (ox * s[1] + kx * d[1]) as isize - p[1] as isize;
                                if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                    continue;
                                }
                                let wv = l.weight.data[((o * cin + c) * kh + ky) * kw + kx] as f64;
                                sum += wv * x[(c * h + iy as usize) * w + ix as usize] as f64;
                            }
                        }
                    }
                    let i = (o * oh + oy) * ow + ox;
                    if let Some(r) = residual {
                        sum += r[i] as f64;
                    }
                    out[i] = if relu { sum.max(0.0) } else { sum } as f32;
                }
            }
        }
        (out, oh, ow)
    }

    /// Runs one conv of a fresh `cin x h x w` input into a whole output map and compares.
    fn check(cin: usize, cout: usize, h: usize, w: usize, g: Geometry, seed: u64) {
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu);
        let l = layer(cin, cout, &g, seed);
        let conv = Conv2d::new(&mut plan, &l).unwrap();
        assert_eq!((conv.in_channels(), conv.out_channels()), (cin, cout));
        let x = random(cin * h * w, seed + 2);
        let (want, oh, ow) = reference(&x, h, w, &l, None, false);
        assert_eq!(conv.output_size(h, w), (oh, ow));
        let input = upload(&mut plan, [1, cin, h, w], &x);
        let output = plan.tensor("out", [1, cout, oh, ow]).unwrap();
        conv.record(&mut plan, "conv", &input.map(), &output.map(), None, false).unwrap();
        let got = run_and_read(&plan, &output);
        assert_close(&got, &want, TOL, &format!("conv {cin}->{cout} {h}x{w} k{:?} s{:?} d{:?} p{:?}", g.k, g.stride, g.dilation, g.pads));
    }

    #[test]
    fn conv3x3_stride1_pad1() {
        // 13x11 = 143 pixels: two pixel tiles, the second partial.
        check(8, 16, 13, 11, square(3, 1, 1, 1), 10);
    }

    #[test]
    fn conv3x3_stride2_pad1_odd_and_even() {
        check(4, 8, 9, 7, square(3, 2, 1, 1), 20);
        check(4, 8, 10, 12, square(3, 2, 1, 1), 21);
    }

    #[test]
    fn dilation6_pad6_on_a_small_map() {
        // The kernel reaches 12 pixels, more than the 5x7 map: most taps fall in the padding.
        check(6, 32, 5, 7, square(3, 1, 6, 6), 30);
        check(5, 8, 14, 9, square(3, 1, 24, 24), 31);
    }

    #[test]
    fn conv1x1_stride1_and_stride2() {
        check(16, 8, 9, 10, square(1, 2, 1, 0), 40);
        check(20, 33, 6, 7, square(1, 1, 1, 0), 41);
    }

    #[test]
    fn single_and_three_input_channels() {
        check(1, 32, 12, 16, square(3, 2, 1, 1), 50);
        check(3, 32, 12, 16, square(3, 2, 1, 1), 51);
    }

    #[test]
    fn output_channels_not_a_multiple_of_the_tile() {
        // K = 180: eleven full chunks and a partial one.
        check(20, 5, 8, 8, square(3, 1, 1, 1), 60);
    }

    #[test]
    fn many_channels_and_tiles() {
        // 224 input channels (K = 2016) into 40 outputs (two channel tiles, the second partial),
        // 20x17 = 340 pixels (three pixel tiles).
        check(224, 40, 20, 17, square(3, 1, 1, 1), 70);
    }

    #[test]
    fn asymmetric_kernel_and_pads() {
        let g = Geometry { k: [2, 3], stride: [1, 2], dilation: [2, 1], pads: [0, 1, 1, 2] };
        check(3, 6, 7, 9, g, 80);
    }

    #[test]
    fn writes_only_its_channel_range() {
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu);
        let (cin, cout, h, w) = (7, 5, 10, 9);
        let l = layer(cin, cout, &square(3, 1, 2, 2), 90);
        let conv = Conv2d::new(&mut plan, &l).unwrap();
        // The input is itself a channel range of a larger map.
        let x_all = random(12 * h * w, 91);
        let x = &x_all[3 * h * w..(3 + cin) * h * w];
        let (want, oh, ow) = reference(x, h, w, &l, None, true);
        let input = upload(&mut plan, [1, 12, h, w], &x_all);
        let before = random(11 * oh * ow, 92);
        let output = upload(&mut plan, [1, 11, oh, ow], &before);
        conv.record(&mut plan, "conv", &input.channels_view(3, cin), &output.channels_view(4, cout), None, true).unwrap();
        let got = run_and_read(&plan, &output);
        let plane = oh * ow;
        assert_eq!(&got[..4 * plane], &before[..4 * plane], "channels before the range were touched");
        assert_eq!(&got[9 * plane..], &before[9 * plane..], "channels after the range were touched");
        assert_close(&got[4 * plane..9 * plane], &want, TOL, "conv into channels 4..9");
    }

    #[test]
    fn residual_then_relu() {
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu);
        let (cin, cout, h, w) = (9, 12, 11, 13);
        let l = layer(cin, cout, &square(3, 1, 1, 1), 100);
        let conv = Conv2d::new(&mut plan, &l).unwrap();
        let x = random(cin * h * w, 101);
        // The residual is channels 2..14 of a 16-channel map; scaled so the sum straddles zero.
        let r_all: Vec<f32> = random(16 * h * w, 102).iter().map(|v| 3.0 * v).collect();
        let r = &r_all[2 * h * w..14 * h * w];
        let input = upload(&mut plan, [1, cin, h, w], &x);
        let res = upload(&mut plan, [1, 16, h, w], &r_all);
        let out_relu = plan.tensor("out relu", [1, cout, h, w]).unwrap();
        let out_plain = plan.tensor("out plain", [1, cout, h, w]).unwrap();
        let rv = res.channels_view(2, cout);
        conv.record(&mut plan, "conv relu", &input.map(), &out_relu.map(), Some(&rv), true).unwrap();
        conv.record(&mut plan, "conv plain", &input.map(), &out_plain.map(), Some(&rv), false).unwrap();
        let got_relu = run_and_read(&plan, &out_relu);
        let got_plain = plan.gpu.read(&out_plain.buffer, 0, out_plain.len()).unwrap();
        let (want_relu, ..) = reference(&x, h, w, &l, Some(r), true);
        let (want_plain, ..) = reference(&x, h, w, &l, Some(r), false);
        assert!(want_plain.iter().any(|&v| v < -0.5) && want_relu.iter().any(|&v| v > 0.5), "test data must exercise the ReLU");
        assert_close(&got_relu, &want_relu, TOL, "conv + residual, ReLU");
        assert_close(&got_plain, &want_plain, TOL, "conv + residual, no ReLU");
    }

    #[test]
    fn refuses_grouped_and_malformed_layers() {
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu);
        let mut grouped = layer(4, 8, &square(3, 1, 1, 1), 110);
        grouped.group = 2;
        grouped.weight.dims[1] = 2;
        grouped.weight.data.truncate(8 * 2 * 9);
        let err = Conv2d::new(&mut plan, &grouped).err().expect("a grouped conv must be refused").to_string();
        assert!(err.contains("group"), "unclear error: {err}");

        let mut bad = layer(4, 8, &square(3, 1, 1, 1), 111);
        bad.strides = vec![0, 1];
        assert!(Conv2d::new(&mut plan, &bad).is_err(), "stride 0 must be refused");
        let mut bad = layer(4, 8, &square(3, 1, 1, 1), 112);
        bad.pads = vec![1, 1];
        assert!(Conv2d::new(&mut plan, &bad).is_err(), "two pads must be refused");
        let mut bad = layer(4, 8, &square(3, 1, 1, 1), 113);
        bad.bias.pop();
        assert!(Conv2d::new(&mut plan, &bad).is_err(), "a short bias must be refused");
    }

    #[test]
    fn record_checks_shapes() {
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu);
        let conv = Conv2d::new(&mut plan, &layer(4, 8, &square(3, 2, 1, 1), 120)).unwrap();
        assert_eq!(conv.output_size(9, 8), (5, 4));
        let input = plan.tensor("in", [1, 4, 9, 8]).unwrap();
        let good = plan.tensor("out", [1, 8, 5, 4]).unwrap();
        let wrong_size = plan.tensor("out", [1, 8, 9, 8]).unwrap();
        let wrong_in = plan.tensor("in5", [1, 5, 9, 8]).unwrap();
        let wrong_res = plan.tensor("res", [1, 7, 5, 4]).unwrap();
        assert!(conv.record(&mut plan, "c", &input.map(), &wrong_size.map(), None, false).is_err());
        assert!(conv.record(&mut plan, "c", &wrong_in.map(), &good.map(), None, false).is_err());
        assert!(conv.record(&mut plan, "c", &input.map(), &good.map(), Some(&wrong_res.map()), false).is_err());
        // Reading one channel range of a map while writing another of the same map is refused.
        let same = Conv2d::new(&mut plan, &layer(4, 4, &square(3, 1, 1, 1), 122)).unwrap();
        let shared = plan.tensor("shared", [1, 8, 9, 8]).unwrap();
        let err = same.record(&mut plan, "c", &shared.channels_view(0, 4), &shared.channels_view(4, 4), None, false).err().unwrap();
        assert!(err.to_string().contains("share a buffer"), "{err}");
        let tiny = plan.tensor("tiny", [1, 4, 1, 1]).unwrap();
        let big = Conv2d::new(&mut plan, &layer(4, 8, &square(3, 1, 2, 0), 121)).unwrap();
        assert_eq!(big.output_size(1, 1), (0, 0));
        assert!(big.record(&mut plan, "c", &tiny.map(), &good.map(), None, false).is_err());
        // Nothing was recorded by the failed calls.
        assert_eq!(plan.steps(), 0);
        conv.record(&mut plan, "c", &input.map(), &good.map(), None, false).unwrap();
        assert_eq!(plan.labels(), ["c"]);
    }

    #[test]
    fn reports_maps_beyond_the_binding_limit() {
        // A 64 KiB storage binding limit: a 32x24x24 map (72 KiB) cannot be bound.
        let Some(gpu) = gpu_with(Some(64 << 10)) else { return };
        let mut plan = Plan::new(gpu);
        let conv = Conv2d::new(&mut plan, &layer(32, 8, &square(3, 1, 1, 1), 130)).unwrap();
        let input = plan.tensor("in", [1, 32, 24, 24]).unwrap();
        let output = plan.tensor("out", [1, 8, 24, 24]).unwrap();
        let err = conv.record(&mut plan, "c", &input.map(), &output.map(), None, false).err().expect("must not fit").to_string();
        assert!(err.contains("binding limit"), "unexpected error: {err}");
    }
}
