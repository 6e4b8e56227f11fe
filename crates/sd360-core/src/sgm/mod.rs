//! Semi-global matching on the sphere: a training-free estimator for top-bottom pairs, next to
//! the network.
//!
//! The columns of a top-bottom pair are its epipolar lines: top pixel `(r, c)` sees the point
//! that the bottom camera sees at `(r − k, c)`, disparity `k · 180/H` degrees (SPEC section 1).
//! Steps: census codes of both images ([`census`]), their Hamming distance per level, summed
//! along 8 wrapping paths ([`aggregate`]), the best level and the bottom view's best level ([`select`]), a
//! sub-level refinement on the images ([`subpixel`]), a consistency check, speckle removal, filling from the background
//! and a median ([`filter`]), a confidence from the cost margin and the check, and the
//! confident matches spread over the map as planes along the image's surfaces ([`propagate`]).
//! Only the u16 sums `S` are held (`H·W·levels·2` bytes: 200 MB at 512x1024 and 68°), never a
//! float volume. Inputs taller than [`SgmParams::max_rows`] are matched at that height and the
//! result resized back (disparity in degrees does not depend on resolution); from
//! [`SgmParams::coarse_from_rows`] a second pass at half the height checks the first ([`scales`]).

pub mod aggregate;
pub mod census;
pub mod filter;
pub mod isa;
pub mod propagate;
pub mod scales;
pub mod select;
pub mod subpixel;

pub use aggregate::Paths;
pub use isa::Isa;

use crate::error::{Error, Result};
use crate::io::color::ColorImage;
use crate::map::ScalarMap;
use crate::resample;
use serde::Serialize;

/// The matcher's settings; the defaults were chosen on 20 pairs of our photographic validation
/// split (P1 5-20 and P2 60-250 all gave 1.04-1.28° disparity MAE there; 4 paths 3 % worse).
#[derive(Debug, Clone, Serialize)]
pub struct SgmParams {
    /// Largest disparity searched, degrees (the network's range is 68°).
    pub max_disparity_deg: f64,
    /// Taller inputs are matched at this many rows.
    pub max_rows: usize,
    /// From this matching height on, a second pass at half the height checks the first and
    /// replaces it where they disagree ([`scales`]); `None` matches at one height.
    pub coarse_from_rows: Option<usize>,
    /// Penalty for a one-level change between neighbours, census bits.
    pub p1: u16,
    /// Penalty for a larger jump, census bits, before lowering at edges.
    pub p2: u16,
    /// Grey-level difference (0-255) at which P2 is halved; 0 keeps P2 constant.
    pub p2_edge_scale: f32,
    pub paths: Paths,
    /// Levels by which the top and bottom views may disagree and still be consistent.
    pub consistency_levels: u16,
    /// Regions smaller than this fraction of the image are removed as speckles.
    pub speckle_fraction: f64,
    /// Neighbours within this many levels belong to one region.
    pub speckle_levels: f32,
    /// The cost margin `(S₂ − S₁)/S₂` that gives confidence 1 (confidence grows linearly with
    /// it). At 0.7, confidence 0.5 kept the better half of the consistent pixels of our
    /// photographic validation split; the margin ranked pixels by error better than the local
    /// contrast or their product did.
    pub confidence_margin: f32,
    /// Disparities below this many levels are not resolved and come out as 0 (invalid: beyond
    /// range) rather than as depths of hundreds of metres from a sub-level wobble around level 0.
    /// At 0.5, our photographic validation split's depth RMSE fell from 27 m to 1.7 m, the
    /// disparity MAE rose by 0.04 %.
    pub min_disparity_levels: f32,
    /// Reach, in degrees, of the edge-aware propagation of confident matches into the whole map
    /// as planes ([`propagate`]); `None` keeps the filled matches as they are. On the 100 pairs
    /// of our photographic validation split: no propagation 0.964° disparity MAE; the
    /// confidence-weighted mean of the matches (the previous version) 0.821° at 14° and 0.808°
    /// at 28°; planes 0.790° at 14°, 0.765° at 28°, 0.752° at 60° (colour scale 40); with
    /// everything below and the level weighting of [`propagate`], 0.686° at 40°, 0.681° at 60°,
    /// 0.682° at 90°.
    pub propagation_deg: Option<f64>,
    /// Colour difference (sum over RGB, 0-255) that weighs as much as the reach. With planes at
    /// 60° on the same split: 40 gave 0.752°, 60 0.741°, 80 0.743° (at 40°, 100 gave 0.755°; at
    /// 14°, 25 was 3 % worse than 40).
    pub propagation_color: f32,
    /// How far, in levels, a match may lie from the plane its surroundings fit before it counts
    /// less: its confidence is multiplied by `exp(−(δ/τ)²)` and a second fit is made with those
    /// weights. A wrong match that its surface disagrees with loses its say in the fill and in
    /// the confidence map: at 2 levels the validation split's confident pixels (≥ 0.5) went from
    /// 0.344° on 54.4 % of them to 0.313° on 51.5 %, its whole map from 0.741° to 0.736°.
    pub agreement_levels: f32,
}

impl Default for SgmParams {
    fn default() -> Self {
        Self {
            max_disparity_deg: 68.0,
            max_rows: 512,
            coarse_from_rows: Some(512),
            p1: 10,
            p2: 120,
            p2_edge_scale: 20.0,
            paths: Paths::Eight,
            consistency_levels: 1,
            speckle_fraction: 1.0 / 2000.0,
            speckle_levels: 1.0,
            confidence_margin: 0.7,
            min_disparity_levels: 0.5,
            propagation_deg: Some(60.0),
            propagation_color: 60.0,
            agreement_levels: 2.0,
        }
    }
}

impl SgmParams {
    pub fn check(&self) -> Result<()> {
        let bad = |what: &str| Err(Error::Invalid(format!("sgm: {what}")));
        if !(self.max_disparity_deg.is_finite()
            && self.max_disparity_deg > 0.0
            && self.max_disparity_deg <= 180.0)
        {
            return bad("the largest disparity must be in (0, 180] degrees");
        }
        if self.max_rows < 16 {
            return bad("the matching height must be at least 16 rows");
        }
        if self.coarse_from_rows.is_some_and(|r| r < 32) {
            return bad("the second, half-height pass needs a matching height of at least 32 rows");
        }
        if !(self.p1 < self.p2 && self.p2 <= 1000) {
            return bad("penalties must satisfy P1 < P2 <= 1000");
        }
        if !(self.p2_edge_scale.is_finite() && self.p2_edge_scale >= 0.0) {
            return bad("the P2 edge scale must be a non-negative number");
        }
        if !(self.speckle_fraction.is_finite() && (0.0..1.0).contains(&self.speckle_fraction)) {
            return bad("the speckle fraction must be in [0, 1)");
        }
        if !(self.min_disparity_levels.is_finite() && self.min_disparity_levels >= 0.0) {
            return bad("the smallest resolved disparity must be a non-negative number of levels");
        }
        if let Some(deg) = self.propagation_deg {
            if !(deg.is_finite() && deg > 0.0 && deg <= 360.0) {
                return bad("the propagation's reach must be in (0, 360] degrees");
            }
        }
        if !(self.propagation_color.is_finite() && self.propagation_color > 0.0) {
            return bad("the propagation's colour scale must be positive");
        }
        if !(self.agreement_levels.is_finite() && self.agreement_levels > 0.0) {
            return bad("the agreement scale must be a positive number of levels");
        }
        if !(self.confidence_margin.is_finite() && self.confidence_margin > 0.0) {
            return bad("the confidence margin must be positive");
        }
        Ok(())
    }

    /// Disparity levels at `rows` rows: one per row step, `0..=max`.
    pub fn levels(&self, rows: usize) -> usize {
        let per_degree = rows as f64 / 180.0;
        ((self.max_disparity_deg * per_degree).floor() as usize + 1).clamp(1, rows)
    }

    pub fn summary(&self, isa: Isa) -> String {
        format!(
            "semi-global matching (census {}x{}, {} paths, P1 {} P2 {}, up to {}°, at most {} rows{}, {}, {})",
            census::WINDOW_W,
            census::WINDOW_H,
            match self.paths {
                Paths::Four => 4,
                Paths::Eight => 8,
            },
            self.p1,
            self.p2,
            self.max_disparity_deg,
            self.max_rows,
            match self.coarse_from_rows {
                Some(r) => format!(", checked at half height from {r}"),
                None => String::new(),
            },
            match self.propagation_deg {
                Some(deg) => format!("planes propagated {deg}°"),
                None => "no propagation".to_string(),
            },
            isa.name()
        )
    }
}

/// What the matcher gives, at the input images' size.
#[derive(Debug, Clone)]
pub struct SgmOutput {
    /// Degrees, dense (holes filled from their surroundings); 0 where the disparity is below
    /// [`SgmParams::min_disparity_levels`] (sky, or too far to resolve).
    pub disparity: ScalarMap,
    /// 0 (a guess: inconsistent, a speckle or a filled hole) to 1 (a distinct, consistent match).
    pub confidence: ScalarMap,
}

/// Matches a pair; both images the same 2:1 size.
pub fn estimate(
    top: &ColorImage,
    bottom: &ColorImage,
    params: &SgmParams,
    isa: Isa,
) -> Result<SgmOutput> {
    params.check()?;
    let (h, w) = (top.height, top.width);
    if (h, w) != (bottom.height, bottom.width) || w != 2 * h || h < 16 {
        return Err(Error::Invalid(format!(
            "top {}x{} and bottom {}x{} must be one 2:1 size of at least 32x16",
            top.width, top.height, bottom.width, bottom.height
        )));
    }
    let hw = h.min(params.max_rows);
    let ww = 2 * hw;
    let (mut degrees, mut conf) = match_degrees(top, bottom, params, isa, hw);
    if params.coarse_from_rows.is_some_and(|r| hw >= r) {
        let hc = hw / 2;
        let (d, c) = match_degrees(top, bottom, params, isa, hc);
        let d = resample::resize_sphere(&d, hc, 2 * hc, 1, hw, ww);
        let c = resample::resize_sphere(&c, hc, 2 * hc, 1, hw, ww);
        scales::merge(&mut degrees, &mut conf, &d, &c, 180.0 / hw as f32);
    }
    if hw != h {
        degrees = resample::resize_sphere(&degrees, hw, ww, 1, h, w);
        conf = resample::resize_sphere(&conf, hw, ww, 1, h, w);
    }
    Ok(SgmOutput {
        disparity: ScalarMap::new(h, w, degrees),
        confidence: ScalarMap::new(h, w, conf),
    })
}

/// Disparity in degrees and confidence at `rows` rows (the images resized there if need be).
fn match_degrees(
    top: &ColorImage,
    bottom: &ColorImage,
    params: &SgmParams,
    isa: Isa,
    rows: usize,
) -> (Vec<f32>, Vec<f32>) {
    let (levels, conf) = if rows != top.height {
        let resize = |img: &ColorImage| ColorImage {
            height: rows,
            width: 2 * rows,
            data: resample::resize_sphere(&img.data, img.height, img.width, 3, rows, 2 * rows),
        };
        let (t, b) = (resize(top), resize(bottom));
        match_levels(&t, &b, params, isa)
    } else {
        match_levels(top, bottom, params, isa)
    };
    let step = 180.0 / rows as f32;
    let floor = params.min_disparity_levels;
    let degrees = levels.iter().map(|&k| if k < floor { 0.0 } else { k * step }).collect();
    (degrees, conf)
}

/// Disparity in levels and confidence at the images' own size.
pub fn match_levels(
    top: &ColorImage,
    bottom: &ColorImage,
    params: &SgmParams,
    isa: Isa,
) -> (Vec<f32>, Vec<f32>) {
    let (h, w) = (top.height, top.width);
    let levels = params.levels(h);
    let grey_top = census::grey(top);
    let grey_bottom = census::grey(bottom);
    let pair = census::CensusPair::new(&grey_top, &grey_bottom, h, w, levels);
    let pen = aggregate::Penalties::new(params.p1, params.p2, params.p2_edge_scale);
    let acc = aggregate::aggregate(&pair, &grey_top, &pen, params.paths, isa);
    let mut sel = select::select(&acc, h, w, levels);
    drop(acc);
    for (i, o) in subpixel::offsets(&grey_top, &grey_bottom, h, w, &sel.top_level)
        .into_iter()
        .enumerate()
    {
        if let Some(o) = o {
            // The mean of the two fits: see `subpixel`.
            sel.top[i] = 0.5 * (sel.top[i] + sel.top_level[i] as f32 + o);
        }
    }
    let mut status = sel.status(params.consistency_levels);
    let mut valid: Vec<bool> = status.iter().map(|s| *s == filter::Status::Valid).collect();
    let min_size = ((h * w) as f64 * params.speckle_fraction).round() as usize;
    filter::remove_speckles(&sel.top, &mut valid, h, w, params.speckle_levels, min_size);
    for (s, v) in status.iter_mut().zip(&valid) {
        if !v && *s == filter::Status::Valid {
            *s = filter::Status::Mismatched;
        }
    }
    let mut disp = sel.top;
    filter::fill_directional(&mut disp, &status, h, w, h / 2);
    let mut disp = filter::median3(&disp, h, w);
    let mut conf: Vec<f32> = (0..h * w)
        .map(|i| {
            if valid[i] {
                (sel.margin[i] / params.confidence_margin).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
        .collect();
    if let Some(deg) = params.propagation_deg {
        let spread = propagate::Propagation {
            sigma_space: (deg * h as f64 / 180.0) as f32,
            sigma_color: params.propagation_color,
            iterations: propagate::ITERATIONS,
            ridge: propagate::RIDGE,
        };
        let max_level = (levels - 1) as f32;
        let domain = propagate::Domain::new(top, &spread);
        // A first fit judges each match by its surface; the second leaves out those it doubts.
        let fit = propagate::propagate_on(&domain, &disp, &conf, max_level);
        for ((c, d), f) in conf.iter_mut().zip(&disp).zip(&fit) {
            *c *= (-((d - f) / params.agreement_levels).powi(2)).exp();
        }
        disp = propagate::propagate_on(&domain, &disp, &conf, max_level);
    }
    (disp, conf)
}
