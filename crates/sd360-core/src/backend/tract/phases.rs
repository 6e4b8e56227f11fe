//! A convolution dilated by `k` along rows and columns as `k²` undilated ones (issue 19).
//!
//! With dilation `k` and "same" pads `k`, output cell `(k·r + p, k·c + q)` reads only the input
//! cells `(k·(r + i) + p, k·(c + j) + q)`, `i, j ∈ {-1, 0, 1}`: the cells of the same phase
//! `(p, q)`, and those outside the image are exactly the ones outside the phase. So each phase
//! is a plain pad-1 convolution of the phase's own cells, which the Winograd kernel computes
//! (the network's 128-channel layers at dilation 2 took 10 % of the CPU time on the direct
//! kernel). The phases are copied out and back: two passes over input and output against
//! hundreds of multiply-adds per cell.

use super::direct_conv_kernel::each_task;

/// Runs `conv` (an undilated convolution of `c_in` to `c_out` channels over `[depth][rows][cols]`
/// volumes, writing every output cell) on each phase of `x` (`[c_in][input]`), and puts its
/// outputs in place in `y` (`[c_out][input]`).
#[allow(clippy::too_many_arguments)]
pub(super) fn run_phases(
    dilation: usize,
    c_in: usize,
    c_out: usize,
    x: &[f32],
    input: [usize; 3],
    y: &mut [f32],
    pool: Option<&rayon::ThreadPool>,
    conv: impl Fn(&[f32], [usize; 3], &mut [f32]) -> Result<(), String>,
) -> Result<(), String> {
    let [d, h, w] = input;
    let k = dilation;
    if k == 0 || x.len() != c_in * d * h * w || y.len() != c_out * d * h * w {
        return Err(format!("dilation {k}, buffers of {} and {} values for {input:?}", x.len(), y.len()));
    }
    // phase (0, 0) is the largest: one pair of buffers serves every phase
    let most = d * h.div_ceil(k) * w.div_ceil(k);
    let (mut xp, mut yp) = (vec![0.0f32; c_in * most], vec![0.0f32; c_out * most]);
    for p in 0..k.min(h) {
        for q in 0..k.min(w) {
            let phase = [d, (h - p).div_ceil(k), (w - q).div_ceil(k)];
            let n: usize = phase.iter().product();
            let (xs, ys) = (&mut xp[..c_in * n], &mut yp[..c_out * n]);
            let at = Phase { input, k, p, q, rows: phase[1], cols: phase[2] };
            for_planes(pool, xs, at.size(), |plane, out| at.gather(&x[plane * h * w..][..h * w], out));
            conv(xs, phase, ys)?;
            let ys: &[f32] = ys;
            let out = SharedPlanes(y.as_mut_ptr());
            let scatter = |plane: usize| {
                // SAFETY: each plane of `y` is written by one call, the phase's cells of it only
                // (phases are disjoint), and `y` outlives the loop.
                unsafe { at.scatter(&ys[plane * at.size()..][..at.size()], out.plane(plane, h * w)) }
            };
            each_task(pool, c_out * d, scatter);
        }
    }
    Ok(())
}

/// Where phase `(p, q)` of a `k`-dilated image lies: `rows x cols` cells from `(p, q)`, `k` apart.
#[derive(Clone, Copy)]
struct Phase {
    input: [usize; 3],
    k: usize,
    p: usize,
    q: usize,
    rows: usize,
    cols: usize,
}

impl Phase {
    fn size(&self) -> usize {
        self.rows * self.cols
    }

    /// The phase's cells of one image plane, `[rows][cols]`.
    fn gather(&self, plane: &[f32], out: &mut [f32]) {
        let w = self.input[2];
        for (r, row) in out.chunks_exact_mut(self.cols).enumerate() {
            let from = &plane[(self.k * r + self.p) * w + self.q..];
            for (c, v) in row.iter_mut().enumerate() {
                *v = from[self.k * c];
            }
        }
    }

    /// # Safety
    /// `plane` points at an image plane of `h · w` cells that nothing else writes meanwhile.
    unsafe fn scatter(&self, phase: &[f32], plane: *mut f32) {
        let w = self.input[2];
        for (r, row) in phase.chunks_exact(self.cols).enumerate() {
            let to = plane.wrapping_add((self.k * r + self.p) * w + self.q);
            for (c, &v) in row.iter().enumerate() {
                unsafe { *to.add(self.k * c) = v };
            }
        }
    }
}

/// `y`'s planes, written by parallel tasks that each take one.
#[derive(Clone, Copy)]
struct SharedPlanes(*mut f32);
// SAFETY: see `run_phases`: each task writes its own plane.
unsafe impl Send for SharedPlanes {}
unsafe impl Sync for SharedPlanes {}

impl SharedPlanes {
    fn plane(self, i: usize, size: usize) -> *mut f32 {
        self.0.wrapping_add(i * size)
    }
}

/// `f(i, chunk)` for each `size`-cell chunk of `out`, on the pool's threads.
fn for_planes(pool: Option<&rayon::ThreadPool>, out: &mut [f32], size: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    use rayon::prelude::*;
    match pool {
        Some(pool) if pool.current_num_threads() > 1 => pool.install(|| out.par_chunks_exact_mut(size).enumerate().for_each(|(i, c)| f(i, c))),
        _ => out.chunks_exact_mut(size).enumerate().for_each(|(i, c)| f(i, c)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3x3 convolution of one channel with dilation `k` (pads `k`), summed plainly.
    fn dilated(x: &[f32], h: usize, w: usize, k: usize, g: &[f32; 9]) -> Vec<f32> {
        let mut y = vec![0.0; h * w];
        for r in 0..h {
            for c in 0..w {
                for i in 0..3 {
                    for j in 0..3 {
                        let (rr, cc) = ((r + k * i) as isize - k as isize, (c + k * j) as isize - k as isize);
                        if (0..h as isize).contains(&rr) && (0..w as isize).contains(&cc) {
                            y[r * w + c] += g[i * 3 + j] * x[rr as usize * w + cc as usize];
                        }
                    }
                }
            }
        }
        y
    }

    /// The phases of a dilated convolution, each convolved undilated, are the dilated
    /// convolution, exactly (the same products in the same order): extents that are and are not
    /// multiples of `k`, and smaller than `k`.
    #[test]
    fn phases_of_a_dilated_convolution_are_plain_convolutions() {
        let g = [0.5, -1.0, 2.0, 0.25, 1.5, -0.75, 3.0, -2.0, 1.0];
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        for (h, w, k) in [(8, 12, 2), (7, 9, 2), (5, 13, 3), (1, 5, 2), (2, 3, 6), (11, 17, 4)] {
            let x: Vec<f32> = (0..2 * h * w).map(|i| ((i * 7919) % 23) as f32 - 11.0).collect();
            let want: Vec<f32> = x.chunks(h * w).flat_map(|plane| dilated(plane, h, w, k, &g)).collect();
            for pool in [None, Some(&pool)] {
                let mut got = vec![f32::NAN; want.len()];
                let plain = |xs: &[f32], phase: [usize; 3], ys: &mut [f32]| {
                    let [d, ph, pw] = phase;
                    for (xi, yi) in xs.chunks(ph * pw).zip(ys.chunks_mut(ph * pw)).take(d) {
                        yi.copy_from_slice(&dilated(xi, ph, pw, 1, &g));
                    }
                    Ok(())
                };
                run_phases(k, 1, 1, &x, [2, h, w], &mut got, pool, plain).unwrap();
                assert_eq!(got, want, "{h}x{w}, dilation {k}");
            }
        }
    }

    #[test]
    fn wrong_buffers_are_refused() {
        let conv = |_: &[f32], _: [usize; 3], _: &mut [f32]| Ok(());
        assert!(run_phases(2, 2, 3, &[0.0; 10], [1, 2, 3], &mut [0.0; 18], None, conv).unwrap_err().contains("buffers"));
        assert!(run_phases(0, 1, 1, &[0.0; 6], [1, 2, 3], &mut [0.0; 6], None, conv).is_err());
    }
}
