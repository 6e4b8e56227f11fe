import numpy as np
import pytest
import torch

from sd360_torch.preprocess import (IMAGENET_MEAN, IMAGENET_STD, crop_wrap, latitude_deg, polar_map,
                                    preprocess_image, wrap_pad)


def test_latitude_rows():
    lat = latitude_deg(512)
    assert lat[0] == pytest.approx(89.82421875)
    assert lat[-1] == pytest.approx(-89.82421875)
    assert lat[255] == pytest.approx(180 / 1024)
    p = polar_map(64, 10)
    assert p.shape == (1, 64, 10) and p.dtype == np.float32
    assert np.all(p[0] == p[0, :, :1])  # constant along each row


def test_colour_modes():
    img = np.zeros((2, 2, 3), np.uint8)
    img[0, 0] = (255, 128, 0)
    ours = preprocess_image(img, "ours")
    ref = preprocess_image(img, "reference")
    gray = preprocess_image(img, "reference_gray")
    assert ours.shape == (3, 2, 2)
    assert ours[0, 0, 0].item() == pytest.approx((1.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0])
    assert ours[1, 0, 0].item() == pytest.approx((128 / 255 - IMAGENET_MEAN[1]) / IMAGENET_STD[1])
    # The reference quirk: 0..255 values normalised with the [0, 1] statistics.
    assert ref[0, 0, 0].item() == pytest.approx((255.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0], rel=1e-6)
    assert ref[2, 1, 1].item() == pytest.approx(-IMAGENET_MEAN[2] / IMAGENET_STD[2])
    g = 0.2125 * 255 + 0.7154 * 128
    assert torch.allclose(gray[:, 0, 0], torch.full((3,), g), rtol=1e-5)
    assert float(gray[:, 1, 1].abs().max()) == 0.0
    with pytest.raises(ValueError):
        preprocess_image(img, "imagenet")


def test_wrap_pad_is_circular_and_crop_undoes_it():
    x = torch.arange(2 * 3 * 64, dtype=torch.float32).view(1, 2, 3, 64)
    p = wrap_pad(x, 8)
    assert p.shape[-1] == 80
    assert torch.equal(p[..., :8], x[..., -8:]) and torch.equal(p[..., -8:], x[..., :8])
    assert torch.equal(crop_wrap(p, 8), x)
    quarter = p[..., ::4]  # an output at W/4, like the cost volume
    assert torch.equal(crop_wrap(quarter, 8, scale=4), x[..., ::4])
