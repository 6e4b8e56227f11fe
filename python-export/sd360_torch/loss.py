"""Training loss: weighted smooth L1 on the three predictions over valid ground truth."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F

from .config import MAX_DISP

LOSS_WEIGHTS = (0.5, 0.7, 1.0)


def valid_mask(gt: torch.Tensor, max_disp: float = MAX_DISP, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Pixels a loss or metric may use.

    Without a mask, 0 marks missing ground truth (the paper's sets). With the dataset's own
    mask (valid_up), disparity 0 can be valid: sky at infinity. Disparities at or beyond the
    last bin cannot be regressed either way, and negative or NaN ones are never valid.
    """
    if valid is None:
        return (gt > 0) & (gt < max_disp)
    return valid.bool() & (gt >= 0) & (gt < max_disp)


def disparity_loss(preds: Sequence[torch.Tensor], gt: torch.Tensor, max_disp: float = MAX_DISP,
                   weights: Sequence[float] = LOSS_WEIGHTS, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Σ w_i · mean smooth-L1 (beta 1, degrees) of pred_i over the pixels of `valid_mask`."""
    if len(preds) != len(weights):
        raise ValueError(f"{len(preds)} predictions but {len(weights)} loss weights")
    mask = valid_mask(gt, max_disp, valid)
    if not mask.any():
        # Keep the graph connected so that every DDP rank runs the same backward.
        return sum(p.sum() * 0.0 for p in preds)
    target = gt[mask]
    return sum(w * F.smooth_l1_loss(p[mask].float(), target, beta=1.0)
               for w, p in zip(weights, preds))
