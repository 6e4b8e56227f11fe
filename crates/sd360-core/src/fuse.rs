//! The network and the matcher in one map: the matcher's disparity where it is confident, the
//! network's elsewhere.
//!
//! The two fail in different places. The network fills plain walls and floors from what it
//! learned of rooms, but on images unlike its training renders its disparities drift; the
//! matcher knows nothing of rooms but where it finds a distinct, consistent match it is exact on
//! any image. On 60 photographic validation pairs at 512 rows (2026-12-25, default model step
//! 6572 α0.7, matcher with two heights) the pixels of matcher confidence ≥ 0.5 (56.7 % of them)
//! had 0.382° disparity MAE by the network and 0.248° by the matcher; taking the matcher there
//! gave 0.662° / 0.357 m depth MAE for the whole map against the network's 0.738° / 0.465 m and
//! the matcher's 0.703° / 0.409 m. Tried there and not kept (within 1 % of it, or worse on depth
//! RMSE): thresholds 0.3, 0.7 and 0.9, the mean of the two where they agree within 0.5° or 1°, a
//! blend weighted by the confidence, and the network corrected by the matcher's residuals
//! spread 4-32 pixels (7 m depth RMSE: residuals near zero disparity). Where the network was
//! trained (our procedural rooms, 30 validation pairs at 256 rows) the same rule costs 4 %
//! (0.331° against 0.319°): it is for images unlike the training renders.

use crate::map::ScalarMap;

/// Matcher confidence from which its disparity replaces the network's.
pub const MIN_CONFIDENCE: f32 = 0.5;

/// `network` where `confidence` (the matcher's, same size) is below `min_confidence` or the
/// matcher resolved no disparity (0: beyond its range), `matcher` elsewhere. Degrees in, degrees
/// out.
pub fn fuse(network: &ScalarMap, matcher: &ScalarMap, confidence: &ScalarMap, min_confidence: f32) -> ScalarMap {
    assert!(
        (network.height, network.width) == (matcher.height, matcher.width)
            && (matcher.height, matcher.width) == (confidence.height, confidence.width),
        "fuse: the maps differ in size"
    );
    let data = network
        .data
        .iter()
        .zip(&matcher.data)
        .zip(&confidence.data)
        .map(|((&n, &m), &c)| if c >= min_confidence && m > 0.0 { m } else { n })
        .collect();
    ScalarMap::new(network.height, network.width, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_matcher_replaces_the_network_only_where_it_is_confident_and_resolved() {
        let net = ScalarMap::new(1, 4, vec![5.0, 5.0, 5.0, 5.0]);
        let sgm = ScalarMap::new(1, 4, vec![6.0, 7.0, 0.0, 8.0]);
        let conf = ScalarMap::new(1, 4, vec![0.5, 0.49, 0.9, 1.0]);
        let f = fuse(&net, &sgm, &conf, MIN_CONFIDENCE);
        assert_eq!(f.data, vec![6.0, 5.0, 5.0, 8.0]);
        // Threshold 0: every resolved match stands; above 1: the network alone.
        assert_eq!(fuse(&net, &sgm, &conf, 0.0).data, vec![6.0, 7.0, 5.0, 8.0]);
        assert_eq!(fuse(&net, &sgm, &conf, 1.01).data, net.data);
    }
}
