//! A rig error renders as the turned camera sees the room: re-projecting the misaligned bottom
//! image by the recorded rotation gives the perfectly built rig's bottom image of the same room.

use sd360_core::io::color::ColorImage;
use sd360_core::rig::reproject::Reprojection;
use sd360_synth::{render_pair, Misalign, SynthConfig};

fn color(h: usize, w: usize, rgb: &[u8]) -> ColorImage {
    ColorImage { height: h, width: w, data: rgb.iter().map(|&v| v as f32 / 255.0).collect() }
}

/// Mean absolute difference over the rows within 60° of the horizon (the bottom camera's own
/// pole region sees the rig body in neither render, but resampling is least exact there).
fn mad(a: &ColorImage, b: &ColorImage) -> f64 {
    let (h, w) = (a.height, a.width);
    let rows = h / 6..h - h / 6;
    let n = rows.len() * w * 3;
    let sum: f64 = rows
        .flat_map(|r| (r * w * 3)..((r + 1) * w * 3))
        .map(|i| (a.data[i] - b.data[i]).abs() as f64)
        .sum();
    sum / n as f64
}

#[test]
fn reprojecting_by_the_recorded_rotation_gives_the_perfect_rig() {
    let m = Misalign { tilt_deg: 1.0, yaw_deg: 4.0, axis_lon_deg: 30.0 };
    let base = SynthConfig { height: 128, seed: 11, camera_effects: false, samples: 3, ..SynthConfig::default() };
    let perfect = render_pair(&SynthConfig { misalign: Some(Misalign { tilt_deg: 0.0, yaw_deg: 0.0, ..m }), ..base.clone() }, 0);
    let turned = render_pair(&SynthConfig { misalign: Some(m), ..base.clone() }, 0);
    let plain = render_pair(&base, 0);
    // The top camera and the ground truth do not move.
    assert_eq!(turned.top, perfect.top);
    assert_eq!(turned.disparity, perfect.disparity);
    // Procedural rooms draw no rig error of their own: a zero misalignment is the plain render.
    assert_eq!(plain.bottom, perfect.bottom);

    let (h, w) = (perfect.height, perfect.width);
    let want = color(h, w, &perfect.bottom);
    let got = color(h, w, &turned.bottom);
    let before = mad(&got, &want);
    let back = Reprojection::new(m.bottom_to_top(), h, w).color(&got);
    let after = mad(&back, &want);
    assert!(before > 0.03, "the misalignment changed too little to test: {before}");
    eprintln!("before {before:.4}, after {after:.4}");
    assert!(after < before / 4.0 && after < 0.012, "before {before:.4}, after {after:.4}");
}
