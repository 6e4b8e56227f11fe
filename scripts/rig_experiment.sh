#!/usr/bin/env bash
# Issue 18's proof: photographic rooms with held-out textures (never trained on) rendered at 512
# rows with known rig errors (tilts 0.1-1°, turns 0.5-5°) and with a perfectly built rig, the same
# rooms for every setting. Per setting: `sd360 align` on pairs 0-3 (a calibration from a few
# pairs), the rotation error against the rendered truth, and `sd360 eval` on all pairs without and
# with the rig (network and semi-global matching). Results in data/rig_experiment/ (git-ignored);
# scripts/rig_figure.py draws docs/figures/rig_alignment.svg from them.
#   bash scripts/rig_experiment.sh [PAIRS]
set -euo pipefail
cd "$(dirname "$0")/.."
pairs=${1:-8}
a=${SD360_ASSETS:-.cache/assets}
bash scripts/assets.sh
cargo build --release -q -p sd360-cli
sd360=target/release/sd360
out=data/rig_experiment
mkdir -p "$out"
photo=(--height 512 --seed 2029 --split test --textures "$a/heldout" --pictures "$a/heldout-pictures" --furniture "$a/furniture")
for setting in "0 0" "0.1 0.5" "0.25 1.25" "0.5 2.5" "0.75 3.75" "1 5"; do
  set -- $setting
  name="tilt$1"
  $sd360 synth --out "$out/$name" --count "$pairs" "${photo[@]}" --misalign-tilt "$1" --misalign-yaw "$2" --misalign-axis 75
  calib=()
  for i in 0 1 2 3; do calib+=("$out/$name/test/image_up/$i.png" "$out/$name/test/image_down/$i.png"); done
  $sd360 align "${calib[@]}" -o "$out/$name/rig.json" --baseline 0.2 > "$out/$name/align.log" 2>&1
  for method in network sgm; do
    $sd360 eval --data "$out/$name/test" --method "$method" --report "$out/$name/eval_${method}_raw.json" > /dev/null
    $sd360 eval --data "$out/$name/test" --method "$method" --rig "$out/$name/rig.json" \
      --report "$out/$name/eval_${method}_rig.json" > /dev/null
  done
  echo "$name done"
done
