#!/usr/bin/env bash
# Every test of the project: Rust (all crates, including the shader validation and lavapipe tests)
# and Python (the PyTorch side and the third-party reader tests of our output files).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
cargo test --workspace --locked
cargo build --locked -q -p sd360-cli
SD360_BIN="$PWD/target/debug/sd360" .venv/bin/python -m pytest -q tests/python python-export/tests
