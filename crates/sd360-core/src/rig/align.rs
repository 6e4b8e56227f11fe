//! A rig from its own image pairs: a turn about the vertical from column profiles, corner matches,
//! a robust rotation from all pairs' matches together, then the same again on the bottom images
//! turned by that rotation (the residual offsets are then fractions of a pixel, where the
//! sub-pixel peak is least biased), with a tighter inlier threshold.

use super::estimate::{epipolar_residual, estimate_rotation, Bearing, RobustParams};
use super::matching::{corners, guess_yaw, match_corners, Grey, MatchParams, YawGuess};
use super::{tilt_and_turn, Rig};
use crate::error::{Error, Result};
use crate::io::color::ColorImage;
use glam::DMat3;

#[derive(Debug, Clone, Copy)]
pub struct AlignParams {
    /// Larger inputs are matched at this height (and twice as wide).
    pub max_rows: usize,
    pub matching: MatchParams,
    /// Fewest inlier matches a pair must give.
    pub min_inliers: usize,
    /// Smallest share of a pair's matches that must be inliers.
    pub min_inlier_share: f64,
    /// The column profiles of a pair must correlate at least this well at their best turn.
    pub min_profile_score: f64,
    pub seed: u64,
}

impl Default for AlignParams {
    fn default() -> Self {
        Self {
            max_rows: 1024,
            matching: MatchParams::default(),
            min_inliers: 30,
            min_inlier_share: 0.3,
            min_profile_score: 0.3,
            seed: 2027,
        }
    }
}

/// One pair's share of the estimate.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PairReport {
    pub name: String,
    pub corners: usize,
    pub matches: usize,
    pub inliers: usize,
    /// Column-profile correlation at the first guess of the turn.
    pub profile_score: f64,
    /// Root mean square epipolar residual of its inliers, degrees.
    pub rms_deg: f64,
}

/// The estimated rig and how well the pairs support it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Alignment {
    #[serde(skip)]
    pub rig: Rig,
    /// The bottom camera's tilt off the top camera's axis and its turn about it, degrees.
    pub tilt_deg: f64,
    pub turn_deg: f64,
    /// One standard deviation of the rotation about the top camera's x, y, z axes, degrees.
    pub sigma_deg: [f64; 3],
    /// Root mean square epipolar residual of all inliers, degrees (and in pixels of the matched
    /// size).
    pub rms_deg: f64,
    pub rms_px: f64,
    /// The size the pairs were matched at.
    pub matched_height: usize,
    pub pairs: Vec<PairReport>,
}

/// A pair to align: a name for messages (the files) and its two images.
pub struct PairInput<'a> {
    pub name: String,
    pub top: &'a ColorImage,
    pub bottom: &'a ColorImage,
}

fn grey(image: &ColorImage, rows: usize) -> Grey {
    let luma = image.luma();
    if image.height <= rows {
        return Grey { height: image.height, width: image.width, data: luma };
    }
    let data = crate::resample::resize(&luma, image.height, image.width, 1, rows, 2 * rows);
    Grey { height: rows, width: 2 * rows, data }
}

struct Prepared {
    name: String,
    top: Grey,
    bottom: Grey,
    corners: Vec<(usize, usize)>,
    start: DMat3,
    profile_score: f64,
}

/// Estimates the rig of one or more pairs taken with it; `baseline` is recorded as given.
pub fn align(pairs: &[PairInput], baseline: Option<f64>, p: &AlignParams) -> Result<Alignment> {
    if pairs.is_empty() {
        return Err(Error::Invalid("no image pairs to align".into()));
    }
    let mut prepared = Vec::new();
    for pair in pairs {
        crate::io::color::check_same_size(
            std::path::Path::new(&pair.name),
            (pair.top.height, pair.top.width),
            std::path::Path::new(&pair.name),
            (pair.bottom.height, pair.bottom.width),
        )?;
        let top = grey(pair.top, p.max_rows);
        let bottom = grey(pair.bottom, p.max_rows);
        let guess = guess_yaw(&top, &bottom);
        check_profiles(&pair.name, &guess, p)?;
        let corners = corners(&top, &p.matching);
        prepared.push(Prepared {
            name: pair.name.clone(),
            top,
            bottom,
            corners,
            start: DMat3::from_rotation_z(guess.yaw),
            profile_score: guess.score,
        });
    }
    let h = prepared[0].top.height;
    let pixel = std::f64::consts::PI / h as f64;

    // First pass: each pair from its own turn, wide sideways search.
    let first: Vec<Vec<Bearing>> = prepared
        .iter()
        .map(|q| match_corners(&q.top, &q.bottom.rotated(q.start), q.start, &q.corners, &p.matching, None))
        .collect();
    let start = prepared.iter().max_by(|a, b| a.profile_score.total_cmp(&b.profile_score)).expect("pairs").start;
    let robust = |threshold_px: f64| RobustParams { inlier_threshold: threshold_px * pixel, iterations: 500, seed: p.seed };
    let pooled: Vec<Bearing> = first.iter().flatten().copied().collect();
    let fit = estimate_rotation(&pooled, start, &robust(2.0)).ok_or_else(|| too_few(&prepared, &first))?;

    // Second pass: the bottom images turned by the first estimate, a narrow search.
    let m1 = fit.bottom_to_top;
    let second: Vec<Vec<Bearing>> = prepared
        .iter()
        .map(|q| match_corners(&q.top, &q.bottom.rotated(m1), m1, &q.corners, &p.matching, Some(2)))
        .collect();
    let pooled: Vec<Bearing> = second.iter().flatten().copied().collect();
    let fit = estimate_rotation(&pooled, m1, &robust(1.0)).ok_or_else(|| too_few(&prepared, &second))?;

    let mut reports = Vec::new();
    let mut offset = 0;
    for (q, matches) in prepared.iter().zip(&second) {
        let inl = &fit.inliers[offset..offset + matches.len()];
        offset += matches.len();
        let kept: Vec<&Bearing> = matches.iter().zip(inl).filter(|(_, &i)| i).map(|(b, _)| b).collect();
        let rms = rms_residual(fit.bottom_to_top, &kept);
        let report = PairReport {
            name: q.name.clone(),
            corners: q.corners.len(),
            matches: matches.len(),
            inliers: kept.len(),
            profile_score: q.profile_score,
            rms_deg: rms.to_degrees(),
        };
        if report.inliers < p.min_inliers || (report.inliers as f64) < p.min_inlier_share * report.matches as f64 {
            return Err(Error::Invalid(format!(
                "{}: only {} of {} matches agree with one rig rotation (need {} and {:.0} %): are the \
                 two images views of one place from one rig, at the same time?",
                q.name,
                report.inliers,
                report.matches,
                p.min_inliers,
                100.0 * p.min_inlier_share
            )));
        }
        reports.push(report);
    }
    let rig = Rig { bottom_to_top: fit.bottom_to_top, top_to_rig: DMat3::IDENTITY, baseline };
    let (tilt, turn) = tilt_and_turn(fit.bottom_to_top);
    Ok(Alignment {
        rig,
        tilt_deg: tilt.to_degrees(),
        turn_deg: turn.to_degrees(),
        sigma_deg: fit.sigma.to_array().map(f64::to_degrees),
        rms_deg: fit.rms.to_degrees(),
        rms_px: fit.rms / pixel,
        matched_height: h,
        pairs: reports,
    })
}

fn rms_residual(m: DMat3, kept: &[&Bearing]) -> f64 {
    if kept.is_empty() {
        return 0.0;
    }
    // Inliers always have a residual (they were chosen by it).
    let sum: f64 = kept.iter().filter_map(|b| epipolar_residual(m, b)).map(|r| r * r).sum();
    (sum / kept.len() as f64).sqrt()
}

/// Refuses a pair whose column profiles match best mirrored, or at no turn at all.
fn check_profiles(name: &str, guess: &YawGuess, p: &AlignParams) -> Result<()> {
    if guess.mirrored_score > guess.score + 0.1 {
        return Err(Error::Invalid(format!(
            "{name}: the bottom image looks mirrored left-right against the top one (their columns \
             agree best reversed: {:.2} against {:.2}); flip it before aligning",
            guess.mirrored_score, guess.score
        )));
    }
    if guess.score < p.min_profile_score {
        return Err(Error::Invalid(format!(
            "{name}: the two images' columns do not agree at any turn (best correlation {:.2}, \
             need {:.2}): are they two views of one place from one rig?",
            guess.score, p.min_profile_score
        )));
    }
    Ok(())
}

fn too_few(prepared: &[Prepared], matches: &[Vec<Bearing>]) -> Error {
    let counts: Vec<String> =
        prepared.iter().zip(matches).map(|(q, m)| format!("{}: {} of {} corners", q.name, m.len(), q.corners.len())).collect();
    Error::Invalid(format!(
        "too few matches spread over the sphere to fix the rig's rotation ({}); use pairs with more \
         texture above and below the horizon, or more pairs",
        counts.join(", ")
    ))
}

/// Camera-to-level rotation of the mean pitch and roll of several shots' tags (a camera fixed on
/// a rig: the tags differ by their noise).
pub fn mean_levelling(tags: &[super::pose_tags::PoseTags]) -> DMat3 {
    let n = tags.len().max(1) as f64;
    let pitch = tags.iter().map(|t| t.pitch_deg).sum::<f64>() / n;
    let roll = tags.iter().map(|t| t.roll_deg).sum::<f64>() / n;
    super::pose_tags::PoseTags { pitch_deg: pitch, roll_deg: roll, heading_deg: None }.camera_to_level()
}

/// A rig from levelling alone: each camera levelled by its tags (`top_level`, `bottom_level`:
/// camera to level), the turn between the levelled views from the pairs' column profiles. No
/// matching; as good as the cameras' tilt sensors.
pub fn from_levelling(pairs: &[PairInput], top_level: DMat3, bottom_level: DMat3, baseline: Option<f64>, p: &AlignParams) -> Result<Rig> {
    if pairs.is_empty() {
        return Err(Error::Invalid("no image pairs to align".into()));
    }
    let (mut c, mut s) = (0.0, 0.0);
    for pair in pairs {
        let top = grey(pair.top, p.max_rows).rotated(top_level);
        let bottom = grey(pair.bottom, p.max_rows).rotated(bottom_level);
        let guess = guess_yaw(&top, &bottom);
        check_profiles(&pair.name, &guess, p)?;
        c += guess.yaw.cos();
        s += guess.yaw.sin();
    }
    let turn = s.atan2(c);
    Ok(Rig {
        bottom_to_top: top_level.transpose() * DMat3::from_rotation_z(turn) * bottom_level,
        top_to_rig: top_level,
        baseline,
    })
}
