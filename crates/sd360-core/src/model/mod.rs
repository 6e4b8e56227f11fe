//! The model as read from an ONNX file exported by `python-export/`.

pub mod info;

pub use info::{ModelInfo, Preprocess};
#[cfg(feature = "tract")]
pub mod onnx;

#[cfg(feature = "tract")]
pub use onnx::Model;
