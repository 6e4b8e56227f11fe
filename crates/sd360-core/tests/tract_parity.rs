//! tract vs PyTorch on the golden fixtures of `tests/fixtures`.
#![cfg(feature = "tract")]

mod common;

use common::{cost_diff, disparity_diff, fixture, fixture_input, npy_vec};
use sd360_core::backend::tract::{precision, Isa, Precision, Tiles, TractBackend, TractOptions};
use sd360_core::backend::Backend;
use sd360_core::model::Model;

#[test]
fn tract_matches_pytorch_on_the_fixture_model() {
    let model = Model::from_path(&fixture("tiny.onnx")).expect("fixture model loads");
    let input = fixture_input();
    assert_eq!((input.height, input.width), (model.info.input_height, model.info.input_width));
    let mut backend = TractBackend::new(&model, 2).expect("tract plans the model");
    let out = backend.run(&input).expect("tract runs the model");

    let (cmax, c999) = cost_diff(&out.cost, &npy_vec("cost.npy"));
    eprintln!("cost: rel diff max {cmax:.2e}, 99.9% {c999:.2e}");
    assert!(cmax < 1e-4, "cost differs by {cmax:.2e} of its range");

    let (dmax, d999, d50) = disparity_diff(&out.disparity, &npy_vec("disparity.npy"));
    eprintln!("disparity (deg): diff max {dmax:.2e}, 99.9% {d999:.2e}, median {d50:.2e}");
    assert!(d999 < 1e-3, "99.9 % of disparities within 1e-3 deg, got {d999:.2e}");
    assert!(dmax < 1e-2, "max disparity difference {dmax:.2e} deg");
}

#[test]
fn graph_rewrites_fire_on_the_export_and_are_exact() {
    let model = Model::from_path(&fixture("tiny.onnx")).unwrap();
    let input = fixture_input();
    let run = |rewrite, kernel, winograd| {
        let mut b = TractBackend::with_options(&model, &TractOptions { threads: 2, rewrite, kernel, winograd, ..Default::default() }).unwrap();
        let out = b.run(&input).unwrap();
        (b.rewrites().to_vec(), b.describe(), out)
    };
    let (plain_notes, plain_name, plain) = run(false, None, None);
    assert!(plain_notes.is_empty() && plain_name.contains("plain graph"), "{plain_name}");
    // tract's convolutions, and ours on every vector instruction set this CPU has (CI: AVX-512
    // and AVX2)
    // and ours without Winograd, with F(2, 3) tiles only and with the chosen ones (F(4, 3))
    let mut kernels = vec![(None, None)];
    for isa in Isa::supported().into_iter().filter(|i| i.is_vector()) {
        kernels.extend([(Some(isa), None), (Some(isa), Some(Tiles::F2)), (Some(isa), Some(Tiles::Chosen))]);
    }
    for (kernel, winograd) in kernels {
        let own_kernel = kernel.is_some();
        let (notes, name, rewritten) = run(true, kernel, winograd);
        assert!(notes.iter().any(|n| n.starts_with("regression")), "{notes:?}");
        assert!(notes.iter().any(|n| n.starts_with("deconvolution: 6 ")), "{notes:?}");
        assert!(notes.iter().any(|n| n.starts_with("cost volume: ")), "{notes:?}");
        assert!(notes.iter().any(|n| n.starts_with("schedule: 2 ")), "{notes:?}");
        let direct = notes.iter().find(|n| n.starts_with("direct convolution: "));
        assert_eq!(direct.is_some(), own_kernel, "{notes:?}");
        if let Some(isa) = kernel {
            let note = direct.unwrap();
            assert!(note.contains(&format!("sd360's {isa} kernel")), "{notes:?}");
            // the tiny model's 3x3(x3) convolutions of 8 or more output channels: 33 undilated
            // and 4 at dilation 2 (as phases; the ASPP's at 6-24 stay direct)
            let count = match winograd {
                Some(Tiles::F2) => " 37 of them as Winograd F(2, 3)",
                Some(Tiles::Chosen) => " 37 of them as Winograd F(4, 3) on planes and rows",
                None => " 0 of them as Winograd",
            };
            assert!(note.contains(count), "{note}");
        }
        let expected = if own_kernel { "5 exact graph rewrites" } else { "4 exact graph rewrites" };
        assert!(name.contains(expected), "{name}");
        let kernels = kernel.map_or_else(|| "tract's convolutions".to_string(), |isa| format!("sd360's {isa} kernels"));
        assert!(name.ends_with(&kernels) != winograd.is_some(), "{name}");
        assert_eq!(name.ends_with("Winograd F(2, 3) where it applies"), winograd == Some(Tiles::F2), "{name}");
        assert_eq!(name.ends_with("Winograd F(4, 3) on planes and rows where it applies"), winograd == Some(Tiles::Chosen), "{name}");
        // Exact rewrites: only the order of the sums changes (the cost-volume split sums kernel
        // taps before multiplying: cost 2.7e-6, disparity 99.9 % 1.4e-4 deg on tract's
        // convolutions, 4.7e-6 and 3.1e-4 deg on ours; a wrong tap set gives 0.36 and 23 deg).
        let (cmax, c999) = cost_diff(&rewritten.cost, &plain.cost);
        let (dmax, d999, d50) = disparity_diff(&rewritten.disparity, &plain.disparity);
        eprintln!("rewritten (kernel: {kernel:?}, winograd {winograd:?}) vs plain graph: cost rel diff max {cmax:.2e}, 99.9% {c999:.2e}; disparity (deg) diff max {dmax:.2e}, 99.9% {d999:.2e}, median {d50:.2e}");
        assert!(cmax < 1e-5, "cost differs by {cmax:.2e} of its range");
        assert!(d999 < 5e-4 && dmax < 2e-3, "disparity differs: max {dmax:.2e}, 99.9% {d999:.2e} deg");
        // And against PyTorch, as the plain graph is.
        let (pmax, p999, _) = disparity_diff(&rewritten.disparity, &npy_vec("disparity.npy"));
        assert!(p999 < 1e-3 && pmax < 1e-2, "vs PyTorch: max {pmax:.2e}, 99.9% {p999:.2e}");
    }
}

/// bf16 Winograd products (issue 19) against the fp32 ones and PyTorch, where the CPU has
/// AVX512-BF16; elsewhere the backend refuses them and says why.
#[test]
fn bf16_products_stay_near_fp32_on_the_fixture() {
    let model = Model::from_path(&fixture("tiny.onnx")).unwrap();
    let input = fixture_input();
    let options = |precision| TractOptions { threads: 2, precision, ..Default::default() };
    if !precision::bf16_units() || TractOptions::default().kernel != Some(Isa::Avx512) {
        let e = TractBackend::with_options(&model, &options(Precision::Bf16)).err().expect("bf16 refused without AVX512-BF16").to_string();
        assert!(e.contains("AVX512-BF16"), "{e}");
        return;
    }
    let mut bf16 = TractBackend::with_options(&model, &options(Precision::Bf16)).unwrap();
    let how = "Winograd F(4, 3) on the 3-D layers' planes and rows, F(2, 3) with bf16 products on the 2-D ones";
    assert!(bf16.describe().ends_with(&format!("{how} where it applies")), "{}", bf16.describe());
    assert!(bf16.rewrites().iter().any(|n| n.contains(&format!("as {how}"))), "{:?}", bf16.rewrites());
    let got = bf16.run(&input).unwrap();
    let fp32 = TractBackend::with_options(&model, &options(Precision::Fp32)).unwrap().run(&input).unwrap();
    for (what, want_cost, want_disparity) in [("fp32 Winograd", fp32.cost.clone(), fp32.disparity.clone()), ("PyTorch", npy_vec("cost.npy"), npy_vec("disparity.npy"))] {
        let (cmax, c999) = cost_diff(&got.cost, &want_cost);
        let (dmax, d999, d50) = disparity_diff(&got.disparity, &want_disparity);
        eprintln!("bf16 products vs {what}: cost rel diff max {cmax:.2e}, 99.9% {c999:.2e}; disparity (deg) max {dmax:.2e}, 99.9% {d999:.2e}, median {d50:.2e}");
        // bf16 keeps 8 significant bits of the products' operands, rounded again in each of
        // the tiny model's ~40 Winograd layers, and its untrained cost curves are flat: measured
        // cost 5.0e-2 (99.9 % 3.6e-2) of its range, disparity median 0.36 deg, against fp32's
        // 1e-5 and 5e-4 deg. (The default model on real pairs: median 0.0017 deg, see the
        // README.) Channels paired wrongly put the cost off by its whole range.
        assert!(cmax < 0.1 && c999 < 0.06, "bf16 products vs {what}: cost");
        assert!(d50 < 1.0, "bf16 products vs {what}: disparity");
    }
}

#[test]
fn refuses_a_file_that_is_not_a_model() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("top.onnx");
    std::fs::write(&path, b"definitely not protobuf \x00\xff").unwrap();
    let e = Model::from_path(&path).unwrap_err().to_string();
    assert!(e.contains("top.onnx"), "{e}");
}
