//! Pair in, depth out, by one of three methods: the network (pre-processing, a backend,
//! post-processing), semi-global matching ([`crate::sgm`]), which needs no weights, or both
//! merged ([`crate::fuse`]).

use crate::backend::Backend;
use crate::error::{Error, Result};
use crate::fuse;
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
    /// 0-1 per pixel, where the method has one: the matcher's (semi-global matching, and the
    /// fusion, whose disparity is the matcher's where this is at least [`fuse::MIN_CONFIDENCE`]
    /// and the matcher resolved a disparity).
    pub confidence: Option<ScalarMap>,
}

/// How depth is estimated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Method {
    #[default]
    Network,
    Sgm,
    /// Both, merged by [`crate::fuse`].
    Fused,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Network => "network",
            Method::Sgm => "sgm",
            Method::Fused => "fused",
        }
    }
}

struct Network {
    info: ModelInfo,
    backend: Box<dyn Backend>,
    padding: Padding,
}

impl Network {
    /// Disparity in degrees at the pair's size.
    fn disparity(&mut self, top: &ColorImage, bottom: &ColorImage) -> Result<ScalarMap> {
        let input = preprocess::prepare(top, bottom, &self.info, self.padding);
        let output = self.backend.run(&input)?;
        Ok(preprocess::finish(&output.disparity, &self.info, top.height, top.width))
    }
}

struct Matcher {
    params: SgmParams,
    isa: Isa,
    pool: rayon::ThreadPool,
}

impl Matcher {
    fn new(params: SgmParams, threads: usize) -> Result<Self> {
        params.check()?;
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| Error::Invalid(format!("cannot start {threads} threads: {e}")))?;
        Ok(Self {
            params,
            isa: Isa::detect(),
            pool,
        })
    }

    fn run(&self, top: &ColorImage, bottom: &ColorImage) -> Result<sgm::SgmOutput> {
        self.pool.install(|| sgm::estimate(top, bottom, &self.params, self.isa))
    }

    fn describe(&self) -> String {
        format!(
            "{} on the CPU, {} threads",
            self.params.summary(self.isa),
            self.pool.current_num_threads()
        )
    }
}

enum Engine {
    Network(Network),
    Sgm(Matcher),
    Fused(Network, Matcher),
}

pub struct Estimator {
    engine: Engine,
}

impl Estimator {
    /// The network of `info` on `backend`.
    pub fn new(info: ModelInfo, backend: Box<dyn Backend>, padding: Padding) -> Self {
        Self {
            engine: Engine::Network(Network {
                info,
                backend,
                padding,
            }),
        }
    }

    /// Semi-global matching with `params`, on the best vector instructions of this CPU and
    /// `threads` threads (0: one per core).
    pub fn sgm(params: SgmParams, threads: usize) -> Result<Self> {
        Ok(Self {
            engine: Engine::Sgm(Matcher::new(params, threads)?),
        })
    }

    /// The network and the matcher, merged where the matcher is confident ([`crate::fuse`]).
    pub fn fused(
        info: ModelInfo,
        backend: Box<dyn Backend>,
        padding: Padding,
        params: SgmParams,
        threads: usize,
    ) -> Result<Self> {
        Ok(Self {
            engine: Engine::Fused(
                Network {
                    info,
                    backend,
                    padding,
                },
                Matcher::new(params, threads)?,
            ),
        })
    }

    pub fn method(&self) -> Method {
        match self.engine {
            Engine::Network(_) => Method::Network,
            Engine::Sgm(_) => Method::Sgm,
            Engine::Fused(..) => Method::Fused,
        }
    }

    /// The network's model, if this estimator runs one.
    pub fn info(&self) -> Option<&ModelInfo> {
        match &self.engine {
            Engine::Network(n) | Engine::Fused(n, _) => Some(&n.info),
            Engine::Sgm(_) => None,
        }
    }

    pub fn sgm_params(&self) -> Option<&SgmParams> {
        match &self.engine {
            Engine::Sgm(m) | Engine::Fused(_, m) => Some(&m.params),
            Engine::Network(_) => None,
        }
    }

    /// The baseline depth is computed with when none is given: the model's, else the default.
    pub fn default_baseline(&self) -> f64 {
        self.info().map_or(DEFAULT_BASELINE, |i| i.baseline_m)
    }

    /// The size at which a `(height, width)` pair is best evaluated: the network's trained size
    /// (as its trainer validates), the pair's own for the matcher and the fusion (the network
    /// resizes its input itself; the matcher gains from the pixels).
    pub fn eval_size(&self, height: usize, width: usize) -> (usize, usize) {
        match &self.engine {
            Engine::Network(n) => (n.info.trained_height, n.info.trained_width),
            Engine::Sgm(_) | Engine::Fused(..) => (height, width),
        }
    }

    pub fn describe(&self) -> String {
        match &self.engine {
            Engine::Network(n) => n.backend.describe(),
            Engine::Sgm(m) => m.describe(),
            Engine::Fused(n, m) => format!(
                "the network on {}, and {}, the matcher's disparity where its confidence is at least {}",
                n.backend.describe(),
                m.describe(),
                fuse::MIN_CONFIDENCE
            ),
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
        let (disparity, confidence) = match &mut self.engine {
            Engine::Network(n) => (n.disparity(top, bottom)?, None),
            Engine::Sgm(m) => {
                let out = m.run(top, bottom)?;
                (out.disparity, Some(out.confidence))
            }
            Engine::Fused(n, m) => {
                let network = n.disparity(top, bottom)?;
                let out = m.run(top, bottom)?;
                let fused = fuse::fuse(&network, &out.disparity, &out.confidence, fuse::MIN_CONFIDENCE);
                (fused, Some(out.confidence))
            }
        };
        let depth = disparity.disparity_to_depth(baseline);
        Ok(Estimate {
            disparity,
            depth,
            confidence,
        })
    }
}
