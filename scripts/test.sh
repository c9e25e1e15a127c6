#!/usr/bin/env bash
# Runs every test of the project on a fresh checkout: set-up, Rust (unit, integration, end-to-end)
# and Python (trainer and exporter).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh dev
export ORT_DYLIB_PATH="$(cat .venv/ort-dylib-path)"
cargo fmt --all --check
# Build every target (benchmarks too) in the test profile, so nothing is compiled twice.
cargo test --workspace --all-targets --no-run
cargo test --workspace
if [ -n "$(ls train_py/tests/test_*.py 2>/dev/null)" ]; then
  .venv/bin/python -m pytest -q train_py/tests
fi
