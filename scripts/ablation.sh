#!/usr/bin/env bash
# The paper's ablation on our data: the full model (polar branch, learned LCV) against the
# fixed-shift baseline (no polar input, the LCV filter held at its initial 4/3-degree shift), the
# same smaller variant for both (widths / 2, at most 2 blocks per layer), trained for the same
# number of steps on the same data in the same order, then measured on the test split.
#   nohup bash scripts/ablation.sh [total_steps] > runs/ablation.log 2>&1 &
# Both runs go side by side (one thread each) and resume from their checkpoints when run again;
# the report lands in runs/ablation/report.{json,md}. Uses data/synth256 (scripts/train_default.sh
# renders it). SIGTERM to this script stops both runs cleanly.
set -euo pipefail
cd "$(dirname "$0")/.."
steps=${1:-1800}
threads=${THREADS:-1}
data=${ABLATION_DATA:-../data/synth256}
out=${ABLATION_OUT:-../runs/ablation}
bf16=$(bash scripts/bf16_flag.sh)  # bfloat16 only where it is native
cd python-export
common=(--data "$data" --dataset-name "sd360-synth v1 rooms, 256x512, seed 2026" --height 256
        --width-div 2 --max-blocks 2 --crop-width 128 --batch-size 2 $bf16 --workers 1 --seed 1
        --epochs 1000 --lr-decay-epoch 1000 --total-steps "$steps"
        --val-limit 16 --val-every-steps 300 --checkpoint-every-steps 100 --no-progress)
py() { PYTHONPATH=. ../.venv/bin/python -m sd360_torch --threads "$threads" "$@"; }
py train "${common[@]}" --out "$out/full" --lcv-freeze-steps $((steps / 10)) &
full=$!
py train "${common[@]}" --out "$out/fixed_shift" --no-polar-branch --fixed-shift &
fixed=$!
trap 'kill -TERM "$full" "$fixed"' TERM INT
wait "$full" || wait "$full"
wait "$fixed" || wait "$fixed"
# Final weights (exactly the same budget for both) and the best on validation (the same rule).
# Running this script again after both runs finished only re-does this part.
for run in full fixed_shift; do
  for w in last best; do
    [ -e "$out/$run/$w.pt" ] || continue
    py eval --weights "$out/$run/$w.pt" --data "$data" --split test ${EVAL_LIMIT:+--limit "$EVAL_LIMIT"} \
      --json "$out/$run/test-$w.json" >/dev/null
  done &
done
wait
../.venv/bin/python - "$out" "$steps" <<'PY'
import json, sys
from pathlib import Path
out, steps = Path(sys.argv[1]), int(sys.argv[2])
report = {"total_steps": steps}
rows = []
for run, label in (("full", "full model (polar branch, learned LCV)"),
                   ("fixed_shift", "fixed-shift baseline (no polar input, fixed LCV)")):
    events = [json.loads(l) for l in (out / run / "metrics.jsonl").read_text().splitlines()]
    best = events[-1].get("best", {})
    report[run] = {"best_val_step": best.get("step")}
    for w, what in (("last", f"final, step {steps}"), ("best", f"best on val, step {best.get('step')}")):
        f = out / run / f"test-{w}.json"
        if not f.exists():
            continue
        m = json.loads(f.read_text())
        report[run][w] = m
        rows.append(f"| {label} | {what} | {m['disp_mae']:.3f} | {m['disp_rmse']:.3f} "
                    f"| {m['depth_mae']:.3f} | {m['depth_rmse']:.3f} |")
(out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
table = ("| model | weights | disparity MAE (°) | disparity RMSE (°) | depth MAE (m) | depth RMSE (m) |\n"
         "| --- | --- | --- | --- | --- | --- |\n" + "\n".join(rows) + "\n")
(out / "report.md").write_text(table)
print(table)
PY
