//! Winograd F(m, 3) for the stride-1 3x3(x3) convolutions with "same" pads, the bulk of the
//! network's multiply-adds (issue 19); those dilated along rows and columns run on each phase of
//! the input ([`super::phases`]).
//!
//! Per axis, F(2, 3) computes two outputs of a 3-tap filter from four inputs with four products
//! instead of six, F(4, 3) four outputs from six inputs with six products instead of twelve:
//! `y = Aᵀ [(G g) ⊙ (Bᵀ d)]`. Columns take F(2, 3) (their tiles lie in the vector lanes, two
//! columns each); planes and rows F(2, 3) or F(4, 3) ([`Tiles::choose`]). Nested over three
//! axes, a 4x4x2 block of outputs takes 144 products per input and output channel instead of
//! 864 (a 2x2x2 block with F(2, 3) alone: 64 instead of 216; 2-D 4x2: 24 instead of 72). The
//! products of all input channels for one of the transform positions `ξ` are a small matrix
//! product, `M[ξ][co][tile] = Σ_ci U[ξ][ci][co] · V[ξ][ci][tile]`, which runs as the direct
//! kernel's tiles do: tiles in the vector lanes, 8 (AVX2: 4) output channels broadcast.
//!
//! Nothing large is stored: one task takes one row of tiles (a tile's output planes by its output
//! rows; one plane in 2-D) and up to three vectors of tiles along it (two on AVX2, see `run`),
//! transforms its input into a scratch buffer of `ξ · c_in · tiles` values, multiplies, and
//! transforms each output channel back straight into the output with the BatchNorm/ReLU
//! epilogue. The weights are transformed once, when the node is built.
//!
//! Numbers: F(2, 3)'s transforms have only 0, ±1 and ±½ entries, so the result differs from the
//! direct kernel's by float rounding (relative 1e-6 on the network's layers, see the tests);
//! F(4, 3)'s entries reach 8 and 1/24, a few times that (4e-6). With bf16 products
//! ([`Precision::Bf16`], AVX512-BF16; F(2, 3) only) `U` and `V` hold pairs of input channels as
//! bf16 in one 32-bit word and `vdpbf16ps` sums both products into an fp32 lane; everything else
//! stays fp32 (see [`super::precision`]).

use std::cell::RefCell;

use super::direct_conv_kernel::{each_task, lane_range, prefetch_columns, SharedOut, CO_BLOCK};
use super::isa::Isa;
use super::phases;
use super::precision::{self, Precision};

/// The largest dilation that runs as phases. On Zen 1 (AVX2, 2 threads) the network's
/// 128-to-128 layers at dilation 2 took half the direct kernel's time as 2x2 phases of 64x136;
/// the ASPP's 160-to-32 layers at dilation 6 took as long as on the direct kernel, at 24 (phases
/// of 6x12, narrower than a vector of tiles) 1.8x as long.
pub const MAX_DILATION: usize = 2;

/// Tile vectors one task computes at most (3 x 16 tiles: 96 output columns on AVX-512).
const MAX_VECTORS: usize = 3;

/// Outputs per tile along planes or rows: F(2, 3) or F(4, 3) on that axis. Columns always take
/// F(2, 3): their tiles lie in the vector lanes, whose shifted loads read two columns per lane.
pub const TILES: [usize; 2] = [2, 4];

/// Transform positions of the largest tile (F(4, 3) on planes and rows: 6 x 6 x 4).
const MAX_XIS: usize = 144;

/// Which tiles the Winograd convolutions of a graph take.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tiles {
    /// F(2, 3) on every axis (to compare).
    F2,
    /// The cost model's choice per layer ([`Tiles::choose`]): F(4, 3) on planes and rows.
    Chosen,
}

impl Tiles {
    /// The tile and precision of a Winograd layer (3-D or 2-D) asked to run in `precision`.
    /// F(4, 3) needs 6x6 instead of 4x4 transform positions per 4x4 instead of 2x2 outputs of a
    /// plane (3-D: 144 per 32 outputs instead of 64 per 8) and stores that much less scratch per
    /// output; on Zen 5 it took a 32-to-32 3x3x3 layer of the 512-row network from 0.26-0.29 s
    /// to 0.16-0.17 s (AVX2: 0.32 to 0.20), a 128-to-128 3x3 one from 6.0-8.5 ms to 4.8-6.7 ms.
    /// Its transforms' larger entries make bf16 products 15 times less exact (relative 8e-2
    /// against 5e-3 on the tests' 32-to-32 layer), so bf16 keeps F(2, 3), and the 3-D layers
    /// take F(4, 3) in fp32 instead, which is faster than bf16 on F(2, 3) there (0.17 s against
    /// 0.21 s); on the 2-D layers bf16 on F(2, 3) is the faster (4.9 ms against 6.7 ms).
    pub fn choose(self, three_d: bool, precision: Precision) -> ([usize; 2], Precision) {
        let f2 = [if three_d { 2 } else { 1 }, 2];
        match (self, precision) {
            (Tiles::F2, p) => (f2, p),
            (Tiles::Chosen, Precision::Bf16) if !three_d => (f2, Precision::Bf16),
            (Tiles::Chosen, _) => ([if three_d { 4 } else { 1 }, 4], Precision::Fp32),
        }
    }

    /// What the graph's Winograd layers run, for messages.
    pub fn describe(self, precision: Precision) -> &'static str {
        match (self, precision) {
            (Tiles::F2, Precision::Fp32) => "Winograd F(2, 3)",
            (Tiles::F2, Precision::Bf16) => "Winograd F(2, 3) with bf16 products",
            (Tiles::Chosen, Precision::Fp32) => "Winograd F(4, 3) on planes and rows",
            (Tiles::Chosen, Precision::Bf16) => "Winograd F(4, 3) on the 3-D layers' planes and rows, F(2, 3) with bf16 products on the 2-D ones",
        }
    }
}

/// A stride-1, pad-1 3x3x3 (or 2-D 3x3) convolution with Winograd-transformed weights and the
/// direct kernel's per-channel epilogue `relu?((acc + bias) * scale + shift)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Winograd {
    pub c_in: usize,
    pub c_out: usize,
    /// 3-D (3x3x3 kernel) or 2-D (a 1x3x3 kernel, depth 1 untouched).
    pub three_d: bool,
    pub relu: bool,
    /// Along rows and columns (pads the same): above 1, the convolution runs on each phase of the
    /// input ([`super::phases`]).
    pub dilation: usize,
    /// Outputs per tile along planes and rows (each one of [`TILES`]; planes 1 in 2-D).
    pub tile: [usize; 2],
    /// `[ceil(c_out / 8)][ξ][c_in][8]` (zeros past `c_out`).
    u: Vec<f32>,
    /// With bf16 products: `u` as bf16 pairs of input channels, `[block][ξ][ceil(c_in / 2)][8]`
    /// words ([`precision::pair`]; zero past `c_in`). Empty for fp32.
    u_pairs: Vec<u32>,
    bias: Vec<f32>,
    scale: Vec<f32>,
    shift: Vec<f32>,
    isa: Isa,
    precision: Precision,
}

/// F(2, 3)'s weight transform `G` (4 x 3).
const G2: [[f64; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

/// F(4, 3)'s (6 x 3; interpolation points 0, ±1, ±2 and infinity).
const G4: [[f64; 3]; 6] = [
    [0.25, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];

/// `G` of F(m, 3) for `m` outputs per tile.
fn g_of(m: usize) -> &'static [[f64; 3]] {
    if m == 4 { &G4 } else { &G2 }
}

impl Winograd {
    /// Whether a convolution of these parameters is one this kernel computes, and faster than the
    /// direct kernel: stride 1, kernel 3x3x3 or 1x3x3 with "same" pads, undilated in depth,
    /// dilated alike along rows and columns by at most [`MAX_DILATION`], at least 8 output
    /// channels (the 1-channel classifier ends stay on the direct kernel, whose blocks they fill
    /// better).
    pub fn fits(c_out: usize, kernel: [usize; 3], pad_begin: [usize; 3], pad_end: [usize; 3], dilation: [usize; 3], stride: [usize; 3]) -> bool {
        let [dz, dy, dx] = dilation;
        let plane = if kernel[0] == 3 { 1 } else { 0 };
        let pads = [plane, dy, dy];
        let shape = (kernel == [3, 3, 3] || kernel == [1, 3, 3]) && pad_begin == pads && pad_end == pads;
        shape && dz == 1 && dy == dx && (1..=MAX_DILATION).contains(&dy) && stride == [1, 1, 1] && c_out >= CO_BLOCK
    }

    /// The same convolution dilated by `dilation` along rows and columns.
    pub fn dilated(mut self, dilation: usize) -> Result<Self, String> {
        if dilation == 0 {
            return Err("dilation 0".into());
        }
        self.dilation = dilation;
        Ok(self)
    }

    /// `weight` is `[c_out][c_in][kd][3][3]` (ONNX order, kd 3 or 1); `tile`: outputs per tile
    /// along planes and rows, each one of [`TILES`] (planes ignored in 2-D, recorded as 1); the rest as
    /// [`super::direct_conv_kernel::DirectConv::new`].
    #[allow(clippy::too_many_arguments)]
    pub fn new(weight: &[f32], c_out: usize, c_in: usize, three_d: bool, tile: [usize; 2], bias: Vec<f32>, scale: Vec<f32>, shift: Vec<f32>, relu: bool) -> Result<Self, String> {
        let kd = if three_d { 3 } else { 1 };
        if c_out == 0 || c_in == 0 || weight.len() != c_out * c_in * kd * 9 {
            return Err(format!("{} weights for {c_in} -> {c_out} channels of a {kd}x3x3 kernel", weight.len()));
        }
        if [&bias, &scale, &shift].iter().any(|v| v.len() != c_out) {
            return Err(format!("bias/scale/shift need {c_out} values"));
        }
        if !TILES.contains(&tile[1]) || (three_d && !TILES.contains(&tile[0])) {
            return Err(format!("tile {tile:?}: outputs per tile along planes (3-D) and rows are each one of {TILES:?}"));
        }
        let tile = [if three_d { tile[0] } else { 1 }, tile[1]];
        let mut conv = Self { c_in, c_out, three_d, relu, dilation: 1, tile, u: Vec::new(), u_pairs: Vec::new(), bias, scale, shift, isa: Isa::detect(), precision: Precision::Fp32 };
        let (nz, ny, xis) = (conv.tile_planes(), conv.tile_in_rows(), conv.transform_positions());
        let (gy, gx) = (g_of(tile[1]), g_of(2));
        let gz = |a: usize, k: usize| if three_d { g_of(tile[0])[a][k] } else { 1.0 };
        let mut u = vec![0.0f32; c_out.div_ceil(CO_BLOCK) * xis * c_in * CO_BLOCK];
        for co in 0..c_out {
            let (block, lane) = (co / CO_BLOCK, co % CO_BLOCK);
            for ci in 0..c_in {
                let g = &weight[(co * c_in + ci) * kd * 9..][..kd * 9];
                for a in 0..nz {
                    for (b, gyb) in gy.iter().enumerate() {
                        for (e, gxe) in gx.iter().enumerate() {
                            let mut s = 0.0f64;
                            for kz in 0..kd {
                                for ky in 0..3 {
                                    for kx in 0..3 {
                                        s += gz(a, kz) * gyb[ky] * gxe[kx] * g[(kz * 3 + ky) * 3 + kx] as f64;
                                    }
                                }
                            }
                            let xi = (a * ny + b) * 4 + e;
                            u[((block * xis + xi) * c_in + ci) * CO_BLOCK + lane] = s as f32;
                        }
                    }
                }
            }
        }
        conv.u = u;
        Ok(conv)
    }

    /// The same convolution on instruction set `isa`.
    pub fn with_isa(mut self, isa: Isa) -> Result<Self, String> {
        self.isa = isa.require()?;
        self.check_precision()?;
        Ok(self)
    }

    /// The same convolution with its products in `precision`: bf16 runs on AVX-512 where the CPU
    /// has AVX512-BF16, and in the portable loops (emulated, for the tests) everywhere.
    pub fn with_precision(mut self, precision: Precision) -> Result<Self, String> {
        self.precision = precision;
        self.check_precision()?;
        self.u_pairs = match precision {
            Precision::Fp32 => Vec::new(),
            Precision::Bf16 => {
                let (xis, pairs) = (self.transform_positions(), self.c_in.div_ceil(2));
                let blocks = self.c_out.div_ceil(CO_BLOCK);
                let mut words = vec![0u32; blocks * xis * pairs * CO_BLOCK];
                for bx in 0..blocks * xis {
                    let u = &self.u[bx * self.c_in * CO_BLOCK..][..self.c_in * CO_BLOCK];
                    for p in 0..pairs {
                        for lane in 0..CO_BLOCK {
                            let hi = if 2 * p + 1 < self.c_in { u[(2 * p + 1) * CO_BLOCK + lane] } else { 0.0 };
                            words[(bx * pairs + p) * CO_BLOCK + lane] = precision::pair(u[2 * p * CO_BLOCK + lane], hi);
                        }
                    }
                }
                words
            }
        };
        Ok(self)
    }

    pub fn precision(&self) -> Precision {
        self.precision
    }

    fn check_precision(&self) -> Result<(), String> {
        match (self.precision, self.isa) {
            (Precision::Fp32, _) | (Precision::Bf16, Isa::Portable) => Ok(()),
            (Precision::Bf16, Isa::Avx512) if precision::bf16_units() => Ok(()),
            (Precision::Bf16, isa) => Err(format!("bf16 products need AVX512-BF16 (on {isa}{})", if precision::bf16_units() { "" } else { "; this CPU has none" })),
        }
    }

    /// Same size as the input (stride 1, "same" pads); `None` for an empty one.
    pub fn output_dims(&self, input: [usize; 3]) -> Option<[usize; 3]> {
        (!input.contains(&0)).then_some(input)
    }

    /// Multiply-adds of the convolution it replaces (what the profile's rate is counted in).
    pub fn macs(&self, input: [usize; 3]) -> usize {
        input.iter().product::<usize>() * self.c_out * self.c_in * if self.three_d { 27 } else { 9 }
    }

    /// Input planes of a tile (the output planes and two more in 3-D; 2-D convolutions leave
    /// depth alone).
    fn tile_planes(&self) -> usize {
        if self.three_d { self.tile[0] + 2 } else { 1 }
    }

    /// Input rows of a tile.
    fn tile_in_rows(&self) -> usize {
        self.tile[1] + 2
    }

    /// The input rows of the unit's tiles inside the volume: (tile plane `a`, tile row `b`, the
    /// row's offset in a channel). Rows outside add zeros.
    #[inline(always)]
    fn tile_rows(&self, unit: Unit) -> impl Iterator<Item = (usize, usize, usize)> {
        let [d, h, w] = unit.input;
        let (three_d, [mz, my], ny) = (self.three_d, self.tile, self.tile_in_rows());
        (0..self.tile_planes()).flat_map(move |a| {
            let z = if three_d { (mz * unit.tz + a) as isize - 1 } else { unit.tz as isize };
            (0..ny).filter_map(move |b| {
                let r = (my * unit.ty + b) as isize - 1;
                ((0..d as isize).contains(&z) && (0..h as isize).contains(&r)).then(|| (a, b, (z as usize * h + r as usize) * w))
            })
        })
    }

    fn transform_positions(&self) -> usize {
        self.tile_planes() * self.tile_in_rows() * 4
    }

    /// Convolves one image: `x` is `[c_in][input]`, `y` is `[c_out][input]`; every cell is written.
    pub fn run(&self, x: &[f32], input: [usize; 3], y: &mut [f32], pool: Option<&rayon::ThreadPool>) -> Result<(), String> {
        let n: usize = input.iter().product();
        if n == 0 || x.len() != self.c_in * n || y.len() != self.c_out * n {
            return Err(format!("buffers of {} and {} values for {input:?}", x.len(), y.len()));
        }
        match self.dilation {
            1 => self.run_undilated(x, input, y, pool),
            k => phases::run_phases(k, self.c_in, self.c_out, x, input, y, pool, |x, phase, y| self.run_undilated(x, phase, y, pool)),
        }
    }

    fn run_undilated(&self, x: &[f32], input: [usize; 3], y: &mut [f32], pool: Option<&rayon::ThreadPool>) -> Result<(), String> {
        // AVX2 holds 2 vectors of tiles by 4 channels: with 3 (12 accumulators, 3 inputs and a
        // weight: all 16 registers) the compiler spilled accumulators to the stack in the product
        // loop and a 32-to-32 3x3x3 layer took 2.3x as long as with 2 (Zen 1)
        let (lanes, max_vectors) = match self.isa {
            Isa::Avx512 => (16, MAX_VECTORS),
            Isa::Avx2 => (8, 2),
            Isa::Portable => (8, MAX_VECTORS),
        };
        let [d, h, w] = input;
        let planes = if self.three_d { d.div_ceil(self.tile[0]) } else { d };
        let rows = h.div_ceil(self.tile[1]);
        let vectors = w.div_ceil(2).div_ceil(lanes);
        let chunks = vectors.div_ceil(max_vectors);
        let tasks = planes * rows * chunks;
        let out = SharedOut(y.as_mut_ptr());
        let task = |t: usize| {
            // tile rows fastest: the next task reads two of the same four input rows per plane
            // while they are still in the cache (chunk-fastest read each row twice from memory)
            let (tz, rest) = (t / (rows * chunks), t % (rows * chunks));
            let (chunk, ty) = (rest / rows, rest % rows);
            let first = chunk * max_vectors;
            let unit = Unit { input, tz, ty, first_tile: first * lanes, vectors: (vectors - first).min(max_vectors) };
            SCRATCH.with(|s| {
                let mut s = s.borrow_mut();
                // SAFETY: each task writes the cells of its own tiles only (disjoint planes, rows
                // and columns), `y` outlives the scope, and `with_isa` checked the CPU runs `isa`.
                unsafe { self.task(x, unit, out.get(), &mut s) }
            })
        };
        each_task(pool, tasks, task);
        Ok(())
    }

    unsafe fn task(&self, x: &[f32], unit: Unit, y: *mut f32, scratch: &mut Vec<f32>) {
        #[cfg(target_arch = "x86_64")]
        match self.isa {
            Isa::Avx512 if self.precision == Precision::Bf16 => return unsafe { avx512bf16::task(self, x, unit, y, scratch) },
            Isa::Avx512 => return unsafe { avx512::task(self, x, unit, y, scratch) },
            Isa::Avx2 => return unsafe { avx2::task(self, x, unit, y, scratch) },
            Isa::Portable => {}
        }
        unsafe { portable::task(self, x, unit, y, scratch) }
    }
}

/// The kernel for one vector type: the same code compiled for each instruction set, every
/// function carrying the set's `target_feature` so that the vector operations inline into it.
macro_rules! kernel {
    ($module:ident, $vector:ty, $cp:expr $(, #[$attr:meta])*) => {
        mod $module {
            use super::*;
            type S = $vector;
            /// Output channels per pass of the product.
            const CP: usize = $cp;

            /// One task on vectors `S`, `CP` output channels per pass of the product, on the
            /// kernel's tile size (`NZ` input planes, `NY` input rows).
            $(#[$attr])*
            #[inline]
            pub(super) unsafe fn task(k: &Winograd, x: &[f32], unit: Unit, y: *mut f32, scratch: &mut Vec<f32>) {
                unsafe {
                    match (k.tile_planes(), k.tile_in_rows()) {
                        (1, 4) => task_tiled::<1, 4>(k, x, unit, y, scratch),
                        (1, _) => task_tiled::<1, 6>(k, x, unit, y, scratch),
                        (4, 4) => task_tiled::<4, 4>(k, x, unit, y, scratch),
                        (4, _) => task_tiled::<4, 6>(k, x, unit, y, scratch),
                        (_, 4) => task_tiled::<6, 4>(k, x, unit, y, scratch),
                        _ => task_tiled::<6, 6>(k, x, unit, y, scratch),
                    }
                }
            }

            $(#[$attr])*
            #[inline]
            unsafe fn task_tiled<const NZ: usize, const NY: usize>(k: &Winograd, x: &[f32], unit: Unit, y: *mut f32, scratch: &mut Vec<f32>) {
                let xis = k.transform_positions();
                let span = unit.vectors * S::LANES;
                let bf16 = k.precision == Precision::Bf16;
                // bf16: one 32-bit word holds a pair of input channels
                let rows = if bf16 { k.c_in.div_ceil(2) } else { k.c_in };
                let (v_len, m_len) = (xis * v_stride(rows, span), xis * m_stride(CP, span));
                if scratch.len() < v_len + m_len {
                    scratch.resize(v_len + m_len, 0.0);
                }
                let (v, m) = scratch.split_at_mut(v_len);
                unsafe {
                    if bf16 {
                        input_transform_pairs::<NZ, NY>(k, x, unit, v.as_mut_ptr().cast());
                    } else {
                        input_transform::<NZ, NY>(k, x, unit, v);
                    }
                    for block in 0..k.c_out.div_ceil(CO_BLOCK) {
                        for pass in 0..CO_BLOCK / CP {
                            let co0 = block * CO_BLOCK + pass * CP;
                            if co0 >= k.c_out {
                                break;
                            }
                            if bf16 {
                                let u = &k.u_pairs[(block * xis * rows) * CO_BLOCK + pass * CP..];
                                let v: *const u32 = v.as_ptr().cast();
                                match unit.vectors {
                                    1 => product_pairs::<1>(k, v, u, m, span),
                                    2 => product_pairs::<2>(k, v, u, m, span),
                                    _ => product_pairs::<3>(k, v, u, m, span),
                                }
                            } else {
                                let u = &k.u[(block * xis * k.c_in) * CO_BLOCK + pass * CP..];
                                match unit.vectors {
                                    1 => product::<1>(k, v, u, m, span),
                                    2 => product::<2>(k, v, u, m, span),
                                    _ => product::<3>(k, v, u, m, span),
                                }
                            }
                            for c in 0..CP.min(k.c_out - co0) {
                                output_transform::<NZ, NY>(k, m, c, CP, co0 + c, unit, y);
                            }
                        }
                    }
                }
            }

            /// `V[ξ][ci][tile]` of the unit's tiles: `Bᵀ d B` per axis of each tile's NZxNYx4 input
            /// block, zero outside the volume.
            $(#[$attr])*
            #[inline]
            unsafe fn input_transform<const NZ: usize, const NY: usize>(k: &Winograd, x: &[f32], unit: Unit, v: &mut [f32]) {
                let span = unit.vectors * S::LANES;
                let v = v.as_mut_ptr();
                for ci in 0..k.c_in {
                    prefetch_rows(k, x, unit, ci + PREFETCH_AHEAD, span);
                    for vec in 0..unit.vectors {
                        let at = v.wrapping_add(ci * span + vec * S::LANES);
                        unsafe { transform_tiles::<NZ, NY>(k, x, unit, ci, vec, |xi, val| val.store(at.add(xi * v_stride(k.c_in, span)))) };
                    }
                }
            }

            /// The bf16 products' `V[ξ][ci / 2][tile]`: words of two input channels' values.
            $(#[$attr])*
            #[inline]
            unsafe fn input_transform_pairs<const NZ: usize, const NY: usize>(k: &Winograd, x: &[f32], unit: Unit, v: *mut u32) {
                let span = unit.vectors * S::LANES;
                let pairs = k.c_in.div_ceil(2);
                let mut lo = [unsafe { S::zero() }; MAX_XIS];
                for p in 0..pairs {
                    prefetch_rows(k, x, unit, 2 * p + PREFETCH_AHEAD, span);
                    prefetch_rows(k, x, unit, 2 * p + 1 + PREFETCH_AHEAD, span);
                    for vec in 0..unit.vectors {
                        let at = v.wrapping_add(p * span + vec * S::LANES);
                        unsafe { transform_tiles::<NZ, NY>(k, x, unit, 2 * p, vec, |xi, val| lo[xi] = val) };
                        let store = |xi: usize, hi: S| unsafe { S::store_pairs(lo[xi], hi, at.add(xi * v_stride(pairs, span))) };
                        if 2 * p + 1 < k.c_in {
                            unsafe { transform_tiles::<NZ, NY>(k, x, unit, 2 * p + 1, vec, store) };
                        } else {
                            (0..k.transform_positions()).for_each(|xi| store(xi, unsafe { S::zero() }));
                        }
                    }
                }
            }

            /// `Bᵀ d B` per axis of input channel `ci` for the unit's vector `vec` of tiles, each
            /// transform position `ξ` handed to `sink`.
            $(#[$attr])*
            #[inline]
            unsafe fn transform_tiles<const NZ: usize, const NY: usize>(k: &Winograd, x: &[f32], unit: Unit, ci: usize, vec: usize, mut sink: impl FnMut(usize, S)) {
                let [d, h, w] = unit.input;
                let xc = x.as_ptr().wrapping_add(ci * d * h * w);
                // t[a][b][e]: a input planes, b input rows, e positions along the row after Bᵀ
                let mut t = [[[unsafe { S::zero() }; 4]; NY]; NZ];
                let col0 = 2 * (unit.first_tile + vec * S::LANES) as isize - 1;
                // which columns the shifted loads read: the same for every row
                let window = unsafe { S::window(col0, w) };
                for (a, b, offset) in k.tile_rows(unit) {
                    t[a][b] = unsafe { bt(S::load_shifts(xc.wrapping_add(offset), col0, window)) };
                }
                // along rows, then planes
                for plane in t.iter_mut() {
                    for e in 0..4 {
                        let col = unsafe { bt::<NY>(std::array::from_fn(|b| plane[b][e])) };
                        for (row, val) in plane.iter_mut().zip(col) {
                            row[e] = val;
                        }
                    }
                }
                for b in 0..NY {
                    for e in 0..4 {
                        if NZ == 1 {
                            sink(b * 4 + e, t[0][b][e]);
                        } else {
                            let line = unsafe { bt::<NZ>(std::array::from_fn(|a| t[a][b][e])) };
                            for (a, val) in line.into_iter().enumerate() {
                                sink((a * NY + b) * 4 + e, val);
                            }
                        }
                    }
                }
            }

            /// `M[ξ][c][tile] = Σ_ci U[ξ][ci][c] · V[ξ][ci][tile]` for `CP` channels; `u` starts at the
            /// pass's first channel in its block's `[ξ][c_in][8]` weights.
            $(#[$attr])*
            #[inline]
            unsafe fn product<const NV: usize>(k: &Winograd, v: &[f32], u: &[f32], m: &mut [f32], span: usize) {
                let xis = k.transform_positions();
                for xi in 0..xis {
                    let mut acc = [[unsafe { S::zero() }; CP]; NV];
                    let vx = v.as_ptr().wrapping_add(xi * v_stride(k.c_in, span));
                    let ux = u.as_ptr().wrapping_add(xi * k.c_in * CO_BLOCK);
                    for ci in 0..k.c_in {
                        let vp = vx.wrapping_add(ci * span);
                        let up = ux.wrapping_add(ci * CO_BLOCK);
                        let xs: [S; NV] = std::array::from_fn(|n| unsafe { S::load(vp.add(n * S::LANES)) });
                        for c in 0..CP {
                            let wv = unsafe { S::splat(*up.add(c)) };
                            for n in 0..NV {
                                acc[n][c] = unsafe { xs[n].mul_add(wv, acc[n][c]) };
                            }
                        }
                    }
                    unsafe { store_products(&acc, m, xi, span) };
                }
            }

            /// One position's products, `acc[vector][channel]`, into `M[ξ][c][tile]`.
            $(#[$attr])*
            #[inline]
            unsafe fn store_products<const NV: usize>(acc: &[[S; CP]; NV], m: &mut [f32], xi: usize, span: usize) {
                let mx = m.as_mut_ptr().wrapping_add(xi * m_stride(CP, span));
                for (n, row) in acc.iter().enumerate() {
                    for (c, a) in row.iter().enumerate() {
                        unsafe { a.store(mx.add(c * span + n * S::LANES)) };
                    }
                }
            }

            /// [`product`] with bf16 operands: `v` and `u` hold pairs of input channels per word.
            $(#[$attr])*
            #[inline]
            unsafe fn product_pairs<const NV: usize>(k: &Winograd, v: *const u32, u: &[u32], m: &mut [f32], span: usize) {
                let (xis, pairs) = (k.transform_positions(), k.c_in.div_ceil(2));
                for xi in 0..xis {
                    let mut acc = [[unsafe { S::zero() }; CP]; NV];
                    let vx = v.wrapping_add(xi * v_stride(pairs, span));
                    let ux = u.as_ptr().wrapping_add(xi * pairs * CO_BLOCK);
                    for p in 0..pairs {
                        let vp = vx.wrapping_add(p * span);
                        let up = ux.wrapping_add(p * CO_BLOCK);
                        let xs: [<S as Simd>::Pairs; NV] = std::array::from_fn(|n| unsafe { S::load_pairs(vp.add(n * S::LANES)) });
                        for c in 0..CP {
                            let wv = unsafe { *up.add(c) };
                            for n in 0..NV {
                                acc[n][c] = unsafe { acc[n][c].dot_pairs(xs[n], wv) };
                            }
                        }
                    }
                    unsafe { store_products(&acc, m, xi, span) };
                }
            }

            /// Output channel `co` (row `c` of the pass's `M`) of the unit's tiles: `Aᵀ M A` per axis,
            /// the epilogue, and the cells inside the volume written.
            $(#[$attr])*
            #[inline]
            unsafe fn output_transform<const NZ: usize, const NY: usize>(k: &Winograd, m: &[f32], c: usize, cp: usize, co: usize, unit: Unit, y: *mut f32) {
                let [d, h, w] = unit.input;
                let [mz, my] = k.tile;
                let span = unit.vectors * S::LANES;
                let (bias, scale, shift) = unsafe { (S::splat(k.bias[co]), S::splat(k.scale[co]), S::splat(k.shift[co])) };
                let yc = y.wrapping_add(co * d * h * w);
                for vec in 0..unit.vectors {
                    let at = |xi: usize| unsafe { S::load(m.as_ptr().add(xi * m_stride(cp, span) + c * span + vec * S::LANES)) };
                    // o[a][i][j]: after Aᵀ along the row (j: even or odd column) and the rows (i < my)
                    let mut o = [[[unsafe { S::zero() }; 2]; NY]; NZ];
                    for (a, plane) in o.iter_mut().enumerate() {
                        let mut rows = [[unsafe { S::zero() }; 2]; NY];
                        for (b, row) in rows.iter_mut().enumerate() {
                            let base = (a * NY + b) * 4;
                            *row = unsafe { at_(at(base), at(base + 1), at(base + 2), at(base + 3)) };
                        }
                        for j in 0..2 {
                            let col = unsafe { atn::<NY>(std::array::from_fn(|b| rows[b][j])) };
                            for (i, val) in col.into_iter().enumerate().take(my) {
                                plane[i][j] = val;
                            }
                        }
                    }
                    // out[oz][oy][j]: and along the planes (3-D), each line of outputs once
                    let mut out = [[[unsafe { S::zero() }; 2]; NY]; NZ];
                    for oy in 0..my {
                        for j in 0..2 {
                            if NZ == 1 {
                                out[0][oy][j] = o[0][oy][j];
                            } else {
                                let line = unsafe { atn::<NZ>(std::array::from_fn(|a| o[a][oy][j])) };
                                for (oz, val) in line.into_iter().enumerate().take(mz) {
                                    out[oz][oy][j] = val;
                                }
                            }
                        }
                    }
                    let col0 = 2 * (unit.first_tile + vec * S::LANES);
                    let cols = unsafe { S::cols(col0 as isize, w) };
                    for (oz, plane) in out.iter().enumerate().take(mz) {
                        let z = if k.three_d { mz * unit.tz + oz } else { unit.tz };
                        if z >= d {
                            continue;
                        }
                        for (oy, row) in plane.iter().enumerate().take(my) {
                            let r = my * unit.ty + oy;
                            if r >= h {
                                continue;
                            }
                            let [even, odd] = row.map(|s| {
                                let mut r = unsafe { s.add(bias).mul_add(scale, shift) };
                                if k.relu {
                                    r = unsafe { r.max(S::zero()) };
                                }
                                r
                            });
                            unsafe { S::store_pair(yc.wrapping_add((z * h + r) * w), col0, cols, even, odd) };
                        }
                    }
                }
            }

            /// `Bᵀ q` of F(N - 2, 3): F(2, 3) or F(4, 3).
            $(#[$attr])*
            #[inline]
            unsafe fn bt<const N: usize>(q: [S; N]) -> [S; N] {
                let mut r = q;
                unsafe {
                    if N == 4 {
                        r[..4].copy_from_slice(&[q[0].sub(q[2]), q[1].add(q[2]), q[2].sub(q[1]), q[1].sub(q[3])]);
                    } else {
                        let [d0, d1, d2, d3, d4, d5] = <[S; 6]>::try_from(&q[..]).unwrap();
                        let (four, two, m2, m4, m5) = (S::splat(4.0), S::splat(2.0), S::splat(-2.0), S::splat(-4.0), S::splat(-5.0));
                        let (e42, d31) = (d4.sub(d2), d3.sub(d1));
                        r.copy_from_slice(&[
                            d2.mul_add(m5, d0.mul_add(four, d4)),
                            d1.add(d2).mul_add(m4, d3.add(d4)),
                            d1.sub(d2).mul_add(four, d4.sub(d3)),
                            d31.mul_add(two, e42),
                            d31.mul_add(m2, e42),
                            d3.mul_add(m5, d1.mul_add(four, d5)),
                        ]);
                    }
                }
                r
            }

            /// `Aᵀ m` of F(N - 2, 3) in the first N - 2 entries.
            $(#[$attr])*
            #[inline]
            unsafe fn atn<const N: usize>(m: [S; N]) -> [S; N] {
                let mut r = m;
                unsafe {
                    if N == 4 {
                        r[..2].copy_from_slice(&at_(m[0], m[1], m[2], m[3]));
                    } else {
                        let [m0, m1, m2, m3, m4, m5] = <[S; 6]>::try_from(&m[..]).unwrap();
                        let (s12, d12, s34, d34) = (m1.add(m2), m1.sub(m2), m3.add(m4), m3.sub(m4));
                        r[..4].copy_from_slice(&[
                            m0.add(s12).add(s34),
                            d34.mul_add(S::splat(2.0), d12),
                            s34.mul_add(S::splat(4.0), s12),
                            d34.mul_add(S::splat(8.0), d12).add(m5),
                        ]);
                    }
                }
                r
            }

            /// `Aᵀ m` of F(2, 3).
            $(#[$attr])*
            #[inline]
            unsafe fn at_(m0: S, m1: S, m2: S, m3: S) -> [S; 2] {
                unsafe { [m0.add(m1).add(m2), m1.sub(m2).sub(m3)] }
            }
        }
    };
}

kernel!(portable, Portable, 8);
#[cfg(target_arch = "x86_64")]
kernel!(avx512, Avx512, 8, #[target_feature(enable = "avx512f")]);
#[cfg(target_arch = "x86_64")]
kernel!(avx512bf16, Avx512, 8, #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]);
#[cfg(target_arch = "x86_64")]
kernel!(avx2, Avx2, 4, #[target_feature(enable = "avx2,fma")]);

/// Input channels ahead of the one being transformed whose rows are fetched into the cache.
const PREFETCH_AHEAD: usize = 2;

/// Asks the cache for the input rows of channel `ci` that the unit's input transform reads: the
/// rows of one channel lie far apart (a plane apart, then a row apart), so the hardware's stream
/// prefetchers do not see them coming, and the transform waited on memory for half its time.
#[inline(always)]
fn prefetch_rows(k: &Winograd, x: &[f32], unit: Unit, ci: usize, span: usize) {
    if ci >= k.c_in {
        return;
    }
    let [d, h, w] = unit.input;
    let first = (2 * unit.first_tile).saturating_sub(1);
    let last = (2 * (unit.first_tile + span) + 2).min(w);
    let xc = x.as_ptr().wrapping_add(ci * d * h * w);
    for (_, _, offset) in k.tile_rows(unit) {
        prefetch_columns(xc.wrapping_add(offset), first, last);
    }
}

/// Floats between the transformed input of two transform positions `ξ`, and between their
/// products: a cache line more than the data, since the input transform writes all 64 positions
/// of one channel and the output transform reads all 64 of one: at the plain strides (powers of
/// two times 3) those fall into a few cache sets and evict each other (the input transform took
/// 60 % of the time that way).
fn v_stride(c_in: usize, span: usize) -> usize {
    c_in * span + SKEW
}

fn m_stride(cp: usize, span: usize) -> usize {
    cp * span + SKEW
}

const SKEW: usize = 16;

/// Which tiles one task computes.
#[derive(Debug, Clone, Copy)]
struct Unit {
    input: [usize; 3],
    /// Tile plane (2-D: the plane itself) and tile row.
    tz: usize,
    ty: usize,
    /// First tile along the row, and how many vectors of tiles from it.
    first_tile: usize,
    vectors: usize,
}

thread_local! {
    /// A task's transformed input and products, kept per thread between tasks and runs.
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// A vector of `LANES` floats, as the transforms and the product use it.
trait Simd: Copy {
    const LANES: usize;
    unsafe fn zero() -> Self;
    unsafe fn splat(v: f32) -> Self;
    unsafe fn load(p: *const f32) -> Self;
    unsafe fn store(self, p: *mut f32);
    unsafe fn add(self, o: Self) -> Self;
    unsafe fn sub(self, o: Self) -> Self;
    /// `self * b + c`.
    unsafe fn mul_add(self, b: Self, c: Self) -> Self;
    unsafe fn max(self, o: Self) -> Self;
    /// Which of the `2 · LANES` columns from `start` lie in a row of `limit` (lane masks).
    type Cols: Copy;
    unsafe fn cols(start: isize, limit: usize) -> Self::Cols;
    /// Which of the columns `load_shifts` reads from `start` (`2 · LANES + 3` at most) lie in a
    /// row of `limit`.
    type Window: Copy;
    unsafe fn window(start: isize, limit: usize) -> Self::Window;
    /// `q[j]`'s lanes hold `row[start + j + 2 t]` (`j` < 4) of the vector's tiles `t`, zero where
    /// that column is outside the row (the address is then never read); `window` is
    /// `window(start, row length)`. The lanes may hold the tiles in another order (AVX2: 0 1 4 5
    /// 2 3 6 7), the same for every shift, which `store_pair` undoes.
    unsafe fn load_shifts(row: *const f32, start: isize, window: Self::Window) -> [Self; 4];
    /// Writes tile `t`'s `even` to column `start + 2 t` and its `odd` to `start + 2 t + 1`, those
    /// in the row (the tiles in `load_shifts`' lane order).
    unsafe fn store_pair(row: *mut f32, start: usize, cols: Self::Cols, even: Self, odd: Self);
    /// `LANES` words of two bf16 values each (the bf16 products' operands).
    type Pairs: Copy;
    unsafe fn load_pairs(p: *const u32) -> Self::Pairs;
    /// Word `l` at `p`: [`precision::pair`]`(lo[l], hi[l])`.
    unsafe fn store_pairs(lo: Self, hi: Self, p: *mut u32);
    /// Lane `l`: [`precision::dot_pair`]`(self[l], x[l], w)`.
    unsafe fn dot_pairs(self, x: Self::Pairs, w: u32) -> Self;
}

/// [`Simd`]'s bf16 operations as plain loops over `L` lanes.
#[inline(always)]
unsafe fn store_pairs_lanes<const L: usize>(lo: [f32; L], hi: [f32; L], p: *mut u32) {
    for l in 0..L {
        unsafe { *p.add(l) = precision::pair(lo[l], hi[l]) };
    }
}

#[inline(always)]
fn dot_pairs_lanes<const L: usize>(acc: [f32; L], x: [u32; L], w: u32) -> [f32; L] {
    std::array::from_fn(|l| precision::dot_pair(acc[l], x[l], w))
}

/// Plain loops (CPUs without the vectors; the tests' reference for the algorithm itself).
#[derive(Clone, Copy)]
struct Portable([f32; 8]);

impl Simd for Portable {
    const LANES: usize = 8;
    type Cols = usize;
    #[inline(always)]
    unsafe fn cols(_start: isize, limit: usize) -> usize {
        limit
    }
    #[inline(always)]
    unsafe fn zero() -> Self {
        Portable([0.0; 8])
    }
    #[inline(always)]
    unsafe fn splat(v: f32) -> Self {
        Portable([v; 8])
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> Self {
        Portable(std::array::from_fn(|i| unsafe { *p.add(i) }))
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32) {
        for (i, v) in self.0.iter().enumerate() {
            unsafe { *p.add(i) = *v };
        }
    }
    #[inline(always)]
    unsafe fn add(self, o: Self) -> Self {
        Portable(std::array::from_fn(|i| self.0[i] + o.0[i]))
    }
    #[inline(always)]
    unsafe fn sub(self, o: Self) -> Self {
        Portable(std::array::from_fn(|i| self.0[i] - o.0[i]))
    }
    #[inline(always)]
    unsafe fn mul_add(self, b: Self, c: Self) -> Self {
        Portable(std::array::from_fn(|i| self.0[i].mul_add(b.0[i], c.0[i])))
    }
    #[inline(always)]
    unsafe fn max(self, o: Self) -> Self {
        Portable(std::array::from_fn(|i| self.0[i].max(o.0[i])))
    }
    type Window = usize;
    #[inline(always)]
    unsafe fn window(_start: isize, limit: usize) -> usize {
        limit
    }
    #[inline(always)]
    unsafe fn load_shifts(row: *const f32, start: isize, limit: usize) -> [Self; 4] {
        std::array::from_fn(|j| {
            Portable(std::array::from_fn(|l| {
                let c = start + (j + 2 * l) as isize;
                if c >= 0 && (c as usize) < limit { unsafe { *row.offset(c) } } else { 0.0 }
            }))
        })
    }
    #[inline(always)]
    unsafe fn store_pair(row: *mut f32, start: usize, limit: usize, even: Self, odd: Self) {
        for l in 0..8 {
            for (k, v) in [even.0[l], odd.0[l]].into_iter().enumerate() {
                let c = start + 2 * l + k;
                if c < limit {
                    unsafe { *row.add(c) = v };
                }
            }
        }
    }
    type Pairs = [u32; 8];
    #[inline(always)]
    unsafe fn load_pairs(p: *const u32) -> [u32; 8] {
        std::array::from_fn(|l| unsafe { *p.add(l) })
    }
    #[inline(always)]
    unsafe fn store_pairs(lo: Self, hi: Self, p: *mut u32) {
        unsafe { store_pairs_lanes(lo.0, hi.0, p) }
    }
    #[inline(always)]
    unsafe fn dot_pairs(self, x: [u32; 8], w: u32) -> Self {
        Portable(dot_pairs_lanes(self.0, x, w))
    }
}

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx512(__m512);

/// Lanes `[lo, hi)` as an AVX-512 mask.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn mask16(start: isize, limit: usize) -> __mmask16 {
    let (lo, hi) = lane_range(start, limit, 16);
    (((1u32 << hi) - 1) & !((1u32 << lo) - 1)) as __mmask16
}

#[cfg(target_arch = "x86_64")]
impl Simd for Avx512 {
    const LANES: usize = 16;
    type Cols = [__mmask16; 2];
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn cols(start: isize, limit: usize) -> [__mmask16; 2] {
        [mask16(start, limit), mask16(start + 16, limit)]
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn zero() -> Self {
        Avx512(_mm512_setzero_ps())
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn splat(v: f32) -> Self {
        Avx512(_mm512_set1_ps(v))
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn load(p: *const f32) -> Self {
        Avx512(unsafe { _mm512_loadu_ps(p) })
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn store(self, p: *mut f32) {
        unsafe { _mm512_storeu_ps(p, self.0) }
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn add(self, o: Self) -> Self {
        Avx512(_mm512_add_ps(self.0, o.0))
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn sub(self, o: Self) -> Self {
        Avx512(_mm512_sub_ps(self.0, o.0))
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn mul_add(self, b: Self, c: Self) -> Self {
        Avx512(_mm512_fmadd_ps(self.0, b.0, c.0))
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn max(self, o: Self) -> Self {
        Avx512(_mm512_max_ps(self.0, o.0))
    }
    type Window = [__mmask16; 3];
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn window(start: isize, limit: usize) -> [__mmask16; 3] {
        [mask16(start, limit), mask16(start + 16, limit), mask16(start + 32, limit)]
    }
    /// Three loads for the 35 columns, then each shift a permute of two of them (eight loads
    /// when each shift loaded its own 32 columns).
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn load_shifts(row: *const f32, start: isize, window: [__mmask16; 3]) -> [Self; 4] {
        let p = row.wrapping_offset(start);
        let [a, b, c] = std::array::from_fn(|k| unsafe { _mm512_maskz_loadu_ps(window[k], p.wrapping_add(16 * k)) });
        let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
        let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
        // lanes 1..15 of the shift two columns back, then c's first (second) column
        let next = |k: i32| _mm512_setr_epi32(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16 + k);
        let (q0, q1) = (_mm512_permutex2var_ps(a, even, b), _mm512_permutex2var_ps(a, odd, b));
        let (q2, q3) = (_mm512_permutex2var_ps(q0, next(0), c), _mm512_permutex2var_ps(q1, next(1), c));
        [Avx512(q0), Avx512(q1), Avx512(q2), Avx512(q3)]
    }
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn store_pair(row: *mut f32, start: usize, cols: [__mmask16; 2], even: Self, odd: Self) {
        let first = _mm512_setr_epi32(0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23);
        let second = _mm512_setr_epi32(8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31);
        let p = row.wrapping_add(start);
        unsafe {
            _mm512_mask_storeu_ps(p, cols[0], _mm512_permutex2var_ps(even.0, first, odd.0));
            _mm512_mask_storeu_ps(p.wrapping_add(16), cols[1], _mm512_permutex2var_ps(even.0, second, odd.0));
        }
    }
    type Pairs = __m512i;
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn load_pairs(p: *const u32) -> __m512i {
        unsafe { _mm512_loadu_si512(p.cast()) }
    }
    // called only where `Winograd::check_precision` found the CPU's AVX512-BF16
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn store_pairs(lo: Self, hi: Self, p: *mut u32) {
        unsafe { _mm512_storeu_si512(p.cast(), precision::interleave(lo.0, hi.0)) }
    }
    #[inline]
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn dot_pairs(self, x: __m512i, w: u32) -> Self {
        let (x, w) = unsafe { (std::mem::transmute::<__m512i, __m512bh>(x), std::mem::transmute::<__m512i, __m512bh>(_mm512_set1_epi32(w as i32))) };
        Avx512(_mm512_dpbf16_ps(self.0, x, w))
    }
}

#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Avx2(__m256);

/// Lanes `[lo, hi)` as an AVX2 mask, and whether that is all eight.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn mask8(start: isize, limit: usize) -> (__m256i, bool) {
    let (lo, hi) = lane_range(start, limit, 8);
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let above = _mm256_cmpgt_epi32(lane, _mm256_set1_epi32(lo as i32 - 1));
    let below = _mm256_cmpgt_epi32(_mm256_set1_epi32(hi as i32), lane);
    (_mm256_and_si256(above, below), lo == 0 && hi == 8)
}

#[cfg(target_arch = "x86_64")]
impl Simd for Avx2 {
    const LANES: usize = 8;
    type Cols = [(__m256i, bool); 2];
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn cols(start: isize, limit: usize) -> [(__m256i, bool); 2] {
        unsafe { [mask8(start, limit), mask8(start + 8, limit)] }
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn zero() -> Self {
        Avx2(_mm256_setzero_ps())
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn splat(v: f32) -> Self {
        Avx2(_mm256_set1_ps(v))
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn load(p: *const f32) -> Self {
        Avx2(unsafe { _mm256_loadu_ps(p) })
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn store(self, p: *mut f32) {
        unsafe { _mm256_storeu_ps(p, self.0) }
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn add(self, o: Self) -> Self {
        Avx2(_mm256_add_ps(self.0, o.0))
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn sub(self, o: Self) -> Self {
        Avx2(_mm256_sub_ps(self.0, o.0))
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn mul_add(self, b: Self, c: Self) -> Self {
        Avx2(_mm256_fmadd_ps(self.0, b.0, c.0))
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn max(self, o: Self) -> Self {
        Avx2(_mm256_max_ps(self.0, o.0))
    }
    /// The masks of the 16 columns from `start` and of the 16 from `start + 2`.
    type Window = [[(__m256i, bool); 2]; 2];
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn window(start: isize, limit: usize) -> Self::Window {
        unsafe { [Self::cols(start, limit), Self::cols(start + 2, limit)] }
    }
    /// The lanes hold tiles 0 1 4 5 2 3 6 7 of the vector's eight, not 0-7: splitting 16 columns
    /// into even and odd ones takes one shuffle per vector that way (in order: two), and
    /// `store_pair` puts that order back for free. Shifts 0 and 1 come from the same two loads,
    /// 2 and 3 from two more (each shift on its own took two loads and two shuffles).
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn load_shifts(row: *const f32, start: isize, window: Self::Window) -> [Self; 4] {
        let [d0, d1] = unsafe { Self::load_split(row, start, window[0]) };
        let [d2, d3] = unsafe { Self::load_split(row, start + 2, window[1]) };
        [d0, d1, d2, d3]
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn store_pair(row: *mut f32, start: usize, cols: [(__m256i, bool); 2], even: Self, odd: Self) {
        // lanes in tile order 0 1 4 5 | 2 3 6 7 (see `load_shifts`): interleaving the low and the
        // high halves gives columns 0-7 and 8-15 in order
        let first = _mm256_unpacklo_ps(even.0, odd.0);
        let second = _mm256_unpackhi_ps(even.0, odd.0);
        let p = row.wrapping_add(start);
        for (k, v) in [first, second].into_iter().enumerate() {
            let (m, full) = cols[k];
            let at = p.wrapping_add(8 * k);
            unsafe {
                if full {
                    _mm256_storeu_ps(at, v)
                } else {
                    _mm256_maskstore_ps(at, m, v)
                }
            }
        }
    }
    // AVX2 has no bf16 products (`check_precision` refuses them): the loops keep the trait whole
    type Pairs = [u32; 8];
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn load_pairs(p: *const u32) -> [u32; 8] {
        std::array::from_fn(|l| unsafe { *p.add(l) })
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn store_pairs(lo: Self, hi: Self, p: *mut u32) {
        let lanes = |v: __m256| unsafe { std::mem::transmute::<__m256, [f32; 8]>(v) };
        unsafe { store_pairs_lanes::<8>(lanes(lo.0), lanes(hi.0), p) }
    }
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn dot_pairs(self, x: [u32; 8], w: u32) -> Self {
        let acc = unsafe { std::mem::transmute::<__m256, [f32; 8]>(self.0) };
        Avx2(unsafe { std::mem::transmute::<[f32; 8], __m256>(dot_pairs_lanes::<8>(acc, x, w)) })
    }
}

#[cfg(target_arch = "x86_64")]
impl Avx2 {
    /// The even and the odd ones of the 16 columns from `start` (zero outside the row), lanes in
    /// tile order 0 1 4 5 2 3 6 7: `[row[start + 2 t], row[start + 2 t + 1]]` in tile t's lane.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn load_split(row: *const f32, start: isize, cols: [(__m256i, bool); 2]) -> [Self; 2] {
        let p = row.wrapping_offset(start);
        let ld = |at: *const f32, (m, full): (__m256i, bool)| unsafe { if full { _mm256_loadu_ps(at) } else { _mm256_maskload_ps(at, m) } };
        let (lo, hi) = (ld(p, cols[0]), ld(p.wrapping_add(8), cols[1]));
        // lo0 lo2 hi0 hi2 | lo4 lo6 hi4 hi6: columns 0 2 8 10 | 4 6 12 14, tiles 0 1 4 5 | 2 3 6 7
        let even = _mm256_shuffle_ps::<0b10_00_10_00>(lo, hi);
        let odd = _mm256_shuffle_ps::<0b11_01_11_01>(lo, hi);
        [Avx2(even), Avx2(odd)]
    }
}

#[cfg(test)]
mod tests {
    use super::super::direct_conv_kernel::tests::values;
    use super::super::direct_conv_kernel::DirectConv;
    use super::*;

    /// The direct kernel's output (portable loops: a plain sum over taps), and Winograd's on
    /// every instruction set this CPU runs in `precision` (bf16: where it runs).
    #[allow(clippy::type_complexity)]
    fn outputs(c_in: usize, c_out: usize, three_d: bool, input: [usize; 3], relu: bool, seed: u64, precision: Precision, tile: [usize; 2]) -> (Vec<f32>, Vec<(Isa, Vec<f32>)>) {
        outputs_dilated(c_in, c_out, three_d, input, relu, seed, precision, 1, tile)
    }

    #[allow(clippy::type_complexity, clippy::too_many_arguments)]
    fn outputs_dilated(c_in: usize, c_out: usize, three_d: bool, input: [usize; 3], relu: bool, seed: u64, precision: Precision, k: usize, tile: [usize; 2]) -> (Vec<f32>, Vec<(Isa, Vec<f32>)>) {
        let kernel = if three_d { [3, 3, 3] } else { [1, 3, 3] };
        let pad = [if three_d { 1 } else { 0 }, k, k];
        let taps: usize = kernel.iter().product();
        let weight = values(c_out * c_in * taps, seed);
        let bias = values(c_out, seed + 1);
        let scale: Vec<f32> = values(c_out, seed + 2).iter().map(|v| v + 1.5).collect();
        let shift = values(c_out, seed + 3);
        let x = values(c_in * input.iter().product::<usize>(), seed + 4);
        let direct = DirectConv::new(&weight, c_out, c_in, kernel, pad, pad, [1, k, k], bias.clone(), scale.clone(), shift.clone(), relu)
            .unwrap()
            .with_isa(Isa::Portable)
            .unwrap();
        let mut want = vec![0.0; c_out * input.iter().product::<usize>()];
        direct.run(&x, input, &mut want, None).unwrap();
        let wino = Winograd::new(&weight, c_out, c_in, three_d, tile, bias, scale, shift, relu).unwrap().dilated(k).unwrap();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let got = Isa::supported()
            .into_iter()
            .filter_map(|isa| {
                let conv = wino.clone().with_isa(isa).unwrap().with_precision(precision).ok()?;
                let mut got = vec![f32::NAN; want.len()];
                conv.run(&x, input, &mut got, Some(&pool)).unwrap();
                Some((isa, got))
            })
            .collect();
        (want, got)
    }

    /// The largest difference of `got` from `want`, relative to `want`'s largest magnitude; NaN
    /// (a cell no task wrote) wins.
    fn worst(want: &[f32], got: &[f32]) -> f32 {
        let peak = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        want.iter().zip(got).map(|(a, b)| (a - b).abs() / peak).fold(0.0f32, |m, e| if e.is_nan() || m.is_nan() { f32::NAN } else { m.max(e) })
    }

    fn worst_against_direct(c_in: usize, c_out: usize, three_d: bool, input: [usize; 3], relu: bool, seed: u64, tile: [usize; 2]) -> Vec<(Isa, f32)> {
        let (want, got) = outputs(c_in, c_out, three_d, input, relu, seed, Precision::Fp32, tile);
        got.into_iter().map(|(isa, got)| (isa, worst(&want, &got))).collect()
    }

    /// Every tile: F(2, 3) and F(4, 3) along planes and rows, alone and together.
    const TILE_CASES: [[usize; 2]; 4] = [[2, 2], [4, 4], [2, 4], [4, 2]];

    /// How far float rounding takes a tile's result from the direct kernel's, relative: F(2, 3)'s
    /// transforms have entries 0, ±1 and ±½; F(4, 3)'s up to 8 (and ⅙, 1/24), which scale the
    /// rounding of the sums (4.4e-6 on the 32-to-32 3x3x3 case with F(4, 3) on two axes, 1e-6
    /// with none); a wrong transform is off by the output itself.
    fn tolerance(c_in: usize, tile: [usize; 2]) -> f32 {
        let f4 = tile.iter().filter(|&&m| m == 4).count() as i32;
        2e-6 * (c_in as f32).sqrt() * 4.0 * 2f32.powi(f4)
    }

    /// Odd and even extents (a last tile half outside), widths below one vector, across the
    /// 3-vector task and its remainder, one plane, channel counts that leave a partial block
    /// (and, for bf16, an odd channel count: a half-empty last pair).
    const CASES: [(&str, usize, usize, bool, [usize; 3], bool); 6] = [
        ("3-D 32->32", 32, 32, true, [5, 6, 70], true),
        ("3-D odd extents", 5, 12, true, [3, 7, 13], false),
        ("3-D one plane, narrow", 3, 8, true, [1, 2, 3], true),
        ("3-D wide rows", 4, 16, true, [2, 3, 200], false),
        ("2-D 64->64", 64, 64, false, [1, 9, 41], true),
        ("2-D odd", 7, 20, false, [1, 5, 97], false),
    ];

    #[test]
    fn matches_the_direct_convolution() {
        for tile in TILE_CASES {
            for (what, c_in, c_out, three_d, input, relu) in CASES {
                for (isa, e) in worst_against_direct(c_in, c_out, three_d, input, relu, 17, tile) {
                    assert!(e < tolerance(c_in, if three_d { tile } else { [2, tile[1]] }), "{what}, tile {tile:?}: relative error {e} ({isa})");
                }
            }
        }
    }

    /// Dilated along rows and columns (the network's 2-D layers at dilation 2; larger dilations,
    /// which `fits` leaves to the direct kernel, are computed as well), as phases: extents that
    /// are and are not multiples of the dilation, and below it.
    #[test]
    fn dilated_matches_the_direct_convolution() {
        let cases = [
            ("2-D 128->128 dilation 2", 128, 128, false, [1, 12, 38], 2),
            ("2-D odd dilation 2", 7, 20, false, [1, 9, 45], 2),
            ("2-D dilation 6", 5, 8, false, [1, 13, 50], 6),
            ("2-D dilation 24, rows below it", 3, 8, false, [1, 10, 61], 24),
            ("3-D dilation 2", 6, 16, true, [4, 9, 34], 2),
            ("3-D dilation 3", 4, 12, true, [3, 8, 29], 3),
        ];
        for tile in [[2, 2], [4, 4]] {
            for (what, c_in, c_out, three_d, input, k) in cases {
                let (want, got) = outputs_dilated(c_in, c_out, three_d, input, true, 23, Precision::Fp32, k, tile);
                for (isa, got) in got {
                    let e = worst(&want, &got);
                    assert!(e < tolerance(c_in, tile), "{what}, tile {tile:?}: relative error {e} ({isa})");
                }
            }
        }
    }

    /// bf16 products: the emulation (portable loops) rounds as bf16 does (off the fp32 result by
    /// about bf16's 2^-8, and no more), and the vector kernel computes what it emulates.
    #[test]
    fn bf16_products_match_their_emulation() {
        let mut vector_checked = false;
        for (what, c_in, c_out, three_d, input, relu) in CASES {
            let (want, got) = outputs(c_in, c_out, three_d, input, relu, 29, Precision::Bf16, [2, 2]);
            let emulated = &got.iter().find(|(isa, _)| *isa == Isa::Portable).expect("the portable loops run bf16 everywhere").1;
            let off = worst(&want, emulated);
            assert!(off > 1e-4 && off < 1e-2, "{what}: emulated bf16 off the fp32 direct kernel by {off}");
            for (isa, out) in got.iter().filter(|(isa, _)| *isa != Isa::Portable) {
                let e = worst(emulated, out);
                assert!(e < 2e-6 * (c_in as f32).sqrt() * 4.0, "{what}: {isa} bf16 off its emulation by {e}");
                vector_checked = true;
            }
        }
        assert_eq!(vector_checked, precision::bf16_units(), "the vector kernel runs bf16 exactly where the CPU has it");
        let conv = Winograd::new(&[0.5; 8 * 9], 8, 1, false, [2, 2], vec![0.0; 8], vec![1.0; 8], vec![0.0; 8], false).unwrap();
        if Isa::Avx2.runs_here() {
            assert!(conv.clone().with_isa(Isa::Avx2).unwrap().with_precision(Precision::Bf16).unwrap_err().contains("AVX512-BF16"));
        }
    }

    /// Why [`Tiles::choose`] keeps bf16 on F(2, 3): F(4, 3)'s transforms amplify bf16's rounding
    /// (on the 32-to-32 3x3x3 case 8e-2 of the output's range against 5e-3), and the choice never
    /// pairs them.
    #[test]
    fn bf16_stays_on_f2_tiles() {
        let (c_in, c_out, three_d, input, relu) = (32, 32, true, [5, 6, 70], true);
        let off = |tile| {
            let (want, got) = outputs(c_in, c_out, three_d, input, relu, 29, Precision::Bf16, tile);
            worst(&want, &got.iter().find(|(isa, _)| *isa == Isa::Portable).unwrap().1)
        };
        let (f2, f4) = (off([2, 2]), off([4, 4]));
        assert!(f4 > 5.0 * f2, "bf16 off fp32 by {f2} on F(2, 3), {f4} on F(4, 3)");
        for three_d in [false, true] {
            for precision in [Precision::Fp32, Precision::Bf16] {
                for tiles in [Tiles::F2, Tiles::Chosen] {
                    let (tile, p) = tiles.choose(three_d, precision);
                    assert!(p == Precision::Fp32 || tile[1] == 2, "{tiles:?} {precision:?}: bf16 on {tile:?}");
                    assert_eq!(tile[1] == 4, tiles == Tiles::Chosen && p == Precision::Fp32);
                    assert_eq!(tile[0], if !three_d { 1 } else { tile[1] });
                }
            }
        }
    }

    #[test]
    fn fits_only_stride_1_same_3x3() {
        assert!(Winograd::fits(32, [3, 3, 3], [1; 3], [1; 3], [1; 3], [1; 3]));
        assert!(Winograd::fits(8, [1, 3, 3], [0, 1, 1], [0, 1, 1], [1; 3], [1; 3]));
        assert!(!Winograd::fits(1, [3, 3, 3], [1; 3], [1; 3], [1; 3], [1; 3]), "1-channel heads stay direct");
        assert!(!Winograd::fits(32, [3, 3, 3], [1; 3], [1; 3], [1; 3], [2, 2, 2]), "stride 2");
        assert!(Winograd::fits(32, [1, 3, 3], [0, 2, 2], [0, 2, 2], [1, 2, 2], [1; 3]), "dilated, as phases");
        assert!(Winograd::fits(32, [3, 3, 3], [1, 2, 2], [1, 2, 2], [1, 2, 2], [1; 3]), "dilated in-plane, 3-D");
        assert!(!Winograd::fits(32, [1, 3, 3], [0, 6, 6], [0, 6, 6], [1, 6, 6], [1; 3]), "phases too small to gain");
        assert!(!Winograd::fits(32, [1, 3, 3], [0, 1, 1], [0, 1, 1], [1, 2, 2], [1; 3]), "dilated without its pads");
        assert!(!Winograd::fits(32, [1, 3, 3], [0, 2, 2], [0, 2, 2], [1, 2, 1], [1; 3]), "dilated along rows only");
        assert!(!Winograd::fits(32, [3, 3, 3], [2, 2, 2], [2, 2, 2], [2, 2, 2], [1; 3]), "dilated in depth");
        assert!(!Winograd::fits(32, [3, 3, 3], [1, 2, 2], [1, 2, 2], [2, 2, 2], [1; 3]), "dilated in depth, same pads in-plane");
        assert!(!Winograd::fits(32, [1, 1, 1], [0; 3], [0; 3], [1; 3], [1; 3]), "1x1");
        assert!(Winograd::new(&[0.0; 10], 8, 1, true, [2, 2], vec![0.0; 8], vec![1.0; 8], vec![0.0; 8], false).unwrap_err().contains("weights"));
        assert!(Winograd::new(&[0.0; 8 * 27], 8, 1, true, [3, 2], vec![0.0; 8], vec![1.0; 8], vec![0.0; 8], false).unwrap_err().contains("tile"));
    }
}
