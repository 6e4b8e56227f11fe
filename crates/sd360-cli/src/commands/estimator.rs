//! The estimator that `infer` and `eval` run: the model (a file, or the one built into the
//! binary) on a backend, with wrap or edge padding. One function, so both commands always run a
//! model the same way.

use crate::model_source;
use anyhow::Result;
use sd360_core::backend::tract::TractBackend;
use sd360_core::pipeline::Estimator;
use sd360_core::preprocess::Padding;
use std::path::{Path, PathBuf};

/// Loads the model, binds it to a backend and says on stderr what runs where. Returns the
/// estimator and where the model came from.
pub fn build(model: Option<&Path>, threads: usize, no_wrap: bool) -> Result<(Estimator, PathBuf)> {
    let model = model_source::load(model)?;
    let backend = TractBackend::new(&model, threads)?;
    let padding = if no_wrap { Padding::Edge } else { Padding::Wrap };
    let estimator = Estimator::new(model.info.clone(), Box::new(backend), padding);
    eprintln!("sd360: {} ({})", model.info.summary(), model.source.display());
    eprintln!("sd360: running on {}", estimator.describe());
    Ok((estimator, model.source))
}
