//! Random materials for each role in a room. The distributions are wide on purpose: a model trained
//! on these renders is used on real rooms it has never seen, so no single look may dominate.

use crate::rng::{chance, log_uniform, uniform, weighted, SceneRng};
use crate::textures::{hsv, Material, Pattern, Role};
use glam::{DVec2, Vec3};
use rand::Rng;

/// A colour in a hue/saturation/value box (sRGB-ish HSV), as linear RGB.
fn colour(rng: &mut SceneRng, hue: (f64, f64), sat: (f64, f64), val: (f64, f64)) -> Vec3 {
    hsv(
        uniform(rng, hue.0, hue.1),
        uniform(rng, sat.0, sat.1),
        uniform(rng, val.0, val.1),
    )
}

/// Any hue, moderate saturation: furniture, paint, textiles.
fn any_colour(rng: &mut SceneRng, val: (f64, f64)) -> Vec3 {
    colour(rng, (0.0, 1.0), (0.0, 0.8), val)
}

/// A second colour for a pattern: darker or lighter than `a`, sometimes another hue.
fn partner(rng: &mut SceneRng, a: Vec3) -> Vec3 {
    if chance(rng, 0.3) {
        any_colour(rng, (0.1, 0.9))
    } else {
        let k = if chance(rng, 0.5) {
            uniform(rng, 0.15, 0.6)
        } else {
            uniform(rng, 1.3, 2.5)
        };
        (a * k as f32).min(Vec3::splat(0.95))
    }
}

fn base(pattern: Pattern, a: Vec3, b: Vec3, rng: &mut SceneRng) -> Material {
    let angle = if chance(rng, 0.5) {
        0.0
    } else if chance(rng, 0.5) {
        std::f64::consts::FRAC_PI_2
    } else {
        uniform(rng, 0.0, std::f64::consts::PI)
    };
    Material {
        pattern,
        a,
        b,
        grime: if chance(rng, 0.6) {
            uniform(rng, 0.0, 0.12) as f32
        } else {
            0.0
        },
        emission: 0.0,
        rot: (angle.cos(), angle.sin()),
        seed: rng.random(),
        role: Role::Other,
        gloss: 0.0,
        shininess: 1.0,
    }
}

/// Tags a material with its role; draws nothing, so the procedural scenes stay as they were.
fn with_role(mut m: Material, role: Role) -> Material {
    m.role = role;
    m
}

fn noise(rng: &mut SceneRng, scale: (f64, f64), solid: bool) -> Pattern {
    Pattern::Noise {
        scale: log_uniform(rng, scale.0, scale.1),
        octaves: crate::rng::int(rng, 3, 7) as u32,
        gain: uniform(rng, 0.4, 0.7),
        contrast: log_uniform(rng, 0.5, 4.0),
        solid,
    }
}

fn tiles(rng: &mut SceneRng, size: (f64, f64), stagger_chance: f64) -> Pattern {
    let stagger = chance(rng, stagger_chance);
    let s = log_uniform(rng, size.0, size.1);
    let aspect = if chance(rng, 0.5) {
        1.0
    } else {
        uniform(rng, 0.3, 1.0)
    };
    Pattern::Tiles {
        size: DVec2::new(s, s * aspect),
        grout: uniform(rng, 0.002, 0.015).min(s * 0.2),
        vary: uniform(rng, 0.0, 0.3),
        stagger,
    }
}

fn wood(rng: &mut SceneRng) -> (Pattern, Vec3, Vec3) {
    let a = colour(rng, (0.04, 0.12), (0.3, 0.8), (0.25, 0.85));
    let b = a * uniform(rng, 0.4, 0.75) as f32;
    let p = Pattern::Wood {
        plank: uniform(rng, 0.07, 0.3),
        length: uniform(rng, 0.6, 2.5),
        grain: log_uniform(rng, 0.003, 0.02),
    };
    (p, a, b)
}

pub fn wall(rng: &mut SceneRng) -> Material {
    with_role(wall_pattern(rng), Role::Wall)
}

fn wall_pattern(rng: &mut SceneRng) -> Material {
    let paint = colour(rng, (0.0, 1.0), (0.0, 0.35), (0.45, 0.95));
    match weighted(rng, &[0.2, 0.22, 0.12, 0.14, 0.1, 0.1, 0.08]) {
        0 => {
            let mut m = base(Pattern::Plain, paint, paint, rng);
            // Some walls are perfectly flat on purpose (textureless areas occur in real rooms);
            // most paint has some unevenness.
            m.grime = if chance(rng, 0.3) {
                0.0
            } else {
                uniform(rng, 0.03, 0.12) as f32
            };
            m
        }
        1 => {
            let b = partner(rng, paint);
            let mut m = base(noise(rng, (0.02, 1.5), false), paint, b, rng);
            m.grime = m.grime.max(0.02);
            m
        }
        2 => {
            let brick = colour(rng, (0.0, 0.1), (0.3, 0.8), (0.3, 0.8));
            let mortar = colour(rng, (0.0, 0.15), (0.0, 0.2), (0.5, 0.9));
            let p = Pattern::Tiles {
                size: DVec2::new(uniform(rng, 0.2, 0.3), uniform(rng, 0.06, 0.1)),
                grout: uniform(rng, 0.008, 0.015),
                vary: uniform(rng, 0.1, 0.4),
                stagger: true,
            };
            let mut m = base(p, brick, mortar, rng);
            m.rot = (1.0, 0.0);
            m
        }
        3 => {
            let b = partner(rng, paint);
            let p = match weighted(rng, &[1.0, 1.0, 0.6, 0.6]) {
                0 => Pattern::Stripes {
                    period: log_uniform(rng, 0.01, 0.3),
                    duty: uniform(rng, 0.2, 0.8),
                    angle: 0.0,
                },
                1 => Pattern::Fabric {
                    period: log_uniform(rng, 0.002, 0.01),
                },
                2 => Pattern::Checker {
                    size: log_uniform(rng, 0.02, 0.3),
                },
                _ => Pattern::Speckle {
                    cell: log_uniform(rng, 0.01, 0.1),
                    radius: uniform(rng, 0.1, 0.3),
                },
            };
            base(p, paint, b, rng)
        }
        4 => {
            let grout = colour(rng, (0.0, 1.0), (0.0, 0.1), (0.3, 0.95));
            base(tiles(rng, (0.05, 0.4), 0.3), paint, grout, rng)
        }
        5 => {
            let (p, a, b) = wood(rng);
            let mut m = base(p, a, b, rng);
            m.rot = (0.0, 1.0); // vertical panels
            m
        }
        _ => {
            let stone = colour(rng, (0.0, 1.0), (0.0, 0.2), (0.4, 0.9));
            let vein = partner(rng, stone);
            base(
                Pattern::Marble {
                    scale: log_uniform(rng, 0.2, 2.0),
                },
                stone,
                vein,
                rng,
            )
        }
    }
}

pub fn floor(rng: &mut SceneRng) -> Material {
    with_role(floor_pattern(rng), Role::Floor)
}

fn floor_pattern(rng: &mut SceneRng) -> Material {
    match weighted(rng, &[0.35, 0.25, 0.15, 0.1, 0.1, 0.05]) {
        0 => {
            let (p, a, b) = wood(rng);
            base(p, a, b, rng)
        }
        1 => {
            let a = any_colour(rng, (0.2, 0.9));
            let b = partner(rng, a);
            let p = if chance(rng, 0.2) {
                Pattern::Checker {
                    size: log_uniform(rng, 0.15, 0.6),
                }
            } else {
                tiles(rng, (0.1, 0.8), 0.2)
            };
            base(p, a, b, rng)
        }
        2 => {
            let a = any_colour(rng, (0.15, 0.7));
            let b = a * uniform(rng, 0.5, 0.9) as f32;
            let p = if chance(rng, 0.5) {
                Pattern::Fabric {
                    period: log_uniform(rng, 0.002, 0.008),
                }
            } else {
                noise(rng, (0.01, 0.3), false)
            };
            base(p, a, b, rng)
        }
        3 => {
            let a = colour(rng, (0.0, 1.0), (0.0, 0.1), (0.3, 0.7));
            let b = partner(rng, a);
            base(noise(rng, (0.05, 2.0), false), a, b, rng)
        }
        4 => {
            let a = colour(rng, (0.0, 1.0), (0.0, 0.2), (0.5, 0.95));
            let b = partner(rng, a);
            let p = if chance(rng, 0.5) {
                Pattern::Marble {
                    scale: log_uniform(rng, 0.2, 2.0),
                }
            } else {
                Pattern::Speckle {
                    cell: log_uniform(rng, 0.005, 0.05),
                    radius: uniform(rng, 0.1, 0.35),
                }
            };
            base(p, a, b, rng)
        }
        _ => {
            let a = any_colour(rng, (0.2, 0.8));
            base(Pattern::Plain, a, a, rng)
        }
    }
}

pub fn ceiling(rng: &mut SceneRng) -> Material {
    with_role(ceiling_pattern(rng), Role::Ceiling)
}

fn ceiling_pattern(rng: &mut SceneRng) -> Material {
    let white = colour(rng, (0.0, 1.0), (0.0, 0.12), (0.7, 0.97));
    match weighted(rng, &[0.55, 0.25, 0.2]) {
        0 => base(Pattern::Plain, white, white, rng),
        1 => {
            let grid = white * uniform(rng, 0.4, 0.8) as f32;
            let s = uniform(rng, 0.5, 1.2);
            base(
                Pattern::Tiles {
                    size: DVec2::new(s, s),
                    grout: uniform(rng, 0.01, 0.03),
                    vary: uniform(rng, 0.0, 0.1),
                    stagger: false,
                },
                white,
                grid,
                rng,
            )
        }
        _ => {
            let b = white * uniform(rng, 0.6, 0.9) as f32;
            base(noise(rng, (0.005, 0.2), false), white, b, rng)
        }
    }
}

/// Furniture surfaces: the widest mix, including flat colour.
pub fn furniture(rng: &mut SceneRng, solid: bool) -> Material {
    with_role(furniture_pattern(rng, solid), Role::Furniture)
}

fn furniture_pattern(rng: &mut SceneRng, solid: bool) -> Material {
    let a = any_colour(rng, (0.08, 0.9));
    match weighted(rng, &[0.25, 0.2, 0.2, 0.15, 0.1, 0.1]) {
        0 => base(Pattern::Plain, a, a, rng),
        1 => {
            let (p, a, b) = wood(rng);
            base(p, a, b, rng)
        }
        2 => {
            let b = partner(rng, a);
            base(noise(rng, (0.01, 0.5), solid), a, b, rng)
        }
        3 => {
            let b = partner(rng, a);
            base(
                Pattern::Fabric {
                    period: log_uniform(rng, 0.002, 0.01),
                },
                a,
                b,
                rng,
            )
        }
        4 => {
            let b = partner(rng, a);
            base(
                Pattern::Stripes {
                    period: log_uniform(rng, 0.01, 0.2),
                    duty: uniform(rng, 0.2, 0.8),
                    angle: uniform(rng, 0.0, std::f64::consts::PI),
                },
                a,
                b,
                rng,
            )
        }
        _ => {
            let b = partner(rng, a);
            base(
                Pattern::Checker {
                    size: log_uniform(rng, 0.02, 0.2),
                },
                a,
                b,
                rng,
            )
        }
    }
}

/// A poster or picture of the given size (metres).
pub fn poster(rng: &mut SceneRng, size: DVec2) -> Material {
    with_role(poster_pattern(rng, size), Role::Poster)
}

fn poster_pattern(rng: &mut SceneRng, size: DVec2) -> Material {
    let a = any_colour(rng, (0.1, 0.95));
    let b = any_colour(rng, (0.1, 0.95));
    let mut m = base(Pattern::Poster { size }, a, b, rng);
    m.rot = (1.0, 0.0);
    m
}

/// Printed or written text: paper, whiteboards, book spines, signs.
pub fn text(rng: &mut SceneRng) -> Material {
    with_role(text_pattern(rng), Role::Text)
}

fn text_pattern(rng: &mut SceneRng) -> Material {
    let paper = colour(rng, (0.0, 1.0), (0.0, 0.3), (0.6, 0.97));
    let ink = if chance(rng, 0.7) {
        colour(rng, (0.0, 1.0), (0.0, 0.3), (0.02, 0.25))
    } else {
        any_colour(rng, (0.2, 0.7))
    };
    let line = log_uniform(rng, 0.01, 0.08);
    let mut m = base(
        Pattern::Text {
            line,
            glyph: line * uniform(rng, 0.3, 0.6),
        },
        paper,
        ink,
        rng,
    );
    m.rot = (1.0, 0.0);
    m
}

/// A bright window: sky-like noise, emitting.
pub fn window(rng: &mut SceneRng) -> Material {
    with_role(window_pattern(rng), Role::Window)
}

fn window_pattern(rng: &mut SceneRng) -> Material {
    let sky = colour(rng, (0.5, 0.65), (0.05, 0.5), (0.75, 1.0));
    let cloud = colour(rng, (0.0, 1.0), (0.0, 0.05), (0.85, 1.0));
    let mut m = base(noise(rng, (0.2, 1.5), false), sky, cloud, rng);
    m.emission = uniform(rng, 2.0, 6.0) as f32;
    m.grime = 0.0;
    m
}

/// A glowing lamp shade or fixture diffuser.
pub fn lamp(rng: &mut SceneRng) -> Material {
    with_role(lamp_pattern(rng), Role::Lamp)
}

fn lamp_pattern(rng: &mut SceneRng) -> Material {
    let c = colour(rng, (0.05, 0.15), (0.0, 0.4), (0.85, 1.0));
    let mut m = base(Pattern::Plain, c, c, rng);
    m.emission = uniform(rng, 1.5, 5.0) as f32;
    m.grime = 0.0;
    m
}

/// Foliage of a plant.
pub fn foliage(rng: &mut SceneRng) -> Material {
    with_role(foliage_pattern(rng), Role::Foliage)
}

fn foliage_pattern(rng: &mut SceneRng) -> Material {
    let a = colour(rng, (0.2, 0.4), (0.4, 0.9), (0.15, 0.6));
    let b = a * uniform(rng, 0.3, 0.6) as f32;
    base(noise(rng, (0.01, 0.08), true), a, b, rng)
}

/// A sky: blue to white with clouds, emitting (lies on the cloud plane, metres).
pub fn sky(rng: &mut SceneRng) -> Material {
    let blue = colour(rng, (0.55, 0.62), (0.2, 0.7), (0.6, 1.0));
    let cloud = colour(rng, (0.0, 1.0), (0.0, 0.08), (0.8, 1.0));
    let mut m = base(noise(rng, (200.0, 3000.0), false), blue, cloud, rng);
    m.emission = uniform(rng, 3.0, 8.0) as f32;
    m.grime = 0.0;
    m.rot = (1.0, 0.0);
    with_role(m, Role::Other)
}
