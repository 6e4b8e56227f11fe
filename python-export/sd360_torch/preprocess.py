"""Image pre-processing (SPEC section 4) and spherical geometry per row.

Three colour conventions exist and a model file must say which one it expects:
  - "ours":            RGB/255, then ImageNet mean/std.
  - "reference":       the reference code's quirk, ImageNet mean/std applied to 0..255 values
                       (its float64 arrays bypassed ToTensor's division by 255).
  - "reference_gray":  the reference's real-world weights: grey 0..255 in all three channels,
                       no normalisation.
The polar input is always the latitude in degrees, constant along a row.
"""

from __future__ import annotations

import math

import numpy as np
import torch

PREPROCESS_MODES = ("ours", "reference", "reference_gray")
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# skimage's rgb2gray (ITU-R 709 luma), which the reference used for its grey real-world inputs.
GRAY_WEIGHTS = (0.2125, 0.7154, 0.0721)


def latitude_deg(height: int) -> np.ndarray:
    """lat(r) = 90° − (r + 0.5)·180°/H for r = 0..H-1 (row 0 is the top of the image)."""
    r = np.arange(height, dtype=np.float64)
    return 90.0 - (r + 0.5) * 180.0 / height


def polar_angle_rad(height: int) -> np.ndarray:
    """θ(r) = π − (r + 0.5)·π/H, the angle from the south pole used by the depth formula."""
    r = np.arange(height, dtype=np.float64)
    return math.pi - (r + 0.5) * math.pi / height


def polar_map(height: int, width: int) -> np.ndarray:
    """The network's polar input [1, H, W] float32."""
    lat = latitude_deg(height).astype(np.float32)
    return np.ascontiguousarray(np.broadcast_to(lat[None, :, None], (1, height, width)))


def check_mode(mode: str) -> str:
    if mode not in PREPROCESS_MODES:
        raise ValueError(f"unknown pre-processing mode {mode!r}; expected one of {PREPROCESS_MODES}")
    return mode


def normalize_colour(rgb01: torch.Tensor, mode: str) -> torch.Tensor:
    """[..., 3, H, W] RGB in [0, 1] -> the network's colour input for `mode`.

    Working from [0, 1] lets colour augmentation run once, before any convention is applied.
    """
    check_mode(mode)
    mean = rgb01.new_tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = rgb01.new_tensor(IMAGENET_STD).view(3, 1, 1)
    if mode == "ours":
        return (rgb01 - mean) / std
    if mode == "reference":
        return (rgb01 * 255.0 - mean) / std
    weights = rgb01.new_tensor(GRAY_WEIGHTS).view(3, 1, 1)
    grey = (rgb01 * weights).sum(dim=-3, keepdim=True) * 255.0
    return grey.expand_as(rgb01).contiguous()


def image_to_tensor(image: np.ndarray) -> torch.Tensor:
    """uint8 [H, W, 3] -> float32 [3, H, W] in [0, 1]."""
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"expected a uint8 HxWx3 image, got {image.dtype} {image.shape}")
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float() / 255.0


def preprocess_image(image: np.ndarray, mode: str) -> torch.Tensor:
    """uint8 [H, W, 3] -> network colour input [3, H, W] float32."""
    return normalize_colour(image_to_tensor(image), mode)


def wrap_pad(x: torch.Tensor, pad: int) -> torch.Tensor:
    """Circular padding of `pad` columns on each side: longitude is periodic."""
    if pad == 0:
        return x
    if pad > x.shape[-1]:
        raise ValueError(f"wrap padding {pad} exceeds the width {x.shape[-1]}")
    return torch.cat([x[..., -pad:], x, x[..., :pad]], dim=-1)


def crop_wrap(x: torch.Tensor, pad: int, scale: int = 1) -> torch.Tensor:
    """Undo `wrap_pad` on an output whose width is the input width divided by `scale`."""
    if pad == 0:
        return x
    if pad % scale:
        raise ValueError(f"padding {pad} is not a multiple of the output stride {scale}")
    p = pad // scale
    return x[..., p:x.shape[-1] - p]
