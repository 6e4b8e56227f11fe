//! sd360-synth: synthetic top-bottom 360° stereo datasets with exact ground truth.
//!
//! Each pair is a random room (box, L or T shaped, doorways into farther spaces, furniture, posters,
//! windows, lamps) ray-traced from a vertical two-camera rig into two equirectangular images, with
//! the top camera's depth and disparity computed from the point each pixel-centre ray hits.
//! Two styles: procedural (every surface a procedural pattern, cameras differing in exposure,
//! colour, blur and noise) and photographic ([`Photographic`]: photographs from installed texture
//! packages on the surfaces, gloss and mirror bounces, clutter, consumer-camera optics, tone curves
//! and JPEG, small rig errors).
//!
//! - [`SynthConfig`], [`Split`]: what to render; pair `n` depends only on `(seed, split, n)`.
//! - [`render_pair`] → [`RenderedPair`]: one pair in memory.
//! - [`render_dataset`]: pairs `0..count` on disk in the paper's layout, resumable.
//! - [`write_preview`] / [`contact_sheet`]: a sheet of pairs and depth maps to look at.
//!
//! Internals, public for tests and tools: [`scene_of`] gives a pair's [`Scene`] and [`Rig`], whose
//! [`Scene::trace`] answers what any ray hits.

pub mod bins;
pub mod camera;
pub mod clutter;
pub mod config;
pub mod consumer;
pub mod dataset;
pub mod error;
pub mod furniture;
pub mod layout;
pub mod materials;
pub mod mesh;
pub mod mesh_furniture;
pub mod noise;
pub mod photo;
pub mod preview;
pub mod primitives;
pub mod render;
pub mod rig;
pub mod rng;
pub mod scene;
pub mod shading;
pub mod shell;
pub mod sources;
pub mod stairs;
pub mod texture_library;
pub mod textures;
pub mod world;

pub use config::{Misalign, Split, SynthConfig, PHOTOGRAPHIC_VERSION, RENDERER_VERSION};
pub use dataset::{render_dataset, DatasetSummary, PairPaths, PairStatus};
pub use error::{Result, SynthError};
pub use photo::Photographic;
pub use preview::{contact_sheet, write_preview};
pub use primitives::Ray;
pub use render::{render_pair, render_scene, scene_of, RenderedPair};
pub use rig::Rig;
pub use scene::{Hit, Scene};
pub use texture_library::TextureLibrary;
