from __future__ import annotations

import sys
from pathlib import Path

# pyproject.toml sets pythonpath when pytest starts in python-export; this covers runs that
# collect these tests together with others from the repository root.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import pytest
import torch
from PIL import Image

from sd360_torch.config import ModelConfig
from sd360_torch.fixtures import synthetic_pair, tame_batchnorm
from sd360_torch.model import SD360Net
from sd360_torch.preprocess import polar_map, preprocess_image

TAMED_HW = (64, 128)

# One thread: the machines running these tests share two cores with other builds, and an
# oversubscribed multi-threaded step is several times slower than a single-threaded one.
torch.set_num_threads(1)

def fake_valid_mask(hw=(64, 128)) -> np.ndarray:
    """The valid_up mask `write_fake_dataset(masks=True)` writes: the zero band (sky) counts as
    valid, every fifth column and the bottom row do not."""
    h, w = hw
    valid = np.ones(hw, bool)
    valid[:, ::5] = False
    valid[-1] = False
    return valid


def write_fake_dataset(root: Path, splits: dict[str, int], hw=(64, 128), seed: int = 0,
                       masks: bool = False) -> Path:
    """Paper layout with column-coded images: R = column, G = row, B = noise; disparity from column.

    The codes let tests check that augmentation moves images and disparity together. `masks`
    adds valid_up (fake_valid_mask).
    """
    rng = np.random.default_rng(seed)
    h, w = hw
    cols = np.arange(w)
    rows = np.arange(h)
    for split, n in splits.items():
        for d in ("image_up", "image_down", "disp_up") + (("valid_up",) if masks else ()):
            (root / split / d).mkdir(parents=True, exist_ok=True)
        for i in range(n):
            img = np.zeros((h, w, 3), np.uint8)
            img[..., 0] = (cols * 255 // (w - 1))[None, :]
            img[..., 1] = (rows * 255 // (h - 1))[:, None]
            img[..., 2] = rng.integers(0, 256, (h, w))
            bottom = np.roll(img, -2, axis=0)  # the bottom camera sees things higher up
            disp = np.broadcast_to(1.0 + 60.0 * cols / w, (h, w)).astype(np.float32).copy()
            disp[: h // 8] = 0.0  # an invalid band
            Image.fromarray(img).save(root / split / "image_up" / f"{i}.png")
            Image.fromarray(bottom).save(root / split / "image_down" / f"{i}.png")
            np.save(root / split / "disp_up" / f"{i}.npy", disp)
            if masks:
                Image.fromarray(fake_valid_mask(hw).astype(np.uint8) * 255).save(root / split / "valid_up" / f"{i}.png")
    return root


@pytest.fixture
def dataset_factory(tmp_path):
    """dataset_factory({"train": n, "val": m}[, masks=True]) writes a fake dataset, returns its root."""
    return lambda splits, masks=False: write_fake_dataset(tmp_path / ("masked" if masks else "data"), splits,
                                                          masks=masks)


@pytest.fixture
def fake_dataset(dataset_factory) -> Path:
    return dataset_factory({"train": 6, "val": 2})


def taming_batches(hw=TAMED_HW) -> list[tuple[torch.Tensor, ...]]:
    polar = torch.from_numpy(polar_map(*hw))[None]
    batches = []
    for seed in range(2):
        t, b, _ = synthetic_pair(hw, seed)
        batches.append((preprocess_image(t, "ours")[None], preprocess_image(b, "ours")[None], polar))
    return batches


@pytest.fixture(scope="module")
def tamed() -> SD360Net:
    """A tiny model (widths / 8, one block per layer, 64 rows) with BN statistics of real inputs.

    The architecture is the one `Trainer` builds for the fake dataset with width_div 8, max_blocks 1.
    """
    torch.manual_seed(1)
    model = SD360Net(ModelConfig.scaled(width_div=8, max_blocks=1, height=TAMED_HW[0]))
    tame_batchnorm(model, taming_batches())
    return model
