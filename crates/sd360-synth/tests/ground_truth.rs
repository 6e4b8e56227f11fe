//! The ground truth is right: it agrees with the paper's Eq. 1, and it explains the images (warping
//! the bottom image by it reproduces the top image).

mod common;

use sd360_core::geometry::{disparity_to_depth, Equirect};
use sd360_synth::{render_pair, scene_of, Ray, SynthConfig};

/// Both styles: procedural, and photographic (photographs, gloss, clutter) on the same seeds.
fn styles(height: usize, seed: u64) -> [SynthConfig; 2] {
    [cfg(height, seed), common::photo_cfg(height, seed)]
}

fn cfg(height: usize, seed: u64) -> SynthConfig {
    SynthConfig {
        height,
        seed,
        ..SynthConfig::default()
    }
}

#[test]
fn eq1_applied_to_the_disparity_gives_the_depth() {
    for c in [1, 2, 3].into_iter().flat_map(|seed| styles(64, seed)) {
        let seed = c.seed;
        let pair = render_pair(&c, 0);
        let eq = Equirect::new(pair.height, pair.width);
        let crop = pair.height / 20; // 5 % of the rows at each pole, as the evaluation crops
        let (mut checked, mut worst, mut sky) = (0usize, 0f64, 0usize);
        for r in crop..pair.height - crop {
            let theta = eq.theta(r as f64);
            for col in 0..pair.width {
                let i = r * pair.width + col;
                let (d, z) = (pair.disparity[i] as f64, pair.depth[i] as f64);
                assert!(d >= 0.0 && z >= 0.0 && d.is_finite() && z.is_finite());
                assert_eq!(
                    d > 0.0,
                    z > 0.0,
                    "pixel ({r}, {col}): valid in one map only"
                );
                // The mask holds where the disparity does, and on the sky (disparity 0).
                assert!(d == 0.0 || pair.valid[i] == 255);
                sky += (d == 0.0 && pair.valid[i] == 255) as usize;
                if d > 0.0 {
                    let err = (disparity_to_depth(theta, d, c.baseline) - z).abs() / z;
                    worst = worst.max(err);
                    checked += 1;
                }
            }
        }
        let rows = pair.height - 2 * crop;
        assert!(
            checked + sky > rows * pair.width * 99 / 100,
            "only {checked} valid pixels and {sky} of sky"
        );
        assert!(
            worst < 1e-4,
            "seed {seed}: worst relative depth error {worst}"
        );
    }
}

/// Linear interpolation of the bottom image down column `col` at fractional row `row`.
fn sample_column(img: &[u8], width: usize, height: usize, row: f64, col: usize) -> [f64; 3] {
    let r0 = row.floor().clamp(0.0, (height - 1) as f64) as usize;
    let r1 = (r0 + 1).min(height - 1);
    let t = (row - r0 as f64).clamp(0.0, 1.0);
    let px = |r: usize, ch: usize| img[(r * width + col) * 3 + ch] as f64;
    [0, 1, 2].map(|ch| px(r0, ch) * (1.0 - t) + px(r1, ch) * t)
}

#[test]
fn warping_the_bottom_image_by_the_disparity_reproduces_the_top_image() {
    warp_check(|seed| cfg(128, seed), [11, 12, 13]);
}

#[test]
fn photographic_pairs_pass_the_warp_check_off_their_glossy_surfaces() {
    warp_check(|seed| common::photo_cfg(128, seed), [11, 12, 13, 14]);
}

fn warp_check<const N: usize>(config: impl Fn(u64) -> SynthConfig, seeds: [u64; N]) {
    let (mut warp_err, mut zero_err, mut n) = (0.0, 0.0, 0usize);
    for seed in seeds {
        // Identical cameras (no exposure, blur or noise differences): only geometry remains.
        let c = SynthConfig {
            camera_effects: false,
            ..config(seed)
        };
        let pair = render_pair(&c, 0);
        let (scene, rig) = scene_of(&c, 0);
        let (h, w) = (pair.height, pair.width);
        let eq = Equirect::new(h, w);
        let surface_of = |origin, r: usize, col: usize| {
            let dir = rig.to_world(eq.ray(r, col));
            scene.trace(&Ray { origin, dir }).map(|hit| hit.surface)
        };
        for r in (h / 10..h - h / 10).step_by(2) {
            for col in (0..w).step_by(2) {
                let i = r * w + col;
                let d = pair.disparity[i] as f64;
                if d <= 0.0 {
                    continue;
                }
                // Where the bottom camera sees the same point: the same column, θ larger by d.
                let row_b = eq.row_of_theta(eq.theta(r as f64) + d.to_radians());
                let top_dir = rig.to_world(eq.ray(r, col));
                let top_hit = scene
                    .trace(&Ray {
                        origin: rig.top(),
                        dir: top_dir,
                    })
                    .unwrap();
                // Highlights and reflections move with the viewpoint: no photometric match there.
                if scene.materials[top_hit.material as usize].gloss > 0.0 {
                    continue;
                }
                let p = top_hit.point;
                // Occluded from the bottom camera: nothing to compare.
                let to_p = p - rig.bottom;
                let seen = scene
                    .trace(&Ray {
                        origin: rig.bottom,
                        dir: to_p.normalize(),
                    })
                    .is_some_and(|h| (h.t - to_p.length()).abs() < 1e-6 * to_p.length());
                if !seen {
                    continue;
                }
                // Anti-aliasing mixes surfaces at their edges: keep pixels whose neighbourhood, in
                // both images, is one surface.
                let s = top_hit.surface;
                let top_same = [
                    (r - 1, col),
                    (r + 1, col),
                    (r, (col + 1) % w),
                    (r, (col + w - 1) % w),
                ]
                .iter()
                .all(|&(rr, cc)| surface_of(rig.top(), rr, cc) == Some(s));
                let b0 = row_b.floor().max(0.0) as usize;
                let bottom_same = [b0.saturating_sub(1), b0, b0 + 1, b0 + 2]
                    .iter()
                    .filter(|&&rr| rr < h)
                    .all(|&rr| surface_of(rig.bottom, rr, col) == Some(s));
                if !(top_same && bottom_same) {
                    continue;
                }
                let top_px = [0, 1, 2].map(|ch| pair.top[i * 3 + ch] as f64);
                let warped = sample_column(&pair.bottom, w, h, row_b, col);
                let same_place = sample_column(&pair.bottom, w, h, r as f64, col);
                for ch in 0..3 {
                    warp_err += (top_px[ch] - warped[ch]).abs();
                    zero_err += (top_px[ch] - same_place[ch]).abs();
                }
                n += 3;
            }
        }
    }
    assert!(n > 3 * 3000, "too few comparable pixels: {}", n / 3);
    let (warp, zero) = (warp_err / n as f64, zero_err / n as f64);
    eprintln!(
        "mean abs error per channel: warped {warp:.3}, zero disparity {zero:.3} ({} pixels)",
        n / 3
    );
    assert!(
        zero > 2.0,
        "images too flat for the test to mean anything: {zero}"
    );
    assert!(
        warp < 0.25 * zero,
        "warped {warp:.3} vs zero disparity {zero:.3}"
    );
}

#[test]
fn accelerated_ground_truth_equals_a_brute_force_trace() {
    // The binning must never drop an object a ray meets: compare every pixel with a trace that
    // tests all objects.
    for c in [31, 32, 33, 34]
        .into_iter()
        .flat_map(|seed| styles(48, seed))
    {
        let seed = c.seed;
        let pair = render_pair(&c, 0);
        let (scene, rig) = scene_of(&c, 0);
        let eq = Equirect::new(pair.height, pair.width);
        for r in 0..pair.height {
            for col in 0..pair.width {
                let dir = rig.to_world(eq.ray(r, col));
                let hit = scene
                    .trace(&Ray {
                        origin: rig.top(),
                        dir,
                    })
                    .unwrap();
                let got = pair.depth[r * pair.width + col];
                assert_eq!(got, hit.t as f32, "seed {seed} pixel ({r}, {col})");
            }
        }
    }
}

#[test]
fn camera_effects_change_the_images_never_the_ground_truth() {
    let mut misaligned = 0;
    for seed in 40..52 {
        let c = common::photo_cfg(32, seed);
        let plain = SynthConfig {
            camera_effects: false,
            ..c.clone()
        };
        let (a, b) = (render_pair(&c, 0), render_pair(&plain, 0));
        assert_eq!(a.disparity, b.disparity, "seed {seed}");
        assert_eq!(a.depth, b.depth, "seed {seed}");
        assert_ne!(a.top, b.top, "seed {seed}: consumer effects did nothing");
        assert_ne!(a.bottom, b.bottom, "seed {seed}");
        let (scene, rig) = scene_of(&c, 0);
        misaligned += rig.bottom_rotation.is_some() as usize;
        assert!(
            scene.objects.iter().any(|o| o.mesh.is_some()),
            "seed {seed}: no furniture mesh"
        );
        assert!(scene_of(&plain, 0).1.bottom_rotation.is_none());
    }
    assert!(misaligned > 0, "no misaligned rig in 12 pairs");
}

#[test]
fn courtyards_see_the_sky_at_a_valid_disparity_of_zero() {
    use sd360_synth::layout::Plan;
    use sd360_synth::render::render_scene;
    let c = common::photo_cfg(64, 3);
    let mut seen = 0;
    for seed in 0..6u64 {
        let (scene, rig) = sd360_synth::world::generate_with(seed, 0.2, 3.0, &Plan::COURTYARD);
        assert!(scene.lights.iter().any(|l| l.far), "no sun");
        let pair = render_scene(&scene, &rig, &c, seed);
        let w = pair.width;
        // Straight up from a courtyard: the sky, valid, disparity and depth 0.
        for col in 0..w {
            assert_eq!(pair.valid[col], 255, "seed {seed} column {col}");
            assert_eq!((pair.disparity[col], pair.depth[col]), (0.0, 0.0));
        }
        let sky = pair
            .valid
            .iter()
            .zip(&pair.disparity)
            .filter(|(v, d)| **v == 255 && **d == 0.0);
        seen += sky.count();
        // The sky is bright: the top rows outshine the floor's average by far.
        let mean = |rows: std::ops::Range<usize>| {
            let px = &pair.top[rows.start * w * 3..rows.end * w * 3];
            px.iter().map(|&v| v as f64).sum::<f64>() / px.len() as f64
        };
        assert!(mean(0..4) > 100.0, "seed {seed}: sky mean {}", mean(0..4));
    }
    assert!(seen > 6 * 64 * 128 / 20);
}
