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

/// Replaces, in place, the fine disparity (degrees) and its confidence by the coarse pass's
/// (already resized to the fine size) wherever the coarse one does not confirm it.
pub fn merge(fine: &mut [f32], fine_conf: &mut [f32], coarse: &[f32], coarse_conf: &[f32]) {
    assert!(fine.len() == fine_conf.len() && fine.len() == coarse.len() && fine.len() == coarse_conf.len());
    for i in 0..fine.len() {
        if !keeps_fine(fine[i], coarse[i]) {
            fine[i] = coarse[i];
            fine_conf[i] = coarse_conf[i];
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
    fn merge_takes_value_and_confidence_from_one_pass() {
        let mut fine = vec![10.3, 11.0, 3.5, 30.0];
        let mut conf = vec![0.9, 0.8, 0.7, 0.6];
        let coarse = [10.0, 10.0, 1.5, 20.0];
        let coarse_conf = [0.1, 0.2, 0.3, 0.4];
        merge(&mut fine, &mut conf, &coarse, &coarse_conf);
        assert_eq!(fine, vec![10.3, 10.0, 3.5, 20.0]);
        assert_eq!(conf, vec![0.9, 0.2, 0.7, 0.4]);
    }
}
