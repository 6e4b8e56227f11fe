#!/usr/bin/env bash
# Renders (or completes) the photographic datasets of issue 16's retraining and its evaluation,
# all git-ignored and re-made from seeds and the asset packages (scripts/assets.sh) when missing:
#   data/photo256           train / val / test: training textures and pictures, furniture meshes
#   data/photo256-heldout   test: textures and pictures from packages never trained on
#                           (nexuiz-textures, plasma-workspace-wallpapers), the same furniture
#   data/synth256           test: the procedural test split the previous default model reports
# Counts from the environment: PHOTO_TRAIN (default 4000), PHOTO_VAL (100), PHOTO_TEST (200).
# PHOTO_ROWS=512 renders instead the same rooms at 512x1024 into data/photo512 (the size of most
# users' photographs and of the 512-row stage): PHOTO512_VAL (60), PHOTO512_TEST (200),
# PHOTO512_TRAIN (0); about 1.4 s a pair on two Zen 5 cores.
# Resumable: pairs already on disk are kept. Run it in the background:
#   nohup bash scripts/render_photo.sh > data/render_photo.log 2>&1 &
set -euo pipefail
cd "$(dirname "$0")/.."
case "${PHOTO_ROWS:-256}" in
  256 | 512) ;;
  *) echo "render_photo.sh: PHOTO_ROWS must be 256 or 512, got $PHOTO_ROWS" >&2; exit 2 ;;
esac
bash scripts/assets.sh
cargo build --release -q -p sd360-cli
a=${SD360_ASSETS:-.cache/assets}
sd360=target/release/sd360
if [ "${PHOTO_ROWS:-256}" = 512 ]; then
  photo=(--height 512 --seed 2027 --textures "$a/train" --pictures "$a/pictures" --furniture "$a/furniture")
  $sd360 synth --out data/photo512 --split val --count "${PHOTO512_VAL:-60}" "${photo[@]}"
  $sd360 synth --out data/photo512 --split test --count "${PHOTO512_TEST:-200}" "${photo[@]}"
  if [ "${PHOTO512_TRAIN:-0}" -gt 0 ]; then
    $sd360 synth --out data/photo512 --split train --count "$PHOTO512_TRAIN" "${photo[@]}"
  fi
  exit 0
fi
photo=(--height 256 --seed 2027 --textures "$a/train" --pictures "$a/pictures" --furniture "$a/furniture")
heldout=(--height 256 --seed 2028 --textures "$a/heldout" --pictures "$a/heldout-pictures" --furniture "$a/furniture")
$sd360 synth --out data/synth256 --split test --count 100 --height 256 --seed 2026
$sd360 synth --out data/photo256 --split val --count "${PHOTO_VAL:-100}" "${photo[@]}"
$sd360 synth --out data/photo256 --split test --count "${PHOTO_TEST:-200}" "${photo[@]}"
$sd360 synth --out data/photo256-heldout --split test --count "${PHOTO_TEST:-200}" "${heldout[@]}"
$sd360 synth --out data/photo256 --split train --count "${PHOTO_TRAIN:-4000}" "${photo[@]}"
