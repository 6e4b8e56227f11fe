#!/usr/bin/env bash
# Renders (or completes) the synthetic training data and trains the default model, resuming from
# runs/default256/last.pt, or from best.pt's weights if last.pt is gone. Everything it writes is
# git-ignored (data/, runs/) and re-made from seeds when missing. Run it in the background:
#   nohup bash scripts/train_default.sh 7000 > runs/default256.log 2>&1 &
# then export the best weights into the shipped model:
#   (cd python-export && PYTHONPATH=. ../.venv/bin/python -m sd360_torch export \
#       --weights ../runs/default256/best.pt --out ../models/sd360-default.onnx)
set -euo pipefail
cd "$(dirname "$0")/.."
budget=${1:-7000}   # seconds of training in this invocation
train_count=${TRAIN_COUNT:-2385}  # the set the default model was trained on
# 1 leaves a core to builds: two torch threads sharing the cores with a compiler stall each other
# at every barrier (steps 5-10x slower)
threads=${TRAIN_THREADS:-$(nproc)}
data=data/synth256
splits=(val:48 test:100 "train:$train_count")
complete=1
for split in "${splits[@]}"; do
  have=$( (find "$data/${split%%:*}/disp_up" -name '*.npy' 2>/dev/null || true) | wc -l)
  [ "$have" -ge "${split##*:}" ] || complete=0
done
if [ "$complete" = 0 ]; then  # the release build takes minutes: only when something is missing
  cargo build --release -q -p sd360-cli
  for split in "${splits[@]}"; do
    target/release/sd360 synth --out "$data" --split "${split%%:*}" --count "${split##*:}" --height 256 --seed 2026
  done
fi
mkdir -p runs
# The budget is 20,000 samples (10,004 steps of 2, 8.4 epochs: each epoch's last batch holds one
# pair of the 2,385, so 10,000 steps saw 19,992). SPEC's recipe spends 80 % of its
# epochs at lr 1e-3 and the last 20 % at 1e-4 (400 + 100); scaled to this budget the drop falls at
# epoch 6. The flag was 32 while the budget was open-ended and became 6 at step 7581 (76 %, in epoch
# 6): steps up to 7581 ran at 1e-3, every later one at 1e-4 (the log records each step's lr).
bf16=$(bash scripts/bf16_flag.sh)  # bfloat16 only where it is native
cd python-export
PYTHONPATH=. ../.venv/bin/python -m sd360_torch --threads "$threads" train --data "../$data" \
  --out ../runs/default256 --dataset-name "sd360-synth v1 rooms, 256x512, seed 2026" \
  --height 256 --crop-width 128 --batch-size 2 $bf16 --workers 1 \
  --epochs 40 --lr-decay-epoch 6 --total-steps 10004 --lcv-freeze-epochs 4 \
  --val-limit 16 --val-every-steps 250 --checkpoint-every-steps 50 \
  --time-budget "$budget" --no-progress &
trainer=$!
echo "$trainer" > ../runs/train.pid  # SIGTERM to this pid (or to this script) stops it cleanly
trap 'kill -TERM "$trainer"' TERM INT
wait "$trainer" || wait "$trainer"
