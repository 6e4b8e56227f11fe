//! What a consumer 360° camera does to its picture besides exposure and noise (those are in
//! [`crate::camera`]): two fisheye lenses stitched into one equirectangular image, so light falls
//! off toward the seam between them, the lenses disagree slightly in brightness and geometry
//! along it; a tone curve of the maker's; JPEG compression. Each camera of a rig draws its own.
//! Only the photographic style uses it; nothing here touches the ground truth.

use crate::rng::{chance, log_uniform, uniform, SceneRng};
use glam::Vec3;
use image::codecs::jpeg::JpegEncoder;
use std::f64::consts::PI;

/// Where the stitching seam sits and how bad it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Seam {
    /// Blend width, pixels.
    pub width: f32,
    /// Vertical disagreement of the two lenses across the seam, pixels.
    pub shift: f32,
    /// Relative brightness of the second lens (1 = equal).
    pub gain: f32,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Consumer {
    /// Longitude of the first lens axis, radians in the camera frame; the second is opposite, and
    /// the seams lie 90° from both.
    pub lens_lon: f64,
    /// Darkening at the seam, where light reaches the sensor at 90° off-axis (0..1).
    pub vignette: f32,
    pub seam: Option<Seam>,
    /// Exponent on the display value (a maker's tone curve, darker > 1).
    pub gamma: f32,
    /// Strength of an S-shaped contrast curve (0 = none).
    pub contrast: f32,
    /// JPEG quality the camera saves at, if it does.
    pub jpeg: Option<u8>,
}

/// One camera's consumer effects.
pub fn random_consumer(rng: &mut SceneRng) -> Consumer {
    Consumer {
        lens_lon: uniform(rng, -PI, PI),
        vignette: if chance(rng, 0.7) {
            uniform(rng, 0.05, 0.45) as f32
        } else {
            0.0
        },
        seam: chance(rng, 0.6).then(|| Seam {
            width: uniform(rng, 2.0, 8.0) as f32,
            shift: uniform(rng, -1.5, 1.5) as f32,
            gain: log_uniform(rng, 0.93, 1.07) as f32,
        }),
        gamma: log_uniform(rng, 0.8, 1.25) as f32,
        contrast: if chance(rng, 0.6) {
            uniform(rng, 0.0, 0.6) as f32
        } else {
            0.0
        },
        jpeg: chance(rng, 0.7).then(|| uniform(rng, 55.0, 96.0) as u8),
    }
}

/// Longitude of column `c` (radians), as `sd360_core::geometry` has it.
fn lon_of(c: usize, width: usize) -> f64 {
    (c as f64 + 0.5) / width as f64 * 2.0 * PI - PI
}

/// Lens optics on linear radiance: vignetting toward the seams and the lenses' brightness and
/// vertical disagreement blended across them.
pub fn apply_optics(linear: &mut [Vec3], width: usize, c: &Consumer) {
    let height = linear.len() / width;
    let mut column_gain = vec![1f32; width];
    let mut column_seam = vec![0f32; width];
    for (col, (g, s)) in column_gain.iter_mut().zip(&mut column_seam).enumerate() {
        let lon = lon_of(col, width) - c.lens_lon;
        // |cos| of the angle to the nearer lens axis, along the equator.
        let along = lon.cos();
        if let Some(seam) = c.seam {
            // Signed distance to the nearer seam in pixels; the second lens covers cos < 0.
            let px = along.asin().abs() / (2.0 * PI) * width as f64;
            let t = (0.5 - along.signum() * px / seam.width as f64).clamp(0.0, 1.0) as f32;
            *g = 1.0 + (seam.gain - 1.0) * t;
            *s = (1.0 - (px as f32 / (seam.width * 0.5)).min(1.0)) * seam.shift;
        }
    }
    let original = if c.seam.is_some_and(|s| s.shift != 0.0) {
        Some(linear.to_vec())
    } else {
        None
    };
    for r in 0..height {
        let lat = PI / 2.0 - (r as f64 + 0.5) / height as f64 * PI;
        for col in 0..width {
            let px = &mut linear[r * width + col];
            if let Some(orig) = &original {
                let shift = column_seam[col];
                if shift != 0.0 {
                    // Read the row `shift` away, linear between rows, clamped at the poles.
                    let y = (r as f32 + shift).clamp(0.0, (height - 1) as f32);
                    let (y0, f) = (y.floor() as usize, y - y.floor());
                    let y1 = (y0 + 1).min(height - 1);
                    *px = orig[y0 * width + col] * (1.0 - f) + orig[y1 * width + col] * f;
                }
            }
            if c.vignette > 0.0 {
                let lon = lon_of(col, width) - c.lens_lon;
                let cos_axis = (lat.cos() * lon.cos()).abs();
                let off_axis = cos_axis.clamp(0.0, 1.0).acos() / (PI / 2.0);
                *px *= 1.0 - c.vignette * (off_axis as f32).powi(3);
            }
            *px *= column_gain[col];
        }
    }
}

/// The maker's tone curve on a display value in 0..1.
#[inline]
pub fn tone(s: f32, c: &Consumer) -> f32 {
    let s = s.clamp(0.0, 1.0).powf(c.gamma);
    let smooth = s * s * (3.0 - 2.0 * s);
    s + (smooth - s) * c.contrast
}

/// Saves and reloads RGB8 as the camera's JPEG, if it writes one.
pub fn compress(rgb: Vec<u8>, width: usize, height: usize, c: &Consumer) -> Vec<u8> {
    let Some(quality) = c.jpeg else { return rgb };
    let mut buf = Vec::new();
    JpegEncoder::new_with_quality(&mut buf, quality)
        .encode(
            &rgb,
            width as u32,
            height as u32,
            image::ExtendedColorType::Rgb8,
        )
        .expect("encoding RGB8 to memory");
    image::load_from_memory_with_format(&buf, image::ImageFormat::Jpeg)
        .expect("decoding our own JPEG")
        .to_rgb8()
        .into_raw()
}

#[cfg(test)]
mod tests {
    use super::*;

    const NONE: Consumer = Consumer {
        lens_lon: 0.0,
        vignette: 0.0,
        seam: None,
        gamma: 1.0,
        contrast: 0.0,
        jpeg: None,
    };

    #[test]
    fn vignetting_darkens_the_seams_not_the_lens_centres() {
        let (h, w) = (32, 64);
        let mut img = vec![Vec3::ONE; h * w];
        let c = Consumer {
            vignette: 0.4,
            ..NONE
        };
        apply_optics(&mut img, w, &c);
        let at = |lon_deg: f64| {
            let c = (((lon_deg + 180.0) / 360.0) * w as f64) as usize;
            img[(h / 2) * w + c.min(w - 1)].x
        };
        assert!(
            at(0.0) > 0.99 && at(179.0) > 0.99,
            "{} {}",
            at(0.0),
            at(179.0)
        );
        assert!(at(90.0) < 0.7 && at(-90.0) < 0.7, "{}", at(90.0));
    }

    #[test]
    fn seam_blends_two_lens_gains_and_stays_local() {
        let (h, w) = (16, 128);
        let mut img = vec![Vec3::ONE; h * w];
        let c = Consumer {
            seam: Some(Seam {
                width: 4.0,
                shift: 0.0,
                gain: 1.05,
            }),
            ..NONE
        };
        apply_optics(&mut img, w, &c);
        // Front lens (around lon 0) unchanged, back lens (lon 180) at the gain.
        assert!((img[8 * w + w / 2].x - 1.0).abs() < 1e-6);
        assert!((img[8 * w].x - 1.05).abs() < 1e-6);
        // A shifted seam moves rows only near the seam columns.
        let ramp: Vec<Vec3> = (0..h * w).map(|i| Vec3::splat((i / w) as f32)).collect();
        let mut shifted = ramp.clone();
        let c = Consumer {
            seam: Some(Seam {
                width: 6.0,
                shift: 1.0,
                gain: 1.0,
            }),
            ..NONE
        };
        apply_optics(&mut shifted, w, &c);
        let seam_col = w / 4 - 1; // lon -90°
        assert!((shifted[4 * w + seam_col].x - 4.0).abs() > 0.5);
        assert_eq!(shifted[4 * w + w / 2].x, 4.0);
    }

    #[test]
    fn tone_curve_keeps_black_and_white() {
        let c = Consumer {
            gamma: 1.2,
            contrast: 0.5,
            ..NONE
        };
        assert_eq!(tone(0.0, &c), 0.0);
        assert!((tone(1.0, &c) - 1.0).abs() < 1e-6);
        assert!(tone(0.25, &c) < 0.25);
    }

    #[test]
    fn jpeg_round_trip_is_close_but_not_exact() {
        let (h, w) = (32, 64);
        let rgb: Vec<u8> = (0..h * w * 3).map(|i| ((i * 7) % 251) as u8).collect();
        let out = compress(
            rgb.clone(),
            w,
            h,
            &Consumer {
                jpeg: Some(80),
                ..NONE
            },
        );
        assert_eq!(out.len(), rgb.len());
        assert_ne!(out, rgb);
        assert_eq!(compress(rgb.clone(), w, h, &NONE), rgb);
    }
}
