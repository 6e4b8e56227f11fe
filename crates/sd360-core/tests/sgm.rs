//! Semi-global matching: the optimised aggregation against a textbook one, and the matcher on
//! pairs made with a known disparity.

use sd360_core::io::color::ColorImage;
use sd360_core::sgm::aggregate::{aggregate, wrap_warmup, Paths, Penalties};
use sd360_core::sgm::census::{CensusPair, COST_MAX};
use sd360_core::sgm::{self, Isa, SgmParams};

/// A deterministic texture on the sphere: value noise over polar angle (degrees) and longitude
/// (periodic), in [0, 1], with a smooth component so that sub-pixel shifts are seen.
fn texture(theta_deg: f64, lon_deg: f64, seed: u64) -> f32 {
    let hash = |a: i64, b: i64| {
        let mut x = (a as u64).wrapping_mul(0x9E3779B97F4A7C15)
            ^ (b as u64).wrapping_mul(0xC2B2AE3D27D4EB4F)
            ^ seed;
        x ^= x >> 31;
        x = x.wrapping_mul(0xBF58476D1CE4E5B9);
        x ^= x >> 29;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    // Cells of 4.5° x 4.5° (2.4 rows at 96 rows: band-limited, so that a shift below a row is a
    // shift of the sampled image too), bilinear between their corners; longitude wraps at 80.
    let (u, v) = (theta_deg / 4.5, (lon_deg + 180.0) / 4.5);
    let (iu, iv) = (u.floor(), v.floor());
    let (fu, fv) = (u - iu, v - iv);
    let (iu, iv) = (iu as i64, iv as i64);
    let cell = |a: i64, b: i64| hash(a, b.rem_euclid(80));
    let n = cell(iu, iv) * (1.0 - fu) * (1.0 - fv)
        + cell(iu + 1, iv) * fu * (1.0 - fv)
        + cell(iu, iv + 1) * (1.0 - fu) * fv
        + cell(iu + 1, iv + 1) * fu * fv;
    (0.7 * n
        + 0.3
            * (0.5
                + 0.5 * (theta_deg.to_radians() * 7.0).sin() * (lon_deg.to_radians() * 5.0).cos()))
        as f32
}

fn theta_deg(r: usize, h: usize) -> f64 {
    180.0 - (r as f64 + 0.5) * 180.0 / h as f64
}

fn lon_deg(c: usize, w: usize) -> f64 {
    (c as f64 + 0.5) * 360.0 / w as f64 - 180.0
}

/// A grey image whose pixel `(r, c)` shows `f(θ(r), lon(c))`.
fn image(h: usize, f: impl Fn(f64, f64) -> f32) -> ColorImage {
    let w = 2 * h;
    let mut data = Vec::with_capacity(h * w * 3);
    for r in 0..h {
        for c in 0..w {
            let v = f(theta_deg(r, h), lon_deg(c, w));
            data.extend([v, v, v]);
        }
    }
    ColorImage {
        height: h,
        width: w,
        data,
    }
}

/// A top-bottom pair of one textured sphere at a constant disparity: the bottom camera sees at
/// polar angle θ + d what the top one sees at θ. The bottom image is darker and less contrasted
/// (another exposure), which census must not mind.
fn constant_pair(h: usize, d_deg: f64) -> (ColorImage, ColorImage) {
    let top = image(h, |t, l| texture(t, l, 7));
    let bottom = image(h, |t, l| 0.1 + 0.6 * texture(t - d_deg, l, 7));
    (top, bottom)
}

fn median(mut v: Vec<f32>) -> f32 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// The paths' recursion written out directly: i64 arithmetic, explicit bounds, one direction at
/// a time over a full cost volume, the wrap-around rule of the module documentation.
fn textbook(pair: &CensusPair, grey: &[u8], pen: &Penalties, paths: Paths) -> Vec<u16> {
    let (h, w, d) = (pair.height, pair.width, pair.levels);
    let mut cost = vec![0u8; h * w * d];
    for r in 0..h {
        pair.row_costs(r, 0..w, &mut cost[r * w * d..(r + 1) * w * d]);
    }
    let c_at = |r: usize, c: usize, k: usize| cost[(r * w + c) * d + k] as i64;
    let step = |prev: &[i64], r: usize, c: usize, p2: i64| -> Vec<i64> {
        let m = *prev.iter().min().unwrap();
        (0..d)
            .map(|k| {
                let mut best = prev[k];
                if k > 0 {
                    best = best.min(prev[k - 1] + pen.p1 as i64);
                }
                if k + 1 < d {
                    best = best.min(prev[k + 1] + pen.p1 as i64);
                }
                c_at(r, c, k) + best.min(m + p2) - m
            })
            .collect()
    };
    let mut dirs: Vec<(isize, isize)> = vec![(0, 1), (0, -1), (1, 0), (-1, 0)];
    if paths == Paths::Eight {
        dirs.extend([(1, 1), (1, -1), (-1, 1), (-1, -1)]);
    }
    let mut sum = vec![0i64; h * w * d];
    for (dr, dc) in dirs {
        if dr == 0 {
            let warm = wrap_warmup(w);
            for r in 0..h {
                let mut prev: Option<(Vec<i64>, usize)> = None;
                for i in 0..warm + w {
                    let c = if dc == 1 {
                        (w - warm + i) % w
                    } else {
                        (warm as isize - 1 - i as isize).rem_euclid(w as isize) as usize
                    };
                    let l = match &prev {
                        None => (0..d).map(|k| c_at(r, c, k)).collect(),
                        Some((p, pc)) => {
                            step(p, r, c, pen.p2(grey[r * w + c], grey[r * w + pc]) as i64)
                        }
                    };
                    if i >= warm {
                        for k in 0..d {
                            sum[(r * w + c) * d + k] += l[k];
                        }
                    }
                    prev = Some((l, c));
                }
            }
        } else {
            let mut l_all = vec![Vec::new(); h * w];
            let rows: Vec<usize> = if dr == 1 {
                (0..h).collect()
            } else {
                (0..h).rev().collect()
            };
            for r in rows {
                for c in 0..w {
                    let pr = r as isize - dr;
                    let pc = (c as isize - dc).rem_euclid(w as isize) as usize;
                    let l = if pr < 0 || pr >= h as isize {
                        (0..d).map(|k| c_at(r, c, k)).collect()
                    } else {
                        let pr = pr as usize;
                        step(
                            &l_all[pr * w + pc],
                            r,
                            c,
                            pen.p2(grey[r * w + c], grey[pr * w + pc]) as i64,
                        )
                    };
                    for k in 0..d {
                        sum[(r * w + c) * d + k] += l[k];
                    }
                    l_all[r * w + c] = l;
                }
            }
        }
    }
    sum.into_iter()
        .map(|v| u16::try_from(v).expect("sum fits u16"))
        .collect()
}

fn noise_grey(h: usize, w: usize, seed: u64) -> Vec<u8> {
    let mut x = seed;
    (0..h * w)
        .map(|i| {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            // Smooth in places so that P2 varies, noisy in others.
            let v = ((x >> 33) % 256) as u8;
            if (i / w) % 3 == 0 {
                v / 16 * 16
            } else {
                v
            }
        })
        .collect()
}

#[test]
fn optimised_aggregation_equals_the_textbook_recursion() {
    for (h, w, d, paths) in [
        (10, 20, 6, Paths::Eight),
        (9, 18, 9, Paths::Four),
        (12, 24, 5, Paths::Eight),
    ] {
        let top = noise_grey(h, w, 1 + h as u64);
        let bottom = noise_grey(h, w, 99 + h as u64);
        let pair = CensusPair::new(&top, &bottom, h, w, d);
        let pen = Penalties::new(7, 60, 20.0);
        let expect = textbook(&pair, &top, &pen, paths);
        for isa in Isa::available() {
            let got = aggregate(&pair, &top, &pen, paths, isa);
            assert_eq!(got, expect, "{h}x{w}, {d} levels, {paths:?}, {isa:?}");
        }
    }
}

#[test]
fn a_constant_disparity_is_found_where_the_cost_peaks() {
    let h = 96;
    let step = 180.0 / h as f64;
    let d_deg = 7.3 * step; // between levels 7 and 8
    let (top, bottom) = constant_pair(h, d_deg);
    let (w, levels) = (2 * h, 20);
    let pair = CensusPair::new(
        &sgm::census::grey(&top),
        &sgm::census::grey(&bottom),
        h,
        w,
        levels,
    );
    // The raw cost of a mid-latitude row is lowest, summed over the row, at level 7 or 8.
    let r = h / 2;
    let mut costs = vec![0u8; w * levels];
    pair.row_costs(r, 0..w, &mut costs);
    let total: Vec<u32> = (0..levels)
        .map(|k| (0..w).map(|c| costs[c * levels + k] as u32).sum())
        .collect();
    let best = (0..levels).min_by_key(|&k| total[k]).unwrap();
    assert!(best == 7 || best == 8, "row cost per level {total:?}");
    assert!(total[best] * 2 < total[2], "the peak stands out: {total:?}");
    assert!(costs.iter().all(|&c| c <= COST_MAX));

    // The matches themselves, away from the poles; then with the propagation, which fits
    // planes: one disparity at every latitude is no surface in space (toward the north pole the
    // bottom view's angle θ + d passes 180°), so only the mid-latitudes (±52°), where planes
    // can follow it, are held to the same bounds.
    let unpropagated = SgmParams { propagation_deg: None, ..SgmParams::default() };
    let margin = (0.05 * h as f64) as usize;
    // Two heights (96 and 48 rows): the coarse pass must confirm the fine matches.
    let two_scales = SgmParams { coarse_from_rows: Some(64), ..SgmParams::default() };
    for (params, rows) in [
        (unpropagated, margin..h - margin),
        (SgmParams::default(), 20..h - 20),
        (two_scales, 20..h - 20),
    ] {
        let out = sgm::estimate(&top, &bottom, &params, Isa::detect()).unwrap();
        let inner: Vec<f32> = rows
            .clone()
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| out.disparity.get(r, c))
            .collect();
        let med = median(inner.clone());
        assert!(
            (med as f64 - d_deg).abs() < 0.1 * step + 0.02,
            "median {med}° for {d_deg}° (rows {rows:?})"
        );
        let close = inner
            .iter()
            .filter(|&&v| (v as f64 - d_deg).abs() < 0.5 * step)
            .count() as f64
            / inner.len() as f64;
        assert!(close > 0.95, "{close} of the pixels within half a level (rows {rows:?})");
    }
}

#[test]
fn a_pair_rolled_across_the_seam_gives_the_rolled_disparity() {
    let h = 64;
    let w = 2 * h;
    // A disparity that changes with longitude, so that the seam is not a constant region.
    let d = |lon: f64| 4.0 + 3.0 * (lon.to_radians()).sin().max(0.0);
    let top = image(h, |t, l| texture(t, l, 3));
    let bottom = image(h, |t, l| texture(t - d(l), l, 3));
    let roll = |img: &ColorImage, s: usize| {
        let mut out = img.clone();
        for r in 0..h {
            for c in 0..w {
                let (src, dst) = (3 * (r * w + c), 3 * (r * w + (c + s) % w));
                out.data[dst..dst + 3].copy_from_slice(&img.data[src..src + 3]);
            }
        }
        out
    };
    // One height, and two (64 and 32 rows, rolled by a whole number of coarse columns): the
    // half-height pass wraps around the seam in its resizing too.
    let two_scales = SgmParams { coarse_from_rows: Some(64), ..SgmParams::default() };
    for (params, s) in [(SgmParams::default(), 37), (two_scales, 38)] {
        let a = sgm::estimate(&top, &bottom, &params, Isa::detect()).unwrap();
        let b = sgm::estimate(&roll(&top, s), &roll(&bottom, s), &params, Isa::detect()).unwrap();
        // Equal up to rounding: the propagation's planes are fitted in directions whose sines and
        // cosines of longitude change with the roll in their last bits.
        let mut same = 0;
        for r in 0..h {
            for c in 0..w {
                if (a.disparity.get(r, c) - b.disparity.get(r, (c + s) % w)).abs() < 1e-3 {
                    same += 1;
                }
            }
        }
        let frac = same as f64 / (h * w) as f64;
        assert!(frac > 0.999, "{frac} of the pixels equal (within 0.001°) after rolling by {s} ({params:?})");
    }
}

#[test]
fn the_consistency_check_marks_an_occlusion() {
    // A background at 4 levels, a foreground square at 12 levels in rows 40..60, columns 60..100
    // of the top view. The bottom camera sees the square 12 rows higher, where it hides the
    // background of top rows 32..40 (8 rows just above the square): seen from the top only.
    let (h, w) = (96usize, 192usize);
    let step = 180.0 / h as f64;
    let (kb, kf) = (4usize, 12usize);
    let (rows, cols) = (40..60, 60..100);
    let bg = |r: isize, c: usize| texture(theta_deg(0, h) - r as f64 * step, lon_deg(c, w), 11);
    let fg = |r: isize, c: usize| texture(theta_deg(0, h) - r as f64 * step, lon_deg(c, w), 12);
    let mut top = vec![0f32; h * w];
    let mut bottom = vec![0f32; h * w];
    for r in 0..h {
        for c in 0..w {
            top[r * w + c] = if rows.contains(&r) && cols.contains(&c) {
                fg(r as isize, c)
            } else {
                bg(r as isize, c)
            };
            // Bottom row rb sees top row rb + k of the surface in front.
            let rf = r + kf;
            bottom[r * w + c] = if rows.contains(&rf) && cols.contains(&c) {
                fg(rf as isize, c)
            } else {
                bg((r + kb) as isize, c)
            };
        }
    }
    let rgb = |g: &[f32]| ColorImage {
        height: h,
        width: w,
        data: g.iter().flat_map(|&v| [v, v, v]).collect(),
    };
    let (occluded_rows, occluded_cols) = (32..40, 62..98);
    let occluded: Vec<(usize, usize)> = occluded_rows
        .flat_map(|r| occluded_cols.clone().map(move |c| (r, c)))
        .collect();
    let unpropagated = SgmParams { propagation_deg: None, ..SgmParams::default() };
    for params in [unpropagated, SgmParams::default()] {
        let out = sgm::estimate(&rgb(&top), &rgb(&bottom), &params, Isa::detect()).unwrap();
        let marked = occluded
            .iter()
            .filter(|&&(r, c)| out.confidence.get(r, c) == 0.0)
            .count();
        assert!(
            marked * 10 >= occluded.len() * 8,
            "{marked} of {} occluded pixels marked",
            occluded.len()
        );
        // Elsewhere (away from the square's edges and the poles) the matches are confident.
        let mut confident = 0;
        let mut total = 0;
        for r in 10..h - 10 {
            for c in 0..w {
                if (26..66).contains(&r) && (54..106).contains(&c) {
                    continue;
                }
                total += 1;
                confident += usize::from(out.confidence.get(r, c) > 0.0);
            }
        }
        assert!(
            confident * 10 >= total * 9,
            "{confident} of {total} background pixels confident"
        );
        // The hole is filled from the background, not the square: by the fill itself to within
        // a level; the propagation's planes, which here see no colour edge between the square
        // and the background (one texture), draw on both, but stay nearer the background.
        let filled: Vec<f32> = occluded
            .iter()
            .map(|&(r, c)| out.disparity.get(r, c))
            .collect();
        let med = median(filled) as f64;
        let (bg, fg) = (kb as f64 * step, kf as f64 * step);
        let bound = if params.propagation_deg.is_none() { step } else { (fg - bg) / 2.0 };
        assert!((med - bg).abs() < bound, "occluded band filled at {med}° (background {bg}°)");
    }
}
