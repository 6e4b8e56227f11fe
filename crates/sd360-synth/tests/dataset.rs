//! Datasets on disk: layout, file formats, determinism, resuming and growing.

mod common;

use ndarray::Array2;
use ndarray_npy::ReadNpyExt;
use sd360_synth::{render_dataset, render_pair, PairPaths, Split, SynthConfig, SynthError};
use std::collections::BTreeMap;
use std::path::Path;

fn small(seed: u64) -> SynthConfig {
    SynthConfig {
        height: 32,
        seed,
        ..SynthConfig::default()
    }
}

/// Every file under `dir`, relative path → bytes.
fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn read_npy(path: &Path) -> Array2<f32> {
    Array2::<f32>::read_npy(std::fs::File::open(path).unwrap()).unwrap()
}

#[test]
fn layout_and_formats_are_the_papers() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small(5);
    let summary = render_dataset(&cfg, dir.path(), 2, &|_| {}).unwrap();
    assert_eq!((summary.rendered, summary.skipped), (2, 0));
    let split = dir.path().join("train");
    for n in 0..2 {
        let p = PairPaths::new(&split, n);
        assert!(p.image_up.ends_with(format!("train/image_up/{n}.png")));
        assert!(p.disp_up.ends_with(format!("train/disp_up/{n}.npy")));
        for img in [&p.image_up, &p.image_down] {
            let i = image::open(img).unwrap();
            assert_eq!((i.width(), i.height()), (64, 32));
            assert!(matches!(i, image::DynamicImage::ImageRgb8(_)));
        }
        let disp = read_npy(&p.disp_up);
        let depth = read_npy(&p.depth_up);
        assert_eq!(disp.dim(), (32, 64));
        assert_eq!(depth.dim(), (32, 64));
        // The files hold exactly what the renderer produced for this pair.
        let pair = render_pair(&cfg, n);
        assert_eq!(disp.as_slice().unwrap(), pair.disparity.as_slice());
        assert_eq!(depth.as_slice().unwrap(), pair.depth.as_slice());
        assert!(depth.iter().all(|&z| z == 0.0 || (0.1..100.0).contains(&z)));
        assert!(disp.iter().any(|&d| d > 0.5));
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(split.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["height"], 32);
    assert_eq!(meta["width"], 64);
    assert_eq!(meta["count"], 2);
    assert_eq!(meta["seed"], 5);
    assert_eq!(meta["split"], "train");
    assert_eq!(meta["baseline"], 0.2);
    assert_eq!(meta["renderer_version"], sd360_synth::RENDERER_VERSION);
}

#[test]
fn same_seed_same_bytes_other_seed_other_pairs() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    render_dataset(&small(9), a.path(), 2, &|_| {}).unwrap();
    render_dataset(&small(9), b.path(), 2, &|_| {}).unwrap();
    assert_eq!(snapshot(a.path()), snapshot(b.path()));

    let p0 = render_pair(&small(9), 0);
    assert_ne!(
        p0.top,
        render_pair(&small(10), 0).top,
        "another seed gave the same pair"
    );
    assert_ne!(
        p0.top,
        render_pair(&small(9), 1).top,
        "two pairs of one seed are the same"
    );
    let val = SynthConfig {
        split: Split::Val,
        ..small(9)
    };
    assert_ne!(
        p0.top,
        render_pair(&val, 0).top,
        "train and val share a scene"
    );
}

#[test]
fn resuming_skips_complete_pairs_and_growing_keeps_old_ones() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = small(21);
    render_dataset(&cfg, dir.path(), 2, &|_| {}).unwrap();
    let before = snapshot(dir.path());
    let split = dir.path().join("train");
    // A crash mid-pair leaves some of its files: that pair is rendered again, the others kept.
    std::fs::remove_file(PairPaths::new(&split, 1).disp_up).unwrap();
    let untouched = PairPaths::new(&split, 0).image_up;
    let mtime = std::fs::metadata(&untouched).unwrap().modified().unwrap();

    let seen = std::sync::Mutex::new(Vec::new());
    let summary = render_dataset(&cfg, dir.path(), 3, &|s| seen.lock().unwrap().push(s)).unwrap();
    assert_eq!((summary.rendered, summary.skipped), (2, 1));
    assert_eq!(
        seen.into_inner().unwrap().len(),
        3,
        "one progress call per pair"
    );
    assert_eq!(
        std::fs::metadata(&untouched).unwrap().modified().unwrap(),
        mtime
    );
    let after = snapshot(dir.path());
    for (name, bytes) in &before {
        if name != "train/meta.json" {
            assert_eq!(after.get(name), Some(bytes), "{name} changed");
        }
    }
    assert!(PairPaths::new(&split, 2).complete(cfg.height, cfg.width()));
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(split.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["count"], 3);

    // Files cut short or emptied (a full disk, an interrupted copy) are not a done pair.
    let (png, npy) = (PairPaths::new(&split, 0).image_down, PairPaths::new(&split, 2).depth_up);
    let whole_png = std::fs::read(&png).unwrap();
    std::fs::write(&png, &whole_png[..whole_png.len() / 2]).unwrap();
    std::fs::write(&npy, b"").unwrap();
    assert!(!PairPaths::new(&split, 0).complete(cfg.height, cfg.width()));
    assert!(!PairPaths::new(&split, 2).complete(cfg.height, cfg.width()));
    let summary = render_dataset(&cfg, dir.path(), 3, &|_| {}).unwrap();
    assert_eq!((summary.rendered, summary.skipped), (2, 1));
    assert_eq!(std::fs::read(&png).unwrap(), whole_png);

    // Rendering into the folder with other settings would mix two datasets: refused.
    let other = SynthConfig {
        baseline: 0.25,
        ..cfg.clone()
    };
    let err = render_dataset(&other, dir.path(), 3, &|_| {}).unwrap_err();
    assert!(matches!(err, SynthError::Mismatch { .. }), "{err}");
    assert!(err.to_string().contains("baseline"), "{err}");
}

#[test]
fn bad_settings_are_refused_before_any_file_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let bad = SynthConfig {
        height: 40,
        ..small(1)
    };
    let err = render_dataset(&bad, dir.path(), 1, &|_| {}).unwrap_err();
    assert!(err.to_string().contains("multiple of 16"), "{err}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn photographic_splits_record_their_textures_and_refuse_other_ones() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = SynthConfig {
        photo: Some(common::photographic()),
        ..small(5)
    };
    render_dataset(&cfg, dir.path(), 2, &|_| {}).unwrap();
    let split = dir.path().join("train");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(split.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["style"], "photographic");
    assert_eq!(
        (meta["textures"].as_u64(), meta["pictures"].as_u64()),
        (Some(6), Some(3))
    );
    assert_eq!(meta["furniture_models"].as_u64(), Some(2));
    assert_eq!(meta["photographic_version"].as_u64(), Some(2));
    let digest = meta["texture_digest"].as_str().unwrap().to_string();
    // Every pair has its mask: 255 wherever the disparity is valid (and on the sky, where it is 0).
    for n in 0..2 {
        let p = PairPaths::new(&split, n).with_mask(&split, n);
        assert!(p.complete(cfg.height, cfg.width()));
        let mask = image::open(p.valid_up.as_ref().unwrap())
            .unwrap()
            .to_luma8();
        let disp = read_npy(&p.disp_up);
        for (m, d) in mask.pixels().zip(disp.iter()) {
            assert!(m.0[0] == 255 || m.0[0] == 0);
            assert!(*d == 0.0 || m.0[0] == 255);
        }
    }
    // The same textures resume; other textures, or none, would mix two datasets.
    render_dataset(&cfg, dir.path(), 2, &|_| {}).unwrap();
    let other = SynthConfig {
        photo: Some(sd360_synth::Photographic::new(
            common::library(6, 9, 99),
            Some(common::library(3, 2, 22)),
        )),
        ..cfg.clone()
    };
    let err = render_dataset(&other, dir.path(), 2, &|_| {}).unwrap_err();
    assert!(err.to_string().contains("texture"), "{err}");
    // Without the furniture it would be another dataset too.
    let bare = SynthConfig {
        photo: Some(sd360_synth::Photographic::new(
            common::library(6, 1, 11),
            Some(common::library(3, 2, 22)),
        )),
        ..cfg.clone()
    };
    let err = render_dataset(&bare, dir.path(), 2, &|_| {}).unwrap_err();
    assert!(err.to_string().contains("furniture"), "{err}");
    let err = render_dataset(&small(5), dir.path(), 2, &|_| {}).unwrap_err();
    assert!(err.to_string().contains("style"), "{err}");
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(split.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["texture_digest"].as_str(), Some(digest.as_str()));
}
