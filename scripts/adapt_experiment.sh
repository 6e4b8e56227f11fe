#!/usr/bin/env bash
# Issue 17's proof with ground truth: the default model adapted, without labels, to a domain-shifted
# rendered set (photographic rooms with the held-out texture packages, never trained on, consumer
# camera effects, random rig errors, and a 0.30 m baseline where the model knows 0.20 m), then
# measured against that set's ground truth and on the regular procedural test split (the split the
# default model reports; the issue allows at most 5 % regression there).
#   bash scripts/adapt_experiment.sh   (ADAPT_PAIRS 200, ADAPT_TEST 50, ADAPT_STEPS 150, ADAPT_LR 1e-4,
#                                       ADAPT_BATCH 1, ADAPT_CROP 128: about 40 minutes on 2 cores)
# Everything lands in data/ and runs/adapt-shift/ (git-ignored); reports in runs/adapt-shift/*.json.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/assets.sh
cargo build --release -q -p sd360-cli
a=${SD360_ASSETS:-.cache/assets}
sd360=target/release/sd360
run=runs/adapt-shift
shifted=(--height 256 --seed 3030 --baseline 0.3 --textures "$a/heldout" --pictures "$a/heldout-pictures" --furniture "$a/furniture")
$sd360 synth --out data/shift256 --split train --count "${ADAPT_PAIRS:-200}" "${shifted[@]}"
$sd360 synth --out data/shift256 --split test --count "${ADAPT_TEST:-50}" "${shifted[@]}"
$sd360 synth --out data/synth256 --split test --count 100 --height 256 --seed 2026
mkdir -p "$run"
# The adaptation reads the training split's images only; its disparity maps stay unread.
$sd360 adapt --top-dir data/shift256/train/image_up --bottom-dir data/shift256/train/image_down \
  -o "$run/adapted.onnx" --run-dir "$run/run" --steps "${ADAPT_STEPS:-150}" --baseline 0.3 \
  --lr "${ADAPT_LR:-1e-4}" --batch-size "${ADAPT_BATCH:-1}" --crop-width "${ADAPT_CROP:-128}"
for model in default adapted; do
  flag=()
  [ "$model" = adapted ] && flag=(--model "$run/adapted.onnx")
  $sd360 eval --data data/shift256 --split test "${flag[@]}" --baseline 0.3 --report "$run/$model-shift.json"
  $sd360 eval --data data/synth256 --split test "${flag[@]}" --baseline 0.2 --report "$run/$model-synth.json"
done
.venv/bin/python scripts/adapt_table.py "$run"
