//! The network's tail in one op of ours: trilinear upsampling of the `[D, H, W]` cost volume to
//! `[K, out_h, out_w]`, softmax over the K bins and the expectation of the bin values.
//!
//! The banded rewrite in [`super::rewrite::regression`] does this with dense products by the
//! interpolation matrices, which are almost all zeros (two taps per row): 45 GFLOP at 512x1024
//! and a tenth of the CPU run with the softmax. Here each output row interpolates its two input
//! rows, then its columns, then per 16 output pixels (one vector) the K bins two taps at a time,
//! with the softmax's maximum, exponentials and both sums in registers: no volume is ever made.
//! The bins loop has an AVX-512 (16 pixels), an AVX2 (8 pixels) and a portable version ([`Isa`]).

use std::sync::Arc;

use tract_onnx::model::ParsingContext;
use tract_onnx::pb;
use tract_onnx::tract_hir::internal::*;

use super::direct_conv::{isa_attr, node_isa, with_plan_pool};
use super::isa::Isa;
use super::graph::{attr_float, attr_int, node, splice};
use super::patterns::{linear_weights, RegressionMatch};

/// The ONNX op type of the fused tail (not a standard op: only our loader knows it).
pub const OP_TYPE: &str = "Sd360Regression";

pub fn register(onnx: &mut tract_onnx::model::Onnx) {
    onnx.op_register.insert(OP_TYPE, build);
}

/// Replaces the exported tail (Resize, Gather, Softmax, Mul, ReduceSum) by one node that runs on
/// `isa`.
pub fn fused_regression(g: &mut pb::GraphProto, m: RegressionMatch, isa: Isa) -> String {
    let RegressionMatch { nodes, cost, bins, k, out_h, out_w, .. } = m;
    let out = g.node[nodes[4]].output[0].clone();
    let attrs = vec![attr_float("bins", &bins), attr_int("out_h", out_h as i64), attr_int("out_w", out_w as i64), isa_attr(isa)];
    let new = vec![node(OP_TYPE, &[&cost], &[&out], attrs)];
    splice(g, &nodes, nodes[0], new, Vec::new(), &out);
    format!("regression: trilinear resize, softmax and expectation fused in sd360's {isa} kernel (no {k}x{out_h}x{out_w} volume)")
}

fn build(_ctx: &ParsingContext, nd: &pb::NodeProto) -> TractResult<(Box<dyn InferenceOp>, Vec<String>)> {
    let bins = nd.get_attr_slice::<f32>("bins")?.to_vec();
    let out_h: usize = nd.get_attr("out_h")?;
    let out_w: usize = nd.get_attr("out_w")?;
    ensure!(!bins.is_empty() && out_h > 0 && out_w > 0, "{OP_TYPE} {}: empty output", nd.name);
    let isa = node_isa(nd)?;
    Ok((expand(Regression { bins: Arc::new(bins), out_h, out_w, isa }), vec![]))
}

/// `[n, 1, D, H, W]` costs to `[n, out_h, out_w]` expected bin values.
#[derive(Debug, Clone, PartialEq)]
pub struct Regression {
    bins: Arc<Vec<f32>>,
    out_h: usize,
    out_w: usize,
    /// Runs on this CPU (`node_isa` checked).
    isa: Isa,
}
impl Eq for Regression {}

/// Two-tap linear interpolation (half-pixel centres, edges clamped): per output index, the two
/// input indices and the second one's weight, from the same weights as the banded rewrite.
fn taps(n_out: usize, n_in: usize) -> Vec<(usize, usize, f32)> {
    let m = linear_weights(n_out, n_in);
    (0..n_out)
        .map(|o| {
            let row = &m[o * n_in..(o + 1) * n_in];
            let i0 = row.iter().position(|&v| v != 0.0).unwrap_or(0);
            let i1 = (i0 + 1).min(n_in - 1);
            let w1 = if i1 == i0 { 0.0 } else { row[i1] };
            (i0, i1, w1)
        })
        .collect()
}

impl Regression {
    /// One image: `cost` is `[d][h][w]`, `out` `[out_h][out_w]`.
    fn run(&self, cost: &[f32], [d, h, w]: [usize; 3], out: &mut [f32], pool: Option<&rayon::ThreadPool>) {
        let (ty, tx, tk) = (taps(self.out_h, h), taps(self.out_w, w), taps(self.bins.len(), d));
        // `plane` is one task's scratch, reused from row to row: made per row it was 0.2 MiB,
        // above glibc's mmap threshold (64 KiB in `sd360`), a map and unmap per output row
        let row = |plane: &mut Vec<f32>, (y, dst): (usize, &mut [f32])| {
            // the two input rows interpolated, then the columns: plane[dd][x]
            let (h0, h1, fy) = ty[y];
            for dd in 0..d {
                let r0 = &cost[(dd * h + h0) * w..][..w];
                let r1 = &cost[(dd * h + h1) * w..][..w];
                for (x, p) in plane[dd * self.out_w..][..self.out_w].iter_mut().enumerate() {
                    let (w0, w1, fx) = tx[x];
                    let a = r0[w0] + fx * (r0[w1] - r0[w0]);
                    let b = r1[w0] + fx * (r1[w1] - r1[w0]);
                    *p = a + fy * (b - a);
                }
            }
            // SAFETY: the CPU runs `self.isa` (`node_isa`); slices are sized above.
            #[cfg(target_arch = "x86_64")]
            match self.isa {
                Isa::Avx512 => return unsafe { expect_avx512(plane, self.out_w, &tk, &self.bins, dst) },
                Isa::Avx2 => return unsafe { expect_avx2(plane, self.out_w, &tk, &self.bins, dst) },
                Isa::Portable => {}
            }
            expect_portable(plane, self.out_w, &tk, &self.bins, dst);
        };
        let scratch = || vec![0.0f32; d * self.out_w];
        match pool {
            Some(pool) if pool.current_num_threads() > 1 => {
                use rayon::prelude::*;
                pool.install(|| out.par_chunks_mut(self.out_w).enumerate().for_each_init(scratch, row));
            }
            _ => {
                let mut plane = scratch();
                out.chunks_mut(self.out_w).enumerate().for_each(|item| row(&mut plane, item));
            }
        }
    }
}

/// Per pixel x: the bins' costs `q_j = plane[d0_j][x] + f_j (plane[d1_j][x] - plane[d0_j][x])`,
/// then `sum_j softmax(q)_j bins_j`.
fn expect_portable(plane: &[f32], out_w: usize, tk: &[(usize, usize, f32)], bins: &[f32], dst: &mut [f32]) {
    let mut q = vec![0.0f32; tk.len()];
    for (x, o) in dst.iter_mut().enumerate() {
        let mut max = f32::NEG_INFINITY;
        for (qj, &(d0, d1, f)) in q.iter_mut().zip(tk) {
            let (a, b) = (plane[d0 * out_w + x], plane[d1 * out_w + x]);
            *qj = a + f * (b - a);
            max = max.max(*qj);
        }
        let (mut sum, mut weighted) = (0.0f32, 0.0f32);
        for (qj, bin) in q.iter().zip(bins) {
            let e = (qj - max).exp();
            sum += e;
            weighted += e * bin;
        }
        *o = weighted / sum;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn expect_avx512(plane: &[f32], out_w: usize, tk: &[(usize, usize, f32)], bins: &[f32], dst: &mut [f32]) {
    use std::arch::x86_64::*;
    let k = tk.len();
    let mut q = vec![_mm512_setzero_ps(); k];
    let p = plane.as_ptr();
    let mut x = 0;
    while x < out_w {
        let lanes = (out_w - x).min(16);
        let mask: __mmask16 = ((1u32 << lanes) - 1) as __mmask16;
        let mut max = _mm512_set1_ps(f32::NEG_INFINITY);
        for (j, &(d0, d1, f)) in tk.iter().enumerate() {
            let a = _mm512_maskz_loadu_ps(mask, p.add(d0 * out_w + x));
            let b = _mm512_maskz_loadu_ps(mask, p.add(d1 * out_w + x));
            let v = _mm512_fmadd_ps(_mm512_set1_ps(f), _mm512_sub_ps(b, a), a);
            q[j] = v;
            max = _mm512_max_ps(max, v);
        }
        let (mut sum, mut weighted) = (_mm512_setzero_ps(), _mm512_setzero_ps());
        for (qj, &bin) in q.iter().zip(bins) {
            let e = exp_avx512(_mm512_sub_ps(*qj, max));
            sum = _mm512_add_ps(sum, e);
            weighted = _mm512_fmadd_ps(e, _mm512_set1_ps(bin), weighted);
        }
        _mm512_mask_storeu_ps(dst.as_mut_ptr().add(x), mask, _mm512_div_ps(weighted, sum));
        x += 16;
    }
}

/// e^x for x <= 0 (a softmax's shifted logits): x = n ln2 + r, |r| <= ln2 / 2, e^r by a degree-6
/// polynomial (relative error about 2e-7, as f32's own rounding), times 2^n by `scalef`
/// (underflows to 0 below -87 like `f32::exp`).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn exp_avx512(x: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512 {
    use std::arch::x86_64::*;
    let x = _mm512_max_ps(x, _mm512_set1_ps(-104.0));
    let n = _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm512_mul_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E)));
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_HI), x);
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(LN2_LO), r);
    let mut y = _mm512_set1_ps(EXP_POLY[0]);
    for &ci in &EXP_POLY[1..] {
        y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(ci));
    }
    _mm512_scalef_ps(y, n)
}

/// ln 2 in two parts (Cody-Waite): r = x - n ln2 keeps its low bits.
const LN2_HI: f32 = 0.693_145_75;
const LN2_LO: f32 = 1.428_606_8e-6;
/// e^r, |r| <= ln2 / 2, by Horner: the Taylor coefficients of degree 6 down to 0.
const EXP_POLY: [f32; 7] = [1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0];

/// [`expect_avx512`] on 8 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn expect_avx2(plane: &[f32], out_w: usize, tk: &[(usize, usize, f32)], bins: &[f32], dst: &mut [f32]) {
    use std::arch::x86_64::*;
    let k = tk.len();
    let mut q = vec![_mm256_setzero_ps(); k];
    let p = plane.as_ptr();
    let lane = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let mut x = 0;
    while x < out_w {
        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32((out_w - x).min(8) as i32), lane);
        let mut max = _mm256_set1_ps(f32::NEG_INFINITY);
        for (j, &(d0, d1, f)) in tk.iter().enumerate() {
            let a = _mm256_maskload_ps(p.add(d0 * out_w + x), mask);
            let b = _mm256_maskload_ps(p.add(d1 * out_w + x), mask);
            let v = _mm256_fmadd_ps(_mm256_set1_ps(f), _mm256_sub_ps(b, a), a);
            q[j] = v;
            max = _mm256_max_ps(max, v);
        }
        let (mut sum, mut weighted) = (_mm256_setzero_ps(), _mm256_setzero_ps());
        for (qj, &bin) in q.iter().zip(bins) {
            let e = exp_avx2(_mm256_sub_ps(*qj, max));
            sum = _mm256_add_ps(sum, e);
            weighted = _mm256_fmadd_ps(e, _mm256_set1_ps(bin), weighted);
        }
        _mm256_maskstore_ps(dst.as_mut_ptr().add(x), mask, _mm256_div_ps(weighted, sum));
        x += 8;
    }
}

/// [`exp_avx512`] without `scalef`: 2^n is built in the exponent bits, so x is clamped at -87
/// (n >= -126, the smallest normal). Below that it returns about e^-87 = 1.6e-38 rather than
/// less: in a softmax whose largest term is e^0 = 1, 204 such terms change nothing in f32.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn exp_avx2(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let x = _mm256_max_ps(x, _mm256_set1_ps(-87.0));
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(x, _mm256_set1_ps(std::f32::consts::LOG2_E)));
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_HI), x);
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_LO), r);
    let mut y = _mm256_set1_ps(EXP_POLY[0]);
    for &ci in &EXP_POLY[1..] {
        y = _mm256_fmadd_ps(y, r, _mm256_set1_ps(ci));
    }
    let two_n = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127))));
    _mm256_mul_ps(y, two_n)
}

impl Expansion for Regression {
    fn name(&self) -> StaticName {
        OP_TYPE.into()
    }

    fn rules<'r, 'p: 'r, 's: 'r>(&'s self, s: &mut Solver<'r>, inputs: &'p [TensorProxy], outputs: &'p [TensorProxy]) -> InferenceResult {
        check_input_arity(inputs, 1)?;
        check_output_arity(outputs, 1)?;
        s.equals(&inputs[0].datum_type, f32::datum_type())?;
        s.equals(&outputs[0].datum_type, f32::datum_type())?;
        s.equals(&inputs[0].rank, 5)?;
        s.equals(&outputs[0].rank, 3)?;
        s.equals(&outputs[0].shape[0], &inputs[0].shape[0])?;
        s.equals(&outputs[0].shape[1], self.out_h.to_dim())?;
        s.equals(&outputs[0].shape[2], self.out_w.to_dim())
    }

    fn wire(&self, prefix: &str, model: &mut TypedModel, inputs: &[OutletId]) -> TractResult<TVec<OutletId>> {
        model.wire_node(prefix, self.clone(), inputs)
    }
}

impl Op for Regression {
    fn name(&self) -> StaticName {
        OP_TYPE.into()
    }

    op_as_typed_op!();
}

impl EvalOp for Regression {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = args_1!(inputs);
        let shape = x.shape().to_vec();
        let [n, 1, d, h, w] = shape[..] else { bail!("{OP_TYPE}: input shape {shape:?}") };
        let mut y = Tensor::zero::<f32>(&[n, self.out_h, self.out_w])?;
        {
            let xs = x.try_as_plain_ram()?;
            let xs = xs.as_slice::<f32>()?;
            let mut yv = y.try_as_plain_ram_mut()?;
            let ys = yv.as_slice_mut::<f32>()?;
            with_plan_pool(|pool| {
                for (xn, yn) in xs.chunks_exact(d * h * w).zip(ys.chunks_exact_mut(self.out_h * self.out_w)) {
                    self.run(xn, [d, h, w], yn, pool);
                }
            });
        }
        Ok(tvec!(y.into_tvalue()))
    }
}

impl TypedOp for Regression {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        Ok(tvec!(f32::fact([inputs[0].shape[0].clone(), self.out_h.to_dim(), self.out_w.to_dim()])))
    }

    as_op!();
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The textbook tail: the full trilinear volume, then softmax and expectation, in f64.
    fn reference(cost: &[f32], [d, h, w]: [usize; 3], bins: &[f32], out_h: usize, out_w: usize) -> Vec<f32> {
        let (mk, mh, mw) = (linear_weights(bins.len(), d), linear_weights(out_h, h), linear_weights(out_w, w));
        let mut out = vec![0.0; out_h * out_w];
        for y in 0..out_h {
            for x in 0..out_w {
                let q: Vec<f64> = (0..bins.len())
                    .map(|j| {
                        let mut s = 0.0f64;
                        for (dd, hh, ww) in (0..d).flat_map(|a| (0..h).flat_map(move |b| (0..w).map(move |c| (a, b, c)))) {
                            let wt = mk[j * d + dd] as f64 * mh[y * h + hh] as f64 * mw[x * w + ww] as f64;
                            s += wt * cost[(dd * h + hh) * w + ww] as f64;
                        }
                        s
                    })
                    .collect();
                let max = q.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = q.iter().map(|v| (v - max).exp()).collect();
                let sum: f64 = e.iter().sum();
                out[y * out_w + x] = (e.iter().zip(bins).map(|(e, b)| e * *b as f64).sum::<f64>() / sum) as f32;
            }
        }
        out
    }

    #[test]
    fn matches_the_full_volume_softmax_and_expectation() {
        let (d, h, w, out_h, out_w) = (6, 3, 5, 9, 37); // 37 columns: two full vectors and a tail
        let bins: Vec<f32> = (0..4 * d).map(|j| j as f32 * 0.9).collect();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        // logits spread over +-6, and over +-150 (exponents below -87: the underflow clamps; the
        // logits' own f32 rounding, 1e-5 at 150, moves the result by as much)
        for (spread, tolerance) in [(12.0f32, 2e-5), (300.0, 1e-4)] {
            let mut s = 7u64;
            let cost: Vec<f32> = (0..d * h * w)
                .map(|_| {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * spread
                })
                .collect();
            let want = reference(&cost, [d, h, w], &bins, out_h, out_w);
            for isa in Isa::supported() {
                let op = Regression { bins: Arc::new(bins.clone()), out_h, out_w, isa };
                let mut got = vec![f32::NAN; out_h * out_w];
                op.run(&cost, [d, h, w], &mut got, Some(&pool));
                let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0f32, |m, e| if e.is_nan() || m.is_nan() { f32::NAN } else { m.max(e) });
                // bins up to 21.6: a few ulps of the result
                assert!(worst < tolerance, "{isa}, spread {spread}: largest difference {worst}");
            }
        }
    }
}
