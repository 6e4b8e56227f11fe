//! A small photographic library made in memory, so the photographic style is tested without the
//! texture packages.
#![allow(dead_code)] // each test file uses its share

use glam::{DVec3, Vec3};
use image::RgbImage;
use sd360_synth::mesh::{Mesh, MeshLibrary, MeshMaterial};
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

/// A table (a top on four thin legs) and a stool as triangle meshes, with a textured top.
pub fn furniture() -> MeshLibrary {
    let leg = |x: f64, y: f64| {
        (
            DVec3::new(x, y, 0.0),
            DVec3::new(x + 0.03, y + 0.03, 0.72),
            1,
        )
    };
    let top = library(1, 7, 0).textures.remove(0);
    let table = Mesh::from_boxes(
        "table",
        "Office",
        &[
            (DVec3::new(0.0, 0.0, 0.72), DVec3::new(1.2, 0.8, 0.75), 0),
            leg(0.02, 0.02),
            leg(1.15, 0.02),
            leg(0.02, 0.75),
            leg(1.15, 0.75),
        ],
        vec![
            MeshMaterial::matte(Vec3::splat(0.8), Some(top)),
            MeshMaterial::matte(Vec3::new(0.2, 0.1, 0.05), None),
        ],
    );
    let stool = Mesh::from_boxes(
        "stool",
        "Lights",
        &[(DVec3::ZERO, DVec3::new(0.35, 0.35, 0.45), 0)],
        vec![MeshMaterial::matte(Vec3::ONE, None)],
    );
    MeshLibrary {
        meshes: vec![table, stool],
        skipped: Vec::new(),
        digest: 77,
    }
}

pub fn photographic() -> Photographic {
    Photographic::new(library(6, 1, 11), Some(library(3, 2, 22))).with_furniture(furniture())
}

pub fn photo_cfg(height: usize, seed: u64) -> SynthConfig {
    SynthConfig {
        height,
        seed,
        photo: Some(photographic()),
        ..SynthConfig::default()
    }
}
