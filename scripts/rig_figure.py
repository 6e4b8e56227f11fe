#!/usr/bin/env python3
"""Issue 18's figure and table from scripts/rig_experiment.sh's results.

    python3 scripts/rig_figure.py [data/rig_experiment] [-o docs/figures/rig_alignment.svg]

Per rendered rig error: the rotation `sd360 align` found (from pairs 0-3) against the truth in the
split's meta.json, and the depth MAE of the network and of semi-global matching on all pairs,
without and with the rig. Two panels, depth MAE against tilt; the perfectly built rig's figure as a
dashed line. Only the standard library (SVG by hand), so it can be re-made wherever the data is.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
W, H = 330, 230
ML, MR, MT, MB = 56, 14, 30, 42


def angle_between(a: list[list[float]], b: list[list[float]]) -> float:
    """Degrees between two rotation matrices (row-major)."""
    trace = sum(a[i][k] * b[i][k] for i in range(3) for k in range(3))
    return math.degrees(math.acos(max(-1.0, min(1.0, (trace - 1.0) / 2.0))))


def load(root: Path) -> list[dict]:
    rows = []
    for d in sorted(root.glob("tilt*"), key=lambda p: float(p.name[4:])):
        meta = json.loads((d / "test/meta.json").read_text())
        rig = json.loads((d / "rig.json").read_text())
        m = meta["misalign"]
        row = {
            "tilt": m["tilt_deg"],
            "yaw": m["yaw_deg"],
            "rotation_error": angle_between(rig["bottom_to_top"]["matrix"], m["bottom_to_top"]),
            "sigma": rig["estimate"]["sigma_deg"],
            "pairs": meta["count"],
        }
        for method in ("network", "sgm"):
            for kind in ("raw", "rig"):
                f = d / f"eval_{method}_{kind}.json"
                if f.exists():
                    o = json.loads(f.read_text())["overall"]
                    row[f"{method}_{kind}"] = (o["disp_mae"], o["depth_mae"])
        rows.append(row)
    return rows


def panel(x0: float, title: str, rows: list[dict], method: str) -> list[str]:
    pts_raw = [(r["tilt"], r[f"{method}_raw"][1]) for r in rows if f"{method}_raw" in r]
    pts_rig = [(r["tilt"], r[f"{method}_rig"][1]) for r in rows if f"{method}_rig" in r]
    perfect = next((r[f"{method}_raw"][1] for r in rows if r["tilt"] == 0 and f"{method}_raw" in r), None)
    top = max([y for _, y in pts_raw + pts_rig] + [0.1])
    step = next(s for s in (0.05, 0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 5.0) if top / s <= 6)
    ymax = step * math.ceil(top / step)
    xmax = max([x for x, _ in pts_raw] + [1.0])
    sx = lambda x: x0 + ML + (W - ML - MR) * x / xmax
    sy = lambda y: MT + (H - MT - MB) * (1 - y / ymax)
    out = [f'<text x="{x0 + W / 2}" y="18" text-anchor="middle" font-size="13">{title}</text>']
    out.append(f'<line x1="{sx(0)}" y1="{sy(0)}" x2="{sx(xmax)}" y2="{sy(0)}" stroke="#000"/>')
    out.append(f'<line x1="{sx(0)}" y1="{sy(0)}" x2="{sx(0)}" y2="{sy(ymax)}" stroke="#000"/>')
    for i in range(round(ymax / step) + 1):
        y = step * i
        out.append(f'<text x="{sx(0) - 4}" y="{sy(y) + 4}" text-anchor="end" font-size="10">{y:.2f}</text>')
    for x in sorted({x for x, _ in pts_raw}):
        out.append(f'<text x="{sx(x)}" y="{sy(0) + 14}" text-anchor="middle" font-size="10">{x:g}</text>')
    out.append(f'<text x="{x0 + ML + (W - ML - MR) / 2}" y="{H - 6}" text-anchor="middle" font-size="11">tilt of the bottom camera, ° (turn = 5 x tilt)</text>')
    out.append(f'<text x="{x0 + 12}" y="{MT + (H - MT - MB) / 2}" font-size="11" transform="rotate(-90 {x0 + 12} {MT + (H - MT - MB) / 2})" text-anchor="middle">depth MAE, m</text>')
    if perfect is not None:
        out.append(f'<line x1="{sx(0)}" y1="{sy(perfect)}" x2="{sx(xmax)}" y2="{sy(perfect)}" stroke="#2ca02c" stroke-dasharray="4 3"/>')
    for pts, colour in ((pts_raw, "#d62728"), (pts_rig, "#1f77b4")):
        path = " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in pts)
        out.append(f'<polyline points="{path}" fill="none" stroke="{colour}" stroke-width="2"/>')
        out += [f'<circle cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="2.5" fill="{colour}"/>' for x, y in pts]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data", nargs="?", default=ROOT / "data/rig_experiment", type=Path)
    ap.add_argument("-o", "--out", default=ROOT / "docs/figures/rig_alignment.svg", type=Path)
    a = ap.parse_args()
    rows = load(a.data)
    print("| tilt ° | turn ° | rotation error ° | network depth MAE m: raw / with rig | sgm depth MAE m: raw / with rig | network disp MAE °: raw / with rig |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        n, s = r.get("network_raw"), r.get("sgm_raw")
        nr, sr = r.get("network_rig"), r.get("sgm_rig")
        fmt = lambda v, i: f"{v[i]:.3f}" if v else "-"
        print(f"| {r['tilt']:g} | {r['yaw']:g} | {r['rotation_error']:.3f} | {fmt(n, 1)} / {fmt(nr, 1)} | {fmt(s, 1)} / {fmt(sr, 1)} | {fmt(n, 0)} / {fmt(nr, 0)} |")
    body = panel(0, "network (default model)", rows, "network") + panel(W, "semi-global matching", rows, "sgm")
    legend = [
        f'<line x1="{ML + 10}" y1="{MT + 6}" x2="{ML + 30}" y2="{MT + 6}" stroke="#d62728" stroke-width="2"/><text x="{ML + 34}" y="{MT + 10}" font-size="10">as rendered</text>',
        f'<line x1="{ML + 10}" y1="{MT + 20}" x2="{ML + 30}" y2="{MT + 20}" stroke="#1f77b4" stroke-width="2"/><text x="{ML + 34}" y="{MT + 24}" font-size="10">with sd360 align\'s rig</text>',
        f'<line x1="{ML + 10}" y1="{MT + 34}" x2="{ML + 30}" y2="{MT + 34}" stroke="#2ca02c" stroke-dasharray="4 3"/><text x="{ML + 34}" y="{MT + 38}" font-size="10">perfectly built rig</text>',
    ]
    svg = f'<svg xmlns="http://www.w3.org/2000/svg" width="{2 * W}" height="{H}" font-family="sans-serif"><rect width="100%" height="100%" fill="#fff"/>' + "".join(body + legend) + "</svg>\n"
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(svg)
    print(f"figure: {a.out}")


if __name__ == "__main__":
    main()
