//! 3D transposed convolution (`shaders/deconv3d.wgsl`): the PSMNet hourglass up-sampling,
//! ConvTranspose3d kernel 3, stride 2, padding 1, output_padding 0 or 1 per dim, with the usual
//! epilogue `out = [ReLU](deconv(x) + bias [+ residual])`.
//!
//! The kernel gathers: every output sums only the taps whose parity matches it (see the shader's
//! header). Volumes larger than one storage binding are processed in chunks of output levels, each
//! binding only the input levels it reads: D is outermost, so both are contiguous ranges.

use super::super::plan::{Binding, Plan};
use super::super::tensor::GpuTensor;
use crate::error::{Error, Result};
use crate::model::weights::ConvLayer;
use std::sync::Arc;

const SHADER: &str = "deconv3d";
/// Output channels per workgroup, input channels per staged chunk, super-pixel tile (rows, columns):
/// fixed by the shader.
const OC_BLOCK: usize = 32;
const IC_CHUNK: usize = 8;
const TILE_H: usize = 8;
const TILE_W: usize = 16;

pub struct Deconv3d {
    name: String,
    in_c: usize,
    out_c: usize,
    /// (D, H, W).
    output_padding: [usize; 3],
    ic_chunks: usize,
    oc_blocks: usize,
    weights: Arc<wgpu::Buffer>,
    weight_len: usize,
    bias: Arc<wgpu::Buffer>,
    bias_len: usize,
}

fn invalid(message: String) -> Error {
    Error::Invalid(message)
}

impl Deconv3d {
    pub fn new(plan: &mut Plan, layer: &ConvLayer) -> Result<Self> {
        let name = &layer.name;
        let refuse = |what: String| invalid(format!("{name}: the wgpu deconv3d kernel supports only ConvTranspose3d kernel 3x3x3, stride 2, padding 1, output_padding 0 or 1, dilation 1, group 1; {what}"));
        if !layer.transposed {
            return Err(refuse("this layer is not a transposed convolution".into()));
        }
        let dims = &layer.weight.dims;
        if dims.len() != 5 {
            return Err(refuse(format!("its weight has shape {dims:?}, not [C_in, C_out, kD, kH, kW]")));
        }
        if dims[2..] != [3, 3, 3] {
            return Err(refuse(format!("its kernel is {:?}", &dims[2..])));
        }
        if layer.group != 1 {
            return Err(refuse(format!("it has group {}", layer.group)));
        }
        if layer.strides != [2, 2, 2] {
            return Err(refuse(format!("it has strides {:?}", layer.strides)));
        }
        if layer.pads != [1; 6] {
            return Err(refuse(format!("it has pads {:?}", layer.pads)));
        }
        if !(layer.dilations.is_empty() || layer.dilations == [1, 1, 1]) {
            return Err(refuse(format!("it has dilations {:?}", layer.dilations)));
        }
        let output_padding = match layer.output_padding.as_slice() {
            [] => [0, 0, 0],
            &[d, h, w] if d <= 1 && h <= 1 && w <= 1 => [d, h, w],
            other => return Err(refuse(format!("it has output_padding {other:?}"))),
        };
        let (in_c, out_c) = (dims[0], dims[1]);
        if in_c == 0 || out_c == 0 {
            return Err(refuse(format!("its weight has shape {dims:?}")));
        }
        if layer.weight.data.len() != in_c * out_c * 27 {
            return Err(invalid(format!("{name}: weight holds {} values for shape {dims:?}", layer.weight.data.len())));
        }
        if layer.bias.len() != out_c {
            return Err(invalid(format!("{name}: {} biases for {out_c} output channels", layer.bias.len())));
        }

        // Reorder ONNX [I, O, kd, kh, kw] into the shader's [kd][oc block][ic padded][kh*3+kw][32 oc],
        // zeros in the padding so padded channels add nothing.
        let ic_chunks = in_c.div_ceil(IC_CHUNK);
        let ic_pad = ic_chunks * IC_CHUNK;
        let oc_blocks = out_c.div_ceil(OC_BLOCK);
        let weight_len = 3 * oc_blocks * ic_pad * 9 * OC_BLOCK;
        if weight_len > plan.max_binding_floats() {
            return Err(invalid(format!(
                "{name}: the reordered weights ({} KiB) exceed the device's storage binding limit ({} KiB)",
                (weight_len * 4) >> 10,
                plan.max_binding_bytes() >> 10
            )));
        }
        let src = &layer.weight.data;
        let mut w = vec![0.0f32; weight_len];
        for i in 0..in_c {
            for o in 0..out_c {
                for kd in 0..3 {
                    for tap in 0..9 {
                        let (ob, oo) = (o / OC_BLOCK, o % OC_BLOCK);
                        let dst = (((kd * oc_blocks + ob) * ic_pad + i) * 9 + tap) * OC_BLOCK + oo;
                        w[dst] = src[((i * out_c + o) * 3 + kd) * 9 + tap];
                    }
                }
            }
        }
        let mut b = layer.bias.clone();
        b.resize(oc_blocks * OC_BLOCK, 0.0);
        let weights = plan.constant(&format!("{name} weight"), &w)?;
        let bias = plan.constant(&format!("{name} bias"), &b)?;
        Ok(Self {
            name: name.clone(),
            in_c,
            out_c,
            output_padding,
            ic_chunks,
            oc_blocks,
            weights,
            weight_len,
            bias,
            bias_len: b.len(),
        })
    }

    pub fn in_channels(&self) -> usize {
        self.in_c
    }

    pub fn out_channels(&self) -> usize {
        self.out_c
    }

    /// `[D, C, H, W]` of the output for an input of `input` (`[D, C_in, H, W]`): per spatial dim
    /// `(n − 1)·2 − 2 + 3 + output_padding = 2n − 1 + output_padding`.
    pub fn output_dims(&self, input: [usize; 4]) -> [usize; 4] {
        let up = |n: usize, p: usize| if n == 0 { 0 } else { 2 * n - 1 + p };
        let [d, h, w] = self.output_padding;
        [up(input[0], d), self.out_c, up(input[2], h), up(input[3], w)]
    }

    /// Records `output = [ReLU](deconv(input) + bias [+ residual])`, one dispatch per chunk of
    /// output levels that fits the device's storage binding limit.
    pub fn record(&self, plan: &mut Plan, label: &str, input: &GpuTensor, output: &GpuTensor, residual: Option<&GpuTensor>, relu: bool) -> Result<()> {
        let [in_d, in_c, in_h, in_w] = input.dims;
        if in_c != self.in_c {
            return Err(invalid(format!("{label}: input {:?} has {in_c} channels, {} expects {}", input.dims, self.name, self.in_c)));
        }
        let out_dims = self.output_dims(input.dims);
        if output.dims != out_dims {
            return Err(invalid(format!("{label}: output is {:?}, the deconvolution of {:?} gives {out_dims:?}", output.dims, input.dims)));
        }
        if let Some(r) = residual {
            if r.dims != out_dims {
                return Err(invalid(format!("{label}: residual is {:?}, the output {out_dims:?}", r.dims)));
            }
        }
        if input.is_empty() {
            return Ok(());
        }
        let out_d = out_dims[0];
        let in_level = input.level_len();
        let out_level = output.level_len();
        let max = plan.max_binding_floats();
        // Input levels read by output levels z0..z1: z even reads z/2, z odd (z-1)/2 and (z+1)/2.
        let input_levels = |z0: usize, z1: usize| (z0 / 2, (z1 / 2).min(in_d - 1) + 1);
        let tiles_x = in_w.div_ceil(TILE_W);
        let tiles_y = in_h.div_ceil(TILE_H);
        let entry = if residual.is_some() { "deconv3d_residual" } else { "deconv3d" };

        let mut z0 = 0;
        while z0 < out_d {
            let mut n = (max / out_level).min(out_d - z0).min(u16::MAX as usize);
            while n > 0 {
                let (lo, hi) = input_levels(z0, z0 + n);
                if (hi - lo) * in_level <= max {
                    break;
                }
                n -= 1;
            }
            if n == 0 {
                return Err(invalid(format!(
                    "{label}: one output level ({} KiB) with the input levels it reads ({} KiB) does not fit the device's storage binding limit of {} KiB",
                    (out_level * 4) >> 10,
                    (2 * in_level * 4) >> 10,
                    plan.max_binding_bytes() >> 10
                )));
            }
            let z1 = z0 + n;
            let (lo, hi) = input_levels(z0, z1);
            let (in_offset, in_len) = (lo * in_level, (hi - lo) * in_level);
            let (out_offset, out_len) = (z0 * out_level, n * out_level);
            let in_base = plan.storage_range(in_offset, in_len)?.2;
            let out_base = plan.storage_range(out_offset, out_len)?.2;
            let res_base = match residual {
                Some(_) => plan.storage_range(out_offset, out_len)?.2,
                None => 0,
            };
            let params: [u32; 16] = [
                in_c as u32,
                in_h as u32,
                in_w as u32,
                in_d as u32,
                self.out_c as u32,
                out_dims[2] as u32,
                out_dims[3] as u32,
                z0 as u32,
                lo as u32,
                in_base,
                out_base,
                res_base,
                self.ic_chunks as u32,
                self.oc_blocks as u32,
                relu as u32,
                0,
            ];
            let mut bindings = vec![
                Binding::Uniform(bytemuck::cast_slice(&params)),
                Binding::Storage { buffer: &input.buffer, offset: in_offset, len: in_len },
                Binding::Storage { buffer: &self.weights, offset: 0, len: self.weight_len },
                Binding::Storage { buffer: &self.bias, offset: 0, len: self.bias_len },
                Binding::Storage { buffer: &output.buffer, offset: out_offset, len: out_len },
            ];
            if let Some(r) = residual {
                bindings.push(Binding::Storage { buffer: &r.buffer, offset: out_offset, len: out_len });
            }
            let workgroups = [tiles_x as u32, (tiles_y * self.oc_blocks) as u32, n as u32];
            let step = if z0 == 0 && z1 == out_d { label.to_string() } else { format!("{label} levels {z0}..{z1}") };
            plan.dispatch(&step, SHADER, entry, &bindings, workgroups)?;
            z0 = z1;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{assert_close, gpu, gpu_with, random, run_and_read, upload};
    use super::*;
    use crate::model::weights::Tensor;

    /// Sums of a few hundred f32 products: relative 1e-4 leaves room for a different order.
    const TOL: f32 = 1e-4;

    fn layer(in_c: usize, out_c: usize, k: usize, stride: usize, output_padding: [usize; 3], seed: u64) -> ConvLayer {
        ConvLayer {
            name: "test.deconv".into(),
            transposed: true,
            weight: Tensor { dims: vec![in_c, out_c, k, k, k], data: random(in_c * out_c * k * k * k, seed) },
            bias: random(out_c, seed + 1),
            strides: vec![stride; 3],
            pads: vec![1; 6],
            dilations: vec![1; 3],
            output_padding: output_padding.to_vec(),
            group: 1,
        }
    }

    /// The definition as a scatter: every input value times every tap, added at
    /// z = 2·iz − 1 + k per dim (dropped outside the output), then bias, residual, ReLU.
    fn reference(l: &ConvLayer, x: &[f32], dims: [usize; 4], out: [usize; 4], residual: Option<&[f32]>, relu: bool) -> Vec<f32> {
        let [d, c, h, w] = dims;
        let [od, oc, oh, ow] = out;
        let mut y = vec![0.0f32; out.iter().product()];
        let wt = &l.weight.data;
        for iz in 0..d {
            for i in 0..c {
                for iy in 0..h {
                    for ix in 0..w {
                        let v = x[((iz * c + i) * h + iy) * w + ix];
                        for kd in 0..3 {
                            for kh in 0..3 {
                                for kw in 0..3 {
                                    let (z, yy, xx) = ((2 * iz + kd) as isize - 1, (2 * iy + kh) as isize - 1, (2 * ix + kw) as isize - 1);
                                    if z < 0 || yy < 0 || xx < 0 || z >= od as isize || yy >= oh as isize || xx >= ow as isize {
                                        continue;
                                    }
                                    let (z, yy, xx) = (z as usize, yy as usize, xx as usize);
                                    for o in 0..oc {
                                        y[((z * oc + o) * oh + yy) * ow + xx] += v * wt[(((i * oc + o) * 3 + kd) * 3 + kh) * 3 + kw];
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        for (n, v) in y.iter_mut().enumerate() {
            let o = (n / (oh * ow)) % oc;
            *v += l.bias[o] + residual.map_or(0.0, |r| r[n]);
            if relu {
                *v = v.max(0.0);
            }
        }
        y
    }

    /// Runs one deconvolution on the device and checks it against the reference; returns the
    /// recorded dispatch labels.
    fn check(max_binding: Option<u64>, l: &ConvLayer, dims: [usize; 4], with_residual: bool, relu: bool, want_dims: [usize; 4]) -> Option<Vec<String>> {
        let gpu = gpu_with(max_binding)?;
        let mut plan = Plan::new(gpu);
        let op = Deconv3d::new(&mut plan, l).unwrap();
        let out_dims = op.output_dims(dims);
        assert_eq!(out_dims, want_dims, "output dims of {dims:?}");
        let x = random(dims.iter().product(), 7);
        let input = upload(&mut plan, dims, &x);
        let res_data = random(out_dims.iter().product(), 11);
        let residual = with_residual.then(|| upload(&mut plan, out_dims, &res_data));
        let output = plan.tensor("out", out_dims).unwrap();
        op.record(&mut plan, "deconv", &input, &output, residual.as_ref(), relu).unwrap();
        let labels: Vec<String> = plan.labels().iter().map(|s| s.to_string()).collect();
        let got = run_and_read(&plan, &output);
        let want = reference(l, &x, dims, out_dims, with_residual.then_some(&res_data[..]), relu);
        if relu {
            assert!(want.iter().any(|&v| v == 0.0) && want.iter().any(|&v| v > 0.0), "the ReLU case should clip something");
        }
        assert_close(&got, &want, TOL, &format!("deconv {dims:?} -> {out_dims:?} residual {with_residual} relu {relu}"));
        Some(labels)
    }

    #[test]
    fn output_padding_one_all_dims() {
        // Even output sizes everywhere (the hourglass's first deconv, D 13 -> 26 style); no residual.
        let l = layer(4, 8, 3, 2, [1, 1, 1], 1);
        check(None, &l, [7, 4, 5, 6], false, false, [14, 8, 10, 12]);
    }

    #[test]
    fn output_padding_zero_in_depth() {
        // Odd depth (the second deconv, D 26 -> 51 style), odd H/W input sizes.
        let l = layer(6, 4, 3, 2, [0, 1, 1], 2);
        check(None, &l, [7, 6, 3, 5], false, false, [13, 4, 6, 10]);
    }

    #[test]
    fn several_tiles_and_channel_blocks() {
        // H > 8 and W > 16 input pixels (several tiles), 12 input channels (2 chunks, the last
        // partial), 36 output channels (2 blocks, the last partial), output_padding 0 in H.
        let l = layer(12, 36, 3, 2, [1, 0, 1], 3);
        check(None, &l, [3, 12, 10, 18], false, false, [6, 36, 19, 36]);
    }

    #[test]
    fn residual_and_relu() {
        // post = ReLU(BN(deconv(b)) + presqu)
        let l = layer(8, 8, 3, 2, [1, 1, 1], 4);
        check(None, &l, [7, 8, 4, 3], true, true, [14, 8, 8, 6]);
    }

    #[test]
    fn residual_without_relu() {
        // out = BN(deconv(post)) (+ cost0 added by the caller's block)
        let l = layer(8, 4, 3, 2, [0, 1, 1], 5);
        check(None, &l, [13, 8, 3, 4], true, false, [25, 4, 6, 8]);
    }

    #[test]
    fn relu_without_residual() {
        let l = layer(5, 6, 3, 2, [0, 1, 1], 6);
        check(None, &l, [4, 5, 4, 4], false, true, [7, 6, 8, 8]);
    }

    #[test]
    fn chunked_under_small_binding_limit() {
        // One output level is 8·12·12 floats = 4.5 KiB, the whole output 58 or 63 KiB: a 32 KiB
        // binding limit (the padded weights take 27 KiB) leaves room for 7 levels per chunk.
        for (padding, want_d) in [([1, 1, 1], 14), ([0, 1, 1], 13)] {
            let l = layer(8, 8, 3, 2, padding, 7);
            let Some(labels) = check(Some(32 << 10), &l, [7, 8, 6, 6], true, true, [want_d, 8, 12, 12]) else { return };
            assert!(labels.len() > 1, "expected several chunks, got {labels:?}");
            assert!(labels.iter().all(|s| s.starts_with("deconv levels ")), "{labels:?}");
        }
    }

    #[test]
    fn level_too_large_for_binding_is_an_error() {
        let Some(gpu) = gpu_with(Some(32 << 10)) else { return };
        let mut plan = Plan::new(gpu);
        let op = Deconv3d::new(&mut plan, &layer(8, 8, 3, 2, [1, 1, 1], 8)).unwrap();
        let dims = [2, 8, 16, 16];
        let input = plan.tensor("in", dims).unwrap();
        let output = plan.tensor("out", op.output_dims(dims)).unwrap();
        let err = op.record(&mut plan, "deconv", &input, &output, None, false).unwrap_err().to_string();
        assert!(err.contains("does not fit the device's storage binding limit"), "{err}");
        assert_eq!(plan.steps(), 0);
    }

    #[test]
    fn network_shapes() {
        // SPEC section 2: [13, 64, 32, 64] -> [26, 64, 64, 128] -> [51, 32, 128, 256] at 512 x 1024.
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu);
        let first = Deconv3d::new(&mut plan, &layer(64, 64, 3, 2, [1, 1, 1], 9)).unwrap();
        let second = Deconv3d::new(&mut plan, &layer(64, 32, 3, 2, [0, 1, 1], 10)).unwrap();
        assert_eq!((first.in_channels(), first.out_channels()), (64, 64));
        assert_eq!((second.in_channels(), second.out_channels()), (64, 32));
        assert_eq!(first.output_dims([13, 64, 32, 64]), [26, 64, 64, 128]);
        assert_eq!(second.output_dims([26, 64, 64, 128]), [51, 32, 128, 256]);
    }

    /// Timing of the hourglass's first deconvolution at 512 x 1024 (`cargo test ... -- --ignored`).
    #[test]
    #[ignore]
    fn bench_hourglass_deconv() {
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu.clone());
        let op = Deconv3d::new(&mut plan, &layer(64, 64, 3, 2, [1, 1, 1], 9)).unwrap();
        let dims = [13, 64, 32, 64];
        let input = upload(&mut plan, dims, &random(dims.iter().product(), 1));
        let output = plan.tensor("out", op.output_dims(dims)).unwrap();
        op.record(&mut plan, "deconv", &input, &output, None, true).unwrap();
        plan.submit().unwrap();
        gpu.wait("warm-up").unwrap();
        let start = std::time::Instant::now();
        plan.submit().unwrap();
        gpu.wait("bench").unwrap();
        let s = start.elapsed().as_secs_f64();
        let flop = output.len() as f64 * 64.0 * 27.0 / 8.0 * 2.0;
        eprintln!("deconv {dims:?} -> {:?} on {}: {:.1} ms, {:.2} GFLOP/s", output.dims, gpu.describe(), s * 1e3, flop / s / 1e9);
    }

    #[test]
    fn refuses_unsupported_layers() {
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu);
        let err = Deconv3d::new(&mut plan, &layer(4, 4, 3, 1, [0, 0, 0], 1)).err().expect("stride 1 refused").to_string();
        assert!(err.contains("stride 2") && err.contains("strides [1, 1, 1]"), "{err}");
        let err = Deconv3d::new(&mut plan, &layer(4, 4, 5, 2, [1, 1, 1], 1)).err().expect("5x5x5 refused").to_string();
        assert!(err.contains("kernel 3x3x3") && err.contains("kernel is [5, 5, 5]"), "{err}");
        let err = Deconv3d::new(&mut plan, &layer(4, 4, 3, 2, [2, 1, 1], 1)).err().expect("output_padding 2 refused").to_string();
        assert!(err.contains("output_padding [2, 1, 1]"), "{err}");
        let mut conv = layer(4, 4, 3, 2, [1, 1, 1], 1);
        conv.transposed = false;
        assert!(Deconv3d::new(&mut plan, &conv).is_err());
    }
}
