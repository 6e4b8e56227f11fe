#!/usr/bin/env python3
"""Render a point cloud written by `sd360` (PLY: float x y z, uchar red green blue) to a PNG.

A picture for a README or a report, where opening MeshLab is not possible: a perspective view
from above and outside the room, a z-buffer, square splats, and the ceiling cut away so the
floor and the furniture show. Several clouds given together are drawn side by side from the
same camera (for example the prediction next to the ground truth), each with its title.

    scripts/render_cloud.py pred.ply gt.ply --titles "sd360,ground truth" -o cloud.png

Needs numpy and Pillow (both in the project's venv).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

PLY_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        data = path.read_bytes()
    except OSError as e:
        raise SystemExit(f"{path}: {e.strerror}")
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise SystemExit(f"{path}: not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    fmt = next((l.split()[1] for l in header if l.startswith("format ")), "")
    props = [l.split()[-1] for l in header if l.startswith("property ")]
    count = next((int(l.split()[-1]) for l in header if l.startswith("element vertex ")), None)
    if props != ["x", "y", "z", "red", "green", "blue"] or count is None:
        raise SystemExit(f"{path}: expected sd360's vertex layout (x y z red green blue), got {props}")
    body = data[end + len(b"end_header\n"):]
    if fmt == "binary_little_endian":
        if len(body) < count * PLY_DTYPE.itemsize:
            raise SystemExit(f"{path}: truncated ({len(body)} bytes for {count} points)")
        v = np.frombuffer(body, PLY_DTYPE, count)
        xyz = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64)
        rgb = np.stack([v["r"], v["g"], v["b"]], 1)
    elif fmt == "ascii":
        a = np.loadtxt(body.decode().splitlines()[:count], ndmin=2)
        xyz, rgb = a[:, :3], a[:, 3:6].astype(np.uint8)
    else:
        raise SystemExit(f"{path}: unsupported PLY format {fmt!r}")
    keep = np.isfinite(xyz).all(1)
    return xyz[keep], rgb[keep]


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rows: camera right, down, forward (z up world)."""
    f = target - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    return np.stack([r, d, f])


def render(xyz, rgb, eye, target, size, fov_deg, splat, background):
    w, h = size
    cam = (xyz - eye) @ look_at(eye, target).T
    front = cam[:, 2] > 1e-3
    cam, rgb = cam[front], rgb[front]
    focal = 0.5 * w / math.tan(math.radians(fov_deg) / 2)
    u = (focal * cam[:, 0] / cam[:, 2] + w / 2).astype(np.int64)
    v = (focal * cam[:, 1] / cam[:, 2] + h / 2).astype(np.int64)
    # Far to near, so nearer points overwrite farther ones; every splat offset takes part.
    order = np.argsort(-cam[:, 2])
    u, v, rgb, depth = u[order], v[order], rgb[order], cam[order, 2]
    # Light shading by distance keeps surfaces apart where colours are alike.
    shade = np.clip(1.15 - 0.25 * (depth - depth.min()) / max(np.ptp(depth), 1e-6), 0.6, 1.0)
    colour = (rgb * shade[:, None]).astype(np.uint8)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = background
    zbuf = np.full((h, w), np.inf)
    for dy in range(splat):
        for dx in range(splat):
            uu, vv = u + dx - splat // 2, v + dy - splat // 2
            ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
            uu, vv, dd, cc = uu[ok], vv[ok], depth[ok], colour[ok]
            # Last write wins within one assignment; points are sorted far to near.
            nearer = dd < zbuf[vv, uu]
            img[vv[nearer], uu[nearer]] = cc[nearer]
            zbuf[vv[nearer], uu[nearer]] = dd[nearer]
    return img


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("clouds", nargs="+", type=Path, help="PLY files from sd360 (drawn side by side)")
    p.add_argument("-o", "--out", type=Path, required=True, help="output PNG")
    p.add_argument("--titles", help="comma-separated titles, one per cloud")
    p.add_argument("--size", default="640x480", help="pixels per view, WxH")
    p.add_argument("--azimuth", type=float, default=35.0, help="degrees around the vertical axis")
    p.add_argument("--elevation", type=float, default=50.0, help="degrees above the horizon")
    p.add_argument("--distance", type=float, help="metres from the room centre (default: from the first cloud)")
    p.add_argument("--ceiling-cut", type=float, default=0.6,
                   help="drop points higher than this many metres above the top camera")
    p.add_argument("--fov", type=float, default=55.0, help="horizontal field of view, degrees")
    p.add_argument("--splat", type=int, default=2, help="point size in pixels")
    p.add_argument("--frame-from", type=int, default=0,
                   help="which cloud (0-based) places the camera, e.g. the ground truth's")
    a = p.parse_args(argv)
    w, h = (int(s) for s in a.size.lower().split("x"))
    titles = a.titles.split(",") if a.titles else [c.stem for c in a.clouds]
    if len(titles) != len(a.clouds):
        raise SystemExit(f"{len(titles)} titles for {len(a.clouds)} clouds")

    clouds = []
    for path in a.clouds:
        xyz, rgb = read_ply(path)
        keep = xyz[:, 2] <= a.ceiling_cut
        if not keep.any():
            raise SystemExit(f"{path}: no points below the ceiling cut ({a.ceiling_cut} m)")
        clouds.append((xyz[keep], rgb[keep]))
    # One camera for all views, placed from one cloud, so they compare like for like.
    if not 0 <= a.frame_from < len(clouds):
        raise SystemExit(f"--frame-from {a.frame_from}: there are {len(clouds)} clouds")
    ref = clouds[a.frame_from][0]
    target = np.median(ref, 0)
    radius = np.quantile(np.linalg.norm(ref[:, :2] - target[:2], axis=1), 0.95)
    dist = a.distance or 3.0 * radius
    az, el = math.radians(a.azimuth), math.radians(a.elevation)
    eye = target + dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    views = []
    for (xyz, rgb), title in zip(clouds, titles):
        img = Image.fromarray(render(xyz, rgb, eye, target, (w, h), a.fov, a.splat, (24, 24, 28)))
        ImageDraw.Draw(img).text((10, 8), title, fill=(235, 235, 235))
        views.append(img)
    sheet = Image.new("RGB", (w * len(views), h))
    for i, img in enumerate(views):
        sheet.paste(img, (i * w, 0))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(a.out.name + ".tmp")
    sheet.save(tmp, format="PNG")
    tmp.replace(a.out)  # never a half-written picture
    print(f"{a.out}: {len(views)} view(s), {sum(len(c[0]) for c in clouds)} points")
    return 0


if __name__ == "__main__":
    sys.exit(main())
