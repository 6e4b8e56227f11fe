#!/usr/bin/env python3
"""Issue 16's comparison of weights files on the splits it names, as a Markdown table.

    .venv/bin/python scripts/compare_models.py shipped=models/sd360-default.onnx step2000=runs/photo256-mix3/best.pt \
        [--bf16] [--json runs/compare.json] [--splits choice|report|all] [--earlier runs/compare_shipped.json]

The first model is the reference: every other row gives its change against it in per cent. The
validation splits (`choice`) are where weights are chosen; the test splits (`report`) only report:
the photographic and held-out test splits' first 50 pairs (as the README's earlier tables) and the
whole procedural test split (the no-regression check). Every model goes through the trainer's own
evaluator, the same way (`python -m sd360_torch eval`), so the rows compare like with like. An
exported ONNX file is first imported (`python -m sd360_torch import-onnx`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "python-export"))

SPLITS = {  # label: (data folder, split, pairs or None for all)
    "photographic val": ("data/photo256", "val", None),
    "procedural val": ("data/synth256", "val", None),
    "photographic test": ("data/photo256", "test", 50),
    "held-out textures test": ("data/photo256-heldout", "test", 50),
    "procedural test": ("data/synth256", "test", None),
}
GROUPS = {"choice": list(SPLITS)[:2], "report": list(SPLITS)[2:], "all": list(SPLITS)}
COLUMNS = [("disp_mae", "disparity MAE (°)"), ("disp_rmse", "disparity RMSE (°)"),
           ("depth_mae", "depth MAE (m)"), ("depth_rmse", "depth RMSE (m)")]


def weights_file(path: Path) -> Path:
    if path.suffix != ".onnx":
        return path
    from sd360_torch.import_onnx import import_onnx_weights

    out = ROOT / "runs" / f"{path.stem}.imported.pt"
    if not out.exists() or out.stat().st_mtime < path.stat().st_mtime:
        out.parent.mkdir(parents=True, exist_ok=True)
        import_onnx_weights(path, out)
    return out


def evaluate_on(model, record: dict, split: str, bf16: bool, at_most: int | None) -> dict:
    import torch

    from sd360_torch.config import DEFAULT_WRAP_PAD
    from sd360_torch.evaluate import evaluate_split

    data, name, limit = SPLITS[split]
    if at_most is not None:
        limit = at_most if limit is None else min(limit, at_most)
    folder = ROOT / data
    if not (folder / name).is_dir():
        raise SystemExit(f"{folder / name}: missing (bash scripts/render_photo.sh renders it)")
    return evaluate_split(model, record, str(folder), name, torch.device("cpu"), DEFAULT_WRAP_PAD,
                          bf16, limit=limit, progress=False)


def table(results: dict, labels: list[str], splits: list[str]) -> str:
    rows = ["| split (pairs) | model | " + " | ".join(c for _, c in COLUMNS) + " |",
            "| --- | --- |" + " --- |" * len(COLUMNS)]
    for split in splits:
        ref = results[labels[0]][split]
        if any(results[label][split]["images"] != ref["images"] for label in labels):
            raise SystemExit(f"{split}: the models were evaluated on different numbers of pairs (--limit)")
        for label in labels:
            m = results[label][split]
            cells = []
            for key, _ in COLUMNS:
                cell = f"{m[key]:.3f}"
                if label != labels[0]:
                    cell += f" ({100 * (m[key] / ref[key] - 1):+.0f} %)"
                cells.append(cell)
            rows.append(f"| {split} ({m['images']}) | {label} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("models", nargs="*", help="LABEL=WEIGHTS (.pt or .onnx); the first is the reference")
    ap.add_argument("--earlier", type=Path, action="append", default=[],
                    help="a --json file of an earlier run: its models come first, not evaluated again")
    ap.add_argument("--splits", choices=list(GROUPS), default="all")
    ap.add_argument("--bf16", action="store_true", help="the network in bfloat16 (where the CPU has the units)")
    ap.add_argument("--json", type=Path, help="also write every number here")
    ap.add_argument("--threads", type=int, help="torch CPU threads (default: all cores)")
    ap.add_argument("--limit", type=int, help="at most this many pairs of each split (a quick look)")
    args = ap.parse_args()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    models = []
    for item in args.models:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise SystemExit(f"{item!r}: expected LABEL=WEIGHTS")
        if not Path(path).is_file():
            raise SystemExit(f"{path}: no such weights file")
        models.append((label, weights_file(Path(path))))
    splits = GROUPS[args.splits]
    results = {}
    for path in args.earlier:
        if not path.is_file():
            raise SystemExit(f"{path}: no such file (a --json of an earlier run)")
        for label, by_split in json.loads(path.read_text()).items():
            missing = [s for s in splits if s not in by_split]
            if missing:
                raise SystemExit(f"{path}: {label} has no {', '.join(missing)}")
            if label in results:
                raise SystemExit(f"{path}: the label {label!r} is there twice")
            results[label] = by_split
    if not results and not models:
        raise SystemExit("no models to compare")
    if models:
        import torch

        from sd360_torch.checkpoint import load_weights
        from sd360_torch.evaluate import warn_if_emulated_bf16

        warn_if_emulated_bf16(torch.device("cpu"), args.bf16)
    for label, weights in models:
        if label in results:
            raise SystemExit(f"the label {label!r} is there twice")
        results[label] = {}
        model, record = load_weights(str(weights))  # once per model, not once per split
        for split in splits:
            results[label][split] = evaluate_on(model, record, split, args.bf16, args.limit)
            m = results[label][split]
            print(f"{label} / {split}: " + ", ".join(f"{k} {m[k]:.4f}" for k, _ in COLUMNS), file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    print(table(results, list(results), splits))


if __name__ == "__main__":
    main()
