"""The self-supervised losses of `sd360 adapt` against hand-computed cases."""

import math

import torch
import torch.nn.functional as F

from sd360_torch import selfsup

H, W = 64, 128
ROW_DEG = 180.0 / H  # one row of disparity, degrees


def texture(seed: int = 0, b: int = 1) -> torch.Tensor:
    """A smooth random RGB texture in [0, 1] (blurred noise: SSIM needs structure, a warp needs
    values between rows to be meaningful)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b, 3, H, W, generator=g)
    x = F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="circular"), 3, stride=1)
    return (x - x.amin()) / (x.amax() - x.amin())


def shifted(bottom: torch.Tensor, rows: int) -> torch.Tensor:
    """The top image of a scene at constant disparity `rows` rows: top row r is bottom row r - rows."""
    top = bottom.clone()
    top[:, :, rows:] = bottom[:, :, : H - rows]
    return top


def test_a_constant_disparity_moves_rows_by_d_h_over_180():
    bottom = texture()
    for rows in (0, 1, 3, 10):
        disp = torch.full((1, H, W), rows * ROW_DEG)
        warped, inside = selfsup.warp_bottom_to_top(bottom, disp)
        torch.testing.assert_close(warped[:, :, rows:], bottom[:, :, : H - rows], atol=1e-5, rtol=0)
        assert inside[:, rows:].all() and not inside[:, :rows].any()
    # Half a row: the mean of the two rows either side, by hand.
    disp = torch.full((1, H, W), 2.5 * ROW_DEG)
    warped, _ = selfsup.warp_bottom_to_top(bottom, disp)
    r, c = 20, 37
    want = 0.5 * (bottom[0, :, r - 2, c] + bottom[0, :, r - 3, c])
    torch.testing.assert_close(warped[0, :, r, c], want, atol=1e-5, rtol=0)


def test_the_loss_is_lowest_at_the_true_disparity():
    bottom = texture(1)
    top = shifted(bottom, 4)
    true = 4 * ROW_DEG
    def loss(d):
        warped, _ = selfsup.warp_bottom_to_top(bottom, torch.full((1, H, W), d))
        return float(selfsup.photometric_error(warped, top)[:, 8:].mean())
    at_true = loss(true)
    for off in (-2.0, -1.0, -0.5, 0.5, 1.0, 2.0):
        assert loss(true + off * ROW_DEG) > at_true + 1e-3, off
    assert at_true < 1e-4
    # The full loss (masks and smoothness) prefers it too, and its gradient exists and is finite.
    d = torch.full((1, H, W), true + 0.7 * ROW_DEG, requires_grad=True)
    total, parts = selfsup.selfsup_loss(top, bottom, d)
    total.backward()
    assert torch.isfinite(d.grad).all() and d.grad.abs().sum() > 0
    assert 0 < parts["kept"] <= 1
    right, _ = selfsup.selfsup_loss(top, bottom, torch.full((1, H, W), true))
    assert float(right) < float(total.detach())


def test_photometric_ratio_is_zero_at_the_truth_and_one_at_zero():
    bottom = texture(2)
    top = shifted(bottom, 3)
    ratio = selfsup.photometric_ratio(top, bottom, torch.full((1, H, W), 3 * ROW_DEG))
    assert float(ratio) < 1e-4
    assert math.isclose(float(selfsup.photometric_ratio(top, bottom, torch.zeros(1, H, W))), 1.0, abs_tol=1e-6)


def test_occlusion_marks_what_a_nearer_surface_hides():
    # Background at 2 rows, a near band (rows 30..39) at 8 rows. The band shifts 6 rows further up
    # in the bottom view and covers the background just above it: top rows 24..29 read bottom rows
    # 22..27, which the band's rows 30..35 read too, and the band is in front.
    disp = torch.full((1, H, W), 2 * ROW_DEG)
    disp[:, 30:40] = 8 * ROW_DEG
    occ = selfsup.occluded(disp)
    rows = occ[0, :, 5].nonzero().flatten().tolist()
    assert rows == list(range(24, 30)), rows
    assert (occ == occ[:, :, :1]).all()
    # A constant or smoothly varying disparity hides nothing.
    assert not selfsup.occluded(torch.full((1, H, W), 5.0)).any()
    ramp = torch.linspace(0, 3, H).view(1, H, 1).expand(1, H, W).contiguous()
    assert not selfsup.occluded(ramp).any()


def test_masks_drop_sources_outside_the_image_and_textureless_pixels():
    bottom = texture(3)
    top = shifted(bottom, 5)
    mask = selfsup.photometric_mask(top, bottom, torch.full((1, H, W), 5 * ROW_DEG))
    assert not mask[:, :5].any(), "rows whose source is above the image"
    assert mask[:, 8:].float().mean() > 0.9
    # A flat image: the unwarped bottom explains it as well, so nothing is used.
    flat = torch.full((1, 3, H, W), 0.5)
    assert not selfsup.photometric_mask(flat, flat, torch.full((1, H, W), 2.0)).any()
    # The loss on a fully masked pair is the smoothness alone, finite.
    loss, parts = selfsup.selfsup_loss(flat, flat, torch.full((1, H, W), 2.0, requires_grad=True))
    assert parts["kept"] == 0 and torch.isfinite(loss)


def test_smoothness_wraps_columns_and_ignores_image_edges():
    img = torch.zeros(1, 3, H, W)
    img[..., W // 2:] = 1.0  # a strong vertical edge at W/2 (and, wrapped, at 0)
    step = torch.ones(1, H, W)
    step[..., W // 2:] = 2.0
    at_edge = float(selfsup.smoothness(step, img))
    moved = float(selfsup.smoothness(step.roll(W // 4, dims=-1), img))
    assert at_edge < moved
    assert float(selfsup.smoothness(torch.full((1, H, W), 3.0), img)) == 0.0


def test_coarser_scales_pull_a_disparity_rows_off_back_toward_the_truth():
    # A fine texture (no blur): at full resolution a guess two rows off sees unrelated rows and
    # the bilinear warp's gradient (one row either side) points the wrong way; on images pooled by
    # 2 and 4 the same error in degrees is a row or half a row, and the mean over scales points
    # toward the truth.
    g = torch.Generator().manual_seed(5)
    bottom = torch.rand(1, 3, H, W, generator=g)
    top = shifted(bottom, 8)

    def slope(scales):
        offset = torch.zeros((), requires_grad=True)
        disp = torch.full((1, H, W), 10 * ROW_DEG) + offset
        loss, _ = selfsup.selfsup_loss(top, bottom, disp, smooth_weight=0.0, scales=scales)
        loss.backward()
        return float(offset.grad)

    # Too far (10 rows for 8): the loss should fall as the disparity falls (a positive slope).
    assert slope((1,)) < 0 < slope((1, 2, 4))
    # At the truth the multi-scale loss is as low as it gets.
    at = lambda d, s: float(selfsup.selfsup_loss(top, bottom, torch.full((1, H, W), d * ROW_DEG), 0.0, s)[0])  # noqa: E731
    assert at(8, (1, 2, 4)) < min(at(d, (1, 2, 4)) for d in (5, 6, 7, 9, 10, 11))
