"""Soft-argmin disparity regression over 204 bins of 1/3 degree.

Eval mode (and so the exported graph) is SPEC section 2 literally: one 5-D trilinear resize, a
softmax over the bins and the expectation. Training mode computes the same function in a form
whose backward pass is several times cheaper on the CPU, where the reference form took about
half of a training step: trilinear interpolation is three 1-D interpolations, i.e. three small
matrix products (`upsample_trilinear3d`'s backward is a slow scatter), the bins are the last,
contiguous axis, and the softmax-expectation has a one-pass backward.
"""

from __future__ import annotations

from functools import lru_cache

import torch
import torch.nn.functional as F
from torch import nn

from .config import BIN_DEG, NUM_BINS


@lru_cache(maxsize=64)
def linear_upsampling_matrix(n_out: int, n_in: int) -> torch.Tensor:
    """[n_out, n_in] float64 weights of 1-D linear interpolation with half-pixel centres.

    Made by interpolating the identity, so the weights are PyTorch's own.
    """
    eye = torch.eye(n_in, dtype=torch.float64)[None]
    return F.interpolate(eye, size=n_out, mode="linear", align_corners=False)[0].T.contiguous()


def upsample_bins_last(cost: torch.Tensor, bins: int, height: int, width: int) -> torch.Tensor:
    """[N, 1, D, h, w] -> [N, height, width, bins]: trilinear half-pixel interpolation.

    Equal to `F.interpolate(cost, (bins, height, width), mode="trilinear")` moved to bins-last,
    up to float rounding (the sums run in another order).
    """
    n, _, d, h, w = cost.shape
    m_d, m_w, m_h = (linear_upsampling_matrix(o, i).to(cost.device, cost.dtype)
                     for o, i in ((bins, d), (width, w), (height, h)))
    x = torch.matmul(cost[:, 0].permute(0, 2, 3, 1), m_d.T)  # [N, h, w, bins]
    x = torch.matmul(m_w, x)  # [N, h, width, bins]
    return torch.matmul(m_h, x.reshape(n, h, width * bins)).view(n, height, width, bins)


class SoftArgmin(torch.autograd.Function):
    """x [..., K], values [K] -> Σ_k softmax(x)_k · values_k; backward p · (values − E) · g."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        p = torch.softmax(x, dim=-1)
        e = torch.matmul(p, values)
        ctx.save_for_backward(p, e, values)
        return e

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        p, e, values = ctx.saved_tensors
        return (values - e.unsqueeze(-1)).mul_(p).mul_(grad.unsqueeze(-1)), None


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
            cost = cost.float()
            if self.training:
                up = upsample_bins_last(cost, self.num_bins, height, width)
                return SoftArgmin.apply(up, self.bins.view(-1))
            # Index instead of squeeze(1): the exporter turns squeeze into an ONNX `If`.
            up = F.interpolate(cost, size=(self.num_bins, height, width),
                               mode="trilinear", align_corners=False)[:, 0]
            prob = torch.softmax(up, dim=1)
            return (prob * self.bins).sum(dim=1)
