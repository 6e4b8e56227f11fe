//! Cost aggregation along 8 (or 4) straight paths (Hirschmüller 2008), the disparity axis
//! contiguous so that each path step is a run of u16 min/add over the levels.
//!
//! `L_r(p, k) = C(p, k) + min(L_r(p−r, k), L_r(p−r, k±1) + P1, min_j L_r(p−r, j) + P2) − min_j L_r(p−r, j)`
//!
//! summed over the paths into `S(p, k)`. Longitude is periodic, so paths wrap around the seam:
//! the diagonal ones read the previous row's column `c ± 1 mod W`; the horizontal ones, which
//! would have no start on a circle, enter the row `W/2` columns before the seam and keep only the
//! values of the following full lap (by then the entry point no longer shows: a rolled pair gives
//! the rolled result). Vertical and diagonal paths start at the poles.
//! Bounds: `L ≤ COST_MAX + P2`, so 8 paths sum to well under `u16::MAX` for `P2 ≤ 1000`.

use super::census::CensusPair;
use super::isa::Isa;
use rayon::prelude::*;

/// Which paths are summed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Paths {
    /// Horizontal and vertical.
    Four,
    /// Horizontal, vertical and the four diagonals.
    Eight,
}

/// Smoothness penalties, in census bits: P1 for a change of one level, P2 for a larger jump.
/// P2 is lowered across grey-level edges of the top image (where depth jumps are likely):
/// `P2(ΔI) = max(P1 + 1, P2 · s / (s + ΔI))`.
#[derive(Debug, Clone)]
pub struct Penalties {
    pub p1: u16,
    p2: [u16; 256],
}

impl Penalties {
    pub fn new(p1: u16, p2: u16, edge_scale: f32) -> Self {
        assert!(
            p2 <= 1000 && p1 < p2,
            "penalties must satisfy P1 < P2 <= 1000"
        );
        let mut table = [0u16; 256];
        for (di, t) in table.iter_mut().enumerate() {
            let scaled = if edge_scale > 0.0 {
                p2 as f32 * edge_scale / (edge_scale + di as f32)
            } else {
                p2 as f32
            };
            *t = (scaled.round() as u16).max(p1 + 1);
        }
        Self { p1, p2: table }
    }

    #[inline(always)]
    pub fn p2(&self, a: u8, b: u8) -> u16 {
        self.p2[a.abs_diff(b) as usize]
    }
}

/// Beyond the first and last level: larger than any `L + P1`, small enough not to overflow.
const SENTINEL: u16 = 0x3fff;

/// What a path step does with its values besides keeping them for the next step.
const DISCARD: u8 = 0;
const ASSIGN: u8 = 1;
const ADD: u8 = 2;

/// One step of one path. `prev` and `out` hold `levels + 2` values, sentinels first and last;
/// returns the minimum of the new values.
#[inline(always)]
fn step<const MODE: u8>(
    prev: &[u16],
    prev_min: u16,
    cost: &[u8],
    p1: u16,
    p2: u16,
    out: &mut [u16],
    acc: &mut [u16],
) -> u16 {
    let d = cost.len();
    let (lo, mid, hi) = (&prev[..d], &prev[1..d + 1], &prev[2..d + 2]);
    let out = &mut out[1..d + 1];
    let cap = prev_min + p2;
    let mut m = u16::MAX;
    if MODE == DISCARD {
        for k in 0..d {
            let v = cost[k] as u16 + mid[k].min(lo[k].min(hi[k]) + p1).min(cap) - prev_min;
            out[k] = v;
            m = m.min(v);
        }
    } else {
        let acc = &mut acc[..d];
        for k in 0..d {
            let v = cost[k] as u16 + mid[k].min(lo[k].min(hi[k]) + p1).min(cap) - prev_min;
            out[k] = v;
            if MODE == ASSIGN {
                acc[k] = v;
            } else {
                acc[k] += v;
            }
            m = m.min(v);
        }
    }
    m
}

/// A path's state before its first pixel: all zeros, so that the first step gives `L = C`.
fn start_state(levels: usize) -> Vec<u16> {
    let mut s = vec![0u16; levels + 2];
    s[0] = SENTINEL;
    s[levels + 1] = SENTINEL;
    s
}

/// Columns a horizontal path runs before the seam; see the module comment.
pub fn wrap_warmup(width: usize) -> usize {
    (width / 2).max(1)
}

/// Both horizontal paths of one row; `acc` (the row's `S`) is overwritten.
#[inline(always)]
fn horizontal_row(pair: &CensusPair, r: usize, grey: &[u8], pen: &Penalties, acc: &mut [u16]) {
    let (w, d) = (pair.width, pair.levels);
    let mut costs = vec![0u8; w * d];
    pair.row_costs(r, 0..w, &mut costs);
    let grey = &grey[r * w..(r + 1) * w];
    let warm = wrap_warmup(w);
    let (mut a, mut b) = (start_state(d), start_state(d));
    for forward in [true, false] {
        a.copy_from_slice(&start_state(d));
        let mut m = 0u16;
        let mut last = usize::MAX;
        for i in 0..warm + w {
            // Forward from column W − warm, backward from column warm − 1, both mod W.
            let c = if forward {
                (w - warm + i) % w
            } else {
                (warm as isize - 1 - i as isize).rem_euclid(w as isize) as usize
            };
            let p2 = if last == usize::MAX {
                pen.p2(0, 0)
            } else {
                pen.p2(grey[c], grey[last])
            };
            let cost = &costs[c * d..(c + 1) * d];
            let row = &mut acc[c * d..(c + 1) * d];
            m = match (i >= warm, forward) {
                (false, _) => step::<DISCARD>(&a, m, cost, pen.p1, p2, &mut b, row),
                (true, true) => step::<ASSIGN>(&a, m, cost, pen.p1, p2, &mut b, row),
                (true, false) => step::<ADD>(&a, m, cost, pen.p1, p2, &mut b, row),
            };
            std::mem::swap(&mut a, &mut b);
            last = c;
        }
    }
}

/// What the vertical (and diagonal) paths of row `r` read: the state after row `from` (`None` at
/// the pole where they start). State per column: `n_paths` blocks of `levels + 2`, in the order
/// straight, from column `c − 1`, from column `c + 1`.
struct RowStep<'a> {
    pair: &'a CensusPair,
    grey: &'a [u8],
    pen: &'a Penalties,
    n_paths: usize,
    r: usize,
    from: Option<usize>,
    prev: &'a [u16],
    prev_min: &'a [u16],
}

/// Row `r`'s new state for the columns `cols`, their costs added into `acc`.
#[inline(always)]
fn vertical_chunk(
    s: &RowStep,
    cols: std::ops::Range<usize>,
    next: &mut [u16],
    next_min: &mut [u16],
    acc: &mut [u16],
) {
    let (w, d, n_paths) = (s.pair.width, s.pair.levels, s.n_paths);
    let stride = d + 2;
    let block = n_paths * stride;
    let mut costs = vec![0u8; cols.len() * d];
    s.pair.row_costs(s.r, cols.clone(), &mut costs);
    let start = start_state(d);
    for (ci, c) in cols.enumerate() {
        let cost = &costs[ci * d..(ci + 1) * d];
        let g = s.grey[s.r * w + c];
        let sources = [c, (c + w - 1) % w, (c + 1) % w];
        let acc = &mut acc[ci * d..(ci + 1) * d];
        for (p, &sc) in sources.iter().enumerate().take(n_paths) {
            let (state, m, p2) = match s.from {
                None => (&start[..], 0, s.pen.p2(0, 0)),
                Some(pr) => (
                    &s.prev[sc * block + p * stride..][..stride],
                    s.prev_min[sc * n_paths + p],
                    s.pen.p2(g, s.grey[pr * w + sc]),
                ),
            };
            let out = &mut next[ci * block + p * stride..][..stride];
            next_min[ci * n_paths + p] = step::<ADD>(state, m, cost, s.pen.p1, p2, out, acc);
        }
    }
}

macro_rules! isa_variants {
    ($name:ident, $avx2:ident, $avx512:ident, ($($arg:ident: $ty:ty),*)) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,popcnt")]
        unsafe fn $avx2($($arg: $ty),*) { $name($($arg),*) }
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f,avx512bw,avx2,popcnt")]
        unsafe fn $avx512($($arg: $ty),*) { $name($($arg),*) }
    };
}

isa_variants!(horizontal_row, horizontal_row_avx2, horizontal_row_avx512,
    (pair: &CensusPair, r: usize, grey: &[u8], pen: &Penalties, acc: &mut [u16]));
isa_variants!(vertical_chunk, vertical_chunk_avx2, vertical_chunk_avx512,
    (s: &RowStep, cols: std::ops::Range<usize>, next: &mut [u16], next_min: &mut [u16], acc: &mut [u16]));

fn vertical_chunk_isa(
    isa: Isa,
    s: &RowStep,
    cols: std::ops::Range<usize>,
    next: &mut [u16],
    next_min: &mut [u16],
    acc: &mut [u16],
) {
    match isa {
        // SAFETY: `Isa::detect` chose these variants only where the CPU has their features.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { vertical_chunk_avx512(s, cols, next, next_min, acc) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { vertical_chunk_avx2(s, cols, next, next_min, acc) },
        _ => vertical_chunk(s, cols, next, next_min, acc),
    }
}

fn horizontal_row_isa(
    isa: Isa,
    pair: &CensusPair,
    r: usize,
    grey: &[u8],
    pen: &Penalties,
    acc: &mut [u16],
) {
    match isa {
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { horizontal_row_avx512(pair, r, grey, pen, acc) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { horizontal_row_avx2(pair, r, grey, pen, acc) },
        _ => horizontal_row(pair, r, grey, pen, acc),
    }
}

/// `S`, row-major `[h][w][levels]`: the sum over the paths of the aggregated costs.
pub fn aggregate(
    pair: &CensusPair,
    grey_top: &[u8],
    pen: &Penalties,
    paths: Paths,
    isa: Isa,
) -> Vec<u16> {
    let (h, w, d) = (pair.height, pair.width, pair.levels);
    assert_eq!(grey_top.len(), h * w, "aggregate: grey image size");
    let mut acc = vec![0u16; h * w * d];
    acc.par_chunks_mut(w * d)
        .enumerate()
        .for_each(|(r, row)| horizontal_row_isa(isa, pair, r, grey_top, pen, row));
    let n_paths = match paths {
        Paths::Four => 1,
        Paths::Eight => 3,
    };
    for down in [true, false] {
        vertical_pass(pair, grey_top, pen, n_paths, down, isa, &mut acc);
    }
    acc
}

fn vertical_pass(
    pair: &CensusPair,
    grey: &[u8],
    pen: &Penalties,
    n_paths: usize,
    down: bool,
    isa: Isa,
    acc: &mut [u16],
) {
    let (h, w, d) = (pair.height, pair.width, pair.levels);
    let block = n_paths * (d + 2);
    let fresh = || {
        let mut s = vec![0u16; w * block];
        for b in s.chunks_exact_mut(d + 2) {
            b[0] = SENTINEL;
            b[d + 1] = SENTINEL;
        }
        s
    };
    let (mut prev, mut next) = (fresh(), fresh());
    let (mut prev_min, mut next_min) = (vec![0u16; w * n_paths], vec![0u16; w * n_paths]);
    let chunk = (w / (4 * rayon::current_num_threads())).max(8).min(w);
    for i in 0..h {
        let r = if down { i } else { h - 1 - i };
        let from = match (i, down) {
            (0, _) => None,
            (_, true) => Some(r - 1),
            (_, false) => Some(r + 1),
        };
        let row = &mut acc[r * w * d..(r + 1) * w * d];
        let s = RowStep { pair, grey, pen, n_paths, r, from, prev: &prev, prev_min: &prev_min };
        next.par_chunks_mut(chunk * block)
            .zip(next_min.par_chunks_mut(chunk * n_paths))
            .zip(row.par_chunks_mut(chunk * d))
            .enumerate()
            .for_each(|(j, ((nx, nm), ac))| {
                let c0 = j * chunk;
                vertical_chunk_isa(isa, &s, c0..c0 + nm.len() / n_paths, nx, nm, ac);
            });
        std::mem::swap(&mut prev, &mut next);
        std::mem::swap(&mut prev_min, &mut next_min);
    }
}
