import numpy as np
import pytest
import torch

from sd360_torch.data import Augment, EpochSampler, StereoPairs, collate
from sd360_torch.preprocess import IMAGENET_MEAN, IMAGENET_STD, latitude_deg

W = 128


def unnormalise(x: torch.Tensor) -> np.ndarray:
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(3, 1, 1)
    return ((x * std + mean) * 255).round().numpy()


def source_columns(sample) -> np.ndarray:
    """The original column each output column came from, decoded from the R channel."""
    r = unnormalise(sample["top"])[0]
    assert np.all(r == r[:1])  # columns stay whole (no vertical mixing)
    return np.rint(r[0] * (W - 1) / 255).astype(int)


def test_reads_the_paper_layout(fake_dataset):
    ds = StereoPairs(fake_dataset, "train")
    assert len(ds) == 6
    s = ds[0]
    assert s["top"].shape == (3, 64, W) and s["polar"].shape == (1, 64, W)
    assert s["disparity"].shape == (64, W)
    np.testing.assert_allclose(s["polar"][0, :, 0].numpy(), latitude_deg(64), atol=1e-5)
    np.testing.assert_array_equal(source_columns(s), np.arange(W))


def test_flip_roll_and_crop_keep_images_disparity_and_polar_together(fake_dataset):
    aug = Augment.only(hflip_prob=0.5, roll=True)
    ds = StereoPairs(fake_dataset, "train", crop_width=48, augment=aug, seed=3)
    flips = 0
    for epoch in range(3):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            s = ds[i]
            assert s["top"].shape == (3, 64, 48) and s["disparity"].shape == (64, 48)
            cols = source_columns(s)
            expected = 1.0 + 60.0 * cols / W
            np.testing.assert_allclose(s["disparity"][40].numpy(), expected, rtol=1e-6)
            # Rows never move: G codes the row, the invalid band stays at the top, polar = latitude.
            g = unnormalise(s["top"])[1][:, 0]
            np.testing.assert_array_equal(g, np.arange(64) * 255 // 63)
            assert float(s["disparity"][:8].abs().max()) == 0.0
            np.testing.assert_allclose(s["polar"][0, :, 5].numpy(), latitude_deg(64), atol=1e-5)
            # Bottom moved with the top: its R channel codes the same columns.
            np.testing.assert_array_equal(unnormalise(s["bottom"])[0][0], unnormalise(s["top"])[0][0])
            step = np.diff(cols) % W
            assert set(step) <= {1, W - 1}
            flips += step[0] == W - 1
    assert 0 < flips < 18  # both orientations occur


def _to_unit(x: torch.Tensor) -> torch.Tensor:
    """Undoes the ImageNet normalisation of 'ours' mode: back to 0..1 intensities."""
    mean = torch.tensor([0.485, 0.456, 0.406]).view(3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(3, 1, 1)
    return x * std + mean


def test_camera_mismatch_exposes_each_camera_on_its_own_within_its_bound(fake_dataset):
    aug = Augment.only(camera_mismatch=0.1)
    ratios = []
    for seed in range(8):
        s = StereoPairs(fake_dataset, "train", augment=aug, seed=seed)[1]
        top, bottom = _to_unit(s["top"])[:, 2:], _to_unit(s["bottom"])[:, :-2]
        ratios.append(float(bottom.mean() / top.mean()))
    # Brightness x contrast of two cameras, each within 1 +- 0.1: the means differ, but by less than
    # (1.1 / 0.9)^2 (clamping at 0 and 1 can only narrow it).
    assert max(abs(r - 1) for r in ratios) > 0.01, ratios
    assert all(0.9**2 / 1.1**2 - 1e-3 <= r <= 1.1**2 / 0.9**2 + 1e-3 for r in ratios), ratios


def test_sensor_noise_differs_per_camera_and_stays_within_its_sigma(fake_dataset):
    aug = Augment.only(noise_std=0.02)
    plain = StereoPairs(fake_dataset, "train")[1]
    a = StereoPairs(fake_dataset, "train", augment=aug, seed=3)[1]
    b = StereoPairs(fake_dataset, "train", augment=aug, seed=3)[1]
    assert torch.equal(a["top"], b["top"])  # seeded: the same sample twice is the same noise
    d_top = _to_unit(a["top"]) - _to_unit(plain["top"])
    d_bottom = _to_unit(a["bottom"]) - _to_unit(plain["bottom"])
    assert 0 < float(d_top.std()) <= 0.025 and 0 < float(d_bottom.std()) <= 0.025
    assert not torch.allclose(d_bottom[:, :-2], d_top[:, 2:], atol=1e-3)  # independent per camera


def test_resizes_to_the_model_height(fake_dataset):
    s = StereoPairs(fake_dataset, "val", height=32)[0]
    assert s["top"].shape == (3, 32, 64) and s["disparity"].shape == (32, 64)
    np.testing.assert_allclose(s["polar"][0, :, 0].numpy(), latitude_deg(32), atol=1e-5)
    assert set(np.unique(s["disparity"].numpy())) <= set(np.unique(1.0 + 60.0 * np.arange(W) / W).astype(np.float32)) | {0.0}


def test_epoch_sampler_splits_ranks_and_resumes():
    full = list(EpochSampler(10, seed=1))
    assert sorted(full) == list(range(10))
    ranks = [list(EpochSampler(10, seed=1, rank=r, world=3)) for r in range(3)]
    assert all(len(r) == 4 for r in ranks)
    assert set(sum(ranks, [])) == set(range(10))
    s = EpochSampler(10, seed=1)
    s.set_epoch(0, start=4)
    assert list(s) == full[4:]
    s.set_epoch(1)
    assert list(s) != full


def test_collate(fake_dataset):
    ds = StereoPairs(fake_dataset, "train", crop_width=32)
    b = collate([ds[0], ds[1]])
    assert b["top"].shape == (2, 3, 64, 32) and b["disparity"].shape == (2, 64, 32)
    assert b["valid"].shape == (2, 64, 32) and b["valid"].dtype == torch.bool
    assert b["index"].tolist() == [0, 1]


def test_valid_up_masks_are_read_and_move_with_the_disparity(dataset_factory):
    from conftest import fake_valid_mask

    plain = StereoPairs(dataset_factory({"train": 2}), "train")[0]
    np.testing.assert_array_equal(plain["valid"].numpy(), plain["disparity"].numpy() > 0)
    root = dataset_factory({"train": 2}, masks=True)
    s = StereoPairs(root, "train")[0]
    assert s["valid"].dtype == torch.bool
    np.testing.assert_array_equal(s["valid"].numpy(), fake_valid_mask())
    assert torch.equal(s["disparity"], plain["disparity"])
    half = StereoPairs(root, "train", height=32)[0]  # nearest-neighbour, like the disparity
    np.testing.assert_array_equal(half["valid"].numpy(), fake_valid_mask()[1::2, 1::2])
    (root / "train" / "valid_up" / "1.png").unlink()
    with pytest.raises(FileNotFoundError, match="valid_up"):
        StereoPairs(root, "train")


def test_mixed_pairs_index_both_parts_in_order(dataset_factory):
    from sd360_torch.data import MixedPairs

    photo = StereoPairs(dataset_factory({"train": 3}, masks=True), "train")
    plain = StereoPairs(dataset_factory({"train": 2}), "train")
    mixed = MixedPairs([photo, plain])
    assert len(mixed) == 5 and not mixed.has_masks
    for i, (part, j) in enumerate([(photo, 0), (photo, 1), (photo, 2), (plain, 0), (plain, 1)]):
        s = mixed[i]
        assert s["index"] == i
        torch.testing.assert_close(s["disparity"], part[j]["disparity"])
        torch.testing.assert_close(s["valid"], part[j]["valid"])
    with pytest.raises(IndexError):
        mixed[5]
    mixed.set_epoch(3)
    assert photo.epoch == plain.epoch == 3
