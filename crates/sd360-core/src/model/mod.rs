//! The model as read from an ONNX file exported by `python-export/`.

pub mod info;
pub mod onnx;
pub mod proto;
pub mod weights;

pub use info::{ModelInfo, Preprocess};
pub use onnx::Model;
pub use weights::{ConvLayer, Tensor, Weights};
