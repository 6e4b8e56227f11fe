//! Procedural surface materials, evaluated in world (or object) space so that both cameras see
//! exactly the same surface; only the pixel footprint, which decides how much fine detail survives,
//! differs between them.

use crate::noise::{band_weight, fbm2, fbm3, hash2, hash32, unit};
use glam::{DVec2, DVec3, Vec3};

/// What the albedo looks like across a surface.
#[derive(Debug, Clone, Copy)]
pub enum Pattern {
    /// No texture at all: the matching network must learn to rely on context there.
    Plain,
    /// Multi-scale noise between the two colours; `solid` uses 3-D noise (curved surfaces).
    Noise {
        scale: f64,
        octaves: u32,
        gain: f64,
        contrast: f64,
        solid: bool,
    },
    /// Tiles or bricks with grout lines; `stagger` offsets every other row by half a tile.
    Tiles {
        size: DVec2,
        grout: f64,
        vary: f64,
        stagger: bool,
    },
    /// Planks along `u` with wavy grain and dark gaps.
    Wood { plank: f64, length: f64, grain: f64 },
    /// Over-under weave of two thread colours.
    Fabric { period: f64 },
    /// Parallel stripes at an angle.
    Stripes { period: f64, duty: f64, angle: f64 },
    /// Lines of blocky glyphs, like printed or handwritten text.
    Text { line: f64, glyph: f64 },
    /// A composition of coloured rectangles and discs centred on the surface origin.
    Poster { size: DVec2 },
    /// Checkerboard.
    Checker { size: f64 },
    /// Veined stone.
    Marble { scale: f64 },
    /// Scattered dots on a background (terrazzo, speckled paint).
    Speckle { cell: f64, radius: f64 },
    /// A photograph from the scene's [`crate::texture_library::TextureLibrary`], `tile` metres per
    /// repeat, tinted by `a` (the texture's mean times the tint is stored in `b` for lookups that
    /// cannot reach the library). `wrap`: repeated (surfaces) or shown once (posters, window views),
    /// with `offset` the surface coordinates of its lower left corner.
    Image {
        texture: u32,
        tile: DVec2,
        offset: DVec2,
        wrap: bool,
    },
}

/// What a material is used for in a room; the photographic pass picks textures by it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Wall,
    Floor,
    Ceiling,
    Furniture,
    Poster,
    Text,
    Window,
    Lamp,
    Foliage,
    Other,
}

/// A Lambertian material: albedo from a pattern, optional emission (windows, lamp shades).
#[derive(Debug, Clone, Copy)]
pub struct Material {
    pub pattern: Pattern,
    /// Main colour, linear RGB albedo.
    pub a: Vec3,
    /// Second colour (grout, ink, grain, second thread...).
    pub b: Vec3,
    /// Amplitude of a slow brightness variation laid over everything (dirt, uneven paint), so that
    /// even a regular pattern never repeats exactly.
    pub grime: f32,
    /// Radiance emitted, as a multiple of the albedo.
    pub emission: f32,
    /// In-plane rotation of the pattern (cos, sin).
    pub rot: (f64, f64),
    pub seed: u32,
    pub role: Role,
    /// Specular reflectance at normal incidence (0 = matte): a glossy highlight of the lights
    /// and, above [`MIRROR_GLOSS`], a blurred-free mirror image of the room. Both depend on where
    /// the camera is, so the two cameras see them at different places, as on real floors and
    /// screens.
    pub gloss: f32,
    /// Blinn-Phong exponent of the highlight.
    pub shininess: f32,
}

/// Gloss from which a surface also reflects the room (one traced bounce).
pub const MIRROR_GLOSS: f32 = 0.08;

impl Material {
    pub fn plain(a: Vec3, seed: u32) -> Self {
        Material {
            pattern: Pattern::Plain,
            a,
            b: a,
            grime: 0.0,
            emission: 0.0,
            rot: (1.0, 0.0),
            seed,
            role: Role::Other,
            gloss: 0.0,
            shininess: 1.0,
        }
    }

    /// Average albedo over the surface (a photograph's mean colour times its tint).
    pub fn mean_albedo(&self, lib: &crate::texture_library::TextureLibrary) -> Vec3 {
        match self.pattern {
            Pattern::Image { texture, .. } => lib.textures[texture as usize].mean * self.a,
            Pattern::Plain => self.a,
            _ => (self.a + self.b) * 0.5,
        }
    }

    /// Albedo at surface coordinates `uv` (metres) of point `p`, for a pixel footprint of
    /// `footprint` metres on the surface.
    pub fn albedo(&self, uv: DVec2, p: DVec3, footprint: f64) -> Vec3 {
        let (c, s) = self.rot;
        let uv = DVec2::new(c * uv.x - s * uv.y, s * uv.x + c * uv.y);
        let f = footprint.max(1e-6);
        let base = match self.pattern {
            Pattern::Plain => self.a,
            Pattern::Noise {
                scale,
                octaves,
                gain,
                contrast,
                solid,
            } => {
                let n = if solid {
                    fbm3(p, scale, octaves, gain, f, self.seed)
                } else {
                    fbm2(uv.x, uv.y, scale, octaves, gain, f, self.seed)
                };
                mix(self.a, self.b, ((n - 0.5) * contrast + 0.5).clamp(0.0, 1.0))
            }
            Pattern::Tiles {
                size,
                grout,
                vary,
                stagger,
            } => self.tiles(uv, size, grout, vary, stagger, f),
            Pattern::Wood {
                plank,
                length,
                grain,
            } => self.wood(uv, plank, length, grain, f),
            Pattern::Fabric { period } => self.fabric(uv, period, f),
            Pattern::Stripes {
                period,
                duty,
                angle,
            } => {
                let x = (uv.x * angle.cos() + uv.y * angle.sin()) / period;
                let on = smooth_step_edge(x.rem_euclid(1.0), duty, 0.5 * f / period);
                mix_filtered(self.a, self.b, on, duty, band_weight(period, f))
            }
            Pattern::Text { line, glyph } => self.text(uv, line, glyph, f),
            Pattern::Poster { size } => self.poster(uv, size, f),
            Pattern::Checker { size } => {
                let ix = (uv.x / size).floor() as i64;
                let iy = (uv.y / size).floor() as i64;
                let on = ((ix + iy) & 1) as f64;
                mix_filtered(self.a, self.b, on, 0.5, band_weight(size * 2.0, f))
            }
            Pattern::Marble { scale } => {
                let warp = fbm2(uv.x, uv.y, scale, 5, 0.55, f, self.seed);
                let v = ((uv.x + uv.y * 0.3) / scale * 3.0 + warp * 9.0).sin().abs();
                let vein = (1.0 - v).powf(6.0) * band_weight(scale * 0.3, f);
                mix(self.a, self.b, vein.clamp(0.0, 1.0))
            }
            Pattern::Image { .. } => self.b,
            Pattern::Speckle { cell, radius } => {
                let g = uv / cell;
                let (ix, iy) = (g.x.floor() as i32, g.y.floor() as i32);
                let h = hash2(ix, iy, self.seed);
                let centre = DVec2::new(unit(h), unit(hash32(h))) * 0.6 + DVec2::splat(0.2);
                let local = g - DVec2::new(ix as f64, iy as f64);
                let r = radius * (0.5 + unit(hash32(h ^ 0x55)));
                let inside =
                    ((r - (local - centre).length()) * cell / f.max(1e-6) + 0.5).clamp(0.0, 1.0);
                let w = band_weight(cell * r * 2.0, f);
                let coverage = std::f64::consts::PI * r * r * 0.75;
                mix_filtered(self.a, self.b, inside, coverage, w)
            }
        };
        if self.grime > 0.0 {
            let g = fbm2(uv.x + 31.7, uv.y - 11.3, 1.7, 3, 0.5, f, self.seed ^ 0xa5a5) as f32;
            base * (1.0 + self.grime * (2.0 * g - 1.0) * 2.0).max(0.0)
        } else {
            base
        }
    }

    fn tiles(&self, uv: DVec2, size: DVec2, grout: f64, vary: f64, stagger: bool, f: f64) -> Vec3 {
        let row = (uv.y / size.y).floor();
        let shift = if stagger && (row as i64) & 1 == 1 {
            0.5
        } else {
            0.0
        };
        let col = (uv.x / size.x + shift).floor();
        let lu = (uv.x / size.x + shift - col) * size.x;
        let lv = (uv.y / size.y - row) * size.y;
        let edge = lu.min(size.x - lu).min(lv.min(size.y - lv));
        let h = hash2(col as i32, row as i32, self.seed);
        let tint = 1.0 + vary * (unit(h) - 0.5) * 2.0 * band_weight(size.min_element(), f);
        let speck = fbm2(
            uv.x,
            uv.y,
            size.x.min(size.y) * 0.5,
            3,
            0.5,
            f,
            self.seed ^ h,
        ) - 0.5;
        let tile = self.a * (tint + speck * vary) as f32;
        // Grout narrower than the footprint blends to its area share instead of flickering.
        let g = ((grout * 0.5 - edge) / f + 0.5).clamp(0.0, 1.0);
        let share = (grout * (size.x + size.y) / (size.x * size.y)).min(1.0);
        mix_filtered(tile, self.b, g, share, band_weight(grout * 2.0, f))
    }

    fn wood(&self, uv: DVec2, plank: f64, length: f64, grain: f64, f: f64) -> Vec3 {
        let row = (uv.y / plank).floor();
        let offset = unit(hash2(row as i32, 7, self.seed)) * length;
        let piece = ((uv.x + offset) / length).floor();
        let h = hash2(piece as i32, row as i32, self.seed);
        let lv = uv.y - row * plank;
        let lu = uv.x + offset - piece * length;
        let warp = fbm2(uv.x * 0.2, uv.y * 3.0, 0.5, 3, 0.5, f, self.seed ^ h);
        let rings = ((lv / grain + warp * 6.0 + unit(h) * 20.0) * std::f64::consts::TAU).sin();
        let w = band_weight(grain, f);
        let t = 0.5 + 0.5 * rings * w;
        let tint = (0.85 + 0.3 * unit(hash32(h))) as f32;
        let wood = mix(self.a, self.b, t.powf(1.5) * 0.8) * tint;
        let gap = (plank * 0.015).max(0.002);
        let edge = lv.min(plank - lv).min(lu.min(length - lu));
        let g = ((gap - edge) / f + 0.5).clamp(0.0, 1.0) * band_weight(gap * 4.0, f);
        mix(wood, wood * 0.35, g)
    }

    fn fabric(&self, uv: DVec2, period: f64, f: f64) -> Vec3 {
        let (gu, gv) = (uv.x / period, uv.y / period);
        let (iu, iv) = (gu.floor(), gv.floor());
        let over = ((iu as i64 + iv as i64) & 1) == 0;
        let (fu, fv) = (gu - iu, gv - iv);
        // Each thread is brightest along its middle.
        let warp = (std::f64::consts::PI * fu).sin();
        let weft = (std::f64::consts::PI * fv).sin();
        let (colour, shade) = if over { (self.a, weft) } else { (self.b, warp) };
        let w = band_weight(period * 2.0, f);
        let mean = mix(self.a, self.b, 0.5) * 0.82;
        let thread = colour * (0.6 + 0.4 * shade) as f32;
        let mottle = fbm2(uv.x, uv.y, period * 40.0, 3, 0.5, f, self.seed) as f32;
        mix(mean, thread, w) * (0.85 + 0.3 * mottle)
    }

    fn text(&self, uv: DVec2, line: f64, glyph: f64, f: f64) -> Vec3 {
        let row = (uv.y / line).floor();
        let lv = uv.y / line - row;
        // Ink occupies the middle of each line; line lengths vary like a paragraph.
        let in_band = (0.25..0.75).contains(&lv);
        let hl = hash2(row as i32, 3, self.seed);
        let line_len = 10.0 + unit(hl) * 60.0;
        let col = (uv.x / glyph).floor();
        let cell_h = hash2(col as i32, row as i32, self.seed ^ 0x1234);
        let blank = col < 0.0 || col > line_len || unit(cell_h) < 0.17;
        let mut ink = 0.0;
        if in_band && !blank {
            let su = ((uv.x / glyph - col) * 3.0).floor() as u32;
            let sv = ((lv - 0.25) * 2.0 * 4.0).floor() as u32;
            let bit = su.min(2) * 4 + sv.min(3);
            if (hash32(cell_h) >> bit) & 1 == 1 {
                ink = 1.0;
            }
        }
        let w = band_weight(glyph * 0.5, f);
        mix_filtered(self.a, self.b, ink, 0.2, w)
    }

    fn poster(&self, uv: DVec2, size: DVec2, f: f64) -> Vec3 {
        let q = uv / size + DVec2::splat(0.5); // 0..1 across the poster
        let bg = mix(self.a, self.b, q.y.clamp(0.0, 1.0));
        let mut colour = bg;
        let n = 3 + self.seed % 5;
        for i in 0..n {
            let h = hash32(self.seed ^ (i + 1).wrapping_mul(0x9e37_79b9));
            let cx = unit(h);
            let cy = unit(hash32(h ^ 1));
            let rx = 0.08 + 0.3 * unit(hash32(h ^ 2));
            let ry = 0.08 + 0.3 * unit(hash32(h ^ 3));
            let hue = unit(hash32(h ^ 4));
            let fill = hsv(
                hue,
                0.4 + 0.6 * unit(hash32(h ^ 5)),
                0.25 + 0.75 * unit(hash32(h ^ 6)),
            );
            let d = if h & 1 == 0 {
                (((q.x - cx) / rx).powi(2) + ((q.y - cy) / ry).powi(2)).sqrt() - 1.0
            } else {
                ((q.x - cx).abs() / rx).max((q.y - cy).abs() / ry) - 1.0
            };
            // Edge softened by the footprint, measured in poster units.
            let soft = f / size.min_element() / rx.min(ry);
            let a = (0.5 - d / soft.max(1e-4)).clamp(0.0, 1.0);
            colour = mix(colour, fill, a);
        }
        let g = fbm2(uv.x, uv.y, size.min_element() * 0.1, 3, 0.5, f, self.seed) as f32;
        colour * (0.9 + 0.2 * g)
    }
}

/// Linear interpolation of colours.
#[inline]
pub fn mix(a: Vec3, b: Vec3, t: f64) -> Vec3 {
    a + (b - a) * t as f32
}

/// `mix(a, b, t)` where the pattern survives the footprint with weight `w`, falling back to the
/// pattern's average `mix(a, b, share)` where it does not.
#[inline]
fn mix_filtered(a: Vec3, b: Vec3, t: f64, share: f64, w: f64) -> Vec3 {
    mix(a, b, w * t + (1.0 - w) * share)
}

/// 1 inside `[0, duty)` of a period, 0 outside, with edges `soft` wide.
#[inline]
fn smooth_step_edge(x: f64, duty: f64, soft: f64) -> f64 {
    let s = soft.max(1e-6);
    ((x + s) / (2.0 * s))
        .clamp(0.0, 1.0)
        .min(((duty - x) / (2.0 * s) + 0.5).clamp(0.0, 1.0))
}

/// Colour from hue, saturation, value in `[0, 1]`, returned as linear RGB (the HSV is read as sRGB).
pub fn hsv(h: f64, s: f64, v: f64) -> Vec3 {
    let h6 = (h.rem_euclid(1.0)) * 6.0;
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    Vec3::new(
        srgb_to_linear(r + m),
        srgb_to_linear(g + m),
        srgb_to_linear(b + m),
    )
}

pub fn srgb_to_linear(v: f64) -> f32 {
    let v = v.clamp(0.0, 1.0);
    (if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }) as f32
}

#[inline]
pub fn linear_to_srgb(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 {
        v * 12.92
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_all(m: &Material, footprint: f64) -> (f32, f32) {
        let mut lo = f32::MAX;
        let mut hi = f32::MIN;
        for i in 0..400 {
            let uv = DVec2::new(i as f64 * 0.0123, (i % 37) as f64 * 0.031);
            let v = m.albedo(uv, uv.extend(0.3), footprint).element_sum();
            lo = lo.min(v);
            hi = hi.max(v);
        }
        (lo, hi)
    }

    #[test]
    fn every_pattern_varies_when_sharp_and_calms_down_when_far() {
        let patterns = [
            Pattern::Tiles {
                size: DVec2::new(0.3, 0.3),
                grout: 0.01,
                vary: 0.2,
                stagger: true,
            },
            Pattern::Wood {
                plank: 0.15,
                length: 1.2,
                grain: 0.01,
            },
            Pattern::Fabric { period: 0.004 },
            Pattern::Stripes {
                period: 0.05,
                duty: 0.5,
                angle: 0.3,
            },
            Pattern::Text {
                line: 0.03,
                glyph: 0.015,
            },
            Pattern::Checker { size: 0.1 },
            Pattern::Speckle {
                cell: 0.02,
                radius: 0.2,
            },
        ];
        for p in patterns {
            let m = Material {
                pattern: p,
                a: Vec3::splat(0.8),
                b: Vec3::splat(0.05),
                grime: 0.0,
                emission: 0.0,
                rot: (1.0, 0.0),
                seed: 9,
                role: Role::Other,
                gloss: 0.0,
                shininess: 1.0,
            };
            let (lo, hi) = sample_all(&m, 1e-4);
            assert!(hi - lo > 0.2, "{p:?} too flat when sharp: {lo}..{hi}");
            let (lo_far, hi_far) = sample_all(&m, 10.0);
            assert!(
                hi_far - lo_far < 0.25 * (hi - lo),
                "{p:?} aliases when far: {lo_far}..{hi_far}"
            );
        }
    }

    #[test]
    fn plain_is_constant() {
        let m = Material::plain(Vec3::new(0.5, 0.4, 0.3), 1);
        let (lo, hi) = sample_all(&m, 0.01);
        assert_eq!(lo, hi);
    }

    #[test]
    fn srgb_round_trip() {
        for i in 0..=20 {
            let v = i as f64 / 20.0;
            assert!((linear_to_srgb(srgb_to_linear(v)) as f64 - v).abs() < 1e-5);
        }
    }
}
