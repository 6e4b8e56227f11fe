"""The learnable cost volume (LCV) of 360SD-Net.

Disparity between the top and bottom equirectangular images is a vertical angular shift, so
instead of shifting the bottom features by whole pixels (PSMNet) the volume is built by applying a
learnable 7x1 vertical filter repeatedly. Replicate padding at every application is part of the
definition: composing the 51 filters into one long kernel differs at the image borders.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import LCV_TAPS


def initial_lcv_kernel(height: int) -> torch.Tensor:
    """Kernel that moves content down by H/540 feature rows (4/3° at a quarter of H rows)."""
    w = torch.zeros(LCV_TAPS)
    frac = height / 540.0
    w[2] = frac  # the tap at y-1: weight on the row above pulls content down
    w[3] = 1.0 - frac
    return w


class LearnableCostVolume(nn.Module):
    def __init__(self, num_levels: int, height: int):
        super().__init__()
        self.num_levels = num_levels
        # Stored as a [1, 1, 7, 1] conv kernel, the shape the reference checkpoints hold.
        self.weight = nn.Parameter(initial_lcv_kernel(height).view(1, 1, LCV_TAPS, 1))

    def reset_parameters(self, height: int) -> None:
        with torch.no_grad():
            self.weight.copy_(initial_lcv_kernel(height).view_as(self.weight))

    def shift(self, x: torch.Tensor) -> torch.Tensor:
        """One application of the filter, the same kernel on every channel (depthwise)."""
        channels = x.shape[1]
        # A repeated (materialised) weight, not `expand`: the ONNX exporter cannot give an
        # expanded view a static kernel shape.
        kernel = torch.cat([self.weight] * channels, dim=0)
        pad = LCV_TAPS // 2
        return F.conv2d(F.pad(x, (0, 0, pad, pad), mode="replicate"), kernel, groups=channels)

    def forward(self, top: torch.Tensor, bottom: torch.Tensor) -> torch.Tensor:
        """[N, C, h, w] x 2 -> [N, 2C, D, h, w]; level i holds S^i(bottom) next to top."""
        levels = []
        shifted = bottom
        for i in range(self.num_levels):
            if i > 0:
                shifted = self.shift(shifted)
            levels.append(torch.cat([top, shifted], dim=1))
        return torch.stack(levels, dim=2)
