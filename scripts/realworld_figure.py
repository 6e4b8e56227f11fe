#!/usr/bin/env python3
"""The shipped model on pairs it was not trained on, without ground truth: a picture to look at.

    .venv/bin/python scripts/realworld_figure.py TOP_DIR BOTTOM_DIR [-o docs/figures/realworld.png] [--methods network,sgm,fused]
    .venv/bin/python scripts/realworld_figure.py TOP_DIR BOTTOM_DIR --network previous=OLD.onnx --network new=NEW.onnx

runs `sd360 infer` over the matching file names of TOP_DIR and BOTTOM_DIR (for example the
`image_up`/`image_down` folders of a dataset in the paper's layout, such as the real-world and
Matterport3D/Stanford3D examples of the public 360SD-Net repository) and writes one row per pair:
the top image and the predicted depth on a log colour scale (warm = near). Prints the depth
quantiles of each pair, since a picture of depth without a scale hides gross errors, and a
Markdown table of each pair's photometric ratio (SPEC section 5) per column, with the best
constant disparity's. `--network LABEL=MODEL` (repeatable) puts models side by side: one depth
column each, in place of the `network` method's.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent))
from readme_figures import ROOT, colour, label, read_depth  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("top_dir", type=Path)
    p.add_argument("bottom_dir", type=Path)
    p.add_argument("-o", "--out", type=Path, default=ROOT / "docs" / "figures" / "realworld.png")
    p.add_argument("--sd360", type=Path, default=ROOT / "target" / "release" / "sd360")
    p.add_argument("--model", type=Path, help="default: the model built into sd360")
    p.add_argument("--threads", type=int, default=0, help="CPU threads for sd360 (0 = one per core)")
    p.add_argument("--width", type=int, default=512, help="width of each panel in the sheet")
    p.add_argument("--range", type=float, nargs=2, default=(0.5, 10.0), metavar=("NEAR", "FAR"),
                   help="depth colour scale in metres (log), the same for every row")
    p.add_argument("--methods", default="network",
                   help="comma-separated sd360 --method values, one depth column each (sgm adds its "
                        "confidence); every run prints each pair's photometric ratio")
    p.add_argument("--network", action="append", default=[], metavar="LABEL=MODEL",
                   help="a network column with this .onnx model (repeatable; replaces --method network)")
    a = p.parse_args(argv)
    networks = []
    for item in a.network:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"--network {item!r}: expected LABEL=MODEL")
        networks.append((name, Path(path)))
    for f in (a.top_dir, a.bottom_dir, a.sd360, *(m for _, m in networks)):
        if not f.exists():
            raise SystemExit(f"{f}: not found")
    names = sorted(f.name for f in a.top_dir.iterdir() if (a.bottom_dir / f.name).is_file())
    if not names:
        raise SystemExit(f"{a.top_dir}, {a.bottom_dir}: no file names in common")
    h = a.width // 2  # panels are equirectangular, 2:1
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    # (column label, --method, --model): the named networks stand where `network` stands
    columns = []
    for m in methods:
        if m == "network" and networks:
            columns += [(name, "network", path) for name, path in networks]
        else:
            columns.append((m, m, a.model if m in ("network", "fused") else None))
    if len({c[0] for c in columns}) != len(columns):
        raise SystemExit("two columns have the same label")
    ratios: dict[str, dict[str, float]] = {}
    constant: dict[str, float] = {}
    rows = [[] for _ in names]
    with tempfile.TemporaryDirectory() as tmp:
        for i, name in enumerate(names):
            top = np.asarray(Image.open(a.top_dir / name).convert("RGB"))
            rows[i].append(label(top, f"{name}: top image").resize((a.width, h)))
        for k, (column, method, model_path) in enumerate(columns):
            out = Path(tmp) / str(k)
            model = ["--model", model_path] if model_path else []
            outputs = "depth,confidence" if method == "sgm" else "depth"
            print(f"== {column}: --method {method} {' '.join(map(str, model))}", flush=True)
            args = [a.sd360, "infer", "--method", method, "--top-dir", a.top_dir, "--bottom-dir", a.bottom_dir,
                    "--out-dir", out, "--outputs", outputs, "--photometric", "--threads", a.threads, *model]
            proc = subprocess.run([str(x) for x in args], capture_output=True, text=True)
            if proc.returncode:
                raise SystemExit(f"{' '.join(map(str, args))} failed:\n{proc.stderr}")
            print(proc.stdout, end="")
            ratios[column] = {}
            for line in proc.stdout.splitlines():
                m = PHOTOMETRIC.match(line)
                if m:
                    ratios[column][Path(m[1]).stem] = float(m[2])
                    constant[Path(m[1]).stem] = float(m[3])
            for i, name in enumerate(names):
                stem = Path(name).stem
                depth = read_depth(out / f"{stem}.depth.exr")
                q = np.nanquantile(np.where(depth > 0, depth, np.nan), [0.05, 0.5, 0.95])
                print(f"{name} ({column}): depth 5/50/95 % quantiles {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} m")
                text = f"{column}: depth, {a.range[0]:g}-{a.range[1]:g} m log scale"
                rows[i].append(label(colour(depth, *a.range), text).resize((a.width, h)))
                if method == "sgm":
                    conf = read_depth(out / f"{stem}.confidence.exr")
                    grey = (255 * np.clip(conf, 0, 1)).astype(np.uint8)
                    rows[i].append(label(np.stack([grey] * 3, -1), "sgm: confidence 0-1").resize((a.width, h)))
    sheet = Image.new("RGB", (len(rows[0]) * a.width, len(rows) * h))
    for r, row in enumerate(rows):
        for c, im in enumerate(row):
            sheet.paste(im, (c * a.width, r * h))
    a.out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(a.out)
    print(a.out)
    print(ratio_table([Path(n).stem for n in names], ratios, constant))
    return 0


# sd360 infer --photometric's line for each pair (crates/sd360-cli/src/commands/infer.rs)
PHOTOMETRIC = re.compile(r"^(.+): photometric ratio ([0-9.]+) \(best constant disparity [0-9.]+°: ([0-9.]+)\)$")


def ratio_table(stems: list[str], ratios: dict[str, dict[str, float]], constant: dict[str, float]) -> str:
    """Pairs across, one row per column and the best constant disparity first; a pair sd360 gave no
    ratio for is a dash (and left out of that row's mean)."""
    def row(label: str, values: dict[str, float]) -> str:
        cells = [f"{values[s]:.3f}" if s in values else "-" for s in stems]
        got = [values[s] for s in stems if s in values]
        mean = f"{sum(got) / len(got):.3f}" if got else "-"
        return f"| {label} | " + " | ".join(cells) + f" | {mean} |"
    lines = ["| pair | " + " | ".join(stems) + " | mean |", "| --- |" + " --- |" * (len(stems) + 1),
             row("best constant disparity", constant)]
    lines += [row(label, values) for label, values in ratios.items()]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
