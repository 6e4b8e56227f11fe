"""Training augmentation for synthetic-to-real generalisation (SPEC section 7).

Synthetic stereo teaches shortcuts: our renderer's two views agree to the last bit in colour,
exposure and noise, so a network can match pixel values instead of structure. The recipes of the
stereo networks that generalise (RAFT-Stereo, CREStereo) break that with per-camera colour jitter
and occlusions in the second view; for a vertical baseline a circular yaw shift is a free,
exact geometric augmentation besides.

Everything acts on RGB in [0, 1] before the colour convention is applied, photometric changes on
the images only (the ground truth is geometry), geometric ones on images, disparity and the
validity mask together. Every random number comes from the sample's generator (data.py), so a
sample is a function of (seed, epoch, index).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch

from .preprocess import GRAY_WEIGHTS


@dataclass(frozen=True)
class Augment:
    """Probabilities and ranges; `Augment.none()` (validation, test) changes nothing.

    Colour: brightness, contrast and saturation factors uniform in 1 ± the value (torchvision's
    formulas), a hue rotation uniform in ± `hue` turns (RAFT-Stereo: 0.5/π), a gamma uniform in
    1 ± `gamma` (CREStereo: 0.8..1.2). With probability `asymmetric_prob` (RAFT-Stereo: 0.2)
    each camera draws its own factors, else both share one draw. On top, `camera_mismatch`
    always gives each camera a brightness and contrast factor of its own (1 ± it): two real
    cameras never expose alike. `grey_prob`: both images turned grey (the real-world reference
    weights take grey input; some rigs are monochrome).

    Geometry: a horizontal flip with `hflip_prob`, and with `roll` a circular yaw shift of a
    uniform number of columns (longitude is periodic and a rotation about the vertical baseline
    leaves the disparity of every pixel unchanged, so it is exact). Never a vertical flip: it
    swaps the cameras' roles.

    Occlusion: with `eraser_prob` (RAFT-Stereo: 0.5), 1..`eraser_max_boxes` boxes of the bottom
    image only, sides uniform in [`eraser_min_size`, `eraser_max_size`] times the image height
    (RAFT-Stereo: 50-100 px at about 512 rows), filled with the bottom image's mean colour: the
    top view's ground truth stays, as a real occluder in front of one camera would leave it.

    Sensor noise: Gaussian, its sigma drawn uniformly in [0, `noise_std`] per image.
    """

    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    hue: float = 0.5 / math.pi
    gamma: float = 0.2
    asymmetric_prob: float = 0.2
    camera_mismatch: float = 0.1
    grey_prob: float = 0.05
    hflip_prob: float = 0.5
    roll: bool = True
    eraser_prob: float = 0.5
    eraser_max_boxes: int = 2
    eraser_min_size: float = 0.1
    eraser_max_size: float = 0.2
    noise_std: float = 0.02

    def __post_init__(self) -> None:
        for name in ("asymmetric_prob", "grey_prob", "hflip_prob", "eraser_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be a probability, got {getattr(self, name)}")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1) (exponents 1 ± it), got {self.gamma}")
        if not 0.0 <= self.eraser_min_size <= self.eraser_max_size:
            raise ValueError("eraser sizes: need 0 <= eraser_min_size <= eraser_max_size")

    @classmethod
    def none(cls) -> "Augment":
        return cls(**{f.name: type(f.default)(0) for f in dataclasses.fields(cls)})

    @classmethod
    def only(cls, **fields) -> "Augment":
        """Everything off but the given fields (tests, ablations)."""
        return dataclasses.replace(cls.none(), **fields)

    def photometric(self) -> bool:
        return any((self.brightness, self.contrast, self.saturation, self.hue, self.gamma,
                    self.camera_mismatch))


def grey(rgb: torch.Tensor) -> torch.Tensor:
    """[3, H, W] -> luma [1, H, W] (the weights `reference_gray` uses)."""
    return (rgb * rgb.new_tensor(GRAY_WEIGHTS).view(3, 1, 1)).sum(0, keepdim=True)


# YIQ: a hue change is a rotation of the (I, Q) chroma plane about the grey axis Y.
_RGB_TO_YIQ = np.array([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])


def hue_matrix(turns: float) -> np.ndarray:
    a = 2.0 * math.pi * turns
    rot = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]])
    return np.linalg.inv(_RGB_TO_YIQ) @ rot @ _RGB_TO_YIQ


def jitter(rgb: torch.Tensor, brightness: float = 1.0, contrast: float = 1.0, saturation: float = 1.0,
           hue: float = 0.0, gamma: float = 1.0) -> torch.Tensor:
    """Colour factors on [3, H, W] in [0, 1], clamped after each step as torchvision does."""
    rgb = (rgb * brightness).clamp(0, 1)
    mean = grey(rgb).mean()
    rgb = ((rgb - mean) * contrast + mean).clamp(0, 1)
    g = grey(rgb)
    rgb = ((rgb - g) * saturation + g).clamp(0, 1)
    if hue:
        m = rgb.new_tensor(hue_matrix(hue))
        rgb = torch.einsum("ij,jhw->ihw", m, rgb).clamp(0, 1)
    if gamma != 1.0:
        rgb = rgb ** gamma
    return rgb


def _draw_factors(a: Augment, rng: np.random.Generator) -> dict:
    u = lambda m: rng.uniform(-m, m)
    return {"brightness": 1.0 + u(a.brightness), "contrast": 1.0 + u(a.contrast),
            "saturation": 1.0 + u(a.saturation), "hue": u(a.hue), "gamma": 1.0 + u(a.gamma)}


def colour(top: torch.Tensor, bottom: torch.Tensor, a: Augment,
           rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Shared (or, with asymmetric_prob, per-camera) jitter, per-camera mismatch, grey."""
    if a.photometric():
        shared = _draw_factors(a, rng)
        asymmetric = a.asymmetric_prob and rng.random() < a.asymmetric_prob
        out = []
        for t in (top, bottom):
            f = dict(_draw_factors(a, rng) if asymmetric and out else shared)
            f["brightness"] *= 1.0 + rng.uniform(-a.camera_mismatch, a.camera_mismatch)
            f["contrast"] *= 1.0 + rng.uniform(-a.camera_mismatch, a.camera_mismatch)
            out.append(jitter(t, **f))
        top, bottom = out
    if a.grey_prob and rng.random() < a.grey_prob:
        top, bottom = (grey(t).expand(3, -1, -1).contiguous() for t in (top, bottom))
    return top, bottom


def erase(bottom: torch.Tensor, a: Augment, rng: np.random.Generator, height: int) -> torch.Tensor:
    """Occlusion boxes on the bottom image, sized relative to the full image `height`."""
    if not (a.eraser_prob and rng.random() < a.eraser_prob):
        return bottom
    bottom = bottom.clone()
    fill = bottom.mean(dim=(1, 2), keepdim=True)  # taken once, before any box, as RAFT-Stereo does
    h, w = bottom.shape[-2:]
    for _ in range(int(rng.integers(1, max(1, a.eraser_max_boxes) + 1))):
        x0, y0 = int(rng.integers(w)), int(rng.integers(h))
        dx, dy = (max(1, round(rng.uniform(a.eraser_min_size, a.eraser_max_size) * height)) for _ in range(2))
        bottom[:, y0:y0 + dy, x0:x0 + dx] = fill
    return bottom


def add_noise(t: torch.Tensor, a: Augment, rng: np.random.Generator) -> torch.Tensor:
    if not a.noise_std:
        return t
    sigma = rng.uniform(0.0, a.noise_std)
    return (t + torch.from_numpy(rng.normal(0.0, sigma, t.shape).astype(np.float32))).clamp(0, 1)
