"""3D cost aggregation: PSMNet's stacked hourglass with three classification heads."""

from __future__ import annotations

from collections import OrderedDict

import torch
import torch.nn.functional as F
from torch import nn


class ConvBN3d(nn.Sequential):
    """Conv3d 3x3x3 without bias, padding 1, + BatchNorm3d (+ ReLU)."""

    def __init__(self, cin: int, cout: int, stride: int = 1, relu: bool = True):
        layers = OrderedDict(
            conv=nn.Conv3d(cin, cout, 3, stride, 1, bias=False),
            bn=nn.BatchNorm3d(cout),
        )
        if relu:
            layers["relu"] = nn.ReLU(inplace=True)
        super().__init__(layers)


class DeconvBN3d(nn.Sequential):
    """ConvTranspose3d stride 2 + BatchNorm3d; `output_padding` picks the odd/even output size."""

    def __init__(self, cin: int, cout: int, output_padding: tuple[int, int, int]):
        super().__init__(OrderedDict(
            deconv=nn.ConvTranspose3d(cin, cout, 3, 2, 1, output_padding=output_padding, bias=False),
            bn=nn.BatchNorm3d(cout),
        ))


class Hourglass(nn.Module):
    """C -> 2C at D/2 -> 2C at D/4 -> back; D = 51 goes 51 -> 26 -> 13 -> 26 -> 51.

    The decoder's first output_padding is (1,1,1) and the second (0,1,1): 13 -> 26 needs the extra
    row, 26 -> 51 must not have it. H/4 and W/4 are multiples of 4, so they always need it.
    """

    def __init__(self, c: int):
        super().__init__()
        self.down1 = ConvBN3d(c, 2 * c, stride=2)
        self.mid1 = ConvBN3d(2 * c, 2 * c, relu=False)
        self.down2 = ConvBN3d(2 * c, 2 * c, stride=2)
        self.mid2 = ConvBN3d(2 * c, 2 * c)
        self.up1 = DeconvBN3d(2 * c, 2 * c, (1, 1, 1))
        self.up2 = DeconvBN3d(2 * c, c, (0, 1, 1))

    def forward(self, x, presqu=None, postsqu=None):
        pre = self.mid1(self.down1(x))
        pre = F.relu(pre + postsqu) if postsqu is not None else F.relu(pre)
        out = self.mid2(self.down2(pre))
        post = self.up1(out)
        post = F.relu(post + (presqu if presqu is not None else pre))
        return self.up2(post), pre, post


class ClassifierHead(nn.Sequential):
    """Aggregated volume -> one matching cost per level."""

    def __init__(self, c: int):
        super().__init__(OrderedDict(
            conv=ConvBN3d(c, c),
            out=nn.Conv3d(c, 1, 3, 1, 1, bias=False),
        ))


class StackedHourglass(nn.Module):
    """[N, 2F, D, h, w] cost volume -> (cost1, cost2, cost3), each [N, 1, D, h, w].

    The costs are cumulative (cost2 includes cost1, cost3 includes cost2), so inference needs all
    three heads even though only cost3 is regressed.
    """

    def __init__(self, cin: int, c: int):
        super().__init__()
        self.dres0 = nn.Sequential(ConvBN3d(cin, c), ConvBN3d(c, c))
        self.dres1 = nn.Sequential(ConvBN3d(c, c), ConvBN3d(c, c, relu=False))
        self.hourglass1 = Hourglass(c)
        self.hourglass2 = Hourglass(c)
        self.hourglass3 = Hourglass(c)
        self.head1 = ClassifierHead(c)
        self.head2 = ClassifierHead(c)
        self.head3 = ClassifierHead(c)

    def forward(self, volume: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        cost0 = self.dres0(volume)
        cost0 = self.dres1(cost0) + cost0
        out1, pre1, post1 = self.hourglass1(cost0)
        out1 = out1 + cost0
        out2, _, post2 = self.hourglass2(out1, pre1, post1)
        out2 = out2 + cost0
        # The reference feeds hourglass3 the *first* hourglass's `pre`, not the second's.
        out3, _, _ = self.hourglass3(out2, pre1, post2)
        out3 = out3 + cost0
        cost1 = self.head1(out1)
        cost2 = self.head2(out2) + cost1
        cost3 = self.head3(out3) + cost2
        return cost1, cost2, cost3
