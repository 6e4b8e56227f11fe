#!/usr/bin/env python3
"""The default model's learning curve, from the trainer's log, as an SVG for the README.

    python3 scripts/learning_curve.py [runs/default256/metrics.jsonl] [-o docs/figures/learning_curve.svg]
        [--x-max 20000]

Three panels against samples seen: the training loss (mean of each 500-step window of logged
steps: one logged step alone is one batch of 2, far too noisy to read), the validation disparity
MAE, and the validation depth MAE and RMSE (the trainer's validation: 16 images, every 250 steps).
A dashed line marks each change of learning rate; a ring marks the weights `best.pt` holds. Only the
standard library: the figure has to be re-made wherever the log is, without plotting packages.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from xml.sax.saxutils import escape

ROOT = Path(__file__).resolve().parents[1]
PANEL_W, PANEL_H = 300, 210
MARGIN_L, MARGIN_R, MARGIN_T, MARGIN_B = 52, 14, 30, 40
LOSS_WINDOW_STEPS = 500
COLOURS = ("#1f77b4", "#d62728", "#2ca02c")


def read_log(path: Path) -> tuple[list[dict], list[dict], list[tuple[int, float]], dict | None]:
    """Validation and training records (last record per step wins: a resumed run may repeat
    steps after its last checkpoint), learning-rate changes as (samples, lr), and the best record."""
    val: dict[int, dict] = {}
    train: dict[int, dict] = {}
    best = None
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        r = json.loads(line)
        event = r.get("event")
        if event == "val":
            val[r["global_step"]] = r
        elif event == "train":
            train[r["global_step"]] = r
        elif event == "stop" and r.get("best"):
            best = r["best"]
    train_rows = [train[k] for k in sorted(train)]
    changes, lr = [], None
    for r in train_rows:
        if lr is not None and r["lr"] != lr:
            changes.append((r["samples_seen"], r["lr"]))
        lr = r["lr"]
    return [val[k] for k in sorted(val)], train_rows, changes, best


def windowed_loss(train: list[dict]) -> list[tuple[float, float]]:
    """(mean samples, mean loss) per window of LOSS_WINDOW_STEPS steps with at least 5 logged steps."""
    windows: dict[int, list[dict]] = {}
    for r in train:
        windows.setdefault(r["global_step"] // LOSS_WINDOW_STEPS, []).append(r)
    out = []
    for k in sorted(windows):
        rows = windows[k]
        if len(rows) >= 5:
            out.append((sum(r["samples_seen"] for r in rows) / len(rows),
                        sum(r["loss"] for r in rows) / len(rows)))
    return out


def nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    span = max(hi - lo, 1e-12)
    raw = span / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def fmt(v: float) -> str:
    return f"{v:,.0f}" if abs(v) >= 100 else f"{v:g}"


def panel(x0: float, title: str, ylabel: str, series: list[tuple[str, list[tuple[float, float]]]],
          x_max: float, changes: list[tuple[int, float]], best_x: float | None) -> list[str]:
    """One panel's SVG elements; series = [(legend, [(samples, value)])]."""
    pw, ph = PANEL_W - MARGIN_L - MARGIN_R, PANEL_H - MARGIN_T - MARGIN_B
    values = [v for _, pts in series for _, v in pts]
    y_lo, y_hi = 0.0, max(values) * 1.05
    sx = lambda x: x0 + MARGIN_L + pw * x / x_max  # noqa: E731
    sy = lambda y: MARGIN_T + ph * (1 - (y - y_lo) / (y_hi - y_lo))  # noqa: E731
    out = [f'<text x="{x0 + MARGIN_L + pw / 2}" y="18" text-anchor="middle" font-weight="bold">'
           f'{escape(title)}</text>',
           f'<rect x="{x0 + MARGIN_L}" y="{MARGIN_T}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>']
    for t in nice_ticks(y_lo, y_hi):
        out.append(f'<line x1="{x0 + MARGIN_L}" x2="{x0 + MARGIN_L + pw}" y1="{sy(t):.1f}" y2="{sy(t):.1f}" '
                   f'stroke="#ddd"/>')
        out.append(f'<text x="{x0 + MARGIN_L - 4}" y="{sy(t) + 4:.1f}" text-anchor="end">{fmt(t)}</text>')
    for t in nice_ticks(0, x_max, 4):
        out.append(f'<text x="{sx(t):.1f}" y="{MARGIN_T + ph + 14}" text-anchor="middle">{fmt(t)}</text>')
    out.append(f'<text x="{x0 + MARGIN_L + pw / 2}" y="{PANEL_H - 6}" text-anchor="middle">samples seen</text>')
    out.append(f'<text transform="translate({x0 + 12},{MARGIN_T + ph / 2}) rotate(-90)" '
               f'text-anchor="middle">{escape(ylabel)}</text>')
    for samples, lr in changes:
        out.append(f'<line x1="{sx(samples):.1f}" x2="{sx(samples):.1f}" y1="{MARGIN_T}" y2="{MARGIN_T + ph}" '
                   f'stroke="#888" stroke-dasharray="4 3"/>')
        out.append(f'<text x="{sx(samples) - 3:.1f}" y="{MARGIN_T + 11}" text-anchor="end" fill="#666">'
                   f'lr {lr:g}</text>')
    for i, (legend, pts) in enumerate(series):
        colour = COLOURS[i % len(COLOURS)]
        path = " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in pts)
        out.append(f'<polyline points="{path}" fill="none" stroke="{colour}" stroke-width="1.5"/>')
        if best_x is not None:
            for x, y in pts:
                if x == best_x:
                    out.append(f'<circle cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="4" fill="none" '
                               f'stroke="{colour}" stroke-width="1.5"/>')
        if len(series) > 1:
            ly = MARGIN_T + ph - 10 - 14 * (len(series) - 1 - i)
            out.append(f'<line x1="{x0 + MARGIN_L + 8}" x2="{x0 + MARGIN_L + 24}" y1="{ly - 4}" y2="{ly - 4}" '
                       f'stroke="{colour}" stroke-width="2"/>')
            out.append(f'<text x="{x0 + MARGIN_L + 28}" y="{ly}">{escape(legend)}</text>')
    return out


def render(log: Path, x_max: float | None = None) -> str:
    """The SVG text; the x axis runs to x_max samples (default: the last logged)."""
    val, train, changes, best = read_log(log)
    if not val:
        raise SystemExit(f"{log}: no validation records")
    x_max = max([x_max or 0] + [r["samples_seen"] for r in val + train])
    best_x = None
    if best is not None:
        best_x = next((r["samples_seen"] for r in val if r["global_step"] == best["step"]), None)
    pts = lambda key: [(r["samples_seen"], r[key]) for r in val if r.get(key) is not None]  # noqa: E731
    panels = [
        ("training loss", f"smooth L1, mean per {LOSS_WINDOW_STEPS} steps", [("loss", windowed_loss(train))], None),
        ("validation disparity MAE", "degrees", [("MAE", pts("disp_mae"))], best_x),
        ("validation depth", "metres", [("MAE", pts("depth_mae")), ("RMSE", pts("depth_rmse"))], best_x),
    ]
    body = []
    for i, (title, ylabel, series, bx) in enumerate(panels):
        body += panel(i * PANEL_W, title, ylabel, series, x_max, changes, bx)
    width, height = PANEL_W * len(panels), PANEL_H
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">\n'
            f'<rect width="{width}" height="{height}" fill="white"/>\n' + "\n".join(body) + "\n</svg>\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", nargs="?", type=Path, default=ROOT / "runs/default256/metrics.jsonl")
    ap.add_argument("-o", "--out", type=Path, default=ROOT / "docs/figures/learning_curve.svg")
    ap.add_argument("--x-max", type=float, help="x axis end in samples, e.g. the budget (20000)")
    args = ap.parse_args()
    svg = render(args.log, args.x_max)
    tmp = args.out.with_suffix(".svg.tmp")
    tmp.write_text(svg)
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
