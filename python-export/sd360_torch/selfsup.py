"""Self-supervised losses for unlabeled top-bottom pairs (SPEC section 7: Monodepth2 on columns).

A top-bottom pair's epipolar lines are the image columns: with disparity `d` (degrees) the top
pixel in row `r` sees what the bottom camera sees in row `r - d·H/180` of the same column. The
bottom image warped that way reconstructs the top one wherever `d` is right, which is a training
signal without labels. Pixels get no photometric term where the reconstruction cannot be right:
their source row leaves the image, the bottom camera does not see them (occluded by something
nearer), or the unwarped bottom image already matches as well (textureless or static regions,
Monodepth2's auto-mask), which would otherwise pull the disparity towards zero.

Tensors are `B x C x H x W` RGB in [0, 1] (the images before the model's colour normalisation) and
`B x H x W` disparities in degrees. Columns wrap (equirectangular longitude); rows do not.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

SSIM_WEIGHT = 0.85
SMOOTHNESS_WEIGHT = 1e-3


def source_rows(disp: torch.Tensor) -> torch.Tensor:
    """The bottom-image row each top pixel reads: `r - d·H/180`."""
    h = disp.shape[-2]
    rows = torch.arange(h, dtype=disp.dtype, device=disp.device).view(1, h, 1)
    return rows - disp * (h / 180.0)


def warp_bottom_to_top(bottom: torch.Tensor, disp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The bottom image seen from the top camera, linear between rows, and where the source row
    lies inside the image (`B x H x W` bool)."""
    b, _, h, w = bottom.shape
    src = source_rows(disp)
    inside = (src >= 0) & (src <= h - 1)
    cols = torch.arange(w, dtype=disp.dtype, device=disp.device).view(1, 1, w).expand(b, h, w)
    # align_corners=True: -1 and 1 are the centres of the first and last row and column.
    grid = torch.stack((cols * (2.0 / max(w - 1, 1)) - 1.0, src * (2.0 / max(h - 1, 1)) - 1.0), dim=-1)
    warped = F.grid_sample(bottom, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return warped, inside


def occluded(disp: torch.Tensor, margin: float = 1e-3) -> torch.Tensor:
    """Top pixels the bottom camera cannot see (`B x H x W` bool).

    Nearer surfaces shift further up in the bottom view. A pixel is hidden when a pixel below it
    in its column reads a source row at or above its own: their rays meet or cross, and the one
    below, with the larger disparity, is in front."""
    src = source_rows(disp)
    # The smallest source row among the pixels strictly below each pixel.
    below = torch.flip(torch.cummin(torch.flip(src, dims=[-2]), dim=-2).values, dims=[-2])
    below = torch.cat((below[:, 1:], torch.full_like(below[:, :1], float("inf"))), dim=1)
    return src > below - margin


def _pad(x: torch.Tensor, p: int) -> torch.Tensor:
    """Columns wrapped (longitude), rows reflected (the poles are not neighbours)."""
    x = torch.cat((x[..., -p:], x, x[..., :p]), dim=-1)
    return F.pad(x, (0, 0, p, p), mode="reflect")


def ssim(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Per-pixel SSIM over 3x3 windows (Monodepth2's constants), `B x C x H x W`."""
    c1, c2 = 0.01**2, 0.03**2
    pool = lambda t: F.avg_pool2d(_pad(t, 1), 3, stride=1)  # noqa: E731
    mx, my = pool(x), pool(y)
    sx = pool(x * x) - mx * mx
    sy = pool(y * y) - my * my
    sxy = pool(x * y) - mx * my
    num = (2 * mx * my + c1) * (2 * sxy + c2)
    den = (mx * mx + my * my + c1) * (sx + sy + c2)
    return num / den


def photometric_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """`0.85·(1 − SSIM)/2 + 0.15·|pred − target|`, mean over channels: `B x H x W`."""
    structure = ((1 - ssim(pred, target)) / 2).clamp(0, 1).mean(1)
    return SSIM_WEIGHT * structure + (1 - SSIM_WEIGHT) * (pred - target).abs().mean(1)


def smoothness(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware smoothness of mean-normalised disparity: gradients count less across image edges.
    Columns wrap."""
    d = disp / (disp.mean(dim=(-2, -1), keepdim=True).abs() + 1e-7)
    dx = (d - d.roll(-1, dims=-1)).abs()
    dy = (d[:, :-1] - d[:, 1:]).abs()
    ix = (image - image.roll(-1, dims=-1)).abs().mean(1)
    iy = (image[:, :, :-1] - image[:, :, 1:]).abs().mean(1)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def photometric_mask(top: torch.Tensor, bottom: torch.Tensor, disp: torch.Tensor) -> torch.Tensor:
    """Where the photometric term applies (`B x H x W` bool): source inside the image, not
    occluded, and warping explains more than the unwarped bottom image does."""
    warped, inside = warp_bottom_to_top(bottom, disp)
    return _mask(top, bottom, disp, photometric_error(warped, top), inside)


def _mask(top, bottom, disp, error, inside) -> torch.Tensor:
    """`photometric_mask` from the warp's error and validity, already computed."""
    return inside & ~occluded(disp) & (error < photometric_error(bottom, top))


def _masked_photometric(top, bottom, disp) -> tuple[torch.Tensor, torch.Tensor]:
    warped, inside = warp_bottom_to_top(bottom, disp)
    error = photometric_error(warped, top)
    with torch.no_grad():
        mask = _mask(top, bottom, disp.detach(), error.detach(), inside)
    return (error * mask).sum() / mask.sum().clamp(min=1), mask


def selfsup_loss(top: torch.Tensor, bottom: torch.Tensor, disp: torch.Tensor,
                 smooth_weight: float = SMOOTHNESS_WEIGHT, scales: tuple[int, ...] = (1,)
                 ) -> tuple[torch.Tensor, dict]:
    """Masked photometric error of the reconstruction plus edge-aware smoothness; with the parts
    (`photometric`, `smoothness`, `kept`: the fraction of pixels the photometric term used, and
    `mask`: those pixels, at full resolution).

    `scales` > 1 add the same error on images and disparity average-pooled by that factor (the
    mean over scales is the term). A bilinear warp's gradient sees one row either side, so at full
    resolution a disparity more than a row off cannot tell which way to move; at a quarter of the
    resolution the same error in degrees is a quarter of a row. Disparity is in degrees, so the
    pooled map needs no rescaling."""
    photo, mask = _masked_photometric(top, bottom, disp)
    terms = [photo]
    for s in scales:
        if s == 1:
            continue
        pool = lambda t: F.avg_pool2d(t, s)  # noqa: E731
        terms.append(_masked_photometric(pool(top), pool(bottom), pool(disp[:, None])[:, 0])[0])
    photo = torch.stack(terms).mean()
    kept = mask.float().mean()
    smooth = smoothness(disp, top)
    loss = photo + smooth_weight * smooth
    return loss, {"photometric": float(photo.detach()), "smoothness": float(smooth.detach()), "kept": float(kept),
                  "mask": mask}


def photometric_ratio(top: torch.Tensor, bottom: torch.Tensor, disp: torch.Tensor,
                      pole_crop: float = 0.05) -> torch.Tensor:
    """SPEC section 5's photometric check per pair (`B`): grey L1 of the warped bottom image against
    the top one over rows cropped `pole_crop` at each pole, divided by the same at zero disparity."""
    grey = lambda t: (0.299 * t[:, 0] + 0.587 * t[:, 1] + 0.114 * t[:, 2])  # noqa: E731
    warped, _ = warp_bottom_to_top(bottom, disp)
    h = top.shape[-2]
    crop = int(round(h * pole_crop))
    rows = slice(crop, h - crop)
    err = (grey(warped) - grey(top)).abs()[:, rows].mean(dim=(-2, -1))
    zero = (grey(bottom) - grey(top)).abs()[:, rows].mean(dim=(-2, -1))
    return err / zero.clamp(min=1e-12)
