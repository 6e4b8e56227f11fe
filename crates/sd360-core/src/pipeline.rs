//! Pair in, depth out, by one of two methods: the network (pre-processing, a backend,
//! post-processing) or semi-global matching ([`crate::sgm`]), which needs no weights.

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::geometry::DEFAULT_BASELINE;
use crate::io::color::ColorImage;
use crate::map::ScalarMap;
use crate::model::ModelInfo;
use crate::preprocess::{self, Padding};
use crate::sgm::{self, Isa, SgmParams};

/// Everything one pair gives, at the input images' size.
#[derive(Debug, Clone)]
pub struct Estimate {
    /// Degrees, `θ_bottom − θ_top`.
    pub disparity: ScalarMap,
    /// Metres along the top camera's rays, 0 where Eq. 1 has no valid answer.
    pub depth: ScalarMap,
    /// 0-1 per pixel, where the method has one (semi-global matching).
    pub confidence: Option<ScalarMap>,
}

/// How depth is estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Method {
    #[default]
    Network,
    Sgm,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Network => "network",
            Method::Sgm => "sgm",
        }
    }
}

enum Engine {
    Network {
        info: ModelInfo,
        backend: Box<dyn Backend>,
        padding: Padding,
    },
    Sgm {
        params: SgmParams,
        isa: Isa,
        pool: rayon::ThreadPool,
    },
}

pub struct Estimator {
    engine: Engine,
}

impl Estimator {
    /// The network of `info` on `backend`.
    pub fn new(info: ModelInfo, backend: Box<dyn Backend>, padding: Padding) -> Self {
        Self {
            engine: Engine::Network {
                info,
                backend,
                padding,
            },
        }
    }

    /// Semi-global matching with `params`, on the best vector instructions of this CPU and
    /// `threads` threads (0: one per core).
    pub fn sgm(params: SgmParams, threads: usize) -> Result<Self> {
        params.check()?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| Error::Invalid(format!("cannot start {threads} threads: {e}")))?;
        Ok(Self {
            engine: Engine::Sgm {
                params,
                isa: Isa::detect(),
                pool,
            },
        })
    }

    pub fn method(&self) -> Method {
        match self.engine {
            Engine::Network { .. } => Method::Network,
            Engine::Sgm { .. } => Method::Sgm,
        }
    }

    /// The network's model, if this estimator runs one.
    pub fn info(&self) -> Option<&ModelInfo> {
        match &self.engine {
            Engine::Network { info, .. } => Some(info),
            Engine::Sgm { .. } => None,
        }
    }

    pub fn sgm_params(&self) -> Option<&SgmParams> {
        match &self.engine {
            Engine::Sgm { params, .. } => Some(params),
            Engine::Network { .. } => None,
        }
    }

    /// The baseline depth is computed with when none is given: the model's, else the default.
    pub fn default_baseline(&self) -> f64 {
        self.info().map_or(DEFAULT_BASELINE, |i| i.baseline_m)
    }

    /// The size at which a `(height, width)` pair is best evaluated: the network's trained size
    /// (as its trainer validates), the pair's own for the matcher.
    pub fn eval_size(&self, height: usize, width: usize) -> (usize, usize) {
        self.info()
            .map_or((height, width), |i| (i.trained_height, i.trained_width))
    }

    pub fn describe(&self) -> String {
        match &self.engine {
            Engine::Network { backend, .. } => backend.describe(),
            Engine::Sgm { params, isa, pool } => {
                format!(
                    "{} on the CPU, {} threads",
                    params.summary(*isa),
                    pool.current_num_threads()
                )
            }
        }
    }

    /// Depth for the top camera; `baseline` overrides the default (metres).
    pub fn estimate(
        &mut self,
        top: &ColorImage,
        bottom: &ColorImage,
        baseline: Option<f64>,
    ) -> Result<Estimate> {
        if (top.height, top.width) != (bottom.height, bottom.width) || top.width != 2 * top.height {
            return Err(Error::Invalid(format!(
                "top {}x{} and bottom {}x{} must be one 2:1 size",
                top.width, top.height, bottom.width, bottom.height
            )));
        }
        let baseline = baseline.unwrap_or(self.default_baseline());
        match &mut self.engine {
            Engine::Network {
                info,
                backend,
                padding,
            } => {
                let input = preprocess::prepare(top, bottom, info, *padding);
                let output = backend.run(&input)?;
                let disparity = preprocess::finish(&output.disparity, info, top.height, top.width);
                let depth = disparity.disparity_to_depth(baseline);
                Ok(Estimate {
                    disparity,
                    depth,
                    confidence: None,
                })
            }
            Engine::Sgm { params, isa, pool } => {
                let out = pool.install(|| sgm::estimate(top, bottom, params, *isa))?;
                let depth = out.disparity.disparity_to_depth(baseline);
                Ok(Estimate {
                    disparity: out.disparity,
                    depth,
                    confidence: Some(out.confidence),
                })
            }
        }
    }
}
