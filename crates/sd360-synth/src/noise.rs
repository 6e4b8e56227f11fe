//! Lattice value noise, 2-D and 3-D, and band-limited fractal sums of it.
//!
//! Own code rather than a crate: it is a few lines, it is the renderer's hot path (inlined, no
//! allocation, no permutation table), and its output must never change under a dependency update
//! because datasets are promised to be reproducible from their seed.

/// 32-bit integer hash (lowbias32 by C. Wellons) of a value.
#[inline]
pub fn hash32(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^ (x >> 16)
}

/// Hash of a lattice point in 2-D.
#[inline]
pub fn hash2(ix: i32, iy: i32, seed: u32) -> u32 {
    hash32(
        (ix as u32).wrapping_mul(0x8da6_b343)
            ^ hash32((iy as u32) ^ seed.wrapping_mul(0x9e37_79b9)),
    )
}

/// Hash of a lattice point in 3-D.
#[inline]
pub fn hash3(ix: i32, iy: i32, iz: i32, seed: u32) -> u32 {
    hash32(
        (ix as u32).wrapping_mul(0x8da6_b343)
            ^ (iy as u32).wrapping_mul(0xd816_3841)
            ^ hash32((iz as u32) ^ seed.wrapping_mul(0x9e37_79b9)),
    )
}

/// A hash mapped to `[0, 1)`.
#[inline]
pub fn unit(h: u32) -> f64 {
    (h >> 8) as f64 * (1.0 / 16_777_216.0)
}

/// C2 fade, so the noise has no visible lattice creases under Lambertian shading.
#[inline]
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// Value noise in `[0, 1)`, period 1 lattice.
pub fn value2(x: f64, y: f64, seed: u32) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i32, fy as i32);
    let (tx, ty) = (fade(x - fx), fade(y - fy));
    let v00 = unit(hash2(ix, iy, seed));
    let v10 = unit(hash2(ix + 1, iy, seed));
    let v01 = unit(hash2(ix, iy + 1, seed));
    let v11 = unit(hash2(ix + 1, iy + 1, seed));
    lerp(lerp(v00, v10, tx), lerp(v01, v11, tx), ty)
}

/// Value noise in `[0, 1)` over 3-D space, for curved surfaces that have no flat parametrisation.
pub fn value3(x: f64, y: f64, z: f64, seed: u32) -> f64 {
    let (fx, fy, fz) = (x.floor(), y.floor(), z.floor());
    let (ix, iy, iz) = (fx as i32, fy as i32, fz as i32);
    let (tx, ty, tz) = (fade(x - fx), fade(y - fy), fade(z - fz));
    let c = |dx, dy, dz| unit(hash3(ix + dx, iy + dy, iz + dz, seed));
    let x00 = lerp(c(0, 0, 0), c(1, 0, 0), tx);
    let x10 = lerp(c(0, 1, 0), c(1, 1, 0), tx);
    let x01 = lerp(c(0, 0, 1), c(1, 0, 1), tx);
    let x11 = lerp(c(0, 1, 1), c(1, 1, 1), tx);
    lerp(lerp(x00, x10, ty), lerp(x01, x11, ty), tz)
}

/// How much of a feature of the given period survives a pixel footprint (both metres): 1 when the
/// period spans several pixels, fading to 0 at two pixels. Fading to the mean instead of sampling
/// keeps fine patterns from aliasing into moiré that differs between the two cameras.
#[inline]
pub fn band_weight(period: f64, footprint: f64) -> f64 {
    ((period / footprint - 2.0) / 2.0).clamp(0.0, 1.0)
}

/// Fractal sum of 2-D value noise, `[0, 1)`, centred on 0.5; `scale` is the largest period (metres).
/// Octaves finer than the pixel footprint are replaced by their mean.
pub fn fbm2(x: f64, y: f64, scale: f64, octaves: u32, gain: f64, footprint: f64, seed: u32) -> f64 {
    let mut sum = 0.0;
    let mut total = 0.0;
    let mut amp = 1.0;
    let mut period = scale;
    for o in 0..octaves {
        let w = band_weight(period, footprint);
        // Periods only shrink, so once one octave is filtered out all finer ones are too.
        let v = if w > 0.0 {
            // Offsetting each octave hides the shared lattice alignment.
            let f = 1.0 / period;
            value2(
                x * f + o as f64 * 17.31,
                y * f - o as f64 * 9.73,
                seed.wrapping_add(o),
            )
        } else {
            0.5
        };
        sum += amp * (w * v + (1.0 - w) * 0.5);
        total += amp;
        amp *= gain;
        period *= 0.5;
    }
    sum / total
}

/// Fractal sum of 3-D value noise, `[0, 1)`, band-limited like [`fbm2`].
pub fn fbm3(p: glam::DVec3, scale: f64, octaves: u32, gain: f64, footprint: f64, seed: u32) -> f64 {
    let mut sum = 0.0;
    let mut total = 0.0;
    let mut amp = 1.0;
    let mut period = scale;
    for o in 0..octaves {
        let w = band_weight(period, footprint);
        let v = if w > 0.0 {
            let f = 1.0 / period;
            value3(
                p.x * f + o as f64 * 17.31,
                p.y * f - o as f64 * 9.73,
                p.z * f + o as f64 * 3.17,
                seed.wrapping_add(o),
            )
        } else {
            0.5
        };
        sum += amp * (w * v + (1.0 - w) * 0.5);
        total += amp;
        amp *= gain;
        period *= 0.5;
    }
    sum / total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_noise_is_continuous_and_bounded() {
        let mut prev = value2(0.0, 0.3, 5);
        for i in 1..2000 {
            let x = i as f64 * 0.001;
            let v = value2(x, 0.3, 5);
            assert!((0.0..1.0).contains(&v));
            assert!((v - prev).abs() < 0.01, "jump at {x}");
            prev = v;
        }
    }

    #[test]
    fn fbm_fades_to_the_mean_under_a_huge_footprint() {
        let v = fbm2(0.37, 1.9, 0.1, 5, 0.5, 10.0, 3);
        assert!((v - 0.5).abs() < 1e-12, "{v}");
        let sharp = (0..100)
            .map(|i| (fbm2(i as f64 * 0.013, 0.0, 0.1, 5, 0.5, 1e-4, 3) - 0.5).abs())
            .fold(0.0, f64::max);
        assert!(
            sharp > 0.05,
            "unfiltered fbm should vary, max deviation {sharp}"
        );
    }
}
