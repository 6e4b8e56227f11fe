import math

import numpy as np
import pytest

from sd360_torch.metrics import (MetricAverager, crop_rows, depth_to_disparity, disparity_to_depth,
                                 image_metrics)


def test_crop_is_26_rows_at_512():
    assert crop_rows(512) == 26  # rows 26..485, the reference's [26:486]
    assert crop_rows(256) == 13
    assert crop_rows(4) == 0


def test_hand_computed_example():
    # H = 4 (no rows cropped), W = 2. Rows' polar angles θ = π - (r + .5)π/4.
    gt = np.array([[0.0, 10.0], [20.0, 70.0], [30.0, 40.0], [5.0, 0.0]])
    pred = np.array([[9.0, 11.0], [18.0, 1.0], [30.5, 40.0], [6.0, 3.0]])
    m = image_metrics(pred, gt, baseline=0.2)
    errs = [1.0, -2.0, 0.5, 0.0, 1.0]  # at (0,1) (1,0) (2,0) (2,1) (3,0); 0 and >= 68 ignored
    assert m["disp_mae"] == pytest.approx(4.5 / 5)
    assert m["disp_rmse"] == pytest.approx(math.sqrt(6.25 / 5))

    def depth(d, r):
        th = math.pi - (r + 0.5) * math.pi / 4
        return 0.2 * (math.sin(th) / math.tan(math.radians(d)) + math.cos(th))

    # Depth is valid where the ground-truth depth is positive: d = 0 is not, and neither is 70° at
    # row 1 (θ = 112.5°: sin θ / tan d + cos θ < 0, a point "behind" the top camera's ray).
    assert depth(70.0, 1) < 0
    pix = [(0, 1), (1, 0), (2, 0), (2, 1), (3, 0)]
    derr = [depth(pred[r, c], r) - depth(gt[r, c], r) for r, c in pix]
    assert m["depth_mae"] == pytest.approx(np.mean(np.abs(derr)))
    assert m["depth_rmse"] == pytest.approx(math.sqrt(np.mean(np.square(derr))))


def test_depth_rows_are_cropped_but_disparity_rows_are_not():
    h = 40
    gt = np.full((h, 8), 10.0)
    pred = gt.copy()
    pred[:2] = 20.0  # crop_rows(40) == 2: only the cropped band is wrong
    m = image_metrics(pred, gt)
    assert m["depth_mae"] == 0.0 and m["depth_rmse"] == 0.0
    assert m["disp_mae"] == pytest.approx(10.0 * 2 / h)
    pred[2] = 20.0
    assert image_metrics(pred, gt)["depth_mae"] > 0


def test_depth_formula_round_trips_and_zero_is_invalid():
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 60, (16, 8))
    d[3, 3] = 0.0
    depth = disparity_to_depth(d, 0.2)
    assert depth[3, 3] == 0.0
    back = depth_to_disparity(np.where(depth > 0, depth, 0), 0.2)
    ok = depth > 0
    np.testing.assert_allclose(back[ok], d[ok], rtol=1e-9)
    # Near the south pole (last rows) sin θ -> 0, cos θ -> 1: depth -> B·cos θ + small.
    assert depth[-1, 0] == pytest.approx(0.2 * (math.sin(math.pi / 32) / math.tan(math.radians(d[-1, 0]))
                                                + math.cos(math.pi / 32)))


def test_averager_means_per_image_figures_and_skips_nan():
    a = MetricAverager()
    a.add({"disp_mae": 1.0, "disp_rmse": 2.0, "depth_mae": 3.0, "depth_rmse": 4.0})
    a.add({"disp_mae": 3.0, "disp_rmse": 4.0, "depth_mae": math.nan, "depth_rmse": math.nan})
    r = a.result()
    assert r["disp_mae"] == 2.0 and r["disp_rmse"] == 3.0 and r["depth_mae"] == 3.0 and r["images"] == 2


def test_a_validity_mask_counts_sky_in_disparity_but_not_in_depth():
    gt = np.array([[0.0, 10.0], [20.0, 0.0], [30.0, 70.0], [5.0, 8.0]])
    pred = np.array([[1.0, 11.0], [18.0, 3.0], [30.5, 1.0], [6.0, 0.0]])
    valid = np.array([[True, True], [True, False], [True, True], [False, True]])
    m = image_metrics(pred, gt, baseline=0.2, valid=valid)
    # (0,0) sky counts (error 1), (1,1) and (3,0) are masked out, (2,1) is >= 68.
    errs = [1.0, 1.0, -2.0, 0.5, -8.0]
    assert m["disp_mae"] == pytest.approx(sum(abs(e) for e in errs) / 5)
    unmasked = image_metrics(pred, gt, baseline=0.2)
    masked_depth = image_metrics(pred, np.where(valid, gt, 0.0), baseline=0.2)
    # Depth: the mask only removes pixels; sky (no depth in metres) stays out.
    assert m["depth_mae"] == pytest.approx(masked_depth["depth_mae"]) and m["depth_mae"] != unmasked["depth_mae"]
    # Without a mask file the dataset's mask is gt > 0: the same figures as no mask at all.
    assert image_metrics(pred, gt, baseline=0.2, valid=gt > 0) == unmasked
