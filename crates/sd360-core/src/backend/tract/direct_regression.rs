//! The network's tail in one op of ours: trilinear upsampling of the `[D, H, W]` cost volume to
//! `[K, out_h, out_w]`, softmax over the K bins and the expectation of the bin values.
//!
//! The banded rewrite in [`super::rewrite::regression`] does this with dense products by the
//! interpolation matrices, which are almost all zeros (two taps per row): 45 GFLOP at 512x1024
//! and a tenth of the CPU run with the softmax. Here each output row interpolates its two input
//! rows, then its columns, then per 16 output pixels (one vector) the K bins two taps at a time,
//! with the softmax's maximum, exponentials and both sums in registers: no volume is ever made.

use std::sync::Arc;

use tract_onnx::model::ParsingContext;
use tract_onnx::pb;
use tract_onnx::tract_hir::internal::*;

use super::direct_conv::with_plan_pool;
use super::direct_conv_kernel::accelerated;
use super::rewrite::{attr_float, attr_int, linear_weights, node, splice, RegressionMatch};

/// The ONNX op type of the fused tail (not a standard op: only our loader knows it).
pub const OP_TYPE: &str = "Sd360Regression";

pub fn register(onnx: &mut tract_onnx::model::Onnx) {
    onnx.op_register.insert(OP_TYPE, build);
}

/// Replaces the exported tail (Resize, Gather, Softmax, Mul, ReduceSum) by one node.
pub fn fused_regression(g: &mut pb::GraphProto, m: RegressionMatch) -> String {
    let RegressionMatch { nodes, cost, bins, k, out_h, out_w, .. } = m;
    let out = g.node[nodes[4]].output[0].clone();
    let attrs = vec![attr_float("bins", &bins), attr_int("out_h", out_h as i64), attr_int("out_w", out_w as i64)];
    let new = vec![node(OP_TYPE, &[&cost], &[&out], attrs)];
    splice(g, &nodes, nodes[0], new, Vec::new(), &out);
    format!("regression: trilinear resize, softmax and expectation fused in sd360's kernel (no {k}x{out_h}x{out_w} volume)")
}

fn build(_ctx: &ParsingContext, nd: &pb::NodeProto) -> TractResult<(Box<dyn InferenceOp>, Vec<String>)> {
    let bins = nd.get_attr_slice::<f32>("bins")?.to_vec();
    let out_h: usize = nd.get_attr("out_h")?;
    let out_w: usize = nd.get_attr("out_w")?;
    ensure!(!bins.is_empty() && out_h > 0 && out_w > 0, "{OP_TYPE} {}: empty output", nd.name);
    Ok((expand(Regression { bins: Arc::new(bins), out_h, out_w }), vec![]))
}

/// `[n, 1, D, H, W]` costs to `[n, out_h, out_w]` expected bin values.
#[derive(Debug, Clone, PartialEq)]
pub struct Regression {
    bins: Arc<Vec<f32>>,
    out_h: usize,
    out_w: usize,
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
    /// One image: `cost` is `[d][h][w]`, `out` `[out_h][out_w]`; on the vector kernel when
    /// `fast` (which the CPU must have).
    fn run(&self, cost: &[f32], [d, h, w]: [usize; 3], out: &mut [f32], pool: Option<&rayon::ThreadPool>, fast: bool) {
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
            #[cfg(target_arch = "x86_64")]
            if fast {
                // SAFETY: the CPU has AVX-512 (`accelerated`); slices are sized above.
                return unsafe { expect_avx512(plane, self.out_w, &tk, &self.bins, dst) };
            }
            let _ = fast;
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
    // r = x - n ln2 in two parts (Cody-Waite), so r keeps its low bits
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693_145_75), x);
    let r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.428_606_8e-6), r);
    let c = [1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5, 1.0, 1.0f32];
    let mut y = _mm512_set1_ps(c[0]);
    for &ci in &c[1..] {
        y = _mm512_fmadd_ps(y, r, _mm512_set1_ps(ci));
    }
    _mm512_scalef_ps(y, n)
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
                    self.run(xn, [d, h, w], yn, pool, accelerated());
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
        let mut s = 7u64;
        let cost: Vec<f32> = (0..d * h * w)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 12.0 // logits spread over +-6
            })
            .collect();
        let bins: Vec<f32> = (0..4 * d).map(|j| j as f32 * 0.9).collect();
        let op = Regression { bins: Arc::new(bins.clone()), out_h, out_w };
        let want = reference(&cost, [d, h, w], &bins, out_h, out_w);
        let mut got = vec![f32::NAN; out_h * out_w];
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        op.run(&cost, [d, h, w], &mut got, Some(&pool), accelerated());
        let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0f32, |m, e| if e.is_nan() || m.is_nan() { f32::NAN } else { m.max(e) });
        // bins up to 21.6: a few ulps of the result
        assert!(worst < 2e-5, "largest difference {worst} (vector kernel: {})", accelerated());
        let mut portable = vec![f32::NAN; out_h * out_w];
        op.run(&cost, [d, h, w], &mut portable, None, false);
        let worst = want.iter().zip(&portable).map(|(a, b)| (a - b).abs()).fold(0.0f32, |m, e| if e.is_nan() || m.is_nan() { f32::NAN } else { m.max(e) });
        assert!(worst < 2e-5, "portable loops: largest difference {worst}");
    }
}
