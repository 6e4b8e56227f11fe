//! From linear radiance to 8-bit sRGB, per camera: exposure, white balance, lens blur, tone curve,
//! sensor noise. The two cameras of a real rig never agree exactly; by default they do not here
//! either, so the network learns to match through such differences.

use crate::consumer::{apply_optics, compress, tone, Consumer};
use crate::rng::{chance, normal, uniform, SceneRng};
use crate::textures::linear_to_srgb;
use glam::Vec3;
use rand::Rng;

/// How one camera turns light into pixels.
#[derive(Debug, Clone, Copy)]
pub struct Look {
    /// Multiplier on the scene's exposure.
    pub exposure: f32,
    /// Per-channel gains.
    pub white_balance: Vec3,
    /// Gaussian blur, pixels (0: none).
    pub blur: f32,
    /// Standard deviation of the additive noise, in display units (0..1).
    pub noise: f32,
}

/// What both cameras share: the scene's auto-exposure target and the tone curve's white point.
#[derive(Debug, Clone, Copy)]
pub struct Development {
    /// Log-average luminance the top image is exposed to.
    pub key: f32,
    /// Radiance (after exposure) that maps to white; brighter saturates.
    pub white: f32,
}

pub fn random_development(rng: &mut SceneRng) -> Development {
    Development {
        key: crate::rng::log_uniform(rng, 0.1, 0.3) as f32,
        white: uniform(rng, 2.0, 8.0) as f32,
    }
}

/// Looks of the (top, bottom) cameras.
pub fn random_looks(rng: &mut SceneRng, effects: bool) -> (Look, Look) {
    let neutral = Look {
        exposure: 1.0,
        white_balance: Vec3::ONE,
        blur: 0.0,
        noise: 0.0,
    };
    if !effects {
        return (neutral, neutral);
    }
    let noise = if chance(rng, 0.7) {
        uniform(rng, 0.0, 0.015) as f32
    } else {
        0.0
    };
    let look = |rng: &mut SceneRng| Look {
        exposure: (normal(rng) * 0.06).clamp(-0.15, 0.15).exp() as f32,
        white_balance: Vec3::new(
            (normal(rng) * 0.02).exp() as f32,
            1.0,
            (normal(rng) * 0.02).exp() as f32,
        ),
        blur: if chance(rng, 0.5) {
            uniform(rng, 0.3, 0.9) as f32
        } else {
            0.0
        },
        noise: noise * uniform(rng, 0.8, 1.2) as f32,
    };
    let top = look(rng);
    let bottom = look(rng);
    (top, bottom)
}

/// Exposure that brings the log-average luminance of `linear` to `key`.
pub fn auto_exposure(linear: &[Vec3], key: f32) -> f32 {
    let mut sum = 0.0f64;
    for c in linear {
        let y = 0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z;
        sum += (y.max(1e-4) as f64).ln();
    }
    let log_avg = (sum / linear.len().max(1) as f64).exp() as f32;
    key / log_avg.max(1e-6)
}

/// Develops one camera's image to interleaved RGB8. `width` is needed for the blur, which wraps
/// around in longitude like the image itself. A consumer camera's optics act on the light first,
/// its tone curve after the sensor's, its JPEG last.
pub fn develop(
    linear: &mut [Vec3],
    width: usize,
    exposure: f32,
    dev: Development,
    look: &Look,
    consumer: Option<&Consumer>,
    rng: &mut SceneRng,
) -> Vec<u8> {
    if let Some(c) = consumer {
        apply_optics(linear, width, c);
    }
    if look.blur > 0.0 {
        blur(linear, width, look.blur);
    }
    let gain = look.white_balance * (exposure * look.exposure);
    let w2 = dev.white * dev.white;
    let mut out = Vec::with_capacity(linear.len() * 3);
    for c in linear.iter() {
        let x = *c * gain;
        for ch in 0..3 {
            let v = x[ch];
            // Extended Reinhard: roughly linear in the shadows, white at `white`.
            let t = v * (1.0 + v / w2) / (1.0 + v);
            let mut s = linear_to_srgb(t);
            if let Some(c) = consumer {
                s = tone(s, c);
            }
            if look.noise > 0.0 {
                s += look.noise * fast_normal(rng);
            }
            out.push((s.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
        }
    }
    match consumer {
        Some(c) => compress(out, width, linear.len() / width, c),
        None => out,
    }
}

/// Approximately normal noise from one draw (Irwin-Hall of four 16-bit uniforms).
#[inline]
fn fast_normal(rng: &mut SceneRng) -> f32 {
    let r: u64 = rng.random();
    let s = (r & 0xffff) + ((r >> 16) & 0xffff) + ((r >> 32) & 0xffff) + (r >> 48);
    (s as f32 / 65536.0 - 2.0) * 3f32.sqrt()
}

/// Separable Gaussian blur, wrapping horizontally and clamping vertically.
fn blur(img: &mut [Vec3], width: usize, sigma: f32) {
    let radius = (sigma * 3.0).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / norm).collect();
    let height = img.len() / width;
    let mut tmp = vec![Vec3::ZERO; img.len()];
    for r in 0..height {
        let row = &img[r * width..(r + 1) * width];
        for c in 0..width {
            let mut acc = Vec3::ZERO;
            for (k, w) in kernel.iter().enumerate() {
                let cc = (c as isize + k as isize - radius).rem_euclid(width as isize) as usize;
                acc += row[cc] * *w;
            }
            tmp[r * width + c] = acc;
        }
    }
    for r in 0..height {
        for c in 0..width {
            let mut acc = Vec3::ZERO;
            for (k, w) in kernel.iter().enumerate() {
                let rr = (r as isize + k as isize - radius).clamp(0, height as isize - 1) as usize;
                acc += tmp[rr * width + c] * *w;
            }
            img[r * width + c] = acc;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream;

    #[test]
    fn auto_exposure_hits_the_key() {
        let img = vec![Vec3::splat(0.02); 64];
        let e = auto_exposure(&img, 0.18);
        assert!((e * 0.02 - 0.18).abs() < 1e-5);
    }

    #[test]
    fn blur_keeps_brightness_and_wraps() {
        let mut img = vec![Vec3::ZERO; 16 * 16];
        img[8 * 16] = Vec3::ONE; // row 8, column 0
        blur(&mut img, 16, 0.8);
        let total: f32 = img.iter().map(|c| c.x).sum();
        assert!((total - 1.0).abs() < 1e-4, "{total}");
        assert!(
            img[8 * 16 + 15].x > 0.05,
            "blur should wrap to the last column"
        );
        assert!(img[8 * 16].x < 0.5);
    }

    #[test]
    fn neutral_looks_develop_identically() {
        let (a, b) = random_looks(&mut stream(1, 2), false);
        let dev = Development {
            key: 0.18,
            white: 4.0,
        };
        let mut x = vec![Vec3::new(0.1, 0.2, 0.3); 8];
        let mut y = x.clone();
        let mut rng = stream(1, 3);
        assert_eq!(
            develop(&mut x, 8, 1.0, dev, &a, None, &mut rng),
            develop(&mut y, 8, 1.0, dev, &b, None, &mut rng)
        );
    }
}
