"""Soft-argmin disparity regression over 204 bins of 1/3 degree."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import BIN_DEG, NUM_BINS


class DisparityRegression(nn.Module):
    """cost [N, 1, D, h, w] -> disparity [N, H, W] in degrees, E[k/3] under softmax over bins."""

    def __init__(self, num_bins: int = NUM_BINS, bin_deg: float = BIN_DEG):
        super().__init__()
        self.num_bins = num_bins
        # Not persistent: a constant of the method, not a weight to be loaded.
        self.register_buffer(
            "bins", (torch.arange(num_bins, dtype=torch.float32) * bin_deg).view(1, num_bins, 1, 1),
            persistent=False,
        )

    def forward(self, cost: torch.Tensor, height: int, width: int) -> torch.Tensor:
        # Upsampling, softmax and the expectation stay fp32 under autocast: in bf16 the softmax
        # over 204 bins and the sum of 204 products lose most of a degree.
        with torch.autocast(device_type=cost.device.type, enabled=False):
            up = F.interpolate(cost.float(), size=(self.num_bins, height, width),
                               mode="trilinear", align_corners=False)
            # Index instead of squeeze(1): the exporter turns squeeze into an ONNX `If`.
            prob = torch.softmax(up[:, 0], dim=1)
            return (prob * self.bins).sum(dim=1)
