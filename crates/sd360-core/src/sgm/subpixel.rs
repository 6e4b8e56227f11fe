//! Sub-level disparity from the images themselves. Census costs change in steps (a bit flips only
//! when a neighbour crosses the centre's grey value), so a fit on them alone leans toward whole
//! levels: on a smooth synthetic texture shifted by 7.3 levels the equiangular fit on the
//! aggregated costs gives 7.15. Around the chosen level the images are compared by zero-mean
//! normalised cross-correlation (exposure and contrast cancel) over a window; its dissimilarity
//! `1 − ZNCC` is close to quadratic in the shift, and a parabola through the three levels around
//! the best one gives 7.27 there. On our renders (textures of every frequency, noise, JPEG) the
//! cost fit was the slightly better one (20 clean validation pairs: disparity MAE 0.582° against
//! 0.593°), so the matcher takes the mean of the two (0.584°, and 7.3 within a tenth of a level).

use rayon::prelude::*;

/// Window rows and columns either side of the centre.
const RY: isize = 2;
const RX: isize = 2;

/// `1 − ZNCC` of the top window at `(r, c)` against the bottom window `k` rows up.
fn dissimilarity(
    top: &[f32],
    bottom: &[f32],
    h: usize,
    w: usize,
    r: usize,
    c: usize,
    k: isize,
) -> Option<f32> {
    let n = ((2 * RY + 1) * (2 * RX + 1)) as f32;
    let (mut st, mut sb, mut stt, mut sbb, mut stb) = (0f32, 0f32, 0f32, 0f32, 0f32);
    for dy in -RY..=RY {
        let rt = r as isize + dy;
        let rb = rt - k;
        if rt < 0 || rt >= h as isize || rb < 0 || rb >= h as isize {
            return None;
        }
        let (rt, rb) = (rt as usize, rb as usize);
        for dx in -RX..=RX {
            let cc = (c as isize + dx).rem_euclid(w as isize) as usize;
            let (t, b) = (top[rt * w + cc], bottom[rb * w + cc]);
            st += t;
            sb += b;
            stt += t * t;
            sbb += b * b;
            stb += t * b;
        }
    }
    let vt = stt - st * st / n;
    let vb = sbb - sb * sb / n;
    if vt <= 1e-3 || vb <= 1e-3 {
        return None;
    }
    Some(1.0 - (stb - st * sb / n) / (vt * vb).sqrt())
}

/// Offsets in (−0.5, 0.5) levels to add to `levels` (the integer best level of each top pixel),
/// or `None` where the window leaves the image, is flat, or the curve has no minimum there.
pub fn offsets(top: &[u8], bottom: &[u8], h: usize, w: usize, levels: &[u16]) -> Vec<Option<f32>> {
    let top: Vec<f32> = top.iter().map(|&v| v as f32).collect();
    let bottom: Vec<f32> = bottom.iter().map(|&v| v as f32).collect();
    (0..h * w)
        .into_par_iter()
        .with_min_len(w)
        .map(|i| {
            let (r, c) = (i / w, i % w);
            let k = levels[i] as isize;
            let at = |k| dissimilarity(&top, &bottom, h, w, r, c, k);
            let (a, b, cc) = (at(k - 1)?, at(k)?, at(k + 1)?);
            let curv = a - 2.0 * b + cc;
            if !(curv > 0.0) || b > a || b > cc {
                return None;
            }
            Some(((a - cc) / (2.0 * curv)).clamp(-0.5, 0.5))
        })
        .collect()
}
