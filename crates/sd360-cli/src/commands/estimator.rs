//! The estimator that `infer` and `eval` run: the model (a file, or the one built into the
//! binary) on a backend, with wrap or edge padding. One function, so both commands always run a
//! model the same way.

use crate::args::RunArgs;
use crate::model_source;
use anyhow::Result;
use sd360_core::backend;
use sd360_core::pipeline::Estimator;
use sd360_core::preprocess::Padding;
use std::path::PathBuf;

/// Loads the model, binds it to a backend and says on stderr what runs where (and, when `auto`
/// fell back to the CPU, why). Returns the estimator and where the model came from.
pub fn build(run: &RunArgs) -> Result<(Estimator, PathBuf)> {
    let model = model_source::load(run.model.as_deref())?;
    let (backend, note) = backend::open(&model, run.backend.choice(), run.threads)?;
    let padding = if run.no_wrap { Padding::Edge } else { Padding::Wrap };
    let estimator = Estimator::new(model.info.clone(), backend, padding);
    eprintln!("sd360: {} ({})", model.info.summary(), model.source.display());
    if let Some(note) = note {
        eprintln!("sd360: {note}");
    }
    eprintln!("sd360: running on {}", estimator.describe());
    Ok((estimator, model.source))
}
