//! Depth from a top/bottom pair with sd360-core as a library:
//! `cargo run -p sd360-core --features tract --example infer -- MODEL.onnx TOP.png BOTTOM.png OUT.exr`

use sd360_core::backend::tract::TractBackend;
use sd360_core::io::{color, maps};
use sd360_core::{model::Model, pipeline::Estimator, preprocess::Padding, MapKind};
use std::path::Path;

fn main() -> sd360_core::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [model, top, bottom, out] = &args[..] else {
        panic!("usage: infer MODEL.onnx TOP.png BOTTOM.png OUT.exr");
    };
    let model = Model::from_path(Path::new(model))?;
    let backend = TractBackend::new(&model, 0)?; // 0 threads = one per core
    let mut estimator = Estimator::new(model.info.clone(), Box::new(backend), Padding::Wrap);
    let (top, bottom) = color::read_pair(Path::new(top), Path::new(bottom))?;
    let estimate = estimator.estimate(&top, &bottom, None)?; // None = the model's baseline
    maps::write_map(Path::new(out), &estimate.depth, MapKind::Depth)
}
