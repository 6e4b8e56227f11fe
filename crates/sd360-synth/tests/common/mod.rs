//! A small photographic library made in memory, so the photographic style is tested without the
//! texture packages.
#![allow(dead_code)] // each test file uses its share

use image::RgbImage;
use sd360_synth::texture_library::{Texture, TextureLibrary};
use sd360_synth::{Photographic, SynthConfig};

/// `n` textures of coloured value noise at several scales (rich enough to match on).
pub fn library(n: usize, seed: u32, digest: u64) -> TextureLibrary {
    let textures = (0..n)
        .map(|i| {
            let s = seed.wrapping_mul(7919).wrapping_add(i as u32);
            let img = RgbImage::from_fn(128, 96, |x, y| {
                let h = |a: u32, b: u32, k: u32| {
                    let mut v = a.wrapping_mul(0x9e37_79b9) ^ b.wrapping_mul(0x85eb_ca6b) ^ k;
                    v ^= v >> 15;
                    v = v.wrapping_mul(0x2c1b_3c6d);
                    (v >> 24) as u8
                };
                let coarse = h(x / 16, y / 16, s);
                let fine = h(x / 2, y / 2, s ^ 0xabc);
                let c = |k: u32| ((coarse as u32 * (2 + k) + fine as u32 * 2) / (4 + k)) as u8;
                image::Rgb([c(0), c(1), c(2)])
            });
            Texture::from_image(format!("noise{seed}-{i}"), &img, 128)
        })
        .collect();
    TextureLibrary {
        textures,
        sources: Vec::new(),
        skipped: Vec::new(),
        digest,
    }
}

pub fn photographic() -> Photographic {
    Photographic::new(library(6, 1, 11), Some(library(3, 2, 22)))
}

pub fn photo_cfg(height: usize, seed: u64) -> SynthConfig {
    SynthConfig {
        height,
        seed,
        photo: Some(photographic()),
        ..SynthConfig::default()
    }
}
