//! The procedural style must keep rendering exactly what it rendered before the photographic style
//! existed: the old test split (and the shipped model's numbers on it) are re-rendered from seeds.
//! The digests below were taken from the renderer before the photographic style was added.

use sd360_synth::{render_pair, Split, SynthConfig};

/// FNV-1a over every byte a pair writes: both images, and the ground truth's bits.
fn digest(cfg: &SynthConfig, n: u64) -> u64 {
    let p = render_pair(cfg, n);
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |b: u8| {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    };
    p.top.iter().chain(&p.bottom).for_each(|&b| eat(b));
    for v in p.disparity.iter().chain(&p.depth) {
        v.to_bits().to_le_bytes().into_iter().for_each(&mut eat);
    }
    h
}

#[test]
fn procedural_pairs_are_unchanged() {
    let cfg = SynthConfig {
        height: 32,
        seed: 2026,
        split: Split::Test,
        ..SynthConfig::default()
    };
    let got: Vec<u64> = (0..3).map(|n| digest(&cfg, n)).collect();
    let want: [u64; 3] = [
        0x0ea0_c4de_a303_492d,
        0xb175_4d0b_d507_4c87,
        0x6d9b_bcc0_a306_f4f2,
    ];
    assert_eq!(got, want, "digests {got:x?}");
}
