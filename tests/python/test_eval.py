"""`sd360 eval` reproduces the Python trainer's validation numbers for the same weights.

The weights are those of `tests/fixtures/tiny.onnx`: `sd360_torch.fixtures.tiny_model(0)` rebuilds
them bit for bit (checked here against the fixture's PyTorch output). The dataset is rendered by
`sd360 synth`; a fourth sample with no valid ground truth checks NaN handling. The Python side is
the trainer's own code: `StereoPairs` at the model's height, `evaluate.predict` with the model's
wrap padding in fp32, `metrics.image_metrics` and `evaluate.evaluate` (MetricAverager).

Tolerance: tract and PyTorch agree on disparity to about 1e-3 degrees at the 99.9 % quantile on
these tamed weights, so every metric must agree to REL = 1e-3 relative (measured: 1e-7 to 1e-6,
printed with -s). Where the sizes differ, the two resize the images differently (PIL bilinear on
8-bit images against sd360's float triangle filter), so that case gets RESIZED_REL
(measured: about 1e-2).

With `valid_up` masks (written here in the three PNG modes the trainer accepts, grey levels on
both sides of its threshold, NaN / infinite / negative ground truth under the mask) both count
the same pixels, at the file's size and resized.
"""
import json
import math
import pathlib
import shutil
import sys

import numpy as np
import pytest
from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "python-export"))

torch = pytest.importorskip("torch")
from sd360_torch.config import MAX_DISP  # noqa: E402
from sd360_torch.data import StereoPairs  # noqa: E402
from sd360_torch.evaluate import evaluate, predict  # noqa: E402
from sd360_torch.export import build_metadata, export_onnx, read_metadata  # noqa: E402
from sd360_torch.fixtures import FIXTURE_HW, tiny_model  # noqa: E402
from sd360_torch.metrics import METRIC_NAMES, image_metrics  # noqa: E402

torch.set_num_threads(1)  # two shared cores
TINY = ROOT / "tests" / "fixtures" / "tiny.onnx"
REL = 1e-3
RESIZED_REL = 3e-2


@pytest.fixture(scope="module")
def model():
    m = tiny_model(0)
    f = ROOT / "tests" / "fixtures"
    with torch.no_grad():
        d = m(*(torch.from_numpy(np.load(f / f"{k}.npy")) for k in ("top", "bottom", "polar")))
    # The same weights as tiny.onnx: its PyTorch output. Not bit for bit across machines: PyTorch's
    # CPU kernels differ by processor (the fixture was made on an Intel CPU with AMX; an AMD EPYC
    # gives differences of up to 2.2e-4°).
    np.testing.assert_allclose(d.numpy(), np.load(f / "disparity.npy"), rtol=0, atol=1e-3)
    return m


def render(sd360, root, height, count):
    sd360("synth", "--out", root, "--count", count, "--height", height, "--split", "test", "--samples", 1)
    return root


@pytest.fixture(scope="module")
def dataset(sd360, tmp_path_factory):
    root = render(sd360, tmp_path_factory.mktemp("eval") / "data", 64, 3)
    split = root / "test"
    # A sample without any valid ground truth: NaN metrics, skipped by the averages.
    for d in ("image_up", "image_down"):
        shutil.copy(split / d / "0.png", split / d / "3.png")
    np.save(split / "disp_up" / "3.npy", np.zeros(FIXTURE_HW, np.float32))
    return root


def python_eval(model, onnx_path, root, limit=None):
    """Per-image and overall metrics exactly as the trainer validates (fp32)."""
    meta = read_metadata(onnx_path)
    pad, baseline = int(meta["sd360.wrap_pad"]), float(meta["sd360.baseline_m"])
    ds = StereoPairs(root, "test", meta["sd360.preprocess"], int(meta["sd360.trained_height"]), limit=limit)
    per = {}
    for i, name in enumerate(ds.names):
        s = ds[i]
        disp = predict(model, s["top"][None], s["bottom"][None], s["polar"][None], pad, bf16=False)
        gt = s["disparity"].numpy()
        valid = s["valid"].numpy() if ds.has_masks else None
        counted = (gt > 0) & (gt < MAX_DISP) if valid is None else valid & (gt >= 0) & (gt < MAX_DISP)
        per[name] = {**image_metrics(disp[0].numpy(), gt, baseline, MAX_DISP, valid=valid),
                     "disparity_pixels": int(counted.sum())}
    overall = evaluate(model, ds, torch.device("cpu"), pad, False, baseline, progress=False)
    return per, overall


def run_eval(sd360, onnx_path, root, out, *extra):
    report, csv = out / "r.json", out / "r.csv"
    proc = sd360("eval", "--data", root, "--model", onnx_path, "--report", report, "--csv", csv,
                 "--threads", 1, *extra)
    return json.loads(report.read_text()), csv.read_text(), proc.stdout


def worst_relative(rust: dict, py: dict) -> float:
    worst = 0.0
    for k in METRIC_NAMES:
        r = math.nan if rust[k] is None else rust[k]
        if math.isnan(py[k]):
            assert math.isnan(r), (k, rust[k], py[k])
            continue
        worst = max(worst, abs(r - py[k]) / max(abs(py[k]), 1e-12))
    return worst


def compare(report, per, overall, tol):
    assert [i["name"] for i in report["images"]] == list(per), "same samples, same order"
    worst = 0.0
    for img in report["images"]:
        py = per[img["name"]]
        assert img["disparity_pixels"] == py["disparity_pixels"], img["name"]
        worst = max(worst, worst_relative(img, py))
    worst = max(worst, worst_relative(report["overall"], overall))
    assert report["overall"]["images"] == overall["images"]
    assert worst < tol, f"worst relative metric difference {worst:.3g}"
    return worst


def test_eval_matches_the_trainers_validation(sd360, model, dataset, tmp_path):
    report, csv, stdout = run_eval(sd360, TINY, dataset, tmp_path)
    per, overall = python_eval(model, TINY, dataset)
    worst = compare(report, per, overall, REL)
    print(f"\nsd360 eval vs PyTorch (tiny.onnx, no wrap padding): worst relative difference {worst:.2g}")
    # The empty sample is NaN (null) in the report and left out of the means, as in Python.
    assert all(report["images"][3][k] is None for k in METRIC_NAMES)
    assert overall["images"] == 3 and report["overall"]["images_per_metric"]["disp_mae"] == 3
    ev = report["evaluation"]
    assert ev["resolution"] == list(FIXTURE_HW) and not ev["resized"] and ev["pad_columns"] == 0
    assert ev["depth_crop_rows"] == 3 and ev["precision"] == "fp32" and not ev["masks"]
    assert report["model"]["trained_size"] == list(FIXTURE_HW)
    assert "tract" in report["backend"]
    assert report["timing"]["pairs"] == 4 and report["timing"]["median_s_per_pair"] > 0
    lines = csv.splitlines()
    assert lines[0].startswith("name,height,width,disp_mae") and len(lines) == 5
    assert float(lines[1].split(",")[3]) == report["images"][0]["disp_mae"]
    assert "NaN" in lines[4]
    assert "mean of 3" in stdout


def test_wrap_padding_agrees(sd360, model, dataset, tmp_path):
    """A tiny export with 32 wrap columns per side: both sides pad circularly by the metadata."""
    h, w = FIXTURE_HW
    pad = 32
    meta = build_metadata(model.cfg, preprocess="ours", trained_hw=FIXTURE_HW, input_hw=(h, w + 2 * pad),
                          wrap_pad=pad, baseline=0.2, provenance={"dataset": "test_eval wrap export"})
    path = tmp_path / "tiny_wrap.onnx"
    export_onnx(model, path, input_hw=(h, w + 2 * pad), metadata=meta)
    report, _, _ = run_eval(sd360, path, dataset, tmp_path, "--limit", 2)
    assert report["evaluation"]["pad_columns"] == pad and report["evaluation"]["padding"] == "wrap"
    assert len(report["images"]) == 2
    per, overall = python_eval(model, path, dataset, limit=2)
    worst = compare(report, per, overall, REL)
    print(f"\nsd360 eval vs PyTorch (wrap padding 32): worst relative difference {worst:.2g}")
    # Without wrapping the numbers move: padding matters, so the agreement above is not luck.
    plain, _, _ = run_eval(sd360, path, dataset, tmp_path, "--limit", 2, "--no-wrap")
    assert plain["evaluation"]["padding"] == "edge"
    assert plain["overall"]["disp_mae"] != report["overall"]["disp_mae"]


def test_other_sizes_are_resized_like_the_trainer(sd360, model, tmp_path):
    root = render(sd360, tmp_path / "big", 128, 2)
    report, _, stdout = run_eval(sd360, TINY, root, tmp_path)
    ev = report["evaluation"]
    assert ev["resized"] and "256x128" in ev["resize_note"] and ev["resolution"] == list(FIXTURE_HW)
    assert report["images"][0]["height"] == 128 and "resized" in stdout
    per, overall = python_eval(model, TINY, root)
    # The ground truth is resampled identically (same valid pixel counts, checked in compare);
    # the images differ by the resampling filters' round-off, hence the looser tolerance.
    worst = compare(report, per, overall, RESIZED_REL)
    print(f"\nsd360 eval vs PyTorch (128-row data, 64-row model): worst relative difference {worst:.2g}")


def write_masks(root, seed=0):
    """valid_up masks for every sample of root/test: 90 % of the positive disparities valid, half
    the zeros (as sky), in modes "L" (grey 0/127 against 128/255), "1" and "P" (a 2-bit palette of
    lumas 29/127 against 150/128) in turn."""
    split = root / "test"
    (split / "valid_up").mkdir()
    rng = np.random.default_rng(seed)
    names = sorted((p.stem for p in (split / "disp_up").glob("*.npy")), key=lambda n: (len(n), n))
    for k, name in enumerate(names):
        gt = np.load(split / "disp_up" / f"{name}.npy")
        valid = np.where(gt > 0, rng.random(gt.shape) > 0.1, rng.random(gt.shape) < 0.5)
        valid |= ~np.isfinite(gt) | (gt < 0)  # marked valid, excluded by 0 <= gt < 68 all the same
        pick = lambda yes, no: np.where(valid, rng.choice(yes, gt.shape), rng.choice(no, gt.shape)).astype(np.uint8)
        mode = ("L", "1", "P")[k % 3]
        if mode == "L":
            img = Image.fromarray(pick([128, 255], [0, 127]), "L")
        elif mode == "1":
            img = Image.fromarray(valid)
        else:
            img = Image.fromarray(pick([1, 3], [0, 2]), "P")
            img.putpalette([0, 0, 255, 0, 255, 0, 127, 127, 127, 128, 128, 128])
        img.save(split / "valid_up" / f"{name}.png")
        assert Image.open(split / "valid_up" / f"{name}.png").mode == mode


@pytest.mark.parametrize("height", [64, 128])
def test_valid_up_masks_agree(sd360, model, dataset, tmp_path, height):
    if height == 64:
        root = tmp_path / "masked"
        shutil.copytree(dataset, root)
        disp = root / "test" / "disp_up" / "1.npy"
        gt = np.load(disp)
        gt[5, 10:14] = [np.nan, np.inf, -1.0, -np.inf]
        np.save(disp, gt)
    else:
        root = render(sd360, tmp_path / "big", 128, 2)
    write_masks(root)
    report, _, stdout = run_eval(sd360, TINY, root, tmp_path)
    assert report["evaluation"]["masks"] and "valid_up masks" in stdout
    per, overall = python_eval(model, TINY, root)
    worst = compare(report, per, overall, REL if height == 64 else RESIZED_REL)
    print(f"\nsd360 eval vs PyTorch (valid_up masks, {height}-row data): worst relative difference {worst:.2g}")
    if height == 64:
        # The sample without valid disparities has masked sky: disparity defined, depth not.
        assert report["images"][3]["disp_mae"] is not None and report["images"][3]["depth_mae"] is None
        assert report["overall"]["images_per_metric"] == {"disp_mae": 4, "disp_rmse": 4, "depth_mae": 3,
                                                           "depth_rmse": 3}
    # Without the folder the counts go back to 0 < gt < 68: the masks were what made them.
    (root / "test" / "valid_up").rename(root / "test" / "valid_up.off")
    plain, _, _ = run_eval(sd360, TINY, root, tmp_path)
    assert not plain["evaluation"]["masks"]
    assert all(a["disparity_pixels"] != b["disparity_pixels"] for a, b in zip(report["images"], plain["images"]))


@pytest.mark.parametrize("backend", ["cpu", "gpu"])
def test_a_model_without_the_polar_branch_runs_on_both_backends(sd360, dataset, tmp_path, backend):
    """The ablation's baseline (polar width 0) keeps the graph's three inputs; both backends run it."""
    import dataclasses

    from sd360_torch.fixtures import FIXTURE_MODE, preprocess_image, synthetic_pair, tame_batchnorm, tiny_config
    from sd360_torch.model import SD360Net
    from sd360_torch.preprocess import polar_map

    torch.manual_seed(5)
    m = SD360Net(dataclasses.replace(tiny_config(), polar=0))
    polar = torch.from_numpy(polar_map(*FIXTURE_HW))[None]
    calib = []
    for k in range(3):
        t, b, _ = synthetic_pair(FIXTURE_HW, k)
        calib.append((preprocess_image(t, FIXTURE_MODE)[None], preprocess_image(b, FIXTURE_MODE)[None], polar))
    tame_batchnorm(m, calib)
    meta = build_metadata(m.cfg, preprocess=FIXTURE_MODE, trained_hw=FIXTURE_HW, input_hw=FIXTURE_HW,
                          wrap_pad=0, baseline=0.2, provenance={"dataset": "test_eval no-polar export"})
    path = tmp_path / "no_polar.onnx"
    export_onnx(m, path, input_hw=FIXTURE_HW, metadata=meta)
    report, _, _ = run_eval(sd360, path, dataset, tmp_path, "--limit", 2, "--backend", backend)
    assert ("tract" in report["backend"]) == (backend == "cpu")
    per, overall = python_eval(m, path, dataset, limit=2)
    worst = compare(report, per, overall, REL)
    print(f"\nsd360 eval --backend {backend} vs PyTorch (no polar branch): worst relative difference {worst:.2g}")
