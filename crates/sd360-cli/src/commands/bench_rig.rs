//! `sd360 bench`'s rig re-projection timing: a 2048x4096 frame turned by a rig's rotation on one
//! thread (the map made once, then applied per frame), against one plain pass over the same frame
//! (its luma) measured in the same run.

use anyhow::{Context, Result};
use sd360_core::io::color::ColorImage;
use sd360_core::rig::{from_euler_zyx, reproject::Reprojection};
use sd360_core::serde_json::{json, Value};
use std::time::Instant;

const HEIGHT: usize = 2048;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn time_reprojection(runs: usize) -> Result<Value> {
    let (h, w) = (HEIGHT, 2 * HEIGHT);
    let data: Vec<f32> = (0..h * w * 3).map(|i| ((i * 2654435761) % 1000) as f32 / 1000.0).collect();
    let frame = ColorImage { height: h, width: w, data };
    let rotation = from_euler_zyx(0.05, 0.008, -0.004);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().context("starting a thread")?;
    let runs = runs.max(1);
    let (mut build, mut apply, mut pass) = (Vec::new(), Vec::new(), Vec::new());
    let mut map = None;
    pool.install(|| {
        for _ in 0..runs {
            let t = Instant::now();
            map = Some(std::hint::black_box(Reprojection::new(rotation, h, w)));
            build.push(t.elapsed().as_secs_f64());
        }
        let map = map.as_ref().expect("built");
        for _ in 0..runs {
            let t = Instant::now();
            std::hint::black_box(map.color(&frame));
            apply.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            std::hint::black_box(frame.luma());
            pass.push(t.elapsed().as_secs_f64());
        }
    });
    let (build, apply, pass) = (median(build), median(apply), median(pass));
    Ok(json!({
        "image_hw": [h, w], "threads": 1, "runs": runs,
        "map_build_s": build, "apply_s": apply, "baseline_luma_pass_s": pass, "apply_ratio_to_baseline": apply / pass,
    }))
}

pub fn print(v: &Value) {
    let f = |k: &str| v[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "rig re-projection, 2048x4096 on one thread: map {:.3} s once per rig and size, then {:.3} s per frame \
         ({:.1}x one plain pass over the frame, {:.3} s)",
        f("map_build_s"),
        f("apply_s"),
        f("apply_ratio_to_baseline"),
        f("baseline_luma_pass_s")
    );
}
