#!/usr/bin/env bash
# Every test of the project: Rust (all crates) and Python (the PyTorch side and the third-party
# reader tests of our output files, which run the sd360 binary).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo build --workspace --locked
NODEVICE_SELECT=1 cargo test --workspace --locked
SD360_BIN="${CARGO_TARGET_DIR:-$PWD/target}/debug/sd360" .venv/bin/python -m pytest -q --durations=15 tests/python python-export/tests
