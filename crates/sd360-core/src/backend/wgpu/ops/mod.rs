//! One dispatch module per shader (`ops/<op>.rs` drives `shaders/<op>.wgsl`). Every op is made
//! once per model from its weights (`new`) and records its dispatches into a [`Plan`] for fixed
//! tensors (`record`); nothing is allocated per run.
//!
//! Shared conventions: tensors are `[D][C][H][W]` f32 (see `tensor.rs`); a convolution's epilogue
//! is `out = [ReLU](conv(x) + bias [+ residual])` — the residual is added before the ReLU, which
//! covers every block of SPEC section 2 (BasicBlock adds with no ReLU, the hourglass adds then
//! ReLUs). BatchNorm is already folded into weight and bias (`model::weights`).
//!
//! [`Plan`]: super::plan::Plan

pub mod conv2d;
pub mod conv3d;
pub mod deconv3d;
pub mod lcv;
pub mod regress;

#[cfg(test)]
pub(crate) mod test_util;
