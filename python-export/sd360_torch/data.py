"""Reader for the paper's MP3D / SF3D layout and geometry-preserving augmentation.

Layout: <root>/<split>/image_up/<n>.png, image_down/<n>.png, disp_up/<n>.npy (float disparity in
degrees for the top view, 0 = invalid). The top ("up") camera is the reference.

Every random choice of a sample is drawn from a generator seeded by (seed, epoch, index), so a
run is reproducible whatever the number of loader workers or ranks, and resumes mid-epoch exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset, Sampler

from .preprocess import GRAY_WEIGHTS, check_mode, image_to_tensor, normalize_colour, polar_map


@dataclass(frozen=True)
class Augment:
    """Only augmentations that keep the top/bottom epipolar geometry valid.

    Colour jitter is photometric; a horizontal flip and a circular roll act on longitude only,
    which is periodic and carries no disparity. A vertical flip would swap the camera roles and
    is never applied.

    Two real cameras never expose alike and their sensors are noisy, while our renderer's two
    views agree to the last bit: `camera_mismatch` adds a brightness and contrast factor of its
    own to each camera (uniform in 1 ± it), and `noise_std` adds Gaussian noise to each image,
    its sigma drawn uniformly in [0, noise_std] per image (0..1 intensity units).
    """

    brightness: float = 0.4
    contrast: float = 0.4
    saturation: float = 0.4
    hflip_prob: float = 0.5
    roll: bool = True
    camera_mismatch: float = 0.1
    noise_std: float = 0.02

    @classmethod
    def none(cls) -> "Augment":
        return cls(0.0, 0.0, 0.0, 0.0, False, 0.0, 0.0)


def list_samples(root: Path, split: str) -> list[str]:
    base = Path(root) / split
    up = base / "image_up"
    if not up.is_dir():
        raise FileNotFoundError(f"no {up}: expected <root>/<split>/image_up, image_down, disp_up")
    names = sorted(p.stem for p in up.glob("*.png"))
    missing = [n for n in names if not (base / "image_down" / f"{n}.png").exists()
               or not (base / "disp_up" / f"{n}.npy").exists()]
    if missing:
        raise FileNotFoundError(f"{len(missing)} samples in {base} lack image_down or disp_up, e.g. {missing[:3]}")
    if not names:
        raise FileNotFoundError(f"no samples in {up}")
    return sorted(names, key=lambda n: (len(n), n))  # numeric names in numeric order


def _jitter(rgb: torch.Tensor, b: float, c: float, s: float) -> torch.Tensor:
    """Brightness, contrast, saturation factors on [3, H, W] in [0, 1] (torchvision's formulas)."""
    w = rgb.new_tensor(GRAY_WEIGHTS).view(3, 1, 1)
    rgb = (rgb * b).clamp(0, 1)
    mean = (rgb * w).sum(0).mean()
    rgb = ((rgb - mean) * c + mean).clamp(0, 1)
    grey = (rgb * w).sum(0, keepdim=True)
    return ((rgb - grey) * s + grey).clamp(0, 1)


class StereoPairs(Dataset):
    """Samples as dicts: top, bottom [3,H,w], polar [1,H,w], disparity [H,w] (degrees, 0 = invalid).

    `height` resizes every sample to the model's row count (disparity in degrees does not change
    with resolution; it is resampled nearest-neighbour so that invalid zeros are not blended).
    `crop_width` takes random full-height crops of that many columns; None keeps the full image.
    """

    def __init__(self, root: str | Path, split: str, mode: str = "ours", height: int | None = None,
                 crop_width: int | None = None, augment: Augment | None = None, seed: int = 0,
                 limit: int | None = None):
        self.base = Path(root) / split
        self.names = list_samples(root, split)[:limit]
        self.mode = check_mode(mode)
        self.height = height
        self.crop_width = crop_width
        self.augment = augment or Augment.none()
        self.seed = seed
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.names)

    def _load(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        top = Image.open(self.base / "image_up" / f"{name}.png").convert("RGB")
        bottom = Image.open(self.base / "image_down" / f"{name}.png").convert("RGB")
        disp = np.load(self.base / "disp_up" / f"{name}.npy").astype(np.float32)
        if disp.ndim == 3:
            disp = disp[..., 0]
        if top.size != bottom.size or top.size != (disp.shape[1], disp.shape[0]):
            raise ValueError(f"sample {name}: sizes differ (top {top.size}, bottom {bottom.size}, "
                             f"disparity {disp.shape[::-1]})")
        if self.height is not None and top.height != self.height:
            w = round(top.width * self.height / top.height)
            size = (w, self.height)
            top = top.resize(size, Image.BILINEAR)
            bottom = bottom.resize(size, Image.BILINEAR)
            disp = np.array(Image.fromarray(disp).resize(size, Image.NEAREST))
        return np.asarray(top), np.asarray(bottom), disp

    def __getitem__(self, index: int) -> dict:
        name = self.names[index]
        top_u8, bottom_u8, disp = self._load(name)
        top, bottom = image_to_tensor(top_u8), image_to_tensor(bottom_u8)
        disp = torch.from_numpy(np.ascontiguousarray(disp))
        h, w = disp.shape
        polar = torch.from_numpy(polar_map(h, w))
        rng = np.random.default_rng([self.seed, self.epoch, index])
        a = self.augment

        if a.brightness or a.contrast or a.saturation or a.camera_mismatch:
            # Shared factors (the same scene through the same optics), times a small one per camera.
            f = [1.0 + rng.uniform(-m, m) for m in (a.brightness, a.contrast, a.saturation)]
            own = lambda: [f[0] * (1.0 + rng.uniform(-a.camera_mismatch, a.camera_mismatch)),
                           f[1] * (1.0 + rng.uniform(-a.camera_mismatch, a.camera_mismatch)), f[2]]
            top, bottom = _jitter(top, *own()), _jitter(bottom, *own())
        if a.hflip_prob and rng.random() < a.hflip_prob:
            top, bottom, disp = top.flip(-1), bottom.flip(-1), disp.flip(-1)
        if a.roll:
            shift = int(rng.integers(w))
            top, bottom, disp = (t.roll(shift, dims=-1) for t in (top, bottom, disp))
        if self.crop_width is not None and self.crop_width < w:
            x0 = int(rng.integers(w - self.crop_width + 1))
            sl = slice(x0, x0 + self.crop_width)
            # The polar map depends on the row only, and crops keep every row, so it stays valid.
            top, bottom, disp, polar = top[..., sl], bottom[..., sl], disp[..., sl], polar[..., sl]
        if a.noise_std:
            noisy = lambda t: (t + torch.from_numpy(
                rng.normal(0.0, rng.uniform(0.0, a.noise_std), t.shape).astype(np.float32))).clamp(0, 1)
            top, bottom = noisy(top), noisy(bottom)

        return {
            "top": normalize_colour(top, self.mode).contiguous(),
            "bottom": normalize_colour(bottom, self.mode).contiguous(),
            "polar": polar.contiguous(),
            "disparity": disp.contiguous(),
            "index": index,
        }


class EpochSampler(Sampler[int]):
    """A seeded permutation per epoch, split across ranks, that can start part-way through.

    `start` counts samples of this rank already consumed in the epoch (used to resume mid-epoch).
    Every rank gets the same number of samples (the permutation is padded by wrapping) so that
    DistributedDataParallel ranks never wait on each other at the end of an epoch.
    """

    def __init__(self, size: int, seed: int = 0, shuffle: bool = True, rank: int = 0, world: int = 1):
        self.size, self.seed, self.shuffle, self.rank, self.world = size, seed, shuffle, rank, world
        self.epoch = 0
        self.start = 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = epoch, start

    def per_rank(self) -> int:
        return math.ceil(self.size / self.world)

    def __len__(self) -> int:
        return max(0, self.per_rank() - self.start)

    def __iter__(self):
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch, 7919]).permutation(self.size)
        else:
            order = np.arange(self.size)
        total = self.per_rank() * self.world
        order = np.resize(order, total)  # wraps around to pad
        mine = order[self.rank::self.world]
        return iter(int(i) for i in mine[self.start:])


def collate(batch: list[dict]) -> dict:
    out = {k: torch.stack([b[k] for b in batch]) for k in ("top", "bottom", "polar", "disparity")}
    out["index"] = torch.tensor([b["index"] for b in batch])
    return out
