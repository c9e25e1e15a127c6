#!/usr/bin/env bash
# Runs every check of the project on a fresh checkout: set-up, formatting and lints (rustfmt,
# clippy, rustdoc, ruff), then the tests: Rust (unit, integration, end-to-end) and Python (trainer
# and exporter).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
# Each phase's end, in seconds since the start, on stderr (where a slow run spends its time).
phase() { echo "test.sh: $1 done at ${SECONDS} s" >&2; }
# The Python set-up (on a fresh checkout mostly unpacking wheels) runs beside the Rust build,
# which does not need it; the checks that do wait for it.
bash scripts/setup.sh dev &
setup=$!
trap 'kill $setup 2>/dev/null || true' EXIT
# A from-scratch build is faster without incremental caches (nothing would reuse them here).
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"
cargo fmt --all --check
phase "rustfmt"
# No two Rust files of the workspace use each other's items (directly or through a cycle).
python3 scripts/check_import_loops.py
phase "import loops"
# Lints and docs share one metadata build of the dependencies (dev profile, no code generation).
cargo clippy --workspace --all-targets --quiet -- -D warnings
phase "clippy"
RUSTDOCFLAGS="-D warnings" cargo doc --no-deps --workspace --quiet
phase "rustdoc"
# Build the tests (what `cargo test` runs; clippy has already checked the benchmarks).
cargo test --workspace --no-run --quiet
phase "building the tests"
wait $setup || { echo "test.sh: scripts/setup.sh dev failed" >&2; exit 1; }
phase "Python set-up"
trap - EXIT
.venv/bin/ruff check --quiet train_py python
export ORT_DYLIB_PATH="$(cat .venv/ort-dylib-path)"
cargo test --workspace
phase "Rust tests"
if [ -n "$(ls train_py/tests/test_*.py 2>/dev/null)" ]; then
  .venv/bin/python -m pytest -q train_py/tests
  phase "Python tests"
fi
# The Python package (crates/nenv-py + python/nenv), built with the test profile the Rust tests
# just built the tree with, then its tests (they compare it with the nenv binary the Rust tests
# ran, target/debug/nenv).
bash scripts/build_python.sh
phase "Python package build"
NENV_BIN="$root/target/debug/nenv" .venv/bin/python -m pytest -q python/tests
phase "Python package tests"
