#!/usr/bin/env python3
"""The README's pictures of the shipped model on one test pair, made with the `sd360` binary.

    .venv/bin/python scripts/readme_figures.py [--data data/synth256 --split test --index 0]

writes docs/figures/pair.png (top image, predicted depth, ground truth depth, error; one colour
scale for both depths) and docs/figures/cloud.png (the predicted and the true point cloud from
the same camera, see scripts/render_cloud.py). Ground truth goes through the same tool: `sd360
depth` turns its disparity into depth, `sd360 pointcloud` makes its cloud.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
from PIL import Image, ImageDraw

ROOT = Path(__file__).resolve().parents[1]
ERROR_SCALE_M = 1.0  # the error panel spans 0 .. this many metres


def run(*args) -> None:
    proc = subprocess.run([str(a) for a in args], capture_output=True, text=True)
    if proc.returncode:
        raise SystemExit(f"{' '.join(map(str, args))} failed:\n{proc.stderr}")


def read_depth(path: Path) -> np.ndarray:
    channels = OpenEXR.File(str(path)).channels()
    return np.asarray(channels["Y"].pixels, np.float32)


def colour(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Turbo, near = warm (as `sd360 --preview`), on a shared log scale; invalid pixels black."""
    valid = np.isfinite(depth) & (depth > 0)
    t = np.zeros_like(depth)
    t[valid] = (np.log(depth[valid]) - np.log(lo)) / (np.log(hi) - np.log(lo))
    u8 = (255 * (1 - np.clip(t, 0, 1))).astype(np.uint8)
    rgb = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    rgb[~valid] = 0
    return rgb


def label(img: np.ndarray, text: str) -> Image.Image:
    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    d.rectangle((0, 0, 8 + 6 * len(text), 16), fill=(0, 0, 0))
    d.text((4, 3), text, fill=(255, 255, 255))
    return im


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=ROOT / "data" / "synth256")
    p.add_argument("--split", default="test")
    p.add_argument("--index", type=int, default=0)
    p.add_argument("--sd360", type=Path, default=ROOT / "target" / "release" / "sd360")
    p.add_argument("--model", type=Path, help="default: the model built into sd360")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    a = p.parse_args(argv)
    split = a.data / a.split
    top, bottom = split / "image_up" / f"{a.index}.png", split / "image_down" / f"{a.index}.png"
    gt_disp = split / "disp_up" / f"{a.index}.npy"
    for f in (top, bottom, gt_disp, a.sd360):
        if not f.exists():
            raise SystemExit(f"{f}: not found")
    a.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        model = ["--model", a.model] if a.model else []
        run(a.sd360, "infer", top, bottom, "-o", t / "pred.exr", "--ply", t / "pred.ply", *model)
        run(a.sd360, "depth", gt_disp, "-o", t / "gt.exr")
        run(a.sd360, "pointcloud", t / "gt.exr", "--color", top, "-o", t / "gt.ply")
        pred, gt = read_depth(t / "pred.exr"), read_depth(t / "gt.exr")
        valid = np.isfinite(gt) & (gt > 0)
        lo, hi = np.quantile(gt[valid], [0.02, 0.98])
        err = np.where(valid, np.abs(pred - gt), np.nan)
        err_u8 = (255 * np.clip(np.nan_to_num(err) / ERROR_SCALE_M, 0, 1)).astype(np.uint8)
        err_rgb = cv2.applyColorMap(err_u8, cv2.COLORMAP_INFERNO)[..., ::-1].copy()
        err_rgb[~valid] = 0
        panels = [
            label(np.asarray(Image.open(top).convert("RGB")), "top camera image"),
            label(colour(pred, lo, hi), "sd360 depth (default model)"),
            label(colour(gt, lo, hi), f"ground truth ({lo:.1f}-{hi:.1f} m, log scale)"),
            label(err_rgb, f"|error|, black 0 .. yellow {ERROR_SCALE_M:g} m"),
        ]
        h, w = pred.shape
        sheet = Image.new("RGB", (w * 2, h * 2))
        for i, im in enumerate(panels):
            sheet.paste(im.resize((w, h)), ((i % 2) * w, (i // 2) * h))
        sheet.save(a.out / "pair.png")
        run(sys.executable, ROOT / "scripts" / "render_cloud.py", t / "pred.ply", t / "gt.ply",
            "--titles", "sd360 (default model),ground truth", "--frame-from", 1, "-o", a.out / "cloud.png")
    m = np.nanmean(err)
    print(f"{a.out / 'pair.png'}, {a.out / 'cloud.png'}: depth MAE on this pair {m:.3f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
