//! Separable triangle-filter resampling of float images with any number of interleaved channels.
//!
//! The `image` crate clamps float pixels to [0, 1], which would destroy disparities in degrees,
//! hence this small resampler. Downscaling widens the filter (antialiasing); sample positions use
//! pixel centres, as OpenCV's and PyTorch's `align_corners = False` do.

/// Resizes row-major interleaved `[h, w, channels]` data to `[out_h, out_w, channels]`, edges
/// clamped (as the network's training pre-processing resizes, which it must match).
pub fn resize(data: &[f32], h: usize, w: usize, channels: usize, out_h: usize, out_w: usize) -> Vec<f32> {
    resize_with(data, (h, w), channels, (out_h, out_w), Edges::Clamp)
}

/// [`resize`] for an equirectangular image: the columns wrap around the seam (longitude 360° is
/// longitude 0), the rows clamp at the poles; a map rolled in longitude resizes to the rolled map.
pub fn resize_sphere(data: &[f32], h: usize, w: usize, channels: usize, out_h: usize, out_w: usize) -> Vec<f32> {
    resize_with(data, (h, w), channels, (out_h, out_w), Edges::WrapColumns)
}

#[derive(Clone, Copy, PartialEq)]
enum Edges {
    Clamp,
    WrapColumns,
}

fn resize_with(
    data: &[f32],
    (h, w): (usize, usize),
    channels: usize,
    (out_h, out_w): (usize, usize),
    edges: Edges,
) -> Vec<f32> {
    assert_eq!(data.len(), h * w * channels, "resample input size");
    if (h, w) == (out_h, out_w) {
        return data.to_vec();
    }
    let cols = weights(w, out_w, edges == Edges::WrapColumns);
    let rows = weights(h, out_h, false);
    let mut tmp = vec![0.0f32; h * out_w * channels];
    for y in 0..h {
        let src = &data[y * w * channels..(y + 1) * w * channels];
        let dst = &mut tmp[y * out_w * channels..(y + 1) * out_w * channels];
        for (x, taps) in cols.iter().enumerate() {
            for &(i, wt) in taps {
                for c in 0..channels {
                    dst[x * channels + c] += wt * src[i * channels + c];
                }
            }
        }
    }
    let row_len = out_w * channels;
    let mut out = vec![0.0f32; out_h * row_len];
    for (y, taps) in rows.iter().enumerate() {
        let dst = &mut out[y * row_len..(y + 1) * row_len];
        for &(i, wt) in taps {
            for (d, s) in dst.iter_mut().zip(&tmp[i * row_len..(i + 1) * row_len]) {
                *d += wt * s;
            }
        }
    }
    out
}

/// For each output index, the input indices and normalised weights of a triangle filter.
fn weights(n_in: usize, n_out: usize, wrap: bool) -> Vec<Vec<(usize, f32)>> {
    let scale = n_in as f64 / n_out as f64;
    let support = scale.max(1.0);
    (0..n_out)
        .map(|o| {
            let centre = (o as f64 + 0.5) * scale - 0.5;
            let lo = (centre - support).floor() as isize;
            let hi = (centre + support).ceil() as isize;
            let mut taps: Vec<(usize, f32)> = Vec::new();
            for i in lo..=hi {
                let wt = 1.0 - ((i as f64 - centre) / support).abs();
                if wt > 0.0 {
                    let idx = if wrap { i.rem_euclid(n_in as isize) } else { i.clamp(0, n_in as isize - 1) } as usize;
                    match taps.iter_mut().find(|(j, _)| *j == idx) {
                        Some(t) => t.1 += wt as f32,
                        None => taps.push((idx, wt as f32)),
                    }
                }
            }
            let total: f32 = taps.iter().map(|t| t.1).sum();
            taps.iter_mut().for_each(|t| t.1 /= total);
            taps
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upsampling_by_two_interpolates_between_centres() {
        let out = resize(&[0.0, 10.0, 100.0], 1, 3, 1, 1, 6);
        // Output centres fall at input positions −0.25, 0.25, 0.75, 1.25, 1.75, 2.25.
        let expect = [0.0, 2.5, 7.5, 32.5, 77.5, 100.0];
        for (a, b) in out.iter().zip(expect) {
            assert!((a - b).abs() < 1e-4, "{out:?}");
        }
    }

    #[test]
    fn sphere_resizing_wraps_the_columns_and_commutes_with_a_roll() {
        // Clamped, the first output column only sees column 0; wrapped, it blends in the last.
        let out = resize_sphere(&[0.0, 10.0, 100.0], 1, 3, 1, 1, 6);
        assert!((out[0] - 25.0).abs() < 1e-4 && (out[5] - 75.0).abs() < 1e-4, "{out:?}");
        let (h, w) = (6, 16);
        let data: Vec<f32> = (0..h * w).map(|i| ((i * 37) % 23) as f32).collect();
        let roll = |d: &[f32], w: usize, s: usize| {
            let mut o = d.to_vec();
            for r in 0..d.len() / w {
                for c in 0..w {
                    o[r * w + (c + s) % w] = d[r * w + c];
                }
            }
            o
        };
        for (oh, ow, s_in, s_out) in [(3, 8, 4, 2), (12, 32, 2, 4)] {
            let a = roll(&resize_sphere(&data, h, w, 1, oh, ow), ow, s_out);
            let b = resize_sphere(&roll(&data, w, s_in), h, w, 1, oh, ow);
            assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-4), "{a:?}\n{b:?}");
        }
    }

    #[test]
    fn downsampling_averages_and_keeps_constants() {
        let data: Vec<f32> = (0..8 * 8 * 2).map(|i| if i % 2 == 0 { 42.0 } else { (i / 2 % 8) as f32 }).collect();
        let out = resize(&data, 8, 8, 2, 2, 2);
        assert!(out.iter().step_by(2).all(|v| (v - 42.0).abs() < 1e-4), "{out:?}");
        // Columns 0..3 average to about 1.5 and 4..7 to about 5.5.
        assert!((out[1] - 1.5).abs() < 0.3 && (out[3] - 5.5).abs() < 0.3, "{out:?}");
    }
}
