"""Reader for the paper's MP3D / SF3D layout, with augmentation (augment.py) and a sampler.

Layout: <root>/<split>/image_up/<n>.png, image_down/<n>.png, disp_up/<n>.npy (float disparity in
degrees for the top view, 0 = invalid). The top ("up") camera is the reference. Optionally
valid_up/<n>.png (8-bit, 255 = ground truth valid, 0 = not): a renderer can then mark sky at
infinity, whose disparity is 0, as valid. Without that folder 0 means invalid, as in the paper.

Every random choice of a sample is drawn from a generator seeded by (seed, epoch, index), so a
run is reproducible whatever the number of loader workers or ranks, and resumes mid-epoch exactly.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset, Sampler

from .augment import Augment, add_noise, colour, erase
from .preprocess import check_mode, image_to_tensor, normalize_colour, polar_map

__all__ = ["Augment", "EpochSampler", "StereoPairs", "collate", "list_samples"]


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
    if (base / "valid_up").is_dir():
        # A partial mask folder would silently mix two meanings of disparity 0: refuse it.
        missing = [n for n in names if not (base / "valid_up" / f"{n}.png").exists()]
        if missing:
            raise FileNotFoundError(f"{base / 'valid_up'} exists but lacks {len(missing)} masks, e.g. {missing[:3]}")
    if not names:
        raise FileNotFoundError(f"no samples in {up}")
    return sorted(names, key=lambda n: (len(n), n))  # numeric names in numeric order


class StereoPairs(Dataset):
    """Samples as dicts: top, bottom [3,H,w], polar [1,H,w], disparity [H,w] (degrees), valid [H,w].

    `valid` is the ground truth's own mask: valid_up where the split has it, else disparity > 0.
    Loss and metrics further drop disparities outside [0, 68) (loss.valid_mask).

    `height` resizes every sample to the model's row count (disparity in degrees does not change
    with resolution; it is resampled nearest-neighbour so that invalid zeros are not blended).
    `crop_width` takes random full-height crops of that many columns; None keeps the full image.
    """

    def __init__(self, root: str | Path, split: str, mode: str = "ours", height: int | None = None,
                 crop_width: int | None = None, augment: Augment | None = None, seed: int = 0,
                 limit: int | None = None):
        self.base = Path(root) / split
        self.names = list_samples(root, split)[:limit]
        self.has_masks = (self.base / "valid_up").is_dir()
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

    def _load(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        top = Image.open(self.base / "image_up" / f"{name}.png").convert("RGB")
        bottom = Image.open(self.base / "image_down" / f"{name}.png").convert("RGB")
        disp = np.load(self.base / "disp_up" / f"{name}.npy").astype(np.float32)
        if disp.ndim == 3:
            disp = disp[..., 0]
        mask = None
        if self.has_masks:
            mask = Image.open(self.base / "valid_up" / f"{name}.png")
            if mask.mode not in ("L", "1", "P"):
                raise ValueError(f"sample {name}: valid_up must be an 8-bit single-channel PNG, got mode {mask.mode}")
            mask = mask.convert("L")
        sizes = {top.size, bottom.size, (disp.shape[1], disp.shape[0])} | ({mask.size} if mask is not None else set())
        if len(sizes) > 1:
            raise ValueError(f"sample {name}: sizes differ (top {top.size}, bottom {bottom.size}, "
                             f"disparity {disp.shape[::-1]}" + (f", valid_up {mask.size})" if mask is not None else ")"))
        if self.height is not None and top.height != self.height:
            w = round(top.width * self.height / top.height)
            size = (w, self.height)
            top = top.resize(size, Image.BILINEAR)
            bottom = bottom.resize(size, Image.BILINEAR)
            disp = np.array(Image.fromarray(disp).resize(size, Image.NEAREST))
            mask = mask.resize(size, Image.NEAREST) if mask is not None else None
        valid = np.asarray(mask) > 127 if mask is not None else disp > 0
        return np.asarray(top), np.asarray(bottom), disp, valid

    def __getitem__(self, index: int) -> dict:
        name = self.names[index]
        top_u8, bottom_u8, disp, valid = self._load(name)
        top, bottom = image_to_tensor(top_u8), image_to_tensor(bottom_u8)
        disp = torch.from_numpy(np.ascontiguousarray(disp))
        valid = torch.from_numpy(np.ascontiguousarray(valid))
        h, w = disp.shape
        polar = torch.from_numpy(polar_map(h, w))
        rng = np.random.default_rng([self.seed, self.epoch, index])
        a = self.augment

        # Colour on the whole panorama, then geometry. The eraser comes after the crop, so that
        # its boxes land in the training view (RAFT-Stereo erases before cropping, on images
        # little larger than its crops; ours are 2-8 times wider than a crop).
        top, bottom = colour(top, bottom, a, rng)
        if a.hflip_prob and rng.random() < a.hflip_prob:
            top, bottom, disp, valid = (t.flip(-1) for t in (top, bottom, disp, valid))
        if a.roll:
            shift = int(rng.integers(w))
            top, bottom, disp, valid = (t.roll(shift, dims=-1) for t in (top, bottom, disp, valid))
        if self.crop_width is not None and self.crop_width < w:
            x0 = int(rng.integers(w - self.crop_width + 1))
            sl = slice(x0, x0 + self.crop_width)
            # The polar map depends on the row only, and crops keep every row, so it stays valid.
            top, bottom, disp, valid, polar = (t[..., sl] for t in (top, bottom, disp, valid, polar))
        bottom = erase(bottom, a, rng, h)
        top, bottom = add_noise(top, a, rng), add_noise(bottom, a, rng)

        return {
            "top": normalize_colour(top, self.mode).contiguous(),
            "bottom": normalize_colour(bottom, self.mode).contiguous(),
            "polar": polar.contiguous(),
            "disparity": disp.contiguous(),
            "valid": valid.contiguous(),
            "index": index,
        }


class MixedPairs(Dataset):
    """Several splits' samples in one index space: photographic rooms with a share of procedural
    ones, so that a fine-tune keeps what the model knew (it forgot the procedural rooms without them:
    +29 % disparity MAE after 1,500 photographic steps). Each part keeps its own masks and resizing."""

    def __init__(self, parts: list[StereoPairs]):
        self.parts = parts
        self.offsets = np.cumsum([0] + [len(p) for p in parts])
        self.augment = parts[0].augment
        self.has_masks = all(p.has_masks for p in parts)

    def set_epoch(self, epoch: int) -> None:
        for p in self.parts:
            p.set_epoch(epoch)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self):
            raise IndexError(index)
        k = int(np.searchsorted(self.offsets, index, side="right") - 1)
        item = self.parts[k][index - int(self.offsets[k])]
        item["index"] = index
        return item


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
    out = {k: torch.stack([b[k] for b in batch]) for k in ("top", "bottom", "polar", "disparity", "valid")}
    out["index"] = torch.tensor([b["index"] for b in batch])
    return out
