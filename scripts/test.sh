#!/usr/bin/env bash
# Runs every check of the project on a fresh checkout: set-up, formatting and lints (rustfmt,
# clippy, rustdoc, ruff), then the tests: Rust (unit, integration, end-to-end) and Python (trainer
# and exporter).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh dev
export ORT_DYLIB_PATH="$(cat .venv/ort-dylib-path)"
cargo fmt --all --check
.venv/bin/ruff check --quiet train_py
# Lints and docs share one metadata build of the dependencies (dev profile, no code generation).
cargo clippy --workspace --all-targets --quiet -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --workspace --quiet
# Build every target (benchmarks too) in the test profile, so nothing is compiled twice.
cargo test --workspace --all-targets --no-run
cargo test --workspace
if [ -n "$(ls train_py/tests/test_*.py 2>/dev/null)" ]; then
  .venv/bin/python -m pytest -q train_py/tests
fi
