#!/usr/bin/env bash
# Prints --bf16 where the trainer's bfloat16 runs on units of its own (CUDA, or a CPU with
# AVX512-BF16 or AMX), nothing elsewhere: emulated it is tens of times slower than fp32 (70x on
# an AVX2-only EPYC). The training scripts put $(bash scripts/bf16_flag.sh) on their command line.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHONPATH=python-export .venv/bin/python - <<'PY'
import torch
from sd360_torch.evaluate import native_bf16
print("--bf16" if torch.cuda.is_available() or native_bf16(torch.device("cpu")) else "")
PY
