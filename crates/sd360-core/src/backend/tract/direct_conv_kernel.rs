//! The inner loops of [`super::direct_conv`]: a convolution (2-D or 3-D, any kernel, pads,
//! dilation and stride, the stride along rows 1 or 2) computed straight from the unpadded
//! input, one output row at a time.
//!
//! Why not tract's own convolution: tract copies every input into a zero-padded tensor (a fifth
//! of a CPU run at 256x512, single-threaded, and the largest tensors alive), then gathers it
//! through per-position offset tables (243 MB of them for the 3-D network at 512x1024), and its
//! matrix product scales to 1.5x on two threads. Here a tap that falls outside the volume is a
//! masked-off lane or a skipped row, nothing is copied, and rows are independent tasks.
//!
//! Tiles, one output row (d, h) each (one output channel on AVX2: three rows, see
//! `single_channel`), as wide as the registers allow:
//! - AVX-512: 48 columns (three 16-lane vectors) by 8 output channels, 24 accumulators of 32
//!   registers. Per input value and tap: 3 (masked) loads, 8 broadcast weights, 24 FMAs.
//! - AVX2: 24 columns (three 8-lane vectors) by 4 output channels, 12 accumulators of 16
//!   registers (3 inputs and a weight fill the rest); an 8-channel block is two passes, the
//!   second skipped when its channels do not exist.
//!   Per input value and tap: 3 loads, 4 broadcasts, 12 FMAs. With stride 2 along rows the
//!   row's input rows are first copied with even and odd columns apart (`DirectConv::apart`),
//!   so the loads stay plain loads.
//!
//! Which one runs is [`Isa`], chosen when the graph is rewritten (`DirectConv::with_isa`).

/// Output channels computed together (a last, partial block computes zeros it does not store).
pub const CO_BLOCK: usize = 8;
/// Most (depth, height) taps a kernel may have (one row list per output row lives on the stack).
pub const MAX_PLANE_TAPS: usize = 64;
/// Widest kernel along the row (one set of lane masks per column tap).
pub const MAX_ROW_TAPS: usize = 16;
/// Output columns per AVX-512 tile: three vectors of 16.
const TILE: usize = 48;
/// Output columns per AVX2 tile: three vectors of 8.
const TILE_AVX2: usize = 24;
/// Output channels per AVX2 pass (half a block).
const CO_AVX2: usize = CO_BLOCK / 2;

use super::isa::Isa;

mod single_channel;

/// A convolution with its weights repacked for the kernel, and the per-channel epilogue
/// `relu?((acc + bias) * scale + shift)` (bias from the convolution, scale and shift from a
/// BatchNormalization folded into it; 0, 1 and 0 when there is none).
#[derive(Debug, Clone, PartialEq)]
pub struct DirectConv {
    pub c_in: usize,
    pub c_out: usize,
    /// Kernel extent along (depth, height, width); a 2-D convolution has depth 1.
    pub kernel: [usize; 3],
    pub pad_begin: [usize; 3],
    pub pad_end: [usize; 3],
    pub dilation: [usize; 3],
    /// Any along depth and height; 1 or 2 along rows (2: on AVX-512 each vector is the even lanes
    /// of two, on AVX2 the row reads a copy with its columns apart, see `apart`).
    pub stride: [usize; 3],
    pub relu: bool,
    /// `[ceil(c_out / 8)][c_in][kd][kh][kw][8]`: the 8 weights one input value meets are
    /// adjacent (zeros past `c_out`).
    packed: Vec<f32>,
    bias: Vec<f32>,
    scale: Vec<f32>,
    shift: Vec<f32>,
    /// The instruction set the rows run on.
    isa: Isa,
}

/// Where the convolution's output lands in the destination tensor `[c_out][dims]`: output
/// (d, h, w) goes to `offset + step * (d, h, w)`, and is dropped past `dims`. Dense is offset 0,
/// step 1; step 2 with offset 0 or 1 puts one parity of a transposed convolution's result in
/// place ([`DirectDeconv`] itself goes through a row buffer, see its `run`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Place {
    pub dims: [usize; 3],
    pub offset: [usize; 3],
    pub step: [usize; 3],
}

impl Place {
    pub fn dense(dims: [usize; 3]) -> Self {
        Self { dims, offset: [0; 3], step: [1; 3] }
    }
}

/// Input and output extents (depth, height, width) of one image, and the output's placement.
#[derive(Debug, Clone, Copy)]
struct Dims {
    input: [usize; 3],
    output: [usize; 3],
    place: Place,
}

impl DirectConv {
    /// `weight` is `[c_out][c_in][kd][kh][kw]` (ONNX order); `bias`, `scale`, `shift` have
    /// `c_out` values each.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        weight: &[f32],
        c_out: usize,
        c_in: usize,
        kernel: [usize; 3],
        pad_begin: [usize; 3],
        pad_end: [usize; 3],
        dilation: [usize; 3],
        bias: Vec<f32>,
        scale: Vec<f32>,
        shift: Vec<f32>,
        relu: bool,
    ) -> Result<Self, String> {
        let taps: usize = kernel.iter().product();
        if c_out == 0 || c_in == 0 {
            return Err(format!("{c_in} input and {c_out} output channels"));
        }
        if kernel.contains(&0) || dilation.contains(&0) {
            return Err(format!("kernel {kernel:?}, dilation {dilation:?}"));
        }
        if kernel[0] * kernel[1] > MAX_PLANE_TAPS || kernel[2] > MAX_ROW_TAPS {
            return Err(format!("kernel {kernel:?} is larger than the kernel handles"));
        }
        if weight.len() != c_out * c_in * taps {
            return Err(format!("{} weights for a {c_out}x{c_in}x{kernel:?} kernel", weight.len()));
        }
        if [&bias, &scale, &shift].iter().any(|v| v.len() != c_out) {
            return Err(format!("bias/scale/shift need {c_out} values"));
        }
        let mut packed = vec![0.0; c_out.div_ceil(CO_BLOCK) * CO_BLOCK * c_in * taps];
        for co in 0..c_out {
            for ci in 0..c_in {
                for t in 0..taps {
                    let (block, lane) = (co / CO_BLOCK, co % CO_BLOCK);
                    packed[((block * c_in + ci) * taps + t) * CO_BLOCK + lane] = weight[(co * c_in + ci) * taps + t];
                }
            }
        }
        Ok(Self { c_in, c_out, kernel, pad_begin, pad_end, dilation, stride: [1; 3], relu, packed, bias, scale, shift, isa: Isa::detect() })
    }

    /// The same convolution on instruction set `isa` (the best this CPU has by default).
    pub fn with_isa(mut self, isa: Isa) -> Result<Self, String> {
        self.isa = isa.require()?;
        Ok(self)
    }

    /// The same convolution with strides `stride`.
    pub fn strided(mut self, stride: [usize; 3]) -> Result<Self, String> {
        if stride.contains(&0) || stride[2] > 2 {
            return Err(format!("stride {stride:?} (1 or 2 along rows)"));
        }
        self.stride = stride;
        Ok(self)
    }

    /// Output extents for an input of `input` (depth, height, width); `None` when the kernel does
    /// not fit.
    pub fn output_dims(&self, input: [usize; 3]) -> Option<[usize; 3]> {
        let mut out = [0; 3];
        for a in 0..3 {
            let span = self.dilation[a] * (self.kernel[a] - 1) + 1;
            out[a] = (input[a] + self.pad_begin[a] + self.pad_end[a]).checked_sub(span)? / self.stride[a] + 1;
        }
        Some(out)
    }

    /// Multiply-adds of one image.
    pub fn macs(&self, input: [usize; 3]) -> usize {
        let out = self.output_dims(input).unwrap_or([0; 3]);
        out.iter().product::<usize>() * self.c_out * self.c_in * self.kernel.iter().product::<usize>()
    }

    /// Convolves one image: `x` is `[c_in][input]`, `y` is `[c_out][output]`. Rows go to `pool`'s
    /// threads when there is one.
    pub fn run(&self, x: &[f32], input: [usize; 3], y: &mut [f32], pool: Option<&rayon::ThreadPool>) -> Result<(), String> {
        let output = self.output_dims(input).ok_or_else(|| format!("input {input:?} is smaller than kernel {:?}", self.kernel))?;
        self.run_placed(x, input, y, Place::dense(output), pool)
    }

    /// [`Self::run`] into the cells of `y` (`[c_out][place.dims]`) that `place` names; the others
    /// keep their values.
    pub fn run_placed(&self, x: &[f32], input: [usize; 3], y: &mut [f32], place: Place, pool: Option<&rayon::ThreadPool>) -> Result<(), String> {
        let output = self.output_dims(input).ok_or_else(|| format!("input {input:?} is smaller than kernel {:?}", self.kernel))?;
        if x.len() != self.c_in * input.iter().product::<usize>() || y.len() != self.c_out * place.dims.iter().product::<usize>() {
            return Err(format!("buffers of {} and {} values for {input:?} -> {:?}", x.len(), y.len(), place.dims));
        }
        if place.step.contains(&0) || place.step[2] > 2 {
            return Err(format!("output steps {:?} (1 or 2 along rows)", place.step));
        }
        let dims = Dims { input, output, place };
        let out = SharedOut(y.as_mut_ptr());
        // one output channel: groups of rows (see `single_channel`)
        let groups = self.row_groups().then(|| output[1].div_ceil(single_channel::ROWS));
        let rows = output[0] * groups.unwrap_or(output[1]);
        // SAFETY: each task writes the cells of its own output rows only (all channels of one
        // (d, h), or of a group of them), so no two tasks write the same element, and `y`
        // outlives the scope.
        let row = |r: usize| unsafe {
            match groups {
                Some(g) => self.row_group(x, dims, r / g, (r % g) * single_channel::ROWS, out.get()),
                None => self.row(x, dims, r / output[1], r % output[1], out.get()),
            }
        };
        each_task(pool, rows, row);
        Ok(())
    }

    /// Output rows `oh0 ..` of plane `od` as one group ([`Self::row_groups`]).
    unsafe fn row_group(&self, x: &[f32], dims: Dims, od: usize, oh0: usize, y: *mut f32) {
        // SAFETY: `row_groups` holds only on AVX2, which `with_isa` checked the CPU runs
        #[cfg(target_arch = "x86_64")]
        unsafe {
            self.rows3_avx2(x.as_ptr(), dims, od, oh0, y)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("row groups run on AVX2 only")
    }

    /// One output row (all channels) at depth `od`, height `oh`.
    unsafe fn row(&self, x: &[f32], dims: Dims, od: usize, oh: usize, y: *mut f32) {
        let Some(dest) = dims.dest_row(od, oh) else { return };
        unsafe { self.row_to(x, dims, od, oh, y.wrapping_add(dest)) }
    }

    /// Output row (`od`, `oh`) into `y`, which points at the row's first cell in channel 0 of a
    /// destination laid out as `dims.place` says (channels `dims.channel_out()` apart).
    unsafe fn row_to(&self, x: &[f32], dims: Dims, od: usize, oh: usize, y: *mut f32) {
        // (kernel plane tap kz * kh + ky, offset of its input row in a channel): taps that fall
        // outside the volume in depth or height add zeros and are skipped
        let mut taps = [(0usize, 0usize); MAX_PLANE_TAPS];
        let mut n = 0;
        let [id, ih, iw] = dims.input;
        for kz in 0..self.kernel[0] {
            let Some(iz) = (od * self.stride[0] + kz * self.dilation[0]).checked_sub(self.pad_begin[0]).filter(|&z| z < id) else { continue };
            for ky in 0..self.kernel[1] {
                let Some(iy) = (oh * self.stride[1] + ky * self.dilation[1]).checked_sub(self.pad_begin[1]).filter(|&v| v < ih) else { continue };
                taps[n] = (kz * self.kernel[1] + ky, (iz * ih + iy) * iw);
                n += 1;
            }
        }
        let taps = &taps[..n];
        // SAFETY: `with_isa` checked that the CPU runs `self.isa`
        #[cfg(target_arch = "x86_64")]
        match (self.isa, self.stride[2]) {
            (Isa::Avx512, 1) => return unsafe { self.row_avx512::<1>(x.as_ptr(), dims, taps, y) },
            (Isa::Avx512, _) => return unsafe { self.row_avx512::<2>(x.as_ptr(), dims, taps, y) },
            (Isa::Avx2, 1) => return unsafe { self.row_avx2(Source::input(self, x.as_ptr(), dims.input, taps), dims, y) },
            (Isa::Avx2, _) => {
                return ROWS_APART.with(|rows| {
                    let mut rows = rows.borrow_mut();
                    let mut apart_taps = [(0usize, 0usize); MAX_PLANE_TAPS];
                    let src = unsafe { self.apart(x, dims.input, taps, &mut rows, &mut apart_taps) };
                    unsafe { self.row_avx2(src, dims, y) }
                })
            }
            (Isa::Portable, _) => {}
        }
        unsafe { self.row_portable(x, dims, taps, y) }
    }

    /// Stride 2 along rows on AVX2: copies the input rows of one output row's taps (all input
    /// channels) into `rows` with their even and odd columns apart, so that every column tap
    /// reads consecutive values of one half. Reading every other column straight from the input
    /// took two loads and two shuffles per vector, redone for every pass of 4 output channels;
    /// the copy is one pass over rows each output row reads.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn apart<'a>(&self, x: &[f32], input: [usize; 3], taps: &[(usize, usize)], rows: &'a mut Vec<f32>, apart_taps: &'a mut [(usize, usize); MAX_PLANE_TAPS]) -> Source<'a> {
        let [id, ih, iw] = input;
        // a row: the even columns, then the odd ones from `half`
        let half = iw.div_ceil(2);
        let (n, chan) = (taps.len(), taps.len() * 2 * half);
        // the tests fill it with NaN: a lane read past a half's columns then shows
        if cfg!(test) {
            rows.clear();
            rows.resize(self.c_in * chan, f32::NAN);
        } else {
            rows.resize(self.c_in * chan, 0.0);
        }
        for ci in 0..self.c_in {
            let xc = &x[ci * id * ih * iw..][..id * ih * iw];
            for (j, &(_, roff)) in taps.iter().enumerate() {
                let (even, odd) = rows[ci * chan + j * 2 * half..][..2 * half].split_at_mut(half);
                unsafe { split_columns(&xc[roff..roff + iw], even, odd) };
            }
        }
        for (j, &(t, _)) in taps.iter().enumerate() {
            apart_taps[j] = (t, j * 2 * half);
        }
        let mut cols = ColumnTaps { base: [0; MAX_ROW_TAPS], shift: [0; MAX_ROW_TAPS], limit: [0; MAX_ROW_TAPS] };
        for kx in 0..self.kernel[2] {
            // output column o reads input column 2 o + s: column o + floor(s / 2) of half s mod 2
            let s = (kx * self.dilation[2]) as isize - self.pad_begin[2] as isize;
            let parity = s.rem_euclid(2) as usize;
            cols.base[kx] = parity * half;
            cols.shift[kx] = s.div_euclid(2);
            cols.limit[kx] = if parity == 0 { half } else { iw / 2 };
        }
        Source { x: rows.as_ptr(), chan, taps: &apart_taps[..n], cols, prefetch: false }
    }

    /// The same sums in plain loops, for CPUs without vectors we wrote for (and the tests'
    /// second opinion).
    /// `y` points at the destination row's first cell in channel 0.
    unsafe fn row_portable(&self, x: &[f32], dims: Dims, taps: &[(usize, usize)], y: *mut f32) {
        let [id, ih, iw] = dims.input;
        let own = dims.output[2];
        let kw = self.kernel[2];
        let ktaps: usize = self.kernel.iter().product();
        let mut acc = vec![0.0f32; own];
        for co in 0..self.c_out {
            acc.fill(0.0);
            let (block, lane) = (co / CO_BLOCK, co % CO_BLOCK);
            for ci in 0..self.c_in {
                let xc = &x[ci * id * ih * iw..][..id * ih * iw];
                for &(t, roff) in taps {
                    let xr = &xc[roff..roff + iw];
                    for kx in 0..kw {
                        let wv = self.packed[((block * self.c_in + ci) * ktaps + t * kw + kx) * CO_BLOCK + lane];
                        let shift = (kx * self.dilation[2]) as isize - self.pad_begin[2] as isize;
                        for (ow, a) in acc.iter_mut().enumerate() {
                            let ix = (ow * self.stride[2]) as isize + shift;
                            if (0..iw as isize).contains(&ix) {
                                *a += xr[ix as usize] * wv;
                            }
                        }
                    }
                }
            }
            let channel = co * dims.channel_out();
            for (ow, a) in acc.iter().enumerate().take(dims.columns()) {
                unsafe { *y.add(channel + ow * dims.place.step[2]) = self.epilogue(co, *a) };
            }
        }
    }

    fn epilogue(&self, co: usize, acc: f32) -> f32 {
        let v = (acc + self.bias[co]) * self.scale[co] + self.shift[co];
        if self.relu { v.max(0.0) } else { v }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn row_avx512<const STRIDE: usize>(&self, x: *const f32, dims: Dims, taps: &[(usize, usize)], y: *mut f32) {
        use std::arch::x86_64::*;
        let [id, ih, iw] = dims.input;
        // columns computed (the kernel's output) and stored (those that land inside the destination)
        let (own, stored) = (dims.output[2], dims.columns());
        let kw = self.kernel[2];
        let ktaps: usize = self.kernel.iter().product();
        let chan_in = id * ih * iw;
        let chan_out = dims.channel_out();
        let step = dims.place.step[2];
        let every_other = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        // lanes [lo, hi) of a 16-lane vector whose first element sits at `start` (may be negative)
        let lanes = |start: isize, limit: usize| -> __mmask16 {
            let (lo, hi) = lane_range(start, limit, 16);
            (((1u32 << hi) - 1) & !((1u32 << lo) - 1)) as __mmask16
        };
        let mut w0 = 0;
        while w0 < own {
            let compute = [0, 1, 2].map(|v| lanes((w0 + 16 * v) as isize, own));
            let store = [0, 1, 2].map(|v| lanes((w0 + 16 * v) as isize, stored));
            // input column of the tile's first output, per column tap, and the lanes of the
            // (3 or 6) vectors of input that are inside the row
            let mut start = [0isize; MAX_ROW_TAPS];
            let mut load = [[0 as __mmask16; 6]; MAX_ROW_TAPS];
            for kx in 0..kw {
                start[kx] = (w0 * STRIDE) as isize + (kx * self.dilation[2]) as isize - self.pad_begin[2] as isize;
                for u in 0..3 * STRIDE {
                    load[kx][u] = lanes(start[kx] + 16 * u as isize, iw);
                    if STRIDE == 1 {
                        load[kx][u] &= compute[u]; // only where the output column exists
                    }
                }
            }
            let window = row_window(start[0], (TILE * STRIDE + (kw - 1) * self.dilation[2]) as isize, iw);
            // 3 vectors of input for column tap `kx` of row `xr`; masked-off lanes are never
            // read, so the address may lie outside
            let inputs = |xr: *const f32, kx: usize| -> [__m512; 3] {
                let p = xr.wrapping_offset(start[kx]);
                let m = &load[kx];
                if STRIDE == 1 {
                    [0, 1, 2].map(|u| unsafe { _mm512_maskz_loadu_ps(m[u], p.wrapping_add(16 * u)) })
                } else {
                    // the even lanes of 32 consecutive values: 16 outputs 2 apart
                    [0, 1, 2].map(|u| unsafe {
                        let lo = _mm512_maskz_loadu_ps(m[2 * u], p.wrapping_add(32 * u));
                        let hi = _mm512_maskz_loadu_ps(m[2 * u + 1], p.wrapping_add(32 * u + 16));
                        _mm512_permutex2var_ps(lo, every_other, hi)
                    })
                }
            };
            for block in 0..self.c_out.div_ceil(CO_BLOCK) {
                // The epilogue reads the accumulators back from memory: indexing `acc` by a
                // channel the loop may skip would keep all 24 in memory instead of registers,
                // spilled around every column-tap loop (half the speed).
                let mut tile = [0.0f32; 3 * CO_BLOCK * 16];
                let wb = self.packed.as_ptr().add(block * self.c_in * ktaps * CO_BLOCK);
                if self.c_out == 1 {
                    // The classifier ends: one channel, so one FMA per load instead of 8 of which
                    // 7 fill absent channels (such a layer took as long as a 32-channel one);
                    // even and odd input channels in separate sums for 6 chains of FMAs.
                    let mut acc = [[_mm512_setzero_ps(); 3]; 2];
                    for ci in 0..self.c_in {
                        prefetch_rows(x, ci + 1, self.c_in, chan_in, taps, window);
                        let (xc, wc) = (x.add(ci * chan_in), wb.add(ci * ktaps * CO_BLOCK));
                        let sums = &mut acc[ci & 1];
                        for &(t, roff) in taps {
                            for kx in 0..kw {
                                let xs = inputs(xc.add(roff), kx);
                                let wv = _mm512_set1_ps(*wc.add((t * kw + kx) * CO_BLOCK));
                                for v in 0..3 {
                                    sums[v] = _mm512_fmadd_ps(xs[v], wv, sums[v]);
                                }
                            }
                        }
                    }
                    for v in 0..3 {
                        _mm512_storeu_ps(tile.as_mut_ptr().add(v * 16), _mm512_add_ps(acc[0][v], acc[1][v]));
                    }
                } else {
                    let mut acc = [[_mm512_setzero_ps(); CO_BLOCK]; 3];
                    for ci in 0..self.c_in {
                        prefetch_rows(x, ci + 1, self.c_in, chan_in, taps, window);
                        let xc = x.add(ci * chan_in);
                        let wc = wb.add(ci * ktaps * CO_BLOCK);
                        for &(t, roff) in taps {
                            let xr = xc.add(roff);
                            for kx in 0..kw {
                                let [x0, x1, x2] = inputs(xr, kx);
                                let wp = wc.add((t * kw + kx) * CO_BLOCK);
                                for c in 0..CO_BLOCK {
                                    let wv = _mm512_set1_ps(*wp.add(c));
                                    acc[0][c] = _mm512_fmadd_ps(x0, wv, acc[0][c]);
                                    acc[1][c] = _mm512_fmadd_ps(x1, wv, acc[1][c]);
                                    acc[2][c] = _mm512_fmadd_ps(x2, wv, acc[2][c]);
                                }
                            }
                        }
                    }
                    for v in 0..3 {
                        for c in 0..CO_BLOCK {
                            _mm512_storeu_ps(tile.as_mut_ptr().add((c * 3 + v) * 16), acc[v][c]);
                        }
                    }
                }
                for c in 0..CO_BLOCK.min(self.c_out - block * CO_BLOCK) {
                    let co = block * CO_BLOCK + c;
                    let (b, s, t) = (_mm512_set1_ps(self.bias[co]), _mm512_set1_ps(self.scale[co]), _mm512_set1_ps(self.shift[co]));
                    let out = y.wrapping_add(co * chan_out);
                    for v in 0..3 {
                        let sum = _mm512_loadu_ps(tile.as_ptr().add((c * 3 + v) * 16));
                        let mut r = _mm512_fmadd_ps(_mm512_add_ps(sum, b), s, t);
                        if self.relu {
                            r = _mm512_max_ps(r, _mm512_setzero_ps());
                        }
                        let at = out.wrapping_add((w0 + 16 * v) * step);
                        if step == 1 {
                            _mm512_mask_storeu_ps(at, store[v], r);
                        } else {
                            _mm512_mask_i32scatter_ps::<4>(at.cast(), store[v], every_other, r);
                        }
                    }
                }
            }
            w0 += TILE;
        }
    }

    /// [`Self::row_avx512`] on AVX2: 24 columns by 4 channels per pass (see the module's notes).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn row_avx2(&self, src: Source, dims: Dims, y: *mut f32) {
        use std::arch::x86_64::*;
        let Source { x, chan: chan_in, taps, cols, prefetch } = src;
        let (own, stored) = (dims.output[2], dims.columns());
        let kw = self.kernel[2];
        let ktaps: usize = self.kernel.iter().product();
        let chan_out = dims.channel_out();
        let step = dims.place.step[2];
        let mut w0 = 0;
        while w0 < own {
            let loads = TileLoads::new(&cols, kw, w0);
            let window = if prefetch { row_window(loads.start[0], (TILE_AVX2 + (kw - 1) * self.dilation[2]) as isize, cols.limit[0]) } else { (0, 0) };
            for block in 0..self.c_out.div_ceil(CO_BLOCK) {
                let wb = self.packed.as_ptr().add(block * self.c_in * ktaps * CO_BLOCK);
                let channels = CO_BLOCK.min(self.c_out - block * CO_BLOCK);
                for pass in 0..channels.div_ceil(CO_AVX2) {
                    // through memory, as in the AVX-512 tile (keeps the accumulators in registers)
                    let mut tile = [0.0f32; 3 * CO_AVX2 * 8];
                    if self.c_out == 1 {
                        // one channel: one FMA per load, as in the AVX-512 tile
                        let mut acc = [[_mm256_setzero_ps(); 3]; 2];
                        for ci in 0..self.c_in {
                            prefetch_rows(x, ci + 1, self.c_in, chan_in, taps, window);
                            let (xc, wc) = (x.add(ci * chan_in), wb.add(ci * ktaps * CO_BLOCK));
                            let sums = &mut acc[ci & 1];
                            for &(t, roff) in taps {
                                for kx in 0..kw {
                                    let xs = loads.vectors(xc.add(roff), kx);
                                    let wv = _mm256_broadcast_ss(&*wc.add((t * kw + kx) * CO_BLOCK));
                                    for v in 0..3 {
                                        sums[v] = _mm256_fmadd_ps(xs[v], wv, sums[v]);
                                    }
                                }
                            }
                        }
                        for v in 0..3 {
                            _mm256_storeu_ps(tile.as_mut_ptr().add(v * 8), _mm256_add_ps(acc[0][v], acc[1][v]));
                        }
                    } else {
                        let mut acc = [[_mm256_setzero_ps(); CO_AVX2]; 3];
                        for ci in 0..self.c_in {
                            prefetch_rows(x, ci + 1, self.c_in, chan_in, taps, window);
                            let xc = x.add(ci * chan_in);
                            let wc = wb.add(ci * ktaps * CO_BLOCK + pass * CO_AVX2);
                            for &(t, roff) in taps {
                                let xr = xc.add(roff);
                                for kx in 0..kw {
                                    let [x0, x1, x2] = loads.vectors(xr, kx);
                                    let wp = wc.add((t * kw + kx) * CO_BLOCK);
                                    for c in 0..CO_AVX2 {
                                        let wv = _mm256_broadcast_ss(&*wp.add(c));
                                        acc[0][c] = _mm256_fmadd_ps(x0, wv, acc[0][c]);
                                        acc[1][c] = _mm256_fmadd_ps(x1, wv, acc[1][c]);
                                        acc[2][c] = _mm256_fmadd_ps(x2, wv, acc[2][c]);
                                    }
                                }
                            }
                        }
                        for v in 0..3 {
                            for c in 0..CO_AVX2 {
                                _mm256_storeu_ps(tile.as_mut_ptr().add((c * 3 + v) * 8), acc[v][c]);
                            }
                        }
                    }
                    for c in 0..CO_AVX2.min(channels - pass * CO_AVX2) {
                        let co = block * CO_BLOCK + pass * CO_AVX2 + c;
                        let out = y.wrapping_add(co * chan_out);
                        for v in 0..3 {
                            let first = w0 + 8 * v;
                            if first >= stored {
                                break;
                            }
                            let sum = _mm256_loadu_ps(tile.as_ptr().add((c * 3 + v) * 8));
                            self.store_avx2(co, sum, out.add(first * step), (stored - first).min(8), step);
                        }
                    }
                }
            }
            w0 += TILE_AVX2;
        }
    }
}

impl DirectConv {
    /// `relu?((sum + bias) * scale + shift)` of channel `co` into the first `n` of its 8 lanes'
    /// cells from `at`, `step` apart.
    #[cfg(target_arch = "x86_64")]
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn store_avx2(&self, co: usize, sum: std::arch::x86_64::__m256, at: *mut f32, n: usize, step: usize) {
        use std::arch::x86_64::*;
        let (b, s, t) = (_mm256_set1_ps(self.bias[co]), _mm256_set1_ps(self.scale[co]), _mm256_set1_ps(self.shift[co]));
        let mut r = _mm256_fmadd_ps(_mm256_add_ps(sum, b), s, t);
        if self.relu {
            r = _mm256_max_ps(r, _mm256_setzero_ps());
        }
        unsafe {
            if step == 1 && n == 8 {
                _mm256_storeu_ps(at, r);
            } else if step == 1 {
                _mm256_maskstore_ps(at, lane_mask_avx2(0, n), r);
            } else {
                // no scatter in AVX2
                let mut lanes = [0.0f32; 8];
                _mm256_storeu_ps(lanes.as_mut_ptr(), r);
                for (i, &value) in lanes.iter().enumerate().take(n) {
                    *at.add(i * step) = value;
                }
            }
        }
    }
}

/// A stride-2, 3x3x3, pad-1 transposed convolution as eight convolutions, one per parity of the
/// output coordinates (1 tap on an even, 2 on an odd position per axis: out[2m] = x[m]·w1,
/// out[2m+1] = x[m]·w2 + x[m+1]·w0), the two column parities of each output row interleaved as
/// the row is written: no multiplications by inserted zeros, no padded copy.
#[derive(Debug, Clone, PartialEq)]
pub struct DirectDeconv {
    pub c_in: usize,
    pub c_out: usize,
    pub output_padding: [usize; 3],
    /// By parity `4 pd + 2 ph + pw`.
    parts: Vec<DirectConv>,
}

impl DirectDeconv {
    /// `weight` is `[c_in][c_out][3][3][3]` (ONNX `ConvTranspose` order).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        weight: &[f32],
        c_in: usize,
        c_out: usize,
        output_padding: [usize; 3],
        bias: Vec<f32>,
        scale: Vec<f32>,
        shift: Vec<f32>,
        relu: bool,
    ) -> Result<Self, String> {
        if weight.len() != c_in * c_out * 27 || output_padding.iter().any(|&p| p > 1) {
            return Err(format!("{} weights for {c_in}->{c_out}, output padding {output_padding:?}", weight.len()));
        }
        let mut parts = Vec::with_capacity(8);
        for parity in 0..8 {
            let odd = [parity >> 2, (parity >> 1) & 1, parity & 1];
            let (k, kernel) = parity_kernel(weight, c_in, c_out, parity);
            // x[m + 1] is past the end at the last m: a zero, as a pad at the end
            parts.push(DirectConv::new(&k, c_out, c_in, kernel, [0; 3], odd, [1; 3], bias.clone(), scale.clone(), shift.clone(), relu)?);
        }
        Ok(Self { c_in, c_out, output_padding, parts })
    }

    /// The same on instruction set `isa` (see [`DirectConv::with_isa`]).
    pub fn with_isa(self, isa: Isa) -> Result<Self, String> {
        let parts = self.parts.into_iter().map(|p| p.with_isa(isa)).collect::<Result<_, _>>()?;
        Ok(Self { parts, ..self })
    }

    /// 2L - 1 + output padding per axis.
    pub fn output_dims(&self, input: [usize; 3]) -> Option<[usize; 3]> {
        input.iter().all(|&l| l > 0).then(|| [0, 1, 2].map(|a| 2 * input[a] - 1 + self.output_padding[a]))
    }

    pub fn macs(&self, input: [usize; 3]) -> usize {
        self.parts.iter().map(|p| p.macs(input)).sum()
    }

    /// `x` is `[c_in][input]`, `y` is `[c_out][output_dims(input)]`; every cell is written.
    ///
    /// The two column parities of one (depth, row) parity run together, row by row: each row's
    /// even and odd cells go to a row buffer first and then out interleaved, so every output row
    /// is written once, in order. Written in place by each part (every other cell), each cache
    /// line of the output was fetched twice, and AVX2 stored every cell on its own.
    pub fn run(&self, x: &[f32], input: [usize; 3], y: &mut [f32], pool: Option<&rayon::ThreadPool>) -> Result<(), String> {
        let dims = self.output_dims(input).ok_or_else(|| format!("empty input {input:?}"))?;
        if x.len() != self.c_in * input.iter().product::<usize>() || y.len() != self.c_out * dims.iter().product::<usize>() {
            return Err(format!("buffers of {} and {} values for {input:?} -> {dims:?}", x.len(), y.len()));
        }
        let [d, h, w] = dims;
        for pair in 0..4 {
            let (pd, ph) = (pair >> 1, pair & 1);
            let (even, odd) = (&self.parts[2 * pair], &self.parts[2 * pair + 1]);
            // both parts have the same extents: 1 or 2 taps along depth and height, and as many
            // output columns as the input has (2 taps along rows with a pad at the end)
            let own = even.output_dims(input).ok_or_else(|| format!("input {input:?}"))?;
            debug_assert_eq!(Some(own), odd.output_dims(input));
            let rows: Vec<(usize, usize)> = (0..own[0]).flat_map(|od| (0..own[1]).map(move |oh| (od, oh))).filter(|&(od, oh)| 2 * od + pd < d && 2 * oh + ph < h).collect();
            // a row buffer: the even part's row of every channel, then the odd part's
            let staged = Dims { input, output: own, place: Place { dims: [1, 1, own[2]], offset: [0; 3], step: [1; 3] } };
            let out = SharedOut(y.as_mut_ptr());
            let row = |r: usize| {
                let (od, oh) = rows[r];
                STAGED.with(|buffer| {
                    let mut buffer = buffer.borrow_mut();
                    buffer.resize(2 * self.c_out * own[2], 0.0);
                    let (a, b) = buffer.split_at_mut(self.c_out * own[2]);
                    // SAFETY: the buffers hold `c_out` rows of `own[2]` cells each, as `staged`
                    // says; `with_isa` checked the CPU runs the parts' instruction set
                    unsafe {
                        even.row_to(x, staged, od, oh, a.as_mut_ptr());
                        odd.row_to(x, staged, od, oh, b.as_mut_ptr());
                    }
                    let start = ((2 * od + pd) * h + 2 * oh + ph) * w;
                    for (co, (a, b)) in a.chunks_exact(own[2]).zip(b.chunks_exact(own[2])).enumerate() {
                        // SAFETY: each task writes its own output row (of every channel), inside `y`
                        let dest = unsafe { std::slice::from_raw_parts_mut(out.get().add(co * d * h * w + start), w) };
                        interleave(a, b, dest);
                    }
                })
            };
            each_task(pool, rows.len(), row);
        }
        Ok(())
    }
}

thread_local! {
    /// [`DirectDeconv::run`]'s row buffers, kept per thread between rows and runs.
    static STAGED: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// `dest[2 m] = even[m]`, `dest[2 m + 1] = odd[m]`, as far as `dest` goes.
fn interleave(even: &[f32], odd: &[f32], dest: &mut [f32]) {
    let pairs = dest.len() / 2;
    for ((cell, &e), &o) in dest.chunks_exact_mut(2).zip(&even[..pairs]).zip(&odd[..pairs]) {
        cell[0] = e;
        cell[1] = o;
    }
    if dest.len() % 2 == 1 {
        dest[2 * pairs] = even[pairs];
    }
}

/// The convolution kernel `[c_out][c_in][kd][kh][kw]` that computes parity `4 pd + 2 ph + pw`
/// of a stride-2, 3x3x3, pad-1 transposed convolution (`weight` `[c_in][c_out][3][3][3]`), and
/// its extents: per axis 1 tap on an even position, 2 on an odd one, in the order of the inputs
/// x[m], x[m + 1] they multiply (out[2m] = x[m]·w1; out[2m+1] = x[m]·w2 + x[m+1]·w0).
pub fn parity_kernel(weight: &[f32], c_in: usize, c_out: usize, parity: usize) -> (Vec<f32>, [usize; 3]) {
    let taps = |odd: usize| -> &'static [usize] { if odd == 1 { &[2, 0] } else { &[1] } };
    let [td, th, tw] = [parity >> 2, (parity >> 1) & 1, parity & 1].map(taps);
    let mut k = Vec::with_capacity(c_out * c_in * td.len() * th.len() * tw.len());
    for co in 0..c_out {
        for ci in 0..c_in {
            for &a in td {
                for &b in th {
                    for &e in tw {
                        k.push(weight[(((ci * c_out + co) * 3 + a) * 3 + b) * 3 + e]);
                    }
                }
            }
        }
    }
    (k, [td.len(), th.len(), tw.len()])
}

impl Dims {
    /// Offset in the destination of output row (od, oh)'s first cell (channel 0), `None` when
    /// the row lands outside it.
    fn dest_row(&self, od: usize, oh: usize) -> Option<usize> {
        let p = &self.place;
        let d = p.offset[0] + p.step[0] * od;
        let h = p.offset[1] + p.step[1] * oh;
        (d < p.dims[0] && h < p.dims[1]).then(|| (d * p.dims[1] + h) * p.dims[2] + p.offset[2])
    }

    /// Output columns that land inside the destination row.
    fn columns(&self) -> usize {
        let p = &self.place;
        p.dims[2].saturating_sub(p.offset[2]).div_ceil(p.step[2]).min(self.output[2])
    }

    fn channel_out(&self) -> usize {
        self.place.dims.iter().product()
    }
}

/// `task(i)` for `i` in `0..n`, on `pool`'s threads when it has more than one.
pub(super) fn each_task(pool: Option<&rayon::ThreadPool>, n: usize, task: impl Fn(usize) + Sync + Send) {
    use rayon::prelude::*;
    match pool {
        Some(pool) if pool.current_num_threads() > 1 => pool.install(|| (0..n).into_par_iter().for_each(task)),
        _ => (0..n).for_each(task),
    }
}

/// The output pointer, shared by the row tasks (each writes its own rows; Winograd's tasks their
/// own tiles, the phases' tasks their own planes).
#[derive(Clone, Copy)]
pub(super) struct SharedOut(pub(super) *mut f32);
// SAFETY: see `DirectConv::run_placed`, `DirectDeconv::run` and `Winograd::run`: tasks write
// disjoint elements.
unsafe impl Send for SharedOut {}
unsafe impl Sync for SharedOut {}
impl SharedOut {
    pub(super) fn get(self) -> *mut f32 {
        self.0
    }
}

/// The input rows one output row reads, as the AVX2 row kernel takes them: `x` with channels
/// `chan` apart, the (plane tap, row offset) of each row of taps, and where each column tap reads.
#[derive(Clone, Copy)]
struct Source<'a> {
    x: *const f32,
    chan: usize,
    taps: &'a [(usize, usize)],
    cols: ColumnTaps,
    /// Whether to fetch the next channel's rows ahead (not for a copy just written).
    prefetch: bool,
}

/// Per column tap `kx`: output column `o` reads column `o + shift` of the row of `limit` columns
/// that starts `base` values into each tap's row.
#[derive(Clone, Copy)]
struct ColumnTaps {
    base: [usize; MAX_ROW_TAPS],
    shift: [isize; MAX_ROW_TAPS],
    limit: [usize; MAX_ROW_TAPS],
}

impl<'a> Source<'a> {
    /// The input itself (stride 1 along rows).
    fn input(conv: &DirectConv, x: *const f32, input: [usize; 3], taps: &'a [(usize, usize)]) -> Self {
        let mut cols = ColumnTaps { base: [0; MAX_ROW_TAPS], shift: [0; MAX_ROW_TAPS], limit: [input[2]; MAX_ROW_TAPS] };
        for kx in 0..conv.kernel[2] {
            cols.shift[kx] = (kx * conv.dilation[2]) as isize - conv.pad_begin[2] as isize;
        }
        Source { x, chan: input.iter().product(), taps, cols, prefetch: true }
    }
}

/// Where a tile of [`TILE_AVX2`] output columns from `w0` reads each column tap `kx`: the first
/// input column (the row's base plus a column), and per vector the lanes inside the row (all: a
/// plain load; some: a masked one).
#[cfg(target_arch = "x86_64")]
struct TileLoads {
    start: [isize; MAX_ROW_TAPS],
    mask: [[std::arch::x86_64::__m256i; 3]; MAX_ROW_TAPS],
    full: [[bool; 3]; MAX_ROW_TAPS],
}

#[cfg(target_arch = "x86_64")]
impl TileLoads {
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn new(cols: &ColumnTaps, kw: usize, w0: usize) -> Self {
        let mut tile = TileLoads { start: [0; MAX_ROW_TAPS], mask: [[std::arch::x86_64::_mm256_setzero_si256(); 3]; MAX_ROW_TAPS], full: [[false; 3]; MAX_ROW_TAPS] };
        for kx in 0..kw {
            let col = w0 as isize + cols.shift[kx];
            tile.start[kx] = cols.base[kx] as isize + col;
            for u in 0..3 {
                let (lo, hi) = lane_range(col + 8 * u as isize, cols.limit[kx], 8);
                tile.mask[kx][u] = unsafe { lane_mask_avx2(lo, hi) };
                tile.full[kx][u] = lo == 0 && hi == 8;
            }
        }
        tile
    }

    /// The three input vectors of column tap `kx` of the tap row `row` (zeros outside the row).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn vectors(&self, row: *const f32, kx: usize) -> [std::arch::x86_64::__m256; 3] {
        use std::arch::x86_64::*;
        let p = row.wrapping_offset(self.start[kx]);
        // masked-off lanes are never read, so the address may lie outside
        std::array::from_fn(|u| unsafe { if self.full[kx][u] { _mm256_loadu_ps(p.wrapping_add(8 * u)) } else { _mm256_maskload_ps(p.wrapping_add(8 * u), self.mask[kx][u]) } })
    }
}

thread_local! {
    /// [`DirectConv::apart`]'s copies, kept per thread between rows and runs.
    static ROWS_APART: std::cell::RefCell<Vec<f32>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// `even[i] = row[2 i]`, `odd[i] = row[2 i + 1]` (`even` holds `ceil(len / 2)`, `odd` at least
/// `len / 2`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn split_columns(row: &[f32], even: &mut [f32], odd: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = row.len();
    assert!(even.len() >= n.div_ceil(2) && odd.len() >= n / 2);
    let mut i = 0;
    while 2 * i + 16 <= n {
        unsafe {
            let (a, b) = (_mm256_loadu_ps(row.as_ptr().add(2 * i)), _mm256_loadu_ps(row.as_ptr().add(2 * i + 8)));
            // a0 a2 b0 b2 | a4 a6 b4 b6, then the 64-bit pairs in order (odd: a1 a3 ...)
            let order = |v: __m256| _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(v)));
            _mm256_storeu_ps(even.as_mut_ptr().add(i), order(_mm256_shuffle_ps::<0b10_00_10_00>(a, b)));
            _mm256_storeu_ps(odd.as_mut_ptr().add(i), order(_mm256_shuffle_ps::<0b11_01_11_01>(a, b)));
        }
        i += 8;
    }
    for c in 2 * i..n {
        if c % 2 == 0 { even[c / 2] = row[c] } else { odd[c / 2] = row[c] }
    }
}

/// The columns `[start, start + len)` of a row of `limit`, clipped to the row.
fn row_window(start: isize, len: isize, limit: usize) -> (usize, usize) {
    (start.clamp(0, limit as isize) as usize, (start + len).clamp(0, limit as isize) as usize)
}

/// Asks the cache for the tile's input rows (`window`: their columns) of channel `ci`, one
/// channel ahead of the sums: the rows of one output row's taps lie a plane or a row apart in
/// each channel, too many streams for the hardware prefetchers, and without this the kernel
/// waited on its loads (a 32 -> 1 layer at 512x1024: 55 % of its time on one load).
#[inline(always)]
fn prefetch_rows(x: *const f32, ci: usize, c_in: usize, chan_in: usize, taps: &[(usize, usize)], (first, last): (usize, usize)) {
    if ci >= c_in {
        return;
    }
    let xc = x.wrapping_add(ci * chan_in);
    for &(_, roff) in taps {
        prefetch_columns(xc.wrapping_add(roff), first, last);
    }
}

/// Asks the cache for columns `[first, last)` of `row` (every cache line of them); a hint only,
/// nothing on CPUs other than x86-64.
#[inline(always)]
pub(super) fn prefetch_columns(row: *const f32, first: usize, last: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        if first >= last {
            return;
        }
        for col in (first..last).step_by(16) {
            // SAFETY: a hint; the callers' columns lie inside the row
            unsafe { _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(col).cast()) };
        }
        unsafe { _mm_prefetch::<_MM_HINT_T0>(row.wrapping_add(last - 1).cast()) };
    }
}

/// Lanes `[lo, hi)` of a `width`-lane vector whose first element sits at column `start` (may be
/// negative) of a row of `limit` columns.
pub(super) fn lane_range(start: isize, limit: usize, width: isize) -> (usize, usize) {
    let lo = (-start).clamp(0, width);
    let hi = (limit as isize - start).clamp(0, width);
    if hi <= lo { (0, 0) } else { (lo as usize, hi as usize) }
}

/// An AVX2 `maskload`/`maskstore` mask of lanes `[lo, hi)` (sign bit set).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lane_mask_avx2(lo: usize, hi: usize) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::*;
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let above = _mm256_cmpgt_epi32(lane, _mm256_set1_epi32(lo as i32 - 1));
    let below = _mm256_cmpgt_epi32(_mm256_set1_epi32(hi as i32), lane);
    _mm256_and_si256(above, below)
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// A textbook convolution, index by index, as the reference.
    fn naive(conv: &Naive, x: &[f32], input: [usize; 3]) -> Vec<f32> {
        let [id, ih, iw] = input;
        let out = conv.op.output_dims(input).unwrap();
        let [kd, kh, kw] = conv.op.kernel;
        let mut y = vec![0.0; conv.op.c_out * out.iter().product::<usize>()];
        for co in 0..conv.op.c_out {
            for z in 0..out[0] {
                for r in 0..out[1] {
                    for c in 0..out[2] {
                        let mut s = 0.0f64;
                        for ci in 0..conv.op.c_in {
                            for a in 0..kd {
                                for b in 0..kh {
                                    for e in 0..kw {
                                        let st = conv.op.stride;
                                        let iz = (z * st[0] + a * conv.op.dilation[0]) as isize - conv.op.pad_begin[0] as isize;
                                        let iy = (r * st[1] + b * conv.op.dilation[1]) as isize - conv.op.pad_begin[1] as isize;
                                        let ix = (c * st[2] + e * conv.op.dilation[2]) as isize - conv.op.pad_begin[2] as isize;
                                        if iz < 0 || iy < 0 || ix < 0 || iz >= id as isize || iy >= ih as isize || ix >= iw as isize {
                                            continue;
                                        }
                                        let xv = x[((ci * id + iz as usize) * ih + iy as usize) * iw + ix as usize];
                                        let wv = conv.weight[(((co * conv.op.c_in + ci) * kd + a) * kh + b) * kw + e];
                                        s += (xv * wv) as f64;
                                    }
                                }
                            }
                        }
                        y[((co * out[0] + z) * out[1] + r) * out[2] + c] = conv.op.epilogue(co, s as f32);
                    }
                }
            }
        }
        y
    }

    struct Naive {
        op: DirectConv,
        weight: Vec<f32>,
    }

    /// Deterministic values in [-1, 1).
    pub(in super::super) fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E3779B97F4A7C15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 23) as f32 - 1.0
            })
            .collect()
    }

    fn case(c_in: usize, c_out: usize, kernel: [usize; 3], pb: [usize; 3], pe: [usize; 3], dil: [usize; 3], relu: bool, seed: u64) -> Naive {
        let taps: usize = kernel.iter().product();
        let weight = values(c_out * c_in * taps, seed);
        let bias = values(c_out, seed + 1);
        let scale = values(c_out, seed + 2).iter().map(|v| v + 1.5).collect();
        let shift = values(c_out, seed + 3);
        let op = DirectConv::new(&weight, c_out, c_in, kernel, pb, pe, dil, bias, scale, shift, relu).unwrap();
        Naive { op, weight }
    }

    /// Runs `conv` on a seeded input with rows over two threads, on instruction set `isa`, into
    /// `place` (dense when `None`), and returns the largest error relative
    /// to the output's scale; cells `place` does not name must keep their sentinel.
    fn worst_error(conv: &Naive, input: [usize; 3], seed: u64, isa: Isa, place: Option<Place>) -> f32 {
        let x = values(conv.op.c_in * input.iter().product::<usize>(), seed);
        let out = conv.op.output_dims(input).unwrap();
        let dense = naive(conv, &x, input);
        let place = place.unwrap_or(Place::dense(out));
        let [pd, ph, pw] = place.dims;
        let mut want = vec![-7.0f32; conv.op.c_out * pd * ph * pw];
        for co in 0..conv.op.c_out {
            for z in 0..out[0] {
                for r in 0..out[1] {
                    for c in 0..out[2] {
                        let at = [0, 1, 2].map(|a| place.offset[a] + place.step[a] * [z, r, c][a]);
                        if at[0] < pd && at[1] < ph && at[2] < pw {
                            want[((co * pd + at[0]) * ph + at[1]) * pw + at[2]] = dense[((co * out[0] + z) * out[1] + r) * out[2] + c];
                        }
                    }
                }
            }
        }
        let mut got = vec![-7.0f32; want.len()];
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        conv.op.clone().with_isa(isa).unwrap().run_placed(&x, input, &mut got, place, Some(&pool)).unwrap();
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        want.iter().zip(&got).map(|(w, g)| (w - g).abs() / scale).fold(0.0, |m: f32, e| if e.is_nan() || m.is_nan() { f32::NAN } else { m.max(e) })
    }

    fn strided(mut conv: Naive, stride: [usize; 3]) -> Naive {
        conv.op = conv.op.strided(stride).unwrap();
        conv
    }

    #[test]
    fn matches_a_textbook_convolution() {
        // (what it exercises, conv, input): widths below, at and across the 48-column tile and
        // the 16-lane vectors, taps off every edge, dilation, uneven pads, ReLU on and off
        let cases = [
            ("3-D 3x3x3 pad 1", case(5, 8, [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], true, 1), [4, 5, 50]),
            ("3-D narrow rows", case(3, 16, [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], false, 2), [3, 4, 7]),
            ("2-D dilation 2", case(4, 8, [1, 3, 3], [0, 2, 2], [0, 2, 2], [1, 2, 2], true, 3), [1, 9, 97]),
            ("2-D 7x1, no pad", case(2, 8, [1, 7, 1], [0, 0, 0], [0, 0, 0], [1, 1, 1], false, 4), [1, 12, 33]),
            ("3-D 2x1x2 uneven pads", case(6, 8, [2, 1, 2], [0, 0, 1], [1, 0, 0], [1, 1, 1], false, 5), [5, 3, 48]),
            ("2-D 1x1", case(16, 24, [1, 1, 1], [0, 0, 0], [0, 0, 0], [1, 1, 1], true, 6), [1, 3, 17]),
            ("3-D, 1 output channel", case(4, 1, [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], false, 8), [3, 4, 20]),
            ("2-D, 1 output channel, stride 2, across tiles", strided(case(5, 1, [1, 3, 3], [0, 1, 1], [0, 1, 1], [1, 1, 1], true, 16), [1, 2, 2]), [1, 5, 131]),
            ("2-D, 12 output channels", case(3, 12, [1, 3, 3], [0, 1, 1], [0, 1, 1], [1, 1, 1], true, 9), [1, 6, 40]),
            ("3-D stride 2", strided(case(4, 16, [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], true, 12), [2, 2, 2]), [5, 6, 99]),
            ("2-D stride 2, odd sizes", strided(case(3, 8, [1, 3, 3], [0, 1, 1], [0, 1, 1], [1, 1, 1], false, 13), [1, 2, 2]), [1, 7, 37]),
            ("2-D 1x1 stride 2", strided(case(5, 8, [1, 1, 1], [0, 0, 0], [0, 0, 0], [1, 1, 1], false, 14), [1, 2, 2]), [1, 4, 10]),
            ("2-D stride 2, dilation 2", strided(case(3, 8, [1, 3, 3], [0, 2, 2], [0, 2, 2], [1, 2, 2], true, 17), [1, 2, 2]), [1, 9, 53]),
            ("3-D stride 2, uneven row pads", strided(case(3, 8, [3, 3, 3], [1, 1, 0], [1, 1, 2], [1, 1, 1], false, 18), [2, 2, 2]), [3, 4, 45]),
            ("2-D stride 2, dilation 2, pad 1 (odd column taps)", strided(case(3, 8, [1, 3, 3], [0, 1, 1], [0, 1, 1], [1, 2, 2], true, 19), [1, 2, 2]), [1, 7, 51]),
            ("3-D stride 2, pads 2, across tiles", strided(case(4, 12, [3, 3, 3], [1, 1, 2], [1, 1, 2], [1, 1, 1], false, 20), [2, 2, 2]), [3, 4, 107]),
            ("3-D stride 3x1x1", strided(case(2, 8, [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], false, 15), [3, 1, 1]), [7, 3, 20]),
            // one output channel in groups of 3 rows (AVX2): a last group of 1 or 2 rows, input
            // rows off either edge, one row in all
            ("3-D, 1 output channel, groups and a rest, across tiles", case(6, 1, [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], true, 21), [4, 8, 53]),
            ("2-D, 1 output channel, uneven row pads", case(3, 1, [1, 3, 3], [0, 2, 1], [0, 0, 1], [1, 1, 1], false, 22), [1, 7, 30]),
            ("3-D, 1 output channel, dilated in depth and along rows", case(2, 1, [3, 3, 3], [2, 1, 2], [2, 1, 2], [2, 1, 2], false, 23), [5, 5, 41]),
            ("2-D, 1 output channel, 3x5 kernel, one row", case(3, 1, [1, 3, 5], [0, 1, 2], [0, 1, 2], [1, 1, 1], true, 24), [1, 1, 26]),
            ("3-D, 1 output channel, stride 2 in depth", strided(case(2, 1, [3, 3, 3], [1, 1, 1], [1, 1, 1], [1, 1, 1], true, 25), [2, 1, 1]), [5, 5, 30]),
            ("2-D, 1 output channel, 3x7 kernel", case(3, 1, [1, 3, 7], [0, 1, 3], [0, 1, 3], [1, 1, 1], false, 27), [1, 5, 45]),
            // and the one-channel cases the row groups leave to the row kernel
            ("2-D, 1 output channel, 7x1 kernel", case(2, 1, [1, 7, 1], [0, 3, 0], [0, 3, 0], [1, 1, 1], false, 28), [1, 9, 30]),
            ("2-D, 1 output channel, dilated along height", case(2, 1, [1, 3, 3], [0, 2, 1], [0, 2, 1], [1, 2, 1], true, 29), [1, 8, 30]),
            ("2-D, 1 output channel, stride 2 along rows only", strided(case(2, 1, [1, 3, 3], [0, 1, 1], [0, 1, 1], [1, 1, 1], false, 30), [1, 1, 2]), [1, 7, 61]),
        ];
        for (what, conv, input) in &cases {
            for isa in Isa::supported() {
                let e = worst_error(conv, *input, 7, isa, None);
                // float sums in a different order: a few ulps of the output's scale
                assert!(e < 1e-5, "{what}: relative error {e} ({isa})");
            }
        }
        eprintln!("direct convolution checked on: {:?}", Isa::supported());
    }

    #[cfg(target_arch = "x86_64")]
    #[test]
    fn splits_a_row_into_even_and_odd_columns() {
        if !Isa::Avx2.runs_here() {
            return;
        }
        for n in 0..=40usize {
            let row: Vec<f32> = (0..n).map(|i| i as f32).collect();
            let (mut even, mut odd) = (vec![f32::NAN; n.div_ceil(2)], vec![f32::NAN; n / 2]);
            unsafe { split_columns(&row, &mut even, &mut odd) };
            let want_even: Vec<f32> = row.iter().copied().step_by(2).collect();
            let want_odd: Vec<f32> = row.iter().copied().skip(1).step_by(2).collect();
            assert_eq!((even, odd), (want_even, want_odd), "a row of {n}");
        }
    }

    #[test]
    fn places_its_output_on_every_other_cell() {
        // a transposed convolution's parity part: step 2, offset 0 or 1, the last cells past the
        // destination dropped (odd extents), the cells in between left alone
        // (and one output channel in groups of rows, which no transposed convolution has)
        for conv in [case(5, 9, [2, 1, 2], [0, 0, 0], [1, 0, 1], [1, 1, 1], true, 10), case(5, 1, [2, 3, 2], [0, 1, 0], [1, 1, 1], [1, 1, 1], true, 26)] {
            let input = [3, 4, 21];
            for (offset, dims) in [([1, 0, 1], [6, 7, 42]), ([0, 1, 0], [5, 8, 41]), ([0, 0, 0], [6, 8, 42])] {
                let place = Place { dims, offset, step: [2, 2, 2] };
                for isa in Isa::supported() {
                    let e = worst_error(&conv, input, 11, isa, Some(place));
                    assert!(e < 1e-5, "{place:?}: relative error {e} ({isa})");
                }
            }
        }
    }

    /// out[o] = sum over i, k with o = 2 i - 1 + k of x[i] w[k] (stride 2, pad 1), per axis.
    fn naive_deconv(x: &[f32], w: &[f32], c_in: usize, c_out: usize, input: [usize; 3], out: [usize; 3]) -> Vec<f32> {
        let mut y = vec![0.0f64; c_out * out.iter().product::<usize>()];
        let [ld, lh, lw] = input;
        for ci in 0..c_in {
            for co in 0..c_out {
                for (z, r, c) in (0..ld).flat_map(|z| (0..lh).flat_map(move |r| (0..lw).map(move |c| (z, r, c)))) {
                    let xv = x[((ci * ld + z) * lh + r) * lw + c] as f64;
                    for (a, b, e) in (0..3).flat_map(|a| (0..3).flat_map(move |b| (0..3).map(move |e| (a, b, e)))) {
                        let o = [2 * z + a, 2 * r + b, 2 * c + e];
                        if o.iter().any(|&v| v == 0) || (0..3).any(|k| o[k] - 1 >= out[k]) {
                            continue;
                        }
                        let wv = w[(((ci * c_out + co) * 3 + a) * 3 + b) * 3 + e] as f64;
                        y[((co * out[0] + o[0] - 1) * out[1] + o[1] - 1) * out[2] + o[2] - 1] += xv * wv;
                    }
                }
            }
        }
        y.into_iter().map(|v| v as f32).collect()
    }

    #[test]
    fn transposed_convolution_matches_the_textbook_one() {
        // rows narrower than a tile, odd and even output extents, rows across tiles with a
        // partial channel block
        for (c_in, c_out, input, output_padding) in [(6, 8, [3, 4, 21], [1, 1, 1]), (6, 8, [2, 5, 17], [0, 1, 0]), (3, 12, [2, 3, 53], [0, 0, 1]), (4, 5, [3, 2, 40], [1, 0, 0])] {
            let w = values(c_in * c_out * 27, 20);
            let x = values(c_in * input.iter().product::<usize>(), 21);
            let deconv = DirectDeconv::new(&w, c_in, c_out, output_padding, vec![0.0; c_out], vec![1.0; c_out], vec![0.0; c_out], false).unwrap();
            let out = deconv.output_dims(input).unwrap();
            assert_eq!(out, [0, 1, 2].map(|a| 2 * input[a] - 1 + output_padding[a]));
            let want = naive_deconv(&x, &w, c_in, c_out, input, out);
            let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
            for isa in Isa::supported() {
                let mut got = vec![f32::NAN; want.len()];
                deconv.clone().with_isa(isa).unwrap().run(&x, input, &mut got, Some(&pool)).unwrap();
                let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs() / scale).fold(0.0f32, |m, e| if e.is_nan() || m.is_nan() { f32::NAN } else { m.max(e) });
                // NaN: a cell no parity wrote
                assert!(worst < 1e-5, "{input:?} {output_padding:?}: relative error {worst} ({isa})");
            }
        }
    }

    #[test]
    fn refuses_shapes_the_kernel_does_not_handle() {
        let w = vec![0.0; 12 * 27];
        let ones = |n| vec![1.0; n];
        let e = DirectConv::new(&w, 0, 1, [3, 3, 3], [1; 3], [1; 3], [1; 3], ones(0), ones(0), ones(0), false);
        assert!(e.unwrap_err().contains("output channels"));
        let e = DirectConv::new(&w[..8 * 27], 8, 2, [3, 3, 3], [1; 3], [1; 3], [1; 3], ones(8), ones(8), ones(8), false);
        assert!(e.unwrap_err().contains("weights"));
        let ok = DirectConv::new(&w[..8 * 27], 8, 1, [3, 3, 3], [1; 3], [1; 3], [1; 3], ones(8), ones(8), ones(8), false).unwrap();
        assert_eq!(ok.output_dims([2, 5, 5]), Some([2, 5, 5]));
        assert!(ok.run(&[0.0; 10], [2, 5, 5], &mut [0.0; 8 * 50], None).unwrap_err().contains("buffers"));
    }
}
