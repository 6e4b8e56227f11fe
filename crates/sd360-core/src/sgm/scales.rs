//! Two matching heights merged into one map.
//!
//! The matcher's settings (census window, penalties per level, median, speckle size) count
//! pixels, and they were chosen at 256 rows. At 512 rows the same window covers half the angle:
//! near and plain surfaces find fewer distinct matches, while far surfaces gain from the finer
//! levels. On 60 photographic validation pairs rendered at 512 rows (2026-12-25): matching at 512
//! rows 0.813° disparity MAE / 0.436 m depth MAE / 1.09 m depth RMSE, at 256 rows (resized back)
//! 0.706° / 0.408 m / 1.45 m; at 256-row inputs the half height (128) was worse everywhere
//! (0.757° against 0.681°), so the second pass only joins from [`super::SgmParams::coarse_from_rows`].
//!
//! The merge keeps the fine disparity where the coarse one confirms it and the coarse one
//! elsewhere: 0.703° / 0.409 m / 1.13 m on those pairs. Tried there and not kept: agreement
//! alone within 0.35-2.5° (1.18-1.26 m depth RMSE), a bound relative to the disparity, the
//! estimate of higher confidence (0.753°), and the far clause below 4° or 8°.
//!
//! Two heights that agree are also evidence: the merged confidence is the larger of the two
//! passes' times `exp(−(gap/level)²)` (level: one fine level, 180°/rows), and 0 where the coarse
//! pass overruled the fine one. On the same pairs the pixels of confidence ≥ 0.5 went from 0.263°
//! on 40.8 % of them (each pass's own confidence) to 0.248° on 56.7 %, the best half by
//! confidence from 0.400° to 0.263° (tried: the mean or geometric mean of the two, the coarse
//! one's, bounds of 0.25° and 0.5°, and half or all of the coarse confidence kept where it
//! overrules: 0.263-0.381° on the best half).

/// The fine disparity stands where it is within this many degrees of the coarse one.
pub const AGREE_DEG: f32 = 0.7;
/// Where the coarse disparity is below this (far surfaces, whose depth needs the fine levels)...
pub const FAR_DEG: f32 = 2.0;
/// ...the fine one stands within this wider bound.
pub const FAR_AGREE_DEG: f32 = 2.5;

/// Whether the fine estimate stands against the coarse one at a pixel.
pub fn keeps_fine(fine: f32, coarse: f32) -> bool {
    let gap = (fine - coarse).abs();
    gap < AGREE_DEG || (coarse < FAR_DEG && gap < FAR_AGREE_DEG)
}

/// Merges in place: the fine disparity (degrees) stands where the coarse pass (already resized
/// to the fine size) confirms it, with the agreement's confidence; elsewhere the coarse
/// disparity replaces it, with confidence 0 (the passes disagree). `level_deg` is one fine level.
pub fn merge(fine: &mut [f32], fine_conf: &mut [f32], coarse: &[f32], coarse_conf: &[f32], level_deg: f32) {
    assert!(fine.len() == fine_conf.len() && fine.len() == coarse.len() && fine.len() == coarse_conf.len());
    for i in 0..fine.len() {
        if keeps_fine(fine[i], coarse[i]) {
            let gap = (fine[i] - coarse[i]) / level_deg;
            fine_conf[i] = fine_conf[i].max(coarse_conf[i]) * (-gap * gap).exp();
        } else {
            fine[i] = coarse[i];
            fine_conf[i] = 0.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fine_disparity_stands_only_where_the_coarse_one_confirms_it() {
        assert!(keeps_fine(10.3, 10.0));
        assert!(!keeps_fine(11.0, 10.0));
        assert!(!keeps_fine(9.0, 10.0));
        // Far: the wider bound.
        assert!(keeps_fine(3.5, 1.5));
        assert!(keeps_fine(0.0, 1.5), "a fine 'too far to resolve' stands where the coarse is far too");
        assert!(!keeps_fine(4.5, 1.5));
        assert!(!keeps_fine(3.5, 2.5), "the wider bound is for far coarse values only");
    }

    #[test]
    fn merge_keeps_confirmed_matches_and_trusts_them_as_far_as_the_passes_agree() {
        let mut fine = vec![10.0, 10.3, 11.0, 3.5, 30.0];
        let mut conf = vec![0.6, 0.9, 0.8, 0.7, 0.6];
        let coarse = [10.0, 10.0, 10.0, 1.5, 20.0];
        let coarse_conf = [0.8, 0.1, 0.2, 0.3, 0.4];
        merge(&mut fine, &mut conf, &coarse, &coarse_conf, 0.3);
        assert_eq!(fine, vec![10.0, 10.3, 10.0, 3.5, 20.0]);
        let expect = [0.8, 0.9 * (-1.0f32).exp(), 0.0, 0.7 * (-(2.0f32 / 0.3).powi(2)).exp(), 0.0];
        for (c, e) in conf.iter().zip(expect) {
            assert!((c - e).abs() < 1e-6, "{conf:?} against {expect:?}");
        }
    }
}
