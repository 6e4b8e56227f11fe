//! One output channel (the classifier ends of the cost-volume hourglasses, 32 -> 1 3x3x3), three
//! output rows per task on AVX2 (issue 19).
//!
//! The row kernel's one-channel case spends a load per FMA: each input vector meets one weight.
//! Three adjacent output rows read five input rows per kernel plane, and the middle ones serve
//! all three, so here each loaded vector feeds up to three FMAs (27 per 15 loads and 3
//! broadcasts, against 9 per 9 loads and 3 broadcasts). Accumulators: 3 rows x 3 vectors, with 3
//! inputs and 3 weights: 15 of 16 registers.

use super::*;

/// Output rows one task computes.
pub(super) const ROWS: usize = 3;

impl DirectConv {
    /// Whether this convolution runs as groups of [`ROWS`] output rows: AVX2, one output channel,
    /// three kernel rows, undilated and stride 1 along height, stride 1 along rows.
    pub(super) fn row_groups(&self) -> bool {
        self.isa == Isa::Avx2 && self.c_out == 1 && self.kernel[1] == 3 && self.dilation[1] == 1 && self.stride[1] == 1 && self.stride[2] == 1
    }

    /// Output rows `oh0 ..` (up to [`ROWS`], those inside the output) of plane `od`.
    ///
    /// # Safety
    /// The CPU runs AVX2 and FMA; `y` is the destination tensor, whose rows `oh0 ..` of plane `od`
    /// nothing else writes meanwhile.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn rows3_avx2(&self, x: *const f32, dims: Dims, od: usize, oh0: usize, y: *mut f32) {
        use std::arch::x86_64::*;
        let [id, ih, iw] = dims.input;
        let (own, stored) = (dims.output[2], dims.columns());
        let rows = ROWS.min(dims.output[1] - oh0);
        let [kd, kh, kw] = self.kernel;
        let ktaps = kd * kh * kw;
        let chan_in = id * ih * iw;
        let step = dims.place.step[2];
        // per kernel plane inside the volume: its tap kz, and the offset in a channel of input
        // row i (output row j, kernel row ky read row i = j + ky), `usize::MAX` outside
        let mut planes = [(0usize, [usize::MAX; ROWS + 2]); MAX_PLANE_TAPS];
        let mut n = 0;
        for kz in 0..kd {
            let Some(iz) = (od * self.stride[0] + kz * self.dilation[0]).checked_sub(self.pad_begin[0]).filter(|&z| z < id) else { continue };
            let mut offsets = [usize::MAX; ROWS + 2];
            for (i, off) in offsets.iter_mut().enumerate() {
                let iy = (oh0 + i) as isize - self.pad_begin[1] as isize;
                if (0..ih as isize).contains(&iy) {
                    *off = (iz * ih + iy as usize) * iw;
                }
            }
            planes[n] = (kz, offsets);
            n += 1;
        }
        let planes = &planes[..n];
        let cols = Source::input(self, x, dims.input, &[]).cols;
        let mut w0 = 0;
        while w0 < own {
            let tile = TileLoads::new(&cols, kw, w0);
            let window = row_window(tile.start[0], (TILE_AVX2 + (kw - 1) * self.dilation[2]) as isize, iw);
            let mut acc = [[_mm256_setzero_ps(); 3]; ROWS];
            for ci in 0..self.c_in {
                if ci + 1 < self.c_in {
                    let next = x.wrapping_add((ci + 1) * chan_in);
                    for (_, offsets) in planes {
                        for &off in offsets.iter().filter(|&&o| o != usize::MAX) {
                            prefetch_columns(next.wrapping_add(off), window.0, window.1);
                        }
                    }
                }
                let xc = x.add(ci * chan_in);
                let wc = self.packed.as_ptr().add(ci * ktaps * CO_BLOCK);
                for &(kz, offsets) in planes {
                    for kx in 0..kw {
                        let w: [__m256; 3] = std::array::from_fn(|ky| _mm256_broadcast_ss(&*wc.add(((kz * kh + ky) * kw + kx) * CO_BLOCK)));
                        // input row $i into output rows $j through kernel rows $i - $j
                        macro_rules! input_row {
                            ($i:expr; $($j:expr),+) => {
                                if offsets[$i] != usize::MAX {
                                    let xs = tile.vectors(xc.add(offsets[$i]), kx);
                                    $(for v in 0..3 {
                                        acc[$j][v] = _mm256_fmadd_ps(xs[v], w[$i - $j], acc[$j][v]);
                                    })+
                                }
                            };
                        }
                        input_row!(0; 0);
                        input_row!(1; 0, 1);
                        input_row!(2; 0, 1, 2);
                        input_row!(3; 1, 2);
                        input_row!(4; 2);
                    }
                }
            }
            for (j, sums) in acc.iter().enumerate().take(rows) {
                let Some(dest) = dims.dest_row(od, oh0 + j) else { continue };
                for (v, &sum) in sums.iter().enumerate() {
                    let first = w0 + 8 * v;
                    if first >= stored {
                        break;
                    }
                    self.store_avx2(0, sum, y.wrapping_add(dest + first * step), (stored - first).min(8), step);
                }
            }
            w0 += TILE_AVX2;
        }
    }
}
