"""2D feature extractor: colour branch (PSMNet-style ResNet), polar branch, ASPP and fusion.

The polar branch is fused late (after layer4) as in the paper's ablation winner: the latitude map
tells the network where on the sphere it is, which the colour branch cannot know from a crop.
"""

from __future__ import annotations

from collections import OrderedDict

import torch
from torch import nn

from .config import ModelConfig


class ConvBN(nn.Sequential):
    """Conv2d without bias + BatchNorm (+ ReLU); padding keeps the size at stride 1."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, stride: int = 1, dilation: int = 1,
                 relu: bool = True):
        padding = dilation if dilation > 1 else (kernel - 1) // 2
        layers = {
            "conv": nn.Conv2d(cin, cout, kernel, stride, padding, dilation=dilation, bias=False),
            "bn": nn.BatchNorm2d(cout),
        }
        if relu:
            layers["relu"] = nn.ReLU(inplace=True)
        super().__init__(OrderedDict(layers))


class Shortcut(nn.Sequential):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__(OrderedDict({
            "conv": nn.Conv2d(cin, cout, 1, stride, bias=False),
            "bn": nn.BatchNorm2d(cout),
        }))


class BasicBlock(nn.Module):
    """PSMNet's residual block: note there is no ReLU after the sum."""

    def __init__(self, cin: int, cout: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        self.conv1 = ConvBN(cin, cout, 3, stride, dilation)
        self.conv2 = ConvBN(cout, cout, 3, 1, dilation, relu=False)
        self.shortcut = Shortcut(cin, cout, stride) if stride != 1 or cin != cout else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.shortcut is None else self.shortcut(x)
        return self.conv2(self.conv1(x)) + identity


def _layer(cin: int, cout: int, blocks: int, stride: int, dilation: int) -> nn.Sequential:
    return nn.Sequential(
        BasicBlock(cin, cout, stride, dilation),
        *[BasicBlock(cout, cout, 1, dilation) for _ in range(blocks - 1)],
    )


class ColourBranch(nn.Module):
    """RGB -> (`raw` layer2 features, layer4 features), both at H/4 x W/4."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        c = cfg.stem
        self.stem = nn.Sequential(ConvBN(3, c, 3, 2), ConvBN(c, c), ConvBN(c, c))
        self.layer1 = _layer(c, c, cfg.layer1_blocks, 1, 1)
        self.layer2 = _layer(c, cfg.layer2, cfg.layer2_blocks, 2, 1)
        self.layer3 = _layer(cfg.layer2, cfg.layer3, cfg.layer3_blocks, 1, 1)
        self.layer4 = _layer(cfg.layer3, cfg.layer4, cfg.layer4_blocks, 1, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raw = self.layer2(self.layer1(self.stem(x)))
        return raw, self.layer4(self.layer3(raw))


class PolarBranch(nn.Sequential):
    """Latitude map (degrees) -> H/4 x W/4 features."""

    def __init__(self, cfg: ModelConfig):
        c = cfg.polar
        super().__init__(ConvBN(1, c, 3, 2), ConvBN(c, c, 3, 2), ConvBN(c, c))


class ASPP(nn.Module):
    """A 1x1 branch and one 3x3 branch per dilation, run in parallel, concatenated."""

    def __init__(self, cin: int, cout: int, dilations: tuple[int, ...]):
        super().__init__()
        self.branches = nn.ModuleList(
            [ConvBN(cin, cout, 1)] + [ConvBN(cin, cout, 3, 1, d) for d in dilations]
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([b(x) for b in self.branches], dim=1)


class FeatureExtractor(nn.Module):
    """(colour [N,3,H,W], polar features [N,P,H/4,W/4]) -> matching features [N,F,H/4,W/4].

    The polar branch is kept outside (see `polar`) because its input, the latitude map, is the same
    for the top and the bottom image: computing it once gives the same result as running it twice.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.colour = ColourBranch(cfg)
        self.polar = PolarBranch(cfg) if cfg.polar else None
        self.aspp = ASPP(cfg.layer4 + cfg.polar, cfg.aspp, cfg.aspp_dilations)
        branches = 1 + len(cfg.aspp_dilations)
        self.fusion = ConvBN(cfg.layer2 + branches * cfg.aspp, cfg.fusion)
        self.project = nn.Conv2d(cfg.fusion, cfg.feature, 1, bias=False)

    def polar_features(self, polar: torch.Tensor) -> torch.Tensor | None:
        return None if self.polar is None else self.polar(polar)

    def forward(self, image: torch.Tensor, polar_features: torch.Tensor | None) -> torch.Tensor:
        raw, deep = self.colour(image)
        context = self.aspp(deep if polar_features is None else torch.cat([deep, polar_features], dim=1))
        return self.project(self.fusion(torch.cat([raw, context], dim=1)))
