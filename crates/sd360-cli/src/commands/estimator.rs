//! The estimator that `infer` and `eval` run: the model (a file, or the one built into the
//! binary) on a backend, with wrap or edge padding, semi-global matching, or both fused. One function, so
//! both commands always run a method the same way.

use crate::args::{MethodArg, RunArgs, SgmArgs};
use crate::model_source;
use anyhow::{bail, Result};
use sd360_core::backend;
use sd360_core::pipeline::Estimator;
use sd360_core::preprocess::Padding;
use sd360_core::sgm::{Paths, SgmParams};
use std::path::PathBuf;

/// Builds the estimator and says on stderr what runs where (and, when `auto` fell back to the
/// CPU, why). Returns it and where the model came from (none for the matcher).
pub fn build(run: &RunArgs) -> Result<(Estimator, Option<PathBuf>)> {
    if run.method == MethodArg::Sgm {
        if run.model.is_some() {
            bail!("--model is for --method network; semi-global matching has no weights");
        }
        let estimator = Estimator::sgm(sgm_params(&run.sgm), run.threads)?;
        eprintln!("sd360: running {}", estimator.describe());
        return Ok((estimator, None));
    }
    if run.method == MethodArg::Network && sgm_flags_given(&run.sgm) {
        bail!("--sgm-* settings are for --method sgm or fused");
    }
    let model = model_source::load(run.model.as_deref())?;
    let precision = run.precision.resolve(run.backend, run.model.is_none())?;
    let (backend, note) = backend::open(&model, run.backend.choice(), run.threads, precision)?;
    let padding = if run.no_wrap {
        Padding::Edge
    } else {
        Padding::Wrap
    };
    let estimator = if run.method == MethodArg::Fused {
        Estimator::fused(model.info.clone(), backend, padding, sgm_params(&run.sgm), run.threads)?
    } else {
        Estimator::new(model.info.clone(), backend, padding)
    };
    eprintln!(
        "sd360: {} ({})",
        model.info.summary(),
        model.source.display()
    );
    if let Some(note) = note {
        eprintln!("sd360: {note}");
    }
    eprintln!("sd360: running on {}", estimator.describe());
    Ok((estimator, Some(model.source)))
}

fn sgm_flags_given(a: &SgmArgs) -> bool {
    a.sgm_max_disparity.is_some()
        || a.sgm_rows.is_some()
        || a.sgm_coarse_from.is_some()
        || a.sgm_p1.is_some()
        || a.sgm_p2.is_some()
        || a.sgm_paths.is_some()
        || a.sgm_propagation.is_some()
}

/// The library's defaults with the flags given on top (checked when the estimator is built).
pub fn sgm_params(a: &SgmArgs) -> SgmParams {
    let mut p = SgmParams::default();
    if let Some(v) = a.sgm_max_disparity {
        p.max_disparity_deg = v;
    }
    if let Some(v) = a.sgm_rows {
        p.max_rows = v;
    }
    if let Some(v) = a.sgm_coarse_from {
        p.coarse_from_rows = (v != 0).then_some(v);
    }
    if let Some(v) = a.sgm_p1 {
        p.p1 = v;
    }
    if let Some(v) = a.sgm_p2 {
        p.p2 = v;
    }
    if let Some(v) = &a.sgm_paths {
        p.paths = if v == "4" { Paths::Four } else { Paths::Eight };
    }
    if let Some(v) = a.sgm_propagation {
        p.propagation_deg = (v != 0.0).then_some(v);
    }
    p
}
