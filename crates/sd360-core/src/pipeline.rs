//! Pair in, depth out: pre-processing, a backend, post-processing.

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::io::color::ColorImage;
use crate::map::ScalarMap;
use crate::model::ModelInfo;
use crate::preprocess::{self, Padding};

/// Everything one pair gives, at the input images' size.
#[derive(Debug, Clone)]
pub struct Estimate {
    /// Degrees, `θ_bottom − θ_top`.
    pub disparity: ScalarMap,
    /// Metres along the top camera's rays, 0 where Eq. 1 has no valid answer.
    pub depth: ScalarMap,
}

pub struct Estimator {
    pub info: ModelInfo,
    backend: Box<dyn Backend>,
    padding: Padding,
}

impl Estimator {
    pub fn new(info: ModelInfo, backend: Box<dyn Backend>, padding: Padding) -> Self {
        Self { info, backend, padding }
    }

    pub fn describe(&self) -> String {
        self.backend.describe()
    }

    /// Depth for the top camera; `baseline` overrides the model's (metres).
    pub fn estimate(&mut self, top: &ColorImage, bottom: &ColorImage, baseline: Option<f64>) -> Result<Estimate> {
        if (top.height, top.width) != (bottom.height, bottom.width) || top.width != 2 * top.height {
            return Err(Error::Invalid(format!(
                "top {}x{} and bottom {}x{} must be one 2:1 size",
                top.width, top.height, bottom.width, bottom.height
            )));
        }
        let input = preprocess::prepare(top, bottom, &self.info, self.padding);
        let output = self.backend.run(&input)?;
        let disparity = preprocess::finish(&output.disparity, &self.info, top.height, top.width);
        let depth = disparity.disparity_to_depth(baseline.unwrap_or(self.info.baseline_m));
        Ok(Estimate { disparity, depth })
    }
}
