//! sd360-core: 360° stereo depth from a top and a bottom equirectangular camera.
//!
//! - [`geometry`]: rows, angles, rays, the polar map and disparity ↔ depth (paper Eq. 1).
//! - [`pointcloud`]: depth + colour → points in the top camera's frame.
//! - [`io`]: colour images in (PNG/JPEG), depth/disparity maps out (EXR, 16-bit PNG, NPY), colour-mapped
//!   previews and PLY point clouds, every file written atomically.
//! - [`sgm`]: semi-global matching, the training-free estimator beside the network.
//! - [`fuse`]: the network and the matcher in one map (`--method fused`).
//! - [`photometric`]: the photometric check for pairs without ground truth (SPEC section 5).
//! - [`rig`]: real rigs: the `rig.json` description, re-projection onto the common axis, and
//!   estimation of a rig from its own pairs (`sd360 align`).
//! - [`eval`]: a model's paper metrics on a dataset split, as the Python trainer validates.

pub mod backend;
pub mod error;
pub mod eval;
pub mod fuse;
#[doc(hidden)]
pub mod fuzz;
pub mod geometry;
pub mod io;
pub mod map;
pub mod model;
pub mod photometric;
pub mod pipeline;
pub mod pointcloud;
pub mod preprocess;
pub mod resample;
pub mod rig;
pub mod sgm;

pub use error::{Error, Result};
pub use geometry::{Equirect, DEFAULT_BASELINE};
pub use map::{MapKind, ScalarMap};
/// Model metadata and evaluation reports hold JSON values of this crate's version.
pub use serde_json;
