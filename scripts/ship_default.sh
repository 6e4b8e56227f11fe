#!/usr/bin/env bash
# Ships a weights file as the default model: exports it (with the onnxruntime parity check) into
# models/sd360-default.onnx, rebuilds the binary that embeds it, and re-makes the README's figures.
#   bash scripts/ship_default.sh runs/default256/best.pt [REAL_TOP_DIR REAL_BOTTOM_DIR]
# The real-world directories (e.g. the image_up/image_down examples of the public 360SD-Net
# repository, not in this repository) re-make docs/figures/realworld.png.
# Choose the weights before, on all 48 validation images, never on the test split:
#   (cd python-export && PYTHONPATH=. ../.venv/bin/python -m sd360_torch eval \
#       --weights ../runs/default256/best.pt --data ../data/synth256 --split val)
set -euo pipefail
cd "$(dirname "$0")/.."
weights=$(realpath "$1")
py=$PWD/.venv/bin/python
tmp=models/.sd360-default.onnx.tmp
# export and check into a temporary file: a failed export never replaces the shipped model
(cd python-export && PYTHONPATH=. "$py" -m sd360_torch export --weights "$weights" --out "../$tmp")
mv "$tmp" models/sd360-default.onnx
cargo build --release --locked -q -p sd360-cli
"$py" scripts/readme_figures.py
if [ $# -ge 3 ]; then
  "$py" scripts/realworld_figure.py "$2" "$3"
fi
"$py" scripts/learning_curve.py --x-max 20000
