#!/usr/bin/env bash
# Renders (or completes) the photographic datasets of issue 16's retraining and its evaluation,
# all git-ignored and re-made from seeds and the asset packages (scripts/assets.sh) when missing:
#   data/photo256           train / val / test: training textures and pictures, furniture meshes
#   data/photo256-heldout   test: textures and pictures from packages never trained on
#                           (nexuiz-textures, plasma-workspace-wallpapers), the same furniture
#   data/synth256           test: the procedural test split the previous default model reports
# Counts from the environment: PHOTO_TRAIN (default 4000), PHOTO_VAL (100), PHOTO_TEST (200).
# Resumable: pairs already on disk are kept. Run it in the background:
#   nohup bash scripts/render_photo.sh > data/render_photo.log 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/assets.sh
cargo build --release -q -p sd360-cli
a=${SD360_ASSETS:-.cache/assets}
photo=(--height 256 --seed 2027 --textures "$a/train" --pictures "$a/pictures" --furniture "$a/furniture")
heldout=(--height 256 --seed 2028 --textures "$a/heldout" --pictures "$a/heldout-pictures" --furniture "$a/furniture")
sd360=target/release/sd360
$sd360 synth --out data/synth256 --split test --count 100 --height 256 --seed 2026
$sd360 synth --out data/photo256 --split val --count "${PHOTO_VAL:-100}" "${photo[@]}"
$sd360 synth --out data/photo256 --split test --count "${PHOTO_TEST:-200}" "${photo[@]}"
$sd360 synth --out data/photo256-heldout --split test --count "${PHOTO_TEST:-200}" "${heldout[@]}"
$sd360 synth --out data/photo256 --split train --count "${PHOTO_TRAIN:-4000}" "${photo[@]}"
