#!/usr/bin/env bash
# The photographic splits at 512 rows (git-ignored, re-made from the seeds and the asset packages
# of scripts/assets.sh): the same rooms as data/photo256's splits of the same name, rendered at
# 512x1024, the size of most users' photographs and of issue 16's 512-row stage.
#   data/photo512   val (PHOTO512_VAL, default 60), test (PHOTO512_TEST, default 200),
#                   train (PHOTO512_TRAIN, default 0)
# Resumable: pairs already on disk are kept. About 1.4 s a pair on two Zen 5 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/assets.sh
cargo build --release -q -p sd360-cli
a=${SD360_ASSETS:-.cache/assets}
photo=(--height 512 --seed 2027 --textures "$a/train" --pictures "$a/pictures" --furniture "$a/furniture")
sd360=target/release/sd360
$sd360 synth --out data/photo512 --split val --count "${PHOTO512_VAL:-60}" "${photo[@]}"
$sd360 synth --out data/photo512 --split test --count "${PHOTO512_TEST:-200}" "${photo[@]}"
if [ "${PHOTO512_TRAIN:-0}" -gt 0 ]; then
  $sd360 synth --out data/photo512 --split train --count "$PHOTO512_TRAIN" "${photo[@]}"
fi
