"""Evaluation metrics of the paper's Table I (SPEC section 5).

Per image: disparity MAE/RMSE (degrees) over 0 < gt < 68 (over 0 <= gt < 68 inside the dataset's
own valid mask where it has one); depth MAE/RMSE (metres) from Eq. 1 over pixels whose
ground-truth depth is positive (and inside that mask), with round(0.05·H) rows dropped at the top and at the
bottom (26 rows at H = 512: rows 26..485, the reference's `[26:486]`). Dataset figures are means
of the per-image figures. Negative ground-truth depths (near the north pole, Eq. 1 is geometry and
not a bug) are excluded as the reference's `depth_gt > 0` mask does.
"""

from __future__ import annotations

import math

import numpy as np

from .config import DEFAULT_BASELINE_M, MAX_DISP
from .preprocess import polar_angle_rad

METRIC_NAMES = ("disp_mae", "disp_rmse", "depth_mae", "depth_rmse")


def crop_rows(height: int, fraction: float = 0.05) -> int:
    return int(round(fraction * height))


def disparity_to_depth(disp_deg: np.ndarray, baseline: float = DEFAULT_BASELINE_M) -> np.ndarray:
    """Eq. 1: depth = B·(sin θ / tan d + cos θ) along the top camera's ray; d = 0 -> depth 0."""
    disp = np.asarray(disp_deg, dtype=np.float64)
    theta = polar_angle_rad(disp.shape[-2])[:, None]
    depth = np.zeros_like(disp)
    ok = disp > 0
    d = np.radians(disp)
    with np.errstate(divide="ignore", invalid="ignore"):
        full = baseline * (np.sin(theta) / np.tan(d) + np.cos(theta))
    depth[ok] = full[ok]
    return depth


def depth_to_disparity(depth: np.ndarray, baseline: float = DEFAULT_BASELINE_M) -> np.ndarray:
    """Inverse of Eq. 1: d = atan2(B·sin θ, depth − B·cos θ), degrees; depth 0 -> 0."""
    depth = np.asarray(depth, dtype=np.float64)
    theta = polar_angle_rad(depth.shape[-2])[:, None]
    d = np.degrees(np.arctan2(baseline * np.sin(theta), depth - baseline * np.cos(theta)))
    return np.where(depth > 0, d, 0.0)


def image_metrics(pred: np.ndarray, gt: np.ndarray, baseline: float = DEFAULT_BASELINE_M,
                  max_disp: float = MAX_DISP, crop_fraction: float = 0.05,
                  valid: np.ndarray | None = None) -> dict[str, float]:
    """Metrics of one [H, W] prediction; NaN where an image has no valid pixel for a metric.

    `valid` is the dataset's own mask (valid_up): disparity then counts 0 <= gt < max_disp
    inside it instead of 0 < gt < max_disp, and depth only the masked pixels (a valid
    disparity of 0, sky at infinity, has no depth in metres and stays out of the depth metrics).
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise ValueError(f"expected two [H, W] arrays of one shape, got {pred.shape} and {gt.shape}")
    if valid is not None and np.shape(valid) != gt.shape:
        raise ValueError(f"valid mask {np.shape(valid)} does not match the disparity {gt.shape}")
    out = {}
    if valid is None:
        disp_valid = (gt > 0) & (gt < max_disp)
    else:
        valid = np.asarray(valid, dtype=bool)
        disp_valid = valid & (gt >= 0) & (gt < max_disp)
    err = pred[disp_valid] - gt[disp_valid]
    out["disp_mae"] = float(np.abs(err).mean()) if err.size else math.nan
    out["disp_rmse"] = float(np.sqrt((err ** 2).mean())) if err.size else math.nan

    c = crop_rows(gt.shape[0], crop_fraction)
    rows = slice(c, gt.shape[0] - c)
    # Depth needs θ of the full image, so convert first and crop after.
    gt_depth = disparity_to_depth(gt, baseline)[rows]
    pred_depth = disparity_to_depth(pred, baseline)[rows]
    dvalid = gt_depth > 0
    if valid is not None:
        dvalid &= valid[rows]
    derr = pred_depth[dvalid] - gt_depth[dvalid]
    out["depth_mae"] = float(np.abs(derr).mean()) if derr.size else math.nan
    out["depth_rmse"] = float(np.sqrt((derr ** 2).mean())) if derr.size else math.nan
    return out


class MetricAverager:
    """Mean of per-image metrics over a dataset, skipping an image's NaN entries."""

    def __init__(self):
        self.sums = {k: 0.0 for k in METRIC_NAMES}
        self.counts = {k: 0 for k in METRIC_NAMES}

    def add(self, metrics: dict[str, float]) -> None:
        for k in METRIC_NAMES:
            if not math.isnan(metrics[k]):
                self.sums[k] += metrics[k]
                self.counts[k] += 1

    def result(self) -> dict[str, float]:
        out = {k: (self.sums[k] / self.counts[k] if self.counts[k] else math.nan) for k in METRIC_NAMES}
        out["images"] = max(self.counts.values())
        return out
