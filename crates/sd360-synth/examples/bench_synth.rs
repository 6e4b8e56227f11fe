//! Seconds per rendered pair, in memory (no file writing), on rayon's pool.
//!
//!     cargo run --release -p sd360-synth --example bench_synth -- [HEIGHT] [PAIRS] [SHEET.png]
//!
//! HEIGHT defaults to 512 (512 x 1024 pairs), PAIRS to 6. Pairs are rendered one after the other,
//! each using every core, so the figure is the latency of one pair; with SHEET.png the rendered
//! pairs are also written as a contact sheet.

use sd360_synth::{contact_sheet, render_pair, SynthConfig};
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let height: usize = args.first().map_or(512, |s| s.parse().expect("HEIGHT"));
    let pairs: u64 = args.get(1).map_or(6, |s| s.parse().expect("PAIRS"));
    let cfg = SynthConfig {
        height,
        seed: 2026,
        ..SynthConfig::default()
    };
    cfg.validate().expect("config");
    println!(
        "sd360-synth: {} x {} pairs, {} per pixel, {} threads",
        cfg.height,
        cfg.width(),
        match cfg.samples {
            1 => "1 sample".to_string(),
            2 => "quincunx (5 samples, 2 rays)".to_string(),
            n => format!("{} samples", n * n),
        },
        rayon::current_num_threads()
    );
    let mut rendered = Vec::new();
    let mut times = Vec::new();
    for n in 0..pairs {
        let t = Instant::now();
        let pair = render_pair(&cfg, n);
        let s = t.elapsed().as_secs_f64();
        let (scene, _) = sd360_synth::scene_of(&cfg, n);
        println!(
            "pair {n}: {s:.3} s ({} objects, {} lights, {} spaces)",
            scene.objects.len(),
            scene.lights.len(),
            scene.shell.spaces.len()
        );
        times.push(s);
        rendered.push(pair);
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let max = times.iter().cloned().fold(0.0, f64::max);
    println!("mean {mean:.3} s per pair, slowest {max:.3} s");
    if let Some(path) = args.get(2) {
        let (w, h, rgb) = contact_sheet(&rendered);
        sd360_core::io::color::write_rgb8_png(std::path::Path::new(path), w, h, &rgb)
            .expect("sheet");
        println!("wrote {path}");
    }
}
