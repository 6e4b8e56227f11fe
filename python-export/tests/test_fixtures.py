"""The committed golden fixtures are consistent, and `fixtures` regenerates them."""

from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
from PIL import Image

from sd360_torch.export import read_metadata
from sd360_torch.fixtures import make_fixtures
from sd360_torch.preprocess import polar_map, preprocess_image

FIXTURES = Path(__file__).resolve().parents[2] / "tests" / "fixtures"


def load(name):
    return np.load(FIXTURES / f"{name}.npy")


def test_fixtures_are_small():
    assert sum(p.stat().st_size for p in FIXTURES.iterdir()) < 4 * 2 ** 20


def test_inputs_are_the_preprocessed_pngs():
    for name in ("top", "bottom"):
        img = np.asarray(Image.open(FIXTURES / f"{name}.png").convert("RGB"))
        np.testing.assert_array_equal(load(name), preprocess_image(img, "ours")[None].numpy())
    np.testing.assert_array_equal(load("polar"), polar_map(64, 128)[None])


def test_onnx_reproduces_the_expected_outputs():
    md = read_metadata(FIXTURES / "tiny.onnx")
    assert (md["sd360.preprocess"], md["sd360.wrap_pad"], md["sd360.input_width"]) == ("ours", "0", "128")
    assert not {n.op_type for n in onnx.load(str(FIXTURES / "tiny.onnx")).graph.node} & {"If", "Loop"}
    sess = ort.InferenceSession(str(FIXTURES / "tiny.onnx"), providers=["CPUExecutionProvider"])
    disp, cost = sess.run(["disparity", "cost"], {k: load(k) for k in ("top", "bottom", "polar")})
    assert cost.shape == load("cost").shape == (1, 1, 51, 16, 32)
    assert np.abs(cost - load("cost")).max() < 5e-4
    assert np.quantile(np.abs(disp - load("disparity")), 0.999) < 5e-3
    assert load("disparity").std() > 5.0  # not saturated: the disparities are spread out


def test_regeneration_gives_the_same_fixtures(tmp_path):
    make_fixtures(tmp_path, seed=0)
    for name in ("top", "bottom", "polar", "gt_disparity"):
        np.testing.assert_array_equal(np.load(tmp_path / f"{name}.npy"), load(name))
    # Outputs may move in the last bits with the thread count.
    np.testing.assert_allclose(np.load(tmp_path / "cost.npy"), load("cost"), atol=5e-4)
    assert np.quantile(np.abs(np.load(tmp_path / "disparity.npy") - load("disparity")), 0.999) < 5e-3
