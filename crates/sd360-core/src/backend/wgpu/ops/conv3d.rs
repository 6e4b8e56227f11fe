//! 3x3x3 convolutions of the cost-volume aggregation (SPEC section 2): zero padding 1, stride 1 or 2
//! in all three dimensions, epilogue `[ReLU](conv + bias [+ residual])`, driving `shaders/conv3d.wgsl`.
//!
//! Volumes can be larger than one storage binding (the full model's first volumes are ~230 MB), so
//! every conv is recorded as one dispatch per chunk of output levels: D is outermost, so a chunk's
//! input levels (with their depth halo), output levels and residual levels are each one contiguous
//! range, bound on its own.
//!
//! Three tilings, picked in [`Conv3d::new`]: stride 1 (16 output channels per workgroup), stride 2
//! (32 per workgroup) and, for the heads' 1-channel conv, one channel per workgroup with a larger
//! pixel tile, so that padding 1 channel up to 16 does not waste 15/16 of the work.

use super::super::plan::{Binding, Plan};
use super::super::tensor::{GpuTensor, MapView};
use crate::error::{Error, Result};
use crate::model::weights::ConvLayer;
use std::sync::{Arc, Mutex};

const SHADER: &str = "conv3d";
/// Output channel counts up to this use the one-channel-per-workgroup tiling (stride 1 only).
const SMALL_COUT: usize = 4;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kernel {
    S1,
    S2,
    Co1,
}

impl Kernel {
    /// Output rows, columns and channels covered by one workgroup.
    fn tile(self) -> (usize, usize, usize) {
        match self {
            Kernel::S1 => (8, 16, 16),
            Kernel::S2 => (4, 16, 32),
            Kernel::Co1 => (16, 16, 1),
        }
    }

    /// Input channels staged per step; the weight layout pads the input channels to a multiple.
    fn ci_step(self) -> usize {
        match self {
            Kernel::S1 => 4,
            Kernel::S2 | Kernel::Co1 => 2,
        }
    }

    /// Weight taps per input channel in the layout (co1 pads 27 to 28 to keep vec4 rows).
    fn taps(self) -> usize {
        match self {
            Kernel::Co1 => 28,
            _ => 27,
        }
    }

    fn entry(self, residual: bool) -> &'static str {
        match (self, residual) {
            (Kernel::S1, false) => "conv_s1",
            (Kernel::S1, true) => "conv_s1_res",
            (Kernel::S2, false) => "conv_s2",
            (Kernel::S2, true) => "conv_s2_res",
            (Kernel::Co1, false) => "conv_co1",
            (Kernel::Co1, true) => "conv_co1_res",
        }
    }
}

/// The shader's uniform block (20 u32, see `Params` in conv3d.wgsl).
#[derive(Default, Clone, Copy)]
struct Params {
    in_d: u32,
    in_c: u32,
    in_h: u32,
    in_w: u32,
    out_d: u32,
    out_c: u32,
    out_h: u32,
    out_w: u32,
    in_base: u32,
    in_lvl0: u32,
    out_base: u32,
    out_lvl0: u32,
    aux_base: u32,
    w_cin: u32,
    cob: u32,
    relu: u32,
    top_c: u32,
    top_cpad: u32,
    w_shift: u32,
}

impl Params {
    fn words(&self) -> [u32; 20] {
        [
            self.in_d, self.in_c, self.in_h, self.in_w, self.out_d, self.out_c, self.out_h, self.out_w, self.in_base,
            self.in_lvl0, self.out_base, self.out_lvl0, self.aux_base, self.w_cin, self.cob, self.relu, self.top_c,
            self.top_cpad, self.w_shift, 0,
        ]
    }
}

fn u32_of(v: usize, what: &str) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::Invalid(format!("conv3d: {what} = {v} does not fit the kernel's 32-bit indices")))
}

/// Weights rearranged to `[co / block][ci padded to ci_pad][taps][block]`, zero where `value` has
/// no channel: the layout every entry point stages from (a block's vec4 rows are contiguous).
fn pack(cout: usize, block: usize, cin: usize, ci_pad: usize, taps: usize, value: impl Fn(usize, usize, usize) -> f32) -> Vec<f32> {
    let blocks = cout.div_ceil(block);
    let cpad = cin.next_multiple_of(ci_pad);
    let mut out = vec![0.0; blocks * cpad * taps * block];
    for b in 0..blocks {
        for ci in 0..cin {
            for t in 0..taps {
                for j in 0..block {
                    let o = b * block + j;
                    if o < cout {
                        out[((b * cpad + ci) * taps + t) * block + j] = value(o, ci, t);
                    }
                }
            }
        }
    }
    out
}

pub struct Conv3d {
    name: String,
    cin: usize,
    cout: usize,
    stride: usize,
    kernel: Kernel,
    /// ONNX layout `[O][I][27]`, kept for [`Conv3d::record_split`]'s rearrangement.
    raw: Vec<f32>,
    weights: Arc<wgpu::Buffer>,
    weights_len: usize,
    bias: Arc<wgpu::Buffer>,
    bias_len: usize,
    /// The split layout for a number of top channels, made on the first `record_split`.
    split: Mutex<Option<(usize, Arc<wgpu::Buffer>, usize)>>,
}

impl Conv3d {
    pub fn new(plan: &mut Plan, layer: &ConvLayer) -> Result<Self> {
        let name = &layer.name;
        let bad = |why: String| Err(Error::Invalid(format!("conv3d {name}: {why}")));
        if layer.transposed {
            return bad("is a transposed convolution (use deconv3d)".into());
        }
        let dims = &layer.weight.dims;
        if dims.len() != 5 {
            return bad(format!("weight has shape {dims:?}, not a 3D convolution kernel [O, I, kD, kH, kW]"));
        }
        if dims[2..] != [3, 3, 3] {
            return bad(format!("kernel {:?} is not supported (only 3x3x3)", &dims[2..]));
        }
        if layer.group != 1 {
            return bad(format!("group {} is not supported (only 1)", layer.group));
        }
        if layer.dilations.iter().any(|&d| d != 1) || !(layer.dilations.is_empty() || layer.dilations.len() == 3) {
            return bad(format!("dilations {:?} are not supported (only 1)", layer.dilations));
        }
        if layer.pads != [1; 6] {
            return bad(format!("pads {:?} are not supported (only 1 on every side)", layer.pads));
        }
        let stride = match layer.strides.as_slice() {
            [1, 1, 1] => 1,
            [2, 2, 2] => 2,
            s => return bad(format!("strides {s:?} are not supported (only 1,1,1 or 2,2,2)")),
        };
        let (cout, cin) = (dims[0], dims[1]);
        if cout == 0 || cin == 0 {
            return bad(format!("weight has shape {dims:?}"));
        }
        if layer.weight.data.len() != cout * cin * 27 {
            return bad(format!("weight holds {} values for shape {dims:?}", layer.weight.data.len()));
        }
        if layer.bias.len() != cout {
            return bad(format!("bias has {} values for {cout} output channels", layer.bias.len()));
        }
        let kernel = match stride {
            2 => Kernel::S2,
            _ if cout <= SMALL_COUT => Kernel::Co1,
            _ => Kernel::S1,
        };
        let raw = layer.weight.data.clone();
        let (_, _, block) = kernel.tile();
        let packed = pack(cout, block, cin, kernel.ci_step(), kernel.taps(), |o, ci, t| {
            if t < 27 { raw[(o * cin + ci) * 27 + t] } else { 0.0 }
        });
        let weights = plan.constant(&format!("{name} weights"), &packed)?;
        // 32 covers every tiling's channel block, the split's included.
        let mut bias = layer.bias.clone();
        bias.resize(cout.next_multiple_of(32), 0.0);
        let bias_buffer = plan.constant(&format!("{name} bias"), &bias)?;
        Ok(Self {
            name: name.clone(),
            cin,
            cout,
            stride,
            kernel,
            raw,
            weights,
            weights_len: packed.len(),
            bias: bias_buffer,
            bias_len: bias.len(),
            split: Mutex::new(None),
        })
    }

    pub fn in_channels(&self) -> usize {
        self.cin
    }

    pub fn out_channels(&self) -> usize {
        self.cout
    }

    pub fn stride(&self) -> usize {
        self.stride
    }

    /// `[D', C_out, H', W']` with `n' = (n + 2 - 3) / s + 1`.
    pub fn output_dims(&self, input: [usize; 4]) -> [usize; 4] {
        let o = |n: usize| (n + 2 - 3) / self.stride + 1;
        [o(input[0]), self.cout, o(input[2]), o(input[3])]
    }

    /// out = [ReLU](conv(input) + bias [+ residual])
    pub fn record(
        &self,
        plan: &mut Plan,
        label: &str,
        input: &GpuTensor,
        output: &GpuTensor,
        residual: Option<&GpuTensor>,
        relu: bool,
    ) -> Result<()> {
        let bad = |why: String| Err(Error::Invalid(format!("conv3d {label} ({}): {why}", self.name)));
        if input.dims[1] != self.cin || input.dims.contains(&0) {
            return bad(format!("input {:?} does not have {} channels", input.dims, self.cin));
        }
        let want = self.output_dims(input.dims);
        if output.dims != want {
            return bad(format!("output is {:?}, should be {want:?} for input {:?}", output.dims, input.dims));
        }
        if let Some(r) = residual {
            if r.dims != want {
                return bad(format!("residual is {:?}, should be {want:?}", r.dims));
            }
            if Arc::ptr_eq(&r.buffer, &output.buffer) {
                return bad("the residual may not be the output's buffer".into());
            }
        }
        if Arc::ptr_eq(&input.buffer, &output.buffer) {
            return bad("the output may not be the input's buffer".into());
        }
        self.check_weights(plan, label, self.weights_len)?;
        let (rows, cols, block) = self.kernel.tile();
        let blocks = self.cout.div_ceil(block);
        let chunks = self.chunks(plan, label, input.dims, want, blocks)?;
        let many = chunks.len() > 1;
        for (o0, o1) in chunks {
            let (lo, hi) = self.input_levels(o0, o1, input.dims[0]);
            let in_off = lo * input.level_len();
            let in_len = (hi - lo) * input.level_len();
            let out_off = o0 * output.level_len();
            let out_len = (o1 - o0) * output.level_len();
            let mut p = Params {
                in_d: u32_of(input.dims[0], "levels")?,
                in_c: u32_of(self.cin, "channels")?,
                in_h: u32_of(input.dims[2], "height")?,
                in_w: u32_of(input.dims[3], "width")?,
                out_d: u32_of(want[0], "levels")?,
                out_c: u32_of(self.cout, "channels")?,
                out_h: u32_of(want[2], "height")?,
                out_w: u32_of(want[3], "width")?,
                in_base: plan.storage_range(in_off, in_len)?.2,
                in_lvl0: lo as u32,
                out_base: plan.storage_range(out_off, out_len)?.2,
                out_lvl0: o0 as u32,
                w_cin: u32_of(self.cin.next_multiple_of(self.kernel.ci_step()), "channels")?,
                cob: blocks as u32,
                relu: relu as u32,
                ..Default::default()
            };
            if residual.is_some() {
                p.aux_base = plan.storage_range(out_off, out_len)?.2;
            }
            let words = p.words();
            let mut bindings = vec![
                Binding::Uniform(bytemuck::cast_slice(&words)),
                Binding::Storage { buffer: &input.buffer, offset: in_off, len: in_len },
                Binding::Storage { buffer: &self.weights, offset: 0, len: self.weights_len },
                Binding::Storage { buffer: &self.bias, offset: 0, len: self.bias_len },
                Binding::Storage { buffer: &output.buffer, offset: out_off, len: out_len },
            ];
            if let Some(r) = residual {
                bindings.push(Binding::Storage { buffer: &r.buffer, offset: out_off, len: out_len });
            }
            let grid = [want[3].div_ceil(cols) as u32, want[2].div_ceil(rows) as u32, ((o1 - o0) * blocks) as u32];
            let name = if many { format!("{label} levels {o0}..{o1}") } else { label.to_string() };
            plan.dispatch(&name, SHADER, self.kernel.entry(residual.is_some()), &bindings, grid)?;
        }
        Ok(())
    }

    /// The first aggregation conv applied to the learnable cost volume without storing it:
    /// input channels 0..Ct come from `top`, a 2D map `[Ct][H][W]` that is the same at every level,
    /// channels Ct..Ct+Cb from `shifted`, a volume `[D][Cb][H][W]`. The volume being convolved is
    /// concat(top, shifted level d) at each level d, zero-padded in D like any conv input (so at
    /// d = 0 and d = D-1 the out-of-range taps contribute nothing for BOTH halves). Stride 1.
    ///
    /// The first call uploads the weights rearranged for this Ct (kept for later calls).
    pub fn record_split(&self, plan: &mut Plan, label: &str, top: &MapView, shifted: &GpuTensor, output: &GpuTensor, relu: bool) -> Result<()> {
        let bad = |why: String| Err(Error::Invalid(format!("conv3d {label} ({}): {why}", self.name)));
        if self.stride != 1 {
            return bad("record_split needs a stride-1 convolution".into());
        }
        let [d, cb, h, w] = shifted.dims;
        let ct = top.channels;
        if ct + cb != self.cin || ct == 0 || cb == 0 {
            return bad(format!("top has {ct} channels and shifted {cb}; the layer takes {} (both parts non-empty)", self.cin));
        }
        if top.height() != h || top.width() != w || d == 0 || h == 0 || w == 0 {
            return bad(format!("top is {}x{} but the shifted volume is {:?}", top.height(), top.width(), shifted.dims));
        }
        let want = [d, self.cout, h, w];
        if output.dims != want {
            return bad(format!("output is {:?}, should be {want:?}", output.dims));
        }
        if Arc::ptr_eq(&output.buffer, &shifted.buffer) || Arc::ptr_eq(&output.buffer, &top.tensor.buffer) {
            return bad("the output may not share a buffer with an input".into());
        }
        let (weights, weights_len, w_shift) = self.split_weights(plan, ct)?;
        self.check_weights(plan, label, weights_len)?;
        if top.len() > plan.max_binding_floats() {
            return bad(format!("the top map ({} floats) exceeds the device's storage binding limit", top.len()));
        }
        let (rows, cols, block) = Kernel::S1.tile();
        let blocks = self.cout.div_ceil(block);
        let chunks = self.chunks(plan, label, shifted.dims, want, blocks)?;
        let many = chunks.len() > 1;
        for (o0, o1) in chunks {
            let (lo, hi) = self.input_levels(o0, o1, d);
            let in_off = lo * shifted.level_len();
            let in_len = (hi - lo) * shifted.level_len();
            let out_off = o0 * output.level_len();
            let out_len = (o1 - o0) * output.level_len();
            let p = Params {
                in_d: u32_of(d, "levels")?,
                in_c: u32_of(cb, "channels")?,
                in_h: u32_of(h, "height")?,
                in_w: u32_of(w, "width")?,
                out_d: u32_of(d, "levels")?,
                out_c: u32_of(self.cout, "channels")?,
                out_h: u32_of(h, "height")?,
                out_w: u32_of(w, "width")?,
                in_base: plan.storage_range(in_off, in_len)?.2,
                in_lvl0: lo as u32,
                out_base: plan.storage_range(out_off, out_len)?.2,
                out_lvl0: o0 as u32,
                aux_base: plan.storage_range(top.offset(), top.len())?.2,
                w_cin: u32_of(cb.next_multiple_of(4), "channels")?,
                cob: blocks as u32,
                relu: relu as u32,
                top_c: u32_of(ct, "channels")?,
                top_cpad: u32_of(ct.next_multiple_of(12), "channels")?,
                w_shift: u32_of(w_shift / 4, "weights")?,
            };
            let words = p.words();
            let bindings = [
                Binding::Uniform(bytemuck::cast_slice(&words)),
                Binding::Storage { buffer: &shifted.buffer, offset: in_off, len: in_len },
                Binding::Storage { buffer: &weights, offset: 0, len: weights_len },
                Binding::Storage { buffer: &self.bias, offset: 0, len: self.bias_len },
                Binding::Storage { buffer: &output.buffer, offset: out_off, len: out_len },
                Binding::Storage { buffer: &top.tensor.buffer, offset: top.offset(), len: top.len() },
            ];
            let grid = [w.div_ceil(cols) as u32, h.div_ceil(rows) as u32, ((o1 - o0) * blocks) as u32];
            let name = if many { format!("{label} levels {o0}..{o1}") } else { label.to_string() };
            plan.dispatch(&name, SHADER, "conv_split", &bindings, grid)?;
        }
        Ok(())
    }

    /// The split layout: for the top channels, the depth taps summed per case of which of them lie
    /// inside the volume (all, not below level 0, not above D-1, only the centre) as 2D kernels
    /// `[4][co/16][Ct pad 12][9][16]`; then the shifted channels `[co/16][Cb pad 4][27][16]`,
    /// starting at float `w_shift`.
    fn split_weights(&self, plan: &mut Plan, ct: usize) -> Result<(Arc<wgpu::Buffer>, usize, usize)> {
        let mut cached = self.split.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((c, buffer, len)) = cached.as_ref() {
            if *c == ct {
                let shift = 4 * self.cout.div_ceil(16) * ct.next_multiple_of(12) * 9 * 16;
                return Ok((buffer.clone(), *len, shift));
            }
        }
        let (cin, raw) = (self.cin, &self.raw);
        let cases: [&[usize]; 4] = [&[0, 1, 2], &[1, 2], &[0, 1], &[1]];
        let mut packed = Vec::new();
        for taps in cases {
            packed.extend(pack(self.cout, 16, ct, 12, 9, |o, ci, t| taps.iter().map(|kz| raw[(o * cin + ci) * 27 + kz * 9 + t]).sum()));
        }
        let shift = packed.len();
        packed.extend(pack(self.cout, 16, cin - ct, 4, 27, |o, ci, t| raw[(o * cin + ct + ci) * 27 + t]));
        let buffer = plan.constant(&format!("{} split weights", self.name), &packed)?;
        *cached = Some((ct, buffer.clone(), packed.len()));
        Ok((buffer, packed.len(), shift))
    }

    fn check_weights(&self, plan: &Plan, label: &str, len: usize) -> Result<()> {
        if len > plan.max_binding_floats() {
            return Err(Error::Invalid(format!(
                "conv3d {label} ({}): its weights ({len} floats) exceed the device's storage binding limit ({} floats)",
                self.name,
                plan.max_binding_floats()
            )));
        }
        Ok(())
    }

    /// Input levels `[lo, hi)` that output levels `[o0, o1)` read (their depth halo, clipped).
    fn input_levels(&self, o0: usize, o1: usize, in_d: usize) -> (usize, usize) {
        let s = self.stride;
        ((o0 * s).saturating_sub(1), ((o1 - 1) * s + 2).min(in_d))
    }

    /// Output level ranges, as few and as even as the binding limit and the grid allow.
    fn chunks(&self, plan: &Plan, label: &str, input: [usize; 4], output: [usize; 4], blocks: usize) -> Result<Vec<(usize, usize)>> {
        let max = plan.max_binding_floats();
        let in_level = input[1] * input[2] * input[3];
        let out_level = output[1] * output[2] * output[3];
        let (in_d, out_d, s) = (input[0], output[0], self.stride);
        let in_fit = max / in_level;
        let out_fit = max / out_level;
        let halo_one = in_d.min(3);
        if in_fit < halo_one || out_fit < 1 {
            return Err(Error::Invalid(format!(
                "conv3d {label} ({}): one output level needs {halo_one} input levels ({} floats) and {out_level} output floats, \
                 more than one storage binding holds on this device ({max} floats)",
                self.name,
                halo_one * in_level
            )));
        }
        // n output levels read at most (n - 1)·s + 3 input levels.
        let by_input = if in_fit >= in_d { out_d } else { (in_fit - 3) / s + 1 };
        let by_grid = plan.gpu.limits.max_compute_workgroups_per_dimension as usize / blocks;
        let n = out_d.min(by_input).min(out_fit).min(by_grid).max(1);
        let count = out_d.div_ceil(n);
        let size = out_d.div_ceil(count);
        Ok((0..count).map(|i| (i * size, ((i + 1) * size).min(out_d))).filter(|(a, b)| a < b).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{assert_close, gpu, gpu_with, random, run_and_read, upload};
    use super::*;
    use crate::model::weights::Tensor;
    use std::time::Instant;

    const TOL: f32 = 1e-4;

    fn layer(cin: usize, cout: usize, stride: usize, seed: u64) -> ConvLayer {
        // Scaled so sums stay O(1) and the relative tolerance is meaningful.
        let scale = 1.0 / (27.0 * cin as f32).sqrt();
        ConvLayer {
            name: format!("test{cin}x{cout}s{stride}"),
            transposed: false,
            weight: Tensor { dims: vec![cout, cin, 3, 3, 3], data: random(cout * cin * 27, seed).iter().map(|v| v * scale * 2.0).collect() },
            bias: random(cout, seed + 1),
            strides: vec![stride; 3],
            pads: vec![1; 6],
            dilations: vec![1; 3],
            output_padding: vec![0; 3],
            group: 1,
        }
    }

    /// Direct 3D convolution on the host.
    fn reference(x: &[f32], dims: [usize; 4], l: &ConvLayer, residual: Option<&[f32]>, relu: bool) -> Vec<f32> {
        let [d, c, h, w] = dims;
        let s = l.strides[0];
        let co = l.weight.dims[0];
        let o = |n: usize| (n - 1) / s + 1;
        let (od, oh, ow) = (o(d), o(h), o(w));
        let mut out = vec![0.0f32; od * co * oh * ow];
        for z in 0..od {
            for oc in 0..co {
                for y in 0..oh {
                    for xx in 0..ow {
                        let mut acc = l.bias[oc] as f64;
                        for ic in 0..c {
                            for kz in 0..3 {
                                let iz = (z * s + kz) as isize - 1;
                                if iz < 0 || iz >= d as isize {
                                    continue;
                                }
                                for ky in 0..3 {
                                    let iy = (y * s + ky) as isize - 1;
                                    if iy < 0 || iy >= h as isize {
                                        continue;
                                    }
                                    for kx in 0..3 {
                                        let ix = (xx * s + kx) as isize - 1;
                                        if ix < 0 || ix >= w as isize {
                                            continue;
                                        }
                                        let xv = x[((iz as usize * c + ic) * h + iy as usize) * w + ix as usize];
                                        let wv = l.weight.data[((oc * c + ic) * 3 + kz) * 9 + ky * 3 + kx];
                                        acc += (xv * wv) as f64;
                                    }
                                }
                            }
                        }
                        let i = ((z * co + oc) * oh + y) * ow + xx;
                        let mut v = acc as f32 + residual.map_or(0.0, |r| r[i]);
                        if relu {
                            v = v.max(0.0);
                        }
                        out[i] = v;
                    }
                }
            }
        }
        out
    }

    /// Runs `record` on random data and compares with the reference; returns the dispatch count.
    fn check(limit: Option<u64>, dims: [usize; 4], cout: usize, stride: usize, with_residual: bool, relu: bool, seed: u64) -> Option<usize> {
        let gpu = gpu_with(limit)?;
        let mut plan = Plan::new(gpu);
        let l = layer(dims[1], cout, stride, seed);
        let conv = Conv3d::new(&mut plan, &l).unwrap();
        let out_dims = conv.output_dims(dims);
        let x = random(dims.iter().product(), seed + 2);
        let r = random(out_dims.iter().product(), seed + 3);
        let input = upload(&mut plan, dims, &x);
        let res = with_residual.then(|| upload(&mut plan, out_dims, &r));
        let output = plan.tensor("out", out_dims).unwrap();
        conv.record(&mut plan, "conv", &input, &output, res.as_ref(), relu).unwrap();
        let got = run_and_read(&plan, &output);
        let want = reference(&x, dims, &l, with_residual.then_some(r.as_slice()), relu);
        let what = format!("conv {dims:?} -> {out_dims:?} stride {stride} residual {with_residual} relu {relu}");
        assert_close(&got, &want, TOL, &what);
        if relu {
            assert!(want.iter().any(|&v| v == 0.0) && want.iter().any(|&v| v > 0.0), "{what}: test data does not exercise the ReLU");
        }
        Some(plan.labels().len())
    }

    #[test]
    fn stride1_odd_sizes() {
        let t = Instant::now();
        check(None, [7, 6, 9, 11], 20, 1, false, false, 1);
        eprintln!("stride1_odd_sizes: {:?}", t.elapsed());
    }

    #[test]
    fn stride1_even_sizes_relu() {
        check(None, [8, 8, 10, 18], 16, 1, false, true, 2);
    }

    #[test]
    fn stride1_64_in() {
        check(None, [5, 64, 6, 8], 32, 1, false, true, 3);
    }

    #[test]
    fn stride1_residual_relu() {
        check(None, [7, 8, 9, 10], 8, 1, true, true, 4);
    }

    #[test]
    fn stride1_residual_no_relu() {
        check(None, [6, 4, 8, 12], 12, 1, true, false, 5);
    }

    #[test]
    fn stride2_odd_sizes() {
        check(None, [9, 5, 7, 11], 8, 2, false, false, 6);
    }

    #[test]
    fn stride2_even_sizes_residual_relu() {
        check(None, [8, 4, 10, 12], 40, 2, true, true, 7);
    }

    #[test]
    fn stride2_relu() {
        check(None, [7, 8, 12, 34], 16, 2, false, true, 8);
    }

    #[test]
    fn one_output_channel() {
        check(None, [7, 8, 9, 13], 1, 1, false, false, 9);
        check(None, [9, 6, 18, 20], 1, 1, true, false, 10);
    }

    #[test]
    fn few_output_channels_relu() {
        check(None, [5, 5, 7, 9], 3, 1, true, true, 11);
    }

    /// A binding limit of a few levels forces several dispatches; the result must not change.
    #[test]
    fn chunked_record() {
        let limit = Some(12 * 1024);
        // Levels of 4·12·12 floats (2304 bytes): at most 5 input levels per binding.
        let n = check(limit, [9, 4, 12, 12], 8, 1, true, true, 12).unwrap_or(2);
        assert!(n > 1, "stride 1: expected several chunks, got {n}");
        let n = check(Some(16 * 1024), [9, 4, 12, 12], 8, 2, false, false, 13).unwrap_or(2);
        assert!(n > 1, "stride 2: expected several chunks, got {n}");
        let n = check(limit, [10, 4, 12, 12], 1, 1, true, false, 14).unwrap_or(2);
        assert!(n > 1, "one channel: expected several chunks, got {n}");
    }

    #[test]
    fn limit_too_small_is_an_error() {
        let Some(gpu) = gpu_with(Some(8 * 1024)) else { return };
        let mut plan = Plan::new(gpu);
        let l = layer(4, 8, 1, 15);
        let conv = Conv3d::new(&mut plan, &l).unwrap();
        // One level is 4·16·16 floats = 4 KiB: three of them do not fit in 8 KiB.
        let input = plan.tensor("in", [5, 4, 16, 16]).unwrap();
        let output = plan.tensor("out", conv.output_dims(input.dims)).unwrap();
        let err = conv.record(&mut plan, "conv", &input, &output, None, false).unwrap_err().to_string();
        assert!(err.contains("one output level needs 3 input levels"), "{err}");
    }

    /// Runs `record_split` and compares with the reference conv on the explicit concatenation.
    fn check_split(limit: Option<u64>, d: usize, ct: usize, cb: usize, h: usize, w: usize, cout: usize, relu: bool, seed: u64) -> Option<usize> {
        let gpu = gpu_with(limit)?;
        let mut plan = Plan::new(gpu);
        let l = layer(ct + cb, cout, 1, seed);
        let conv = Conv3d::new(&mut plan, &l).unwrap();
        // The top map sits at a channel offset inside a larger map, as it does in the network.
        let extra = 3;
        let map = random((ct + extra) * h * w, seed + 2);
        let vol = random(d * cb * h * w, seed + 3);
        let map_t = upload(&mut plan, [1, ct + extra, h, w], &map);
        let top = map_t.channels_view(extra, ct);
        let shifted = upload(&mut plan, [d, cb, h, w], &vol);
        let output = plan.tensor("out", [d, cout, h, w]).unwrap();
        conv.record_split(&mut plan, "split", &top, &shifted, &output, relu).unwrap();
        let got = run_and_read(&plan, &output);
        let plane = h * w;
        let mut cat = Vec::with_capacity(d * (ct + cb) * plane);
        for z in 0..d {
            cat.extend_from_slice(&map[extra * plane..(extra + ct) * plane]);
            cat.extend_from_slice(&vol[z * cb * plane..(z + 1) * cb * plane]);
        }
        let want = reference(&cat, [d, ct + cb, h, w], &l, None, relu);
        assert_close(&got, &want, TOL, &format!("split D={d} Ct={ct} Cb={cb} {h}x{w} -> {cout}"));
        Some(plan.labels().len())
    }

    #[test]
    fn split_matches_concatenated_volume() {
        check_split(None, 7, 13, 6, 9, 11, 20, true, 16);
        check_split(None, 5, 4, 4, 8, 16, 8, false, 17);
    }

    #[test]
    fn split_one_and_two_levels() {
        check_split(None, 1, 5, 3, 6, 7, 8, false, 18);
        check_split(None, 2, 5, 3, 6, 7, 8, true, 19);
    }

    #[test]
    fn chunked_split() {
        // The split weights take 8640 floats; shifted levels of 4·16·20 floats, output levels of
        // 8·16·20: 3 output levels per binding.
        let n = check_split(Some(40 * 1024), 9, 4, 4, 16, 20, 8, true, 20).unwrap_or(2);
        assert!(n > 1, "expected several chunks, got {n}");
    }

    #[test]
    fn refuses_unsupported_layers() {
        let Some(gpu) = gpu() else { return };
        let mut plan = Plan::new(gpu);
        let mut l = layer(4, 8, 1, 21);
        l.weight = Tensor { dims: vec![8, 4, 5, 5, 5], data: vec![0.0; 8 * 4 * 125] };
        l.pads = vec![2; 6];
        let e = Conv3d::new(&mut plan, &l).err().expect("5x5x5 accepted").to_string();
        assert!(e.contains("kernel [5, 5, 5] is not supported"), "{e}");

        let mut l = layer(4, 8, 1, 22);
        l.dilations = vec![2; 3];
        let e = Conv3d::new(&mut plan, &l).err().expect("dilation accepted").to_string();
        assert!(e.contains("dilations [2, 2, 2] are not supported"), "{e}");

        let mut l = layer(4, 8, 1, 23);
        l.strides = vec![1, 2, 2];
        let e = Conv3d::new(&mut plan, &l).err().expect("unequal strides accepted").to_string();
        assert!(e.contains("strides [1, 2, 2]"), "{e}");

        let mut l = layer(4, 8, 1, 24);
        l.pads = vec![0; 6];
        let e = Conv3d::new(&mut plan, &l).err().expect("pad 0 accepted").to_string();
        assert!(e.contains("pads"), "{e}");

        let mut l = layer(4, 8, 1, 25);
        l.group = 2;
        l.weight.dims[1] = 2;
        l.weight.data.truncate(8 * 2 * 27);
        let e = Conv3d::new(&mut plan, &l).err().expect("group 2 accepted").to_string();
        assert!(e.contains("group 2"), "{e}");

        let mut l = layer(4, 8, 1, 26);
        l.transposed = true;
        assert!(Conv3d::new(&mut plan, &l).is_err());

        // record_split on a stride-2 layer, and mismatched channel counts.
        let conv = Conv3d::new(&mut plan, &layer(4, 8, 2, 27)).unwrap();
        let map = plan.tensor("map", [1, 2, 6, 6]).unwrap();
        let vol = plan.tensor("vol", [3, 2, 6, 6]).unwrap();
        let out = plan.tensor("out", [3, 8, 6, 6]).unwrap();
        let e = conv.record_split(&mut plan, "s", &map.map(), &vol, &out, false).unwrap_err().to_string();
        assert!(e.contains("stride-1"), "{e}");
        let conv = Conv3d::new(&mut plan, &layer(5, 8, 1, 28)).unwrap();
        let e = conv.record_split(&mut plan, "s", &map.map(), &vol, &out, false).unwrap_err().to_string();
        assert!(e.contains("the layer takes 5"), "{e}");
    }

    /// Throughput of the main tilings (not a check): `cargo test ... conv3d::tests::throughput -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn throughput() {
        let Some(gpu) = gpu() else { return };
        let (d, h, w) = (13, 32, 64);
        for (cin, cout, stride) in [(32, 32, 1), (32, 64, 2), (64, 64, 1), (32, 1, 1)] {
            let mut plan = Plan::new(gpu.clone());
            let conv = Conv3d::new(&mut plan, &layer(cin, cout, stride, 30)).unwrap();
            let input = plan.tensor("in", [d, cin, h, w]).unwrap();
            let out_dims = conv.output_dims(input.dims);
            let output = plan.tensor("out", out_dims).unwrap();
            conv.record(&mut plan, "conv", &input, &output, None, true).unwrap();
            plan.submit().unwrap();
            plan.gpu.wait("warm-up").unwrap();
            let runs = 3;
            let t = Instant::now();
            for _ in 0..runs {
                plan.submit().unwrap();
            }
            plan.gpu.wait("timing").unwrap();
            let secs = t.elapsed().as_secs_f64() / runs as f64;
            let flop = 2.0 * 27.0 * (cin * out_dims.iter().product::<usize>()) as f64;
            eprintln!("{cin}->{cout} stride {stride} {:?}: {:.2} ms, {:.2} GFLOP/s on {}", out_dims, secs * 1e3, flop / secs / 1e9, gpu.describe());
        }
    }
}
