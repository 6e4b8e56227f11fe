"""Training augmentation: geometry moves images, disparity and mask together; photometry never
touches the ground truth; each knob can be switched off; every sample is a function of its seed."""

import dataclasses

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import fake_valid_mask
from sd360_torch.augment import Augment, hue_matrix, jitter
from sd360_torch.data import StereoPairs
from sd360_torch.preprocess import image_to_tensor, normalize_colour

W = 128


@pytest.fixture
def masked(dataset_factory):
    return dataset_factory({"train": 4}, masks=True)


def unit(x: torch.Tensor) -> torch.Tensor:
    """Undo the ImageNet normalisation of 'ours' mode: back to 0..1 intensities."""
    mean = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
    return x * std + mean


def pair(ds, i, epoch=0):
    ds.set_epoch(epoch)
    return ds[i]


def test_everything_is_on_by_default_and_none_turns_everything_off():
    a, off = Augment(), Augment.none()
    assert a.asymmetric_prob == 0.2 and a.eraser_prob == 0.5 and a.roll and a.hue and a.gamma and a.grey_prob
    assert all(not v for v in dataclasses.asdict(off).values())
    with pytest.raises(ValueError, match="probability"):
        Augment(eraser_prob=1.5)


def test_off_returns_the_files_unchanged(masked):
    s = StereoPairs(masked, "train", augment=Augment.none(), seed=3)[1]
    for key, folder in (("top", "image_up"), ("bottom", "image_down")):
        img = np.asarray(Image.open(masked / "train" / folder / "1.png").convert("RGB"))
        assert torch.equal(s[key], normalize_colour(image_to_tensor(img), "ours"))
    assert torch.equal(s["disparity"], torch.from_numpy(np.load(masked / "train" / "disp_up" / "1.npy")))
    np.testing.assert_array_equal(s["valid"].numpy(), fake_valid_mask())


def test_yaw_shift_rolls_disparity_and_mask_exactly_like_the_images(masked):
    plain = StereoPairs(masked, "train")[0]
    ds = StereoPairs(masked, "train", augment=Augment.only(roll=True), seed=2)
    shifts = set()
    for epoch in range(4):
        s = pair(ds, 0, epoch)
        # R codes the column: the shift is where column 0 went.
        cols = np.rint(unit(s["top"])[0, 0].numpy() * 255 * (W - 1) / 255).astype(int)
        shift = int(np.argmin(cols))
        np.testing.assert_array_equal(cols, np.roll(np.arange(W), shift))
        for key in ("top", "bottom", "disparity", "valid"):
            assert torch.equal(s[key], plain[key].roll(shift, dims=-1)), key
        shifts.add(shift)
    assert len(shifts) > 1


def test_eraser_boxes_only_the_bottom_image_with_its_mean_colour(masked):
    plain = StereoPairs(masked, "train")[2]
    ds = StereoPairs(masked, "train", augment=Augment.only(eraser_prob=1.0, eraser_max_boxes=2), seed=4)
    for epoch in range(3):
        s = pair(ds, 2, epoch)
        for key in ("top", "disparity", "valid", "polar"):
            assert torch.equal(s[key], plain[key]), key
        changed = (s["bottom"] != plain["bottom"]).any(0)
        assert changed.any()
        mean = unit(plain["bottom"]).mean(dim=(1, 2))
        inside = unit(s["bottom"])[:, changed]
        torch.testing.assert_close(inside, mean[:, None].expand_as(inside), atol=1e-5, rtol=0)
        # Boxes of 0.1..0.2 of the 64 rows (6..13 px a side), at most two: a bounded area.
        assert int(changed.sum()) <= 2 * 13 * 13


def test_asymmetric_jitter_gives_each_camera_its_own_statistics_and_joint_does_not(dataset_factory):
    root = dataset_factory({"train": 2})
    colour = dict(brightness=0.4, contrast=0.4, saturation=0.4, hue=0.1, gamma=0.2)
    plain = StereoPairs(root, "train")[1]
    gaps = {}
    for prob in (0.0, 1.0):
        gaps[prob] = []
        for seed in range(6):
            s = StereoPairs(root, "train", augment=Augment.only(asymmetric_prob=prob, **colour), seed=seed)[1]
            assert torch.equal(s["disparity"], plain["disparity"]) and torch.equal(s["valid"], plain["valid"])
            # The bottom image is the top one moved up by 2 rows: compare the same pixels.
            top, bottom = unit(s["top"])[:, 2:], unit(s["bottom"])[:, :-2]
            if prob == 0.0:
                assert torch.allclose(bottom, top, atol=1e-5)
            gaps[prob].append(float((bottom.mean(dim=(1, 2)) - top.mean(dim=(1, 2))).abs().max()))
    assert max(gaps[0.0]) < 1e-5
    assert min(gaps[1.0]) > 1e-3, gaps


def test_hue_rotates_chroma_about_the_grey_axis():
    rgb = torch.rand(3, 8, 8)
    assert np.allclose(hue_matrix(1.0), np.eye(3), atol=1e-12)  # a full turn
    g = torch.full((3, 4, 4), 0.3)
    assert torch.allclose(jitter(g, hue=0.2), g, atol=1e-6)  # hue leaves grey alone
    assert not torch.allclose(jitter(rgb, hue=0.2), rgb, atol=1e-2)


def test_grey_turns_both_images_grey(dataset_factory):
    root = dataset_factory({"train": 1})
    s = StereoPairs(root, "train", augment=Augment.only(grey_prob=1.0))[0]
    for key in ("top", "bottom"):
        x = unit(s[key])
        assert torch.allclose(x[0], x[1], atol=1e-5) and torch.allclose(x[1], x[2], atol=1e-5)


def test_default_augmentation_is_deterministic_per_seed_epoch_index(masked):
    a = StereoPairs(masked, "train", crop_width=32, augment=Augment(), seed=5)
    b = StereoPairs(masked, "train", crop_width=32, augment=Augment(), seed=5)
    for i in range(len(a)):
        sa, sb = a[i], b[i]
        for key in ("top", "bottom", "disparity", "valid", "polar"):
            assert torch.equal(sa[key], sb[key]), (i, key)
    b.set_epoch(1)
    assert not torch.equal(a[2]["top"], b[2]["top"])
    c = StereoPairs(masked, "train", crop_width=32, augment=Augment(), seed=6)
    assert not torch.equal(a[2]["bottom"], c[2]["bottom"])
