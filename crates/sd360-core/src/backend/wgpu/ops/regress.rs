//! The network's output (SPEC section 2, "Output"): the cost `[D][1][h][w]` upsampled trilinearly
//! to `[B][H][W]` (align_corners = False), softmax over the B bins, disparity `Σ_k p_k · k · bin_deg`,
//! all in one kernel (`shaders/regress.wgsl`) so the upsampled volume is never stored.

use super::super::plan::{human_bytes, Binding, Plan};
use super::super::tensor::GpuTensor;
use crate::error::{Error, Result};
use std::sync::Arc;

/// Output tile of one workgroup and its workgroup-memory patch (must match `shaders/regress.wgsl`).
const TILE_W: usize = 32;
const TILE_H: usize = 8;
const PATCH: usize = 3072;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    levels: u32,
    in_h: u32,
    in_w: u32,
    out_h: u32,
    out_w: u32,
    bins: u32,
    staged: u32,
    patch_rows: u32,
    patch_cols: u32,
    base_cost: u32,
    base_out: u32,
    bin_deg: f32,
}

pub struct Regress {
    num_bins: usize,
    bin_deg: f32,
}

/// The shader's `source`: first and second source index of output index `dst` along an axis of
/// `n_in` -> `n_out` (PyTorch align_corners = False, clamped below at 0), in the same integers.
fn source(dst: usize, n_in: usize, n_out: usize) -> (usize, usize) {
    let num = (2 * dst + 1) * n_in;
    let i0 = if num <= n_out { 0 } else { (num - n_out) / (2 * n_out) }.min(n_in - 1);
    (i0, (i0 + 1).min(n_in - 1))
}

/// The largest source extent of any `tile`-long run of outputs along an axis.
fn patch_extent(n_in: usize, n_out: usize, tile: usize) -> usize {
    (0..n_out.div_ceil(tile))
        .map(|t| {
            let first = source(t * tile, n_in, n_out).0;
            let last = source((t * tile + tile - 1).min(n_out - 1), n_in, n_out).1;
            last - first + 1
        })
        .max()
        .unwrap_or(1)
}

/// How a given cost / output pair is tiled.
struct Geometry {
    patch_rows: usize,
    patch_cols: usize,
    /// Whether every tile's patch of all D levels fits workgroup memory.
    staged: bool,
}

impl Regress {
    pub fn new(plan: &mut Plan, num_bins: usize, bin_deg: f32) -> Result<Self> {
        if num_bins == 0 || num_bins > 1 << 16 {
            return Err(Error::Invalid(format!("regression needs 1 to 65536 disparity bins, got {num_bins}")));
        }
        if !bin_deg.is_finite() {
            return Err(Error::Invalid(format!("regression bin width {bin_deg} is not finite")));
        }
        // Compiled here so a shader problem shows when the model is built, not at the first run.
        let gpu = plan.gpu.clone();
        plan.kernels.pipeline(&gpu, "regress", "regress")?;
        Ok(Self { num_bins, bin_deg })
    }

    /// Dims of the disparity for a cost of `[D, 1, h, w]` at full resolution `[H, W]`.
    pub fn output_dims(height: usize, width: usize) -> [usize; 4] {
        [1, 1, height, width]
    }

    fn geometry(&self, cost: &GpuTensor, disparity: &GpuTensor) -> Geometry {
        let [levels, _, h, w] = cost.dims;
        let [_, _, out_h, out_w] = disparity.dims;
        let patch_rows = patch_extent(h, out_h, TILE_H);
        let patch_cols = patch_extent(w, out_w, TILE_W);
        Geometry { patch_rows, patch_cols, staged: levels * patch_rows * patch_cols <= PATCH }
    }

    /// Records the regression of `cost` (`[D, 1, h, w]`) into `disparity` (`[1, 1, H, W]`, any H, W).
    pub fn record(&self, plan: &mut Plan, label: &str, cost: &GpuTensor, disparity: &GpuTensor) -> Result<()> {
        let [levels, one, h, w] = cost.dims;
        let [d1, c1, out_h, out_w] = disparity.dims;
        if one != 1 || cost.is_empty() {
            return Err(Error::Invalid(format!("{label}: cost {:?} should be [D, 1, h, w], non-empty", cost.dims)));
        }
        if d1 != 1 || c1 != 1 || disparity.is_empty() {
            return Err(Error::Invalid(format!("{label}: disparity {:?} should be [1, 1, H, W], non-empty", disparity.dims)));
        }
        if Arc::ptr_eq(&cost.buffer, &disparity.buffer) {
            return Err(Error::Invalid(format!("{label}: cost and disparity share one buffer")));
        }
        // The shader's integer source positions compute (2·out + 1)·in in u32.
        for (what, n_in, n_out) in [("rows", h, out_h), ("columns", w, out_w), ("levels", levels, self.num_bins)] {
            if (2 * n_out as u64 + 1) * n_in as u64 > u32::MAX as u64 {
                return Err(Error::Invalid(format!("{label}: resizing {n_in} to {n_out} {what} is too large for the kernel")));
            }
        }
        for (what, t) in [("cost", cost), ("disparity", disparity)] {
            if t.len() > plan.max_binding_floats() {
                return Err(Error::Invalid(format!(
                    "{label}: the {what} {:?} ({}) exceeds the device's storage binding limit of {}",
                    t.dims,
                    human_bytes((t.len() * 4) as u64),
                    human_bytes(plan.max_binding_bytes() as u64)
                )));
            }
        }
        let geo = self.geometry(cost, disparity);
        let (_, _, base_cost) = plan.storage_range(0, cost.len())?;
        let (_, _, base_out) = plan.storage_range(0, disparity.len())?;
        let params = Params {
            levels: levels as u32,
            in_h: h as u32,
            in_w: w as u32,
            out_h: out_h as u32,
            out_w: out_w as u32,
            bins: self.num_bins as u32,
            staged: geo.staged as u32,
            patch_rows: geo.patch_rows as u32,
            patch_cols: geo.patch_cols as u32,
            base_cost,
            base_out,
            bin_deg: self.bin_deg,
        };
        plan.dispatch(
            label,
            "regress",
            "regress",
            &[
                Binding::Storage { buffer: &cost.buffer, offset: 0, len: cost.len() },
                Binding::Storage { buffer: &disparity.buffer, offset: 0, len: disparity.len() },
                Binding::Uniform(bytemuck::bytes_of(&params)),
            ],
            [out_w.div_ceil(TILE_W) as u32, out_h.div_ceil(TILE_H) as u32, 1],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{gpu, random, run_and_read, upload};
    use super::*;

    /// PyTorch's `area_pixel_compute_source_index` (align_corners = False) and its neighbours,
    /// written independently of the kernel's integer form.
    fn src(dst: usize, n_in: usize, n_out: usize) -> (usize, usize, f64) {
        let s = ((dst as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).max(0.0);
        let i0 = s.floor() as usize;
        (i0, (i0 + 1).min(n_in - 1), s - i0 as f64)
    }

    /// The unfused computation: the whole [B][H][W] trilinear volume, then softmax and the
    /// weighted sum, in f64.
    fn reference(cost: &[f32], [d, h, w]: [usize; 3], bins: usize, out_h: usize, out_w: usize, bin_deg: f64) -> Vec<f32> {
        let at = |l: usize, y: usize, x: usize| cost[(l * h + y) * w + x] as f64;
        let mut volume = vec![0.0f64; bins * out_h * out_w];
        for k in 0..bins {
            let (k0, k1, tk) = src(k, d, bins);
            for y in 0..out_h {
                let (y0, y1, ty) = src(y, h, out_h);
                for x in 0..out_w {
                    let (x0, x1, tx) = src(x, w, out_w);
                    let mut v = 0.0;
                    for (l, wl) in [(k0, 1.0 - tk), (k1, tk)] {
                        for (yy, wy) in [(y0, 1.0 - ty), (y1, ty)] {
                            for (xx, wx) in [(x0, 1.0 - tx), (x1, tx)] {
                                v += wl * wy * wx * at(l, yy, xx);
                            }
                        }
                    }
                    volume[(k * out_h + y) * out_w + x] = v;
                }
            }
        }
        let plane = out_h * out_w;
        (0..plane)
            .map(|i| {
                let max = (0..bins).map(|k| volume[k * plane + i]).fold(f64::MIN, f64::max);
                let e: Vec<f64> = (0..bins).map(|k| (volume[k * plane + i] - max).exp()).collect();
                let total: f64 = e.iter().sum();
                (e.iter().enumerate().map(|(k, e)| e / total * k as f64 * bin_deg).sum::<f64>()) as f32
            })
            .collect()
    }

    /// Runs the kernel; `None` when GPU tests are skipped. Also returns whether the patch was staged.
    fn run(cost: &[f32], dims: [usize; 3], bins: usize, out_h: usize, out_w: usize, bin_deg: f32) -> Option<(Vec<f32>, bool)> {
        let mut plan = Plan::new(gpu()?);
        let c = upload(&mut plan, [dims[0], 1, dims[1], dims[2]], cost);
        let out = plan.tensor("disparity", Regress::output_dims(out_h, out_w)).unwrap();
        let op = Regress::new(&mut plan, bins, bin_deg).unwrap();
        let staged = op.geometry(&c, &out).staged;
        op.record(&mut plan, "regress", &c, &out).unwrap();
        Some((run_and_read(&plan, &out), staged))
    }

    /// Asserts every disparity is within `tol` degrees of the reference.
    fn assert_abs(got: &[f32], want: &[f32], tol: f32, what: &str) {
        assert_eq!(got.len(), want.len());
        let (i, err) = got.iter().zip(want).map(|(g, w)| (g - w).abs()).enumerate().fold((0, 0.0f32), |a, b| if !(b.1 <= a.1) { b } else { a });
        eprintln!("{what}: max error {err:.2e}°");
        assert!(err <= tol, "{what}: pixel {i} is {} but should be {} (error {err:.2e}° > {tol:.0e}°)", got[i], want[i]);
    }

    const BINS: usize = 204;
    const BIN_DEG: f32 = 1.0 / 3.0;

    /// D = 51 -> B = 204 and 4x in space on several shapes, costs uniform in ±10 (peaky softmax).
    #[test]
    fn matches_unfused_reference() {
        for (seed, (h, w)) in [(4, 6), (5, 7), (6, 9)].into_iter().enumerate() {
            let dims = [51, h, w];
            let cost: Vec<f32> = random(51 * h * w, 10 + seed as u64).iter().map(|v| v * 10.0).collect();
            let Some((got, staged)) = run(&cost, dims, BINS, 4 * h, 4 * w, BIN_DEG) else { return };
            assert!(staged, "a 4x upsampling tile fits workgroup memory");
            let want = reference(&cost, dims, BINS, 4 * h, 4 * w, BIN_DEG as f64);
            assert_abs(&got, &want, 1e-4, &format!("cost 51x{h}x{w}"));
        }
    }

    /// Output sizes that are not multiples of 4 (nor of the 8x32 tile) test the interpolation
    /// arithmetic: cost 51x5x7 -> 17x30, and one wider than a tile, 51x9x11 -> 37x45.
    #[test]
    fn non_multiple_output_size() {
        for (seed, (h, w, out_h, out_w)) in [(5, 7, 17, 30), (9, 11, 37, 45)].into_iter().enumerate() {
            let dims = [51, h, w];
            let cost: Vec<f32> = random(51 * h * w, 20 + seed as u64).iter().map(|v| v * 10.0).collect();
            let Some((got, staged)) = run(&cost, dims, BINS, out_h, out_w, BIN_DEG) else { return };
            assert!(staged);
            let want = reference(&cost, dims, BINS, out_h, out_w, BIN_DEG as f64);
            assert_abs(&got, &want, 1e-4, &format!("51x{h}x{w} -> {out_h}x{out_w}"));
        }
    }

    /// Downsampling in space: a tile's patch of all levels exceeds workgroup memory, so the kernel
    /// reads the cost directly.
    #[test]
    fn unstaged_downsampling() {
        let dims = [51, 40, 70];
        let cost: Vec<f32> = random(dims.iter().product(), 30).iter().map(|v| v * 10.0).collect();
        let Some((got, staged)) = run(&cost, dims, BINS, 9, 33, BIN_DEG) else { return };
        assert!(!staged, "a 40x70 patch of 51 levels cannot be staged");
        assert_abs(&got, &reference(&cost, dims, BINS, 9, 33, BIN_DEG as f64), 1e-4, "51x40x70 -> 9x33");
    }

    /// One level dominates everywhere (+40 over costs in ±1): the softmax is a near one-hot peak
    /// around the bins interpolated from that level.
    #[test]
    fn dominant_bin() {
        let (h, w) = (4, 6);
        let dims = [51, h, w];
        let peak = 20;
        let mut cost = random(51 * h * w, 40);
        cost[peak * h * w..(peak + 1) * h * w].iter_mut().for_each(|v| *v += 40.0);
        let Some((got, _)) = run(&cost, dims, BINS, 4 * h, 4 * w, BIN_DEG) else { return };
        let want = reference(&cost, dims, BINS, 4 * h, 4 * w, BIN_DEG as f64);
        assert_abs(&got, &want, 1e-4, "dominant level");
        // Bin k samples level k/4 − 0.375: bins 81 and 82 (levels 19.875, 20.125) weigh level 20 by
        // 0.875, bins 80 and 83 by 0.625 (e^-10 less), so the disparity lies between bins 81 and 82.
        for (i, g) in got.iter().enumerate() {
            assert!(*g > 81.0 / 3.0 && *g < 82.0 / 3.0, "pixel {i}: {g}° is not between the dominant bins 81 and 82");
        }
    }

    /// A tiny case by hand: cost D = 2 levels of 1 x 2 -> B = 4 bins of 1 x 4, bin width 1.
    /// Every axis is 2 -> 4, src = (dst + 0.5)·0.5 − 0.5 = −0.25 (clamped to 0), 0.25, 0.75, 1.25:
    /// weights of (index 0, index 1) are (1, 0), (0.75, 0.25), (0.25, 0.75), (0, 1) (the last has
    /// i0 = 1 = i1). Level 0 = [0, 4], level 1 = [4, 0], so in x: L0 = [0, 1, 3, 4], L1 = [4, 3, 1, 0],
    /// and the bins at pixel X are v_k = (1 − a_k)·L0[X] + a_k·L1[X] with a = (0, 0.25, 0.75, 1):
    /// X 0: [0, 1, 3, 4]; X 1: [1, 1.5, 2.5, 3]; X 2: [3, 2.5, 1.5, 1]; X 3: [4, 3, 1, 0].
    #[test]
    fn hand_computed_tiny_case() {
        let cost = [0.0, 4.0, 4.0, 0.0];
        let Some((got, _)) = run(&cost, [2, 1, 2], 4, 1, 4, 1.0) else { return };
        let bins = [[0.0, 1.0, 3.0, 4.0], [1.0, 1.5, 2.5, 3.0], [3.0, 2.5, 1.5, 1.0], [4.0, 3.0, 1.0, 0.0f64]];
        for (x, v) in bins.iter().enumerate() {
            let e: Vec<f64> = v.iter().map(|v| v.exp()).collect();
            let want = (e[1] + 2.0 * e[2] + 3.0 * e[3]) / e.iter().sum::<f64>();
            assert!((got[x] as f64 - want).abs() < 1e-5, "pixel {x}: {} but by hand {want}", got[x]);
        }
        // Symmetry of the case: d(X) + d(3 − X) = 3.
        assert!((got[0] + got[3] - 3.0).abs() < 1e-5 && (got[1] + got[2] - 3.0).abs() < 1e-5, "{got:?}");
    }

    #[test]
    fn rejects_bad_shapes() {
        let Some(g) = gpu() else { return };
        let mut plan = Plan::new(g);
        assert!(Regress::new(&mut plan, 0, BIN_DEG).is_err());
        assert!(Regress::new(&mut plan, BINS, f32::NAN).is_err());
        let op = Regress::new(&mut plan, BINS, BIN_DEG).unwrap();
        let cost = plan.tensor("cost", [51, 2, 4, 4]).unwrap();
        let out = plan.tensor("out", [1, 1, 16, 16]).unwrap();
        assert!(op.record(&mut plan, "r", &cost, &out).is_err(), "cost with 2 channels");
        let cost = plan.tensor("cost", [51, 1, 4, 4]).unwrap();
        let out2 = plan.tensor("out", [2, 1, 16, 16]).unwrap();
        assert!(op.record(&mut plan, "r", &cost, &out2).is_err(), "disparity with 2 levels");
        assert!(op.record(&mut plan, "r", &cost, &out).is_ok());
    }
}
