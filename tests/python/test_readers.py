"""Third-party readers load every file sd360 writes, with the right values.

Reference values come from numpy implementations of the SPEC's formulas, not from sd360 itself.
"""
import os

os.environ["OPENCV_IO_ENABLE_OPENEXR"] = "1"  # must be set before cv2 is imported

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import OpenEXR  # noqa: E402
import pytest  # noqa: E402
from PIL import Image  # noqa: E402
from plyfile import PlyData  # noqa: E402

H, W = 16, 32
BASELINE = 0.25


def theta(h):
    return np.pi - (np.arange(h) + 0.5) * np.pi / h


def eq1(disp_deg, baseline):
    """Paper Eq. 1 per pixel; invalid (d <= 0 or impossible depth) -> 0."""
    t = theta(disp_deg.shape[0])[:, None]
    d = np.radians(disp_deg.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = baseline * (np.sin(t) / np.tan(d) + np.cos(t))
    z[~(disp_deg > 0) | ~np.isfinite(z) | (z <= 0)] = 0
    return z


def rays(h, w):
    lat = np.radians(90 - (np.arange(h) + 0.5) * 180 / h)[:, None]
    lon = np.radians((np.arange(w) + 0.5) * 360 / w - 180)[None, :]
    return np.stack(
        [np.cos(lat) * np.cos(lon), -np.cos(lat) * np.sin(lon), np.sin(lat) * np.ones_like(lon)], -1
    )


@pytest.fixture
def disparity(tmp_path):
    rng = np.random.default_rng(7)
    disp = rng.uniform(0.2, 30, size=(H, W)).astype(np.float32)
    disp[0, :5] = 0  # invalid pixels must stay invalid
    disp[5, 5] = np.nan
    path = tmp_path / "disp.npy"
    np.save(path, disp)
    return disp, path


def depth_to(sd360, disp_path, out):
    sd360("depth", disp_path, "-o", out, "--baseline", BASELINE)
    return out


def test_exr_with_openexr_and_opencv(sd360, disparity, tmp_path):
    disp, path = disparity
    out = depth_to(sd360, path, tmp_path / "depth.exr")
    expected = eq1(np.nan_to_num(disp), BASELINE)
    with OpenEXR.File(str(out)) as f:
        channels = f.channels()
        assert list(channels) == ["Y"]
        y = channels["Y"].pixels
    assert y.dtype == np.float32 and y.shape == (H, W)
    np.testing.assert_allclose(y, expected, rtol=2e-6, atol=0)
    assert y[0, 0] == 0 and y[5, 5] == 0
    cv = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    assert cv is not None and cv.shape == (H, W)
    np.testing.assert_array_equal(cv, y)


def test_png16_with_pillow(sd360, disparity, tmp_path):
    disp, path = disparity
    out = depth_to(sd360, path, tmp_path / "depth.png")
    img = Image.open(out)
    assert img.mode in ("I;16", "I")
    mm = np.array(img).astype(np.float64)
    expected = np.minimum(np.round(eq1(np.nan_to_num(disp), BASELINE) * 1000), 65535)
    valid = expected > 0
    expected[valid] = np.maximum(expected[valid], 1)
    np.testing.assert_array_equal(mm, expected)


def test_npy_with_numpy(sd360, disparity, tmp_path):
    disp, path = disparity
    out = depth_to(sd360, path, tmp_path / "depth.npy")
    z = np.load(out)
    assert z.dtype == np.float32 and z.shape == (H, W)
    np.testing.assert_allclose(z, eq1(np.nan_to_num(disp), BASELINE), rtol=2e-6, atol=0)
    assert np.isfinite(z).all()


def test_preview_is_8bit_rgb(sd360, disparity, tmp_path):
    _, path = disparity
    sd360("depth", path, "-o", tmp_path / "d.npy", "--preview", tmp_path / "p.png")
    img = Image.open(tmp_path / "p.png")
    assert img.mode == "RGB" and img.size == (W, H)
    assert (np.array(img)[0, 0] == 0).all()  # invalid pixel is black


@pytest.mark.parametrize("ascii_ply", [False, True])
def test_ply_with_plyfile(sd360, disparity, tmp_path, ascii_ply):
    disp, path = disparity
    depth_path = depth_to(sd360, path, tmp_path / "depth.npy")
    rng = np.random.default_rng(3)
    color = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    Image.fromarray(color).save(tmp_path / "top.png")
    args = ["pointcloud", depth_path, "--color", tmp_path / "top.png", "-o", tmp_path / "c.ply",
            "--max-range", 20, "--pole-crop", 0.125]
    sd360(*args, *(["--ascii"] if ascii_ply else []))
    ply = PlyData.read(str(tmp_path / "c.ply"))
    assert ply.text == ascii_ply
    v = ply["vertex"].data
    depth = np.load(depth_path).astype(np.float64)
    keep = (depth > 0) & (depth <= 20)
    keep[:2] = keep[-2:] = False  # 0.125 * 16 rows cropped at each pole
    points = rays(H, W)[keep] * depth[keep][:, None]
    assert len(v) == keep.sum()
    got = np.stack([v["x"], v["y"], v["z"]], -1)
    np.testing.assert_allclose(got, points, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.stack([v["red"], v["green"], v["blue"]], -1), color[keep])
