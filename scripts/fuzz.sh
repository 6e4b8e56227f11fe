#!/usr/bin/env bash
# Coverage-guided fuzzing (libFuzzer) of every reader of a file users hand us (sd360_core::fuzz),
# on stable Rust: SanitizerCoverage is a stable codegen option. AddressSanitizer (nightly only) is
# left out: the code is memory-safe Rust, and what we look for are panics, broken promises, hangs
# and memory blow-ups. Debug assertions and overflow checks are on.
#   scripts/fuzz.sh [SECONDS per target, default 600] [TARGET...]   (targets: image map model text)
# Starts from tests/fuzz/<target>/; findings land in fuzz/artifacts/<target>/: fix the bug, then
# keep the input in tests/fuzz/<target>/ as crash-<what> so `cargo test --test fuzz` replays it.
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-600}
shift || true
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=(image map model text)
triple=$(rustc -vV | sed -n 's/^host: //p')
export RUSTFLAGS="--cfg fuzzing -Cpasses=sancov-module -Cllvm-args=-sanitizer-coverage-level=4 \
-Cllvm-args=-sanitizer-coverage-inline-8bit-counters -Cllvm-args=-sanitizer-coverage-pc-table \
-Cllvm-args=-sanitizer-coverage-trace-compares -Cdebug-assertions -Coverflow-checks"
# An explicit --target keeps the instrumentation out of build scripts and proc macros.
cargo build --manifest-path fuzz/Cargo.toml --release --locked --target "$triple" --target-dir target/fuzz
for t in "${targets[@]}"; do
  work=target/fuzz/corpus/$t
  mkdir -p "$work" "fuzz/artifacts/$t"
  find "tests/fuzz/$t" -type f ! -name README.md -exec cp {} "$work/" \;
  max_len=65536
  if [ "$t" = model ]; then
    cp tests/fixtures/tiny.onnx "$work/"
    max_len=1048576
  fi
  echo "fuzz: $t for $secs s"
  "target/fuzz/$triple/release/$t" "$work" -max_total_time="$secs" -timeout=5 -rss_limit_mb=3072 \
    -max_len="$max_len" -artifact_prefix="fuzz/artifacts/$t/" -print_final_stats=1 2>&1 \
    | grep -E "^#[0-9]+ +(DONE|pulse)|^(stat::|==|SUMMARY|Done)|panicked|artifact" || true
  if [ -n "$(ls -A "fuzz/artifacts/$t")" ]; then
    echo "fuzz: $t found inputs in fuzz/artifacts/$t" >&2
    exit 1
  fi
done
