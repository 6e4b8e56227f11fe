"""360SD-Net: shared feature extractor, learnable cost volume, stacked hourglass, regression."""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import ModelConfig
from .feature import FeatureExtractor
from .hourglass import StackedHourglass
from .lcv import LearnableCostVolume
from .regression import DisparityRegression


class SD360Net(nn.Module):
    """forward(top, bottom, polar) with top/bottom [N,3,H,W] normalised colour, polar [N,1,H,W].

    Training mode returns the three disparity predictions (each [N,H,W], degrees); eval mode
    returns the final disparity [N,H,W], or (disparity, cost3) with `return_cost=True`, where
    cost3 [N,1,D,H/4,W/4] is the pre-upsampling matching cost used for parity tests.
    """

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg or ModelConfig.paper()
        self.feature = FeatureExtractor(self.cfg)
        self.lcv = LearnableCostVolume(self.cfg.num_levels, self.cfg.height)
        self.aggregation = StackedHourglass(2 * self.cfg.feature, self.cfg.volume)
        self.regression = DisparityRegression(self.cfg.num_bins)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """PSMNet's initialisation: He normal (fan-out) for convolutions, BN to identity, LCV from H.

        Transposed convolutions keep PyTorch's default, as in the reference code (whose loop only
        matches Conv2d/Conv3d).
        """
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Conv3d)):
                fan_out = math.prod(m.kernel_size) * m.out_channels
                nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_out))
            elif isinstance(m, (nn.BatchNorm2d, nn.BatchNorm3d)):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)
        self.lcv.reset_parameters(self.cfg.height)

    def costs(self, top, bottom, polar):
        # A model without the polar branch (polar width 0) ignores the map but keeps the input, so
        # every model has the same call and graph contract.
        polar_features = self.feature.polar_features(polar)
        volume = self.lcv(self.feature(top, polar_features), self.feature(bottom, polar_features))
        if self.training:
            # oneDNN's 3-D convolutions work channels-last; given NCDHW, they transpose the
            # volume-sized tensors at every layer, forward and backward (a sixth of a CPU step).
            # A memory layout only: the values are the same.
            volume = volume.contiguous(memory_format=torch.channels_last_3d)
        return self.aggregation(volume)

    def forward(self, top, bottom, polar, return_cost: bool = False):
        h, w = top.shape[-2:]
        cost1, cost2, cost3 = self.costs(top, bottom, polar)
        if self.training:
            return tuple(self.regression(c, h, w) for c in (cost1, cost2, cost3))
        disparity = self.regression(cost3, h, w)
        return (disparity, cost3) if return_cost else disparity


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
