"""The table of scripts/adapt_experiment.sh: the default model and the adapted one on the shifted
test split (ground truth the adaptation never saw) and on the regular procedural test split.
   .venv/bin/python scripts/adapt_table.py runs/adapt-shift"""

import json
import sys
from pathlib import Path

KEYS = ("disp_mae", "disp_rmse", "depth_mae", "depth_rmse")


def main() -> None:
    run = Path(sys.argv[1])
    o = {f.stem: json.loads(f.read_text())["overall"] for f in run.glob("*-*.json")}
    log = [json.loads(line) for line in (run / "run" / "log.jsonl").read_text().splitlines()]
    print("| split | model | disp MAE (°) | disp RMSE (°) | depth MAE (m) | depth RMSE (m) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for split, name in (("shift", "shifted test (held-out textures, 0.30 m)"), ("synth", "procedural test")):
        base = o.get(f"default-{split}")
        for model in ("default", "adapted"):
            r = o.get(f"{model}-{split}")
            if r is None:
                continue
            cells = []
            for k in KEYS:
                cell = f"{r[k]:.3f}"
                if model == "adapted" and base:
                    cell += f" ({100 * (r[k] / base[k] - 1):+.1f} %)"
                cells.append(cell)
            print(f"| {name} | {model} | " + " | ".join(cells) + " |")
    ratios = [(e["step"], e["val_ratio"]) for e in log if "val_ratio" in e]
    print("\nheld-back photometric ratio by step:", ", ".join(f"{s}: {r:.3f}" for s, r in ratios))


if __name__ == "__main__":
    main()
