//! Seeds and random draws.
//!
//! Every pair is generated from its own generator, seeded by `(seed, split, index)` alone, so a pair
//! can be rendered on its own, in any order, on any number of threads, and a dataset can be resumed or
//! grown without changing the pairs it already holds.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

/// The generator every draw goes through; PCG's output is fixed by its crate's stability promise.
pub type SceneRng = Pcg64Mcg;

/// SplitMix64's finaliser: a bijective 64-bit mix, so distinct inputs never share a seed.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Seed of one pair; the split is salted in so `train/0` and `val/0` are different scenes.
pub fn pair_seed(seed: u64, split_salt: u64, index: u64) -> u64 {
    mix64(mix64(mix64(seed) ^ split_salt) ^ index)
}

/// A generator for a sub-stream of a pair (scene, sensor noise of one camera, ...), so adding draws
/// to one stream does not shift the others.
pub fn stream(pair_seed: u64, stream: u64) -> SceneRng {
    SceneRng::seed_from_u64(mix64(pair_seed ^ mix64(stream)))
}

/// Uniform in `[lo, hi)`; tolerates `lo == hi` (a degenerate range gives `lo`).
pub fn uniform(rng: &mut SceneRng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

/// Log-uniform in `[lo, hi)`: scales (sizes, frequencies) spread evenly over orders of magnitude.
pub fn log_uniform(rng: &mut SceneRng, lo: f64, hi: f64) -> f64 {
    uniform(rng, lo.ln(), hi.ln()).exp()
}

pub fn chance(rng: &mut SceneRng, p: f64) -> bool {
    rng.random::<f64>() < p
}

/// Index drawn with the given relative weights.
pub fn weighted(rng: &mut SceneRng, weights: &[f64]) -> usize {
    let total: f64 = weights.iter().sum();
    let mut x = rng.random::<f64>() * total;
    for (i, w) in weights.iter().enumerate() {
        if x < *w {
            return i;
        }
        x -= w;
    }
    weights.len() - 1
}

pub fn int(rng: &mut SceneRng, lo: usize, hi_inclusive: usize) -> usize {
    rng.random_range(lo..=hi_inclusive)
}

/// Standard normal draw (Box-Muller); rand's distributions live in another crate.
pub fn normal(rng: &mut SceneRng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_seeds_differ_by_every_input() {
        let a = pair_seed(1, 2, 3);
        assert_ne!(a, pair_seed(0, 2, 3));
        assert_ne!(a, pair_seed(1, 0, 3));
        assert_ne!(a, pair_seed(1, 2, 4));
        assert_eq!(a, pair_seed(1, 2, 3));
    }

    #[test]
    fn weighted_respects_zero_weights() {
        let mut rng = stream(7, 0);
        for _ in 0..1000 {
            assert_ne!(weighted(&mut rng, &[1.0, 0.0, 2.0]), 1);
        }
    }
}
