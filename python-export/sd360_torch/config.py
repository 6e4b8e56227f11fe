"""Architecture configuration and the constants of the disparity discretisation.

The disparity range, the number of cost-volume levels and the output bins are properties of the
method (SPEC section 2), not of a model size, so they are module constants shared by every variant.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

MAX_DISP = 68  # degrees; ground truth at or above this is ignored by loss and metrics
NUM_LEVELS = 51  # cost-volume levels: 68° / (4/3° per LCV step)
NUM_BINS = 204  # upsampled disparity bins = 3 * MAX_DISP
BIN_DEG = 1.0 / 3.0  # width of one output bin in degrees
LCV_TAPS = 7  # length of the learnable vertical shift filter
LCV_STEP_DEG = 4.0 / 3.0  # nominal shift per level that the initial filter realises
DEFAULT_BASELINE_M = 0.20
DEFAULT_WRAP_PAD = 32  # columns of circular padding on each side at inference


@dataclass(frozen=True)
class ModelConfig:
    """Channel widths and block counts of 360SD-Net.

    `height` is part of the architecture: the LCV's initial filter is derived from it and a model
    only produces meaningful disparities on inputs of that many rows (SPEC section 2, constraints).
    """

    height: int = 512
    stem: int = 32  # colour stem and layer1 width
    layer1_blocks: int = 3
    layer2: int = 64  # the `raw` skip features
    layer2_blocks: int = 16
    layer3: int = 128
    layer3_blocks: int = 3
    layer4: int = 128  # dilation 2
    layer4_blocks: int = 3
    polar: int = 32  # 0: no polar branch (the ablation's baseline), ASPP sees layer4 alone
    aspp: int = 32  # per branch
    aspp_dilations: tuple[int, ...] = (6, 12, 18, 24)
    fusion: int = 128
    feature: int = 32  # matching features per image; the cost volume has twice this
    volume: int = 32  # 3D aggregation width (hourglasses go to twice this)
    num_levels: int = NUM_LEVELS
    max_disp: int = MAX_DISP

    def __post_init__(self) -> None:
        if self.height % 16:
            raise ValueError(f"height must be a multiple of 16, got {self.height}")
        if self.polar < 0:
            raise ValueError(f"polar width must be >= 0, got {self.polar}")
        if self.num_levels * 4 != self.max_disp * 3:
            raise ValueError("num_levels must be 3/4 of max_disp (one level per 4/3 degree)")

    @classmethod
    def paper(cls, height: int = 512) -> "ModelConfig":
        return cls(height=height)

    @classmethod
    def scaled(cls, width_div: int = 1, max_blocks: int | None = None, height: int = 512) -> "ModelConfig":
        """A smaller variant with every structural element kept.

        Widths are divided by `width_div` (at least 1 channel), every residual layer keeps at most
        `max_blocks` blocks (at least 1, so downsampling shortcuts stay). D, the ASPP dilations and
        the three hourglasses and heads are never reduced.
        """
        base = cls(height=height)

        def w(c: int) -> int:
            return max(1, c // width_div)

        def b(n: int) -> int:
            return n if max_blocks is None else max(1, min(n, max_blocks))

        return dataclasses.replace(
            base,
            stem=w(base.stem),
            layer1_blocks=b(base.layer1_blocks),
            layer2=w(base.layer2),
            layer2_blocks=b(base.layer2_blocks),
            layer3=w(base.layer3),
            layer3_blocks=b(base.layer3_blocks),
            layer4=w(base.layer4),
            layer4_blocks=b(base.layer4_blocks),
            polar=w(base.polar),
            aspp=w(base.aspp),
            fusion=w(base.fusion),
            feature=w(base.feature),
            volume=w(base.volume),
        )

    @property
    def num_bins(self) -> int:
        return self.max_disp * 3

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["aspp_dilations"] = list(self.aspp_dilations)
        return d

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "ModelConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown ModelConfig fields: {sorted(unknown)}")
        d = dict(d)
        if "aspp_dilations" in d:
            d["aspp_dilations"] = tuple(d["aspp_dilations"])
        return cls(**d)

    @classmethod
    def from_json(cls, s: str) -> "ModelConfig":
        return cls.from_dict(json.loads(s))
