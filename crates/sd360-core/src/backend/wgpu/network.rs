//! 360SD-Net (SPEC section 2) assembled from our kernels for one fixed input size. The structure
//! comes from the architecture config in the model's metadata (so every width, from the test
//! variants to the paper's, works), the weights from its ONNX graph; each layer's shape is
//! checked against what the structure expects.
//!
//! Fusions that make the plan cheaper than the graph: concatenations are writes at channel
//! offsets; the cost volume is never stored (the first 3D conv reads the top features and the
//! shifted bottom features directly); upsampling, softmax and regression are one kernel.

use super::ops::{conv2d::Conv2d, conv3d::Conv3d, deconv3d::Deconv3d, lcv::Lcv, regress::Regress};
use super::plan::Plan;
use super::tensor::{GpuTensor, MapView};
use super::Gpu;
use crate::error::{Error, Result};
use crate::model::{ConvLayer, Model, Weights};
use std::collections::HashMap;
use std::sync::Arc;

/// The architecture fields of `sd360.config` (python-export's `ModelConfig`).
#[derive(Debug, Clone, serde::Deserialize)]
pub struct ArchConfig {
    pub height: usize,
    pub stem: usize,
    pub layer1_blocks: usize,
    pub layer2: usize,
    pub layer2_blocks: usize,
    pub layer3: usize,
    pub layer3_blocks: usize,
    pub layer4: usize,
    pub layer4_blocks: usize,
    pub polar: usize,
    pub aspp: usize,
    pub aspp_dilations: Vec<usize>,
    pub fusion: usize,
    pub feature: usize,
    pub volume: usize,
    pub num_levels: usize,
    pub max_disp: usize,
}

/// Buffers handed back once their last reader is recorded; later layers of the same shape reuse
/// them. Steps run in recording order, so reuse after the last recorded use is safe.
#[derive(Default)]
struct Pool {
    free: HashMap<[usize; 4], Vec<GpuTensor>>,
    allocated_bytes: usize,
}

impl Pool {
    fn take(&mut self, plan: &mut Plan, label: &str, dims: [usize; 4]) -> Result<GpuTensor> {
        if let Some(t) = self.free.get_mut(&dims).and_then(Vec::pop) {
            return Ok(t);
        }
        self.allocated_bytes += dims.iter().product::<usize>() * 4;
        plan.tensor(label, dims)
    }

    fn give(&mut self, t: GpuTensor) {
        self.free.entry(t.dims).or_default().push(t);
    }
}

pub struct Network {
    pub plan: Plan,
    pub top: GpuTensor,
    pub bottom: GpuTensor,
    pub polar: GpuTensor,
    pub disparity: GpuTensor,
    pub cost: GpuTensor,
    /// Bytes of activation buffers (weights not included).
    pub activation_bytes: usize,
}

struct Builder<'w, 'g> {
    weights: &'w Weights<'g>,
    plan: Plan,
    pool: Pool,
}

impl Builder<'_, '_> {
    fn layer(&self, name: &str) -> Result<ConvLayer> {
        self.weights.conv(&format!("{name}.weight"))
    }

    fn conv2d(&mut self, name: &str, cin: usize, cout: usize) -> Result<Conv2d> {
        let layer = self.layer(name)?;
        let op = Conv2d::new(&mut self.plan, &layer)?;
        check_channels(name, (op.in_channels(), op.out_channels()), (cin, cout))?;
        Ok(op)
    }

    fn conv3d(&mut self, name: &str, cin: usize, cout: usize) -> Result<Conv3d> {
        let layer = self.layer(name)?;
        let op = Conv3d::new(&mut self.plan, &layer)?;
        check_channels(name, (op.in_channels(), op.out_channels()), (cin, cout))?;
        Ok(op)
    }

    fn deconv3d(&mut self, name: &str, cin: usize, cout: usize) -> Result<Deconv3d> {
        let layer = self.layer(name)?;
        let op = Deconv3d::new(&mut self.plan, &layer)?;
        check_channels(name, (op.in_channels(), op.out_channels()), (cin, cout))?;
        Ok(op)
    }

    /// A 2D conv into a fresh pooled map.
    fn map_conv(&mut self, op: &Conv2d, label: &str, input: &MapView, residual: Option<&MapView>, relu: bool) -> Result<GpuTensor> {
        let (h, w) = op.output_size(input.height(), input.width());
        let out = self.pool.take(&mut self.plan, label, [1, op.out_channels(), h, w])?;
        op.record(&mut self.plan, label, input, &out.map(), residual, relu)?;
        Ok(out)
    }

    /// PSMNet's BasicBlock: conv2(ReLU(conv1(x))) + shortcut(x), no ReLU after the sum. Writes
    /// into `out`, or into a pooled map it returns (the caller gives it back).
    fn basic_block(&mut self, name: &str, cin: usize, cout: usize, input: &MapView, out: Option<MapView>) -> Result<MapView> {
        let conv1 = self.conv2d(&format!("{name}.conv1.conv"), cin, cout)?;
        let conv2 = self.conv2d(&format!("{name}.conv2.conv"), cout, cout)?;
        let (h, w) = conv1.output_size(input.height(), input.width());
        let shortcut = if self.weights.has(&format!("{name}.shortcut.conv.weight")) {
            Some(self.conv2d(&format!("{name}.shortcut.conv"), cin, cout)?)
        } else if cin == cout && (h, w) == (input.height(), input.width()) {
            None
        } else {
            return Err(Error::Invalid(format!("block {name} changes shape but the model has no shortcut for it")));
        };
        let mid = self.map_conv(&conv1, &format!("{name}.conv1"), input, None, true)?;
        let identity = match &shortcut {
            Some(s) => Some(self.map_conv(s, &format!("{name}.shortcut"), input, None, false)?),
            None => None,
        };
        let residual = identity.as_ref().map_or_else(|| input.clone(), GpuTensor::map);
        let out = match out {
            Some(view) => view,
            None => self.pool.take(&mut self.plan, name, [1, cout, h, w])?.map(),
        };
        conv2.record(&mut self.plan, &format!("{name}.conv2"), &mid.map(), &out, Some(&residual), false)?;
        self.pool.give(mid);
        if let Some(t) = identity {
            self.pool.give(t);
        }
        Ok(out)
    }

    /// A residual layer. Its last block writes into `out` when given; otherwise the result is a
    /// pooled map the caller gives back. The input stays the caller's.
    fn res_layer(&mut self, name: &str, blocks: usize, cin: usize, cout: usize, input: &MapView, out: Option<MapView>) -> Result<MapView> {
        let mut view = input.clone();
        let mut owned: Option<GpuTensor> = None;
        for b in 0..blocks {
            let last = b + 1 == blocks;
            let target = if last { out.clone() } else { None };
            let y = self.basic_block(&format!("{name}.{b}"), if b == 0 { cin } else { cout }, cout, &view, target)?;
            if let Some(t) = owned.take() {
                self.pool.give(t);
            }
            if !(last && out.is_some()) {
                owned = Some(y.tensor.clone());
            }
            view = y;
        }
        Ok(view)
    }
}

impl Builder<'_, '_> {
    /// The shared 2D feature extractor on one image: colour branch, late-fused polar features,
    /// ASPP and fusion. Returns `[F][H/4][W/4]` matching features.
    /// `polar` is `None` for a model without the polar branch (width 0, the ablation baseline).
    fn features(&mut self, cfg: &ArchConfig, image: &GpuTensor, polar: Option<&GpuTensor>, tag: &str) -> Result<GpuTensor> {
        let c = "feature.colour";
        let stem: Vec<Conv2d> = (0..3)
            .map(|i| self.conv2d(&format!("{c}.stem.{i}.conv"), if i == 0 { 3 } else { cfg.stem }, cfg.stem))
            .collect::<Result<_>>()?;
        let mut x = self.map_conv(&stem[0], &format!("{tag} stem.0"), &image.map(), None, true)?;
        for (i, op) in stem.iter().enumerate().skip(1) {
            let y = self.map_conv(op, &format!("{tag} stem.{i}"), &x.map(), None, true)?;
            self.pool.give(std::mem::replace(&mut x, y));
        }
        let layer1 = self.res_layer(&format!("{c}.layer1"), cfg.layer1_blocks, cfg.stem, cfg.stem, &x.map(), None)?;
        self.pool.give(x);

        let (h, w) = (image.height() / 4, image.width() / 4);
        let branches = 1 + cfg.aspp_dilations.len();
        // concat(raw, ASPP branches) is built in place: layer2 writes its first channels.
        let fuse_in = self.pool.take(&mut self.plan, &format!("{tag} fusion input"), [1, cfg.layer2 + branches * cfg.aspp, h, w])?;
        let raw = fuse_in.channels_view(0, cfg.layer2);
        self.res_layer(&format!("{c}.layer2"), cfg.layer2_blocks, cfg.stem, cfg.layer2, &layer1, Some(raw.clone()))?;
        self.pool.give(layer1.tensor);
        let layer3 = self.res_layer(&format!("{c}.layer3"), cfg.layer3_blocks, cfg.layer2, cfg.layer3, &raw, None)?;
        // concat(layer4, polar) likewise.
        let aspp_in = self.pool.take(&mut self.plan, &format!("{tag} aspp input"), [1, cfg.layer4 + cfg.polar, h, w])?;
        self.res_layer(&format!("{c}.layer4"), cfg.layer4_blocks, cfg.layer3, cfg.layer4, &layer3, Some(aspp_in.channels_view(0, cfg.layer4)))?;
        self.pool.give(layer3.tensor);
        if let Some(polar) = polar {
            self.plan.copy(&polar.buffer, 0, &aspp_in.buffer, cfg.layer4 * h * w, cfg.polar * h * w);
        }
        for i in 0..branches {
            let op = self.conv2d(&format!("feature.aspp.branches.{i}.conv"), cfg.layer4 + cfg.polar, cfg.aspp)?;
            let out = fuse_in.channels_view(cfg.layer2 + i * cfg.aspp, cfg.aspp);
            op.record(&mut self.plan, &format!("{tag} aspp.{i}"), &aspp_in.map(), &out, None, true)?;
        }
        self.pool.give(aspp_in);
        let fusion = self.conv2d("feature.fusion.conv", cfg.layer2 + branches * cfg.aspp, cfg.fusion)?;
        let fused = self.map_conv(&fusion, &format!("{tag} fusion"), &fuse_in.map(), None, true)?;
        self.pool.give(fuse_in);
        let project = self.conv2d("feature.project", cfg.fusion, cfg.feature)?;
        let features = self.map_conv(&project, &format!("{tag} project"), &fused.map(), None, false)?;
        self.pool.give(fused);
        Ok(features)
    }

    fn volume_conv(&mut self, op: &Conv3d, label: &str, input: &GpuTensor, residual: Option<&GpuTensor>, relu: bool) -> Result<GpuTensor> {
        let out = self.pool.take(&mut self.plan, label, op.output_dims(input.dims))?;
        op.record(&mut self.plan, label, input, &out, residual, relu)?;
        Ok(out)
    }

    /// One hourglass; returns (out + cost0, pre, post). See SPEC section 2 for the wiring.
    fn hourglass(
        &mut self,
        name: &str,
        c: usize,
        x: &GpuTensor,
        presqu: Option<&GpuTensor>,
        postsqu: Option<&GpuTensor>,
        cost0: &GpuTensor,
    ) -> Result<(GpuTensor, GpuTensor, GpuTensor)> {
        let down1 = self.conv3d(&format!("{name}.down1.conv"), c, 2 * c)?;
        let mid1 = self.conv3d(&format!("{name}.mid1.conv"), 2 * c, 2 * c)?;
        let down2 = self.conv3d(&format!("{name}.down2.conv"), 2 * c, 2 * c)?;
        let mid2 = self.conv3d(&format!("{name}.mid2.conv"), 2 * c, 2 * c)?;
        let up1 = self.deconv3d(&format!("{name}.up1.deconv"), 2 * c, 2 * c)?;
        let up2 = self.deconv3d(&format!("{name}.up2.deconv"), 2 * c, c)?;
        let a = self.volume_conv(&down1, &format!("{name}.down1"), x, None, true)?;
        let pre = self.volume_conv(&mid1, &format!("{name}.mid1"), &a, postsqu, true)?;
        self.pool.give(a);
        let b = self.volume_conv(&down2, &format!("{name}.down2"), &pre, None, true)?;
        let b2 = self.volume_conv(&mid2, &format!("{name}.mid2"), &b, None, true)?;
        self.pool.give(b);
        let post_dims = up1.output_dims(b2.dims);
        if post_dims != pre.dims {
            return Err(Error::Invalid(format!("{name}: decoder gives {post_dims:?}, encoder had {:?}", pre.dims)));
        }
        let post = self.pool.take(&mut self.plan, &format!("{name}.up1"), post_dims)?;
        up1.record(&mut self.plan, &format!("{name}.up1"), &b2, &post, Some(presqu.unwrap_or(&pre)), true)?;
        self.pool.give(b2);
        let out_dims = up2.output_dims(post.dims);
        if out_dims != x.dims {
            return Err(Error::Invalid(format!("{name}: output {out_dims:?} differs from its input {:?}", x.dims)));
        }
        let out = self.pool.take(&mut self.plan, &format!("{name}.up2"), out_dims)?;
        up2.record(&mut self.plan, &format!("{name}.up2"), &post, &out, Some(cost0), false)?;
        Ok((out, pre, post))
    }

    /// classif(x) [+ the previous head's cost]: Conv3d(c, 1)(ReLU(convbn3d(c, c)(x))).
    fn head(&mut self, name: &str, c: usize, x: &GpuTensor, previous: Option<&GpuTensor>) -> Result<GpuTensor> {
        let conv = self.conv3d(&format!("{name}.conv.conv"), c, c)?;
        let out = self.conv3d(&format!("{name}.out"), c, 1)?;
        let t = self.volume_conv(&conv, &format!("{name}.conv"), x, None, true)?;
        let cost = self.volume_conv(&out, &format!("{name}.out"), &t, previous, false)?;
        self.pool.give(t);
        Ok(cost)
    }
}

impl Network {
    /// Builds every pipeline, weight buffer and activation buffer for the model's input size.
    pub fn build(gpu: Arc<Gpu>, model: &Model) -> Result<Self> {
        let info = &model.info;
        let bad = |m: String| Error::data(&model.source, m);
        let cfg: ArchConfig = serde_json::from_value(info.config.clone())
            .map_err(|e| bad(format!("metadata sd360.config is not a 360SD-Net architecture: {e}")))?;
        if cfg.height != info.trained_height || cfg.num_levels != info.num_levels || 3 * cfg.max_disp != info.num_bins {
            return Err(bad(format!(
                "architecture config (height {}, {} levels, max disparity {}) disagrees with the model's sizes ({} rows, {} levels, {} bins)",
                cfg.height, cfg.num_levels, cfg.max_disp, info.trained_height, info.num_levels, info.num_bins
            )));
        }
        let (hh, ww) = (info.input_height, info.input_width);
        if hh % 16 != 0 || ww % 16 != 0 {
            return Err(bad(format!("graph input {ww}x{hh} is not a multiple of 16 in both directions")));
        }
        let weights = model.weights();
        let mut b = Builder { weights: &weights, plan: Plan::new(gpu), pool: Pool::default() };
        let result = (|| -> Result<Network> {
            let top = b.plan.tensor("top", [1, 3, hh, ww])?;
            let bottom = b.plan.tensor("bottom", [1, 3, hh, ww])?;
            let polar = b.plan.tensor("polar", [1, 1, hh, ww])?;

            // The polar branch sees the same latitude map for both images: run it once.
            let mut p = None;
            if cfg.polar > 0 {
                let polar_ops: Vec<Conv2d> = (0..3)
                    .map(|i| b.conv2d(&format!("feature.polar.{i}.conv"), if i == 0 { 1 } else { cfg.polar }, cfg.polar))
                    .collect::<Result<_>>()?;
                let mut x = b.map_conv(&polar_ops[0], "polar.0", &polar.map(), None, true)?;
                for (i, op) in polar_ops.iter().enumerate().skip(1) {
                    let y = b.map_conv(op, &format!("polar.{i}"), &x.map(), None, true)?;
                    b.pool.give(std::mem::replace(&mut x, y));
                }
                p = Some(x);
            }
            let top_features = b.features(&cfg, &top, p.as_ref(), "top")?;
            let bottom_features = b.features(&cfg, &bottom, p.as_ref(), "bottom")?;
            if let Some(p) = p {
                b.pool.give(p);
            }

            let (f, v, d) = (cfg.feature, cfg.volume, cfg.num_levels);
            let (h4, w4) = (top_features.height(), top_features.width());
            let lcv = Lcv::new(&mut b.plan, &weights.lcv_filter()?)?;
            let shifted = b.pool.take(&mut b.plan, "shifted bottom features", [d, f, h4, w4])?;
            lcv.record(&mut b.plan, "lcv", &bottom_features.map(), &shifted)?;
            b.pool.give(bottom_features);

            let a = "aggregation";
            let dres00 = b.conv3d(&format!("{a}.dres0.0.conv"), 2 * f, v)?;
            let first = b.pool.take(&mut b.plan, "dres0.0", dres00.output_dims([d, 2 * f, h4, w4]))?;
            dres00.record_split(&mut b.plan, "dres0.0 on the cost volume", &top_features.map(), &shifted, &first, true)?;
            b.pool.give(top_features);
            b.pool.give(shifted);
            let dres01 = b.conv3d(&format!("{a}.dres0.1.conv"), v, v)?;
            let dres0 = b.volume_conv(&dres01, "dres0.1", &first, None, true)?;
            b.pool.give(first);
            let dres10 = b.conv3d(&format!("{a}.dres1.0.conv"), v, v)?;
            let dres11 = b.conv3d(&format!("{a}.dres1.1.conv"), v, v)?;
            let t = b.volume_conv(&dres10, "dres1.0", &dres0, None, true)?;
            let cost0 = b.volume_conv(&dres11, "dres1.1", &t, Some(&dres0), false)?;
            b.pool.give(t);
            b.pool.give(dres0);

            let (out1, pre1, post1) = b.hourglass(&format!("{a}.hourglass1"), v, &cost0, None, None, &cost0)?;
            let (out2, pre2, post2) = b.hourglass(&format!("{a}.hourglass2"), v, &out1, Some(&pre1), Some(&post1), &cost0)?;
            b.pool.give(pre2);
            b.pool.give(post1);
            // As the reference code does, hourglass3 gets the first hourglass's `pre`.
            let (out3, pre3, post3) = b.hourglass(&format!("{a}.hourglass3"), v, &out2, Some(&pre1), Some(&post2), &cost0)?;
            for t in [pre1, pre3, post2, post3, cost0] {
                b.pool.give(t);
            }
            let cost1 = b.head(&format!("{a}.head1"), v, &out1, None)?;
            b.pool.give(out1);
            let cost2 = b.head(&format!("{a}.head2"), v, &out2, Some(&cost1))?;
            b.pool.give(out2);
            b.pool.give(cost1);
            let cost3 = b.head(&format!("{a}.head3"), v, &out3, Some(&cost2))?;
            b.pool.give(out3);
            b.pool.give(cost2);

            let regress = Regress::new(&mut b.plan, info.num_bins, (info.max_disparity_deg / info.num_bins as f64) as f32)?;
            let disparity = b.plan.tensor("disparity", [1, 1, hh, ww])?;
            regress.record(&mut b.plan, "regression", &cost3, &disparity)?;
            let gpu = b.plan.gpu.clone();
            Ok(Network {
                plan: std::mem::replace(&mut b.plan, Plan::new(gpu)),
                top,
                bottom,
                polar,
                disparity,
                cost: cost3,
                activation_bytes: b.pool.allocated_bytes,
            })
        })();
        result.map_err(|e| match e {
            Error::Invalid(m) => Error::data(&model.source, m),
            other => other,
        })
    }
}

fn check_channels(name: &str, got: (usize, usize), want: (usize, usize)) -> Result<()> {
    if got != want {
        return Err(Error::Invalid(format!(
            "layer {name} maps {} to {} channels, but the model's config says {} to {}",
            got.0, got.1, want.0, want.1
        )));
    }
    Ok(())
}
