#!/usr/bin/env bash
# Builds the Python package `nenv` (crates/nenv-py + python/nenv) and installs it, editable, into
# the `.venv` of the checkout this script is in: the native module is copied beside the Python
# sources (python/nenv/_nenv.abi3.so, git-ignored) and a `.pth` file puts python/ on the venv's
# path. Idempotent: a second run rebuilds only what changed.
#
# Profile `test` (opt-level 2 for every crate, line tables): the profile `cargo test --workspace`
# builds the tree with, so after the Rust tests only nenv-py itself is compiled (a release build
# would compile the whole tree again). `maturin develop --profile test` cannot be used: maturin
# builds through `cargo rustc`, which turns the test profile into a test harness. A wheel for
# another machine: `pip install ./python` (maturin, release profile).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="$root/.venv/bin/python"
if [ ! -x "$py" ]; then
  echo "build_python.sh: $root/.venv is missing; run scripts/setup.sh dev first" >&2
  exit 1
fi
export CARGO_INCREMENTAL="${CARGO_INCREMENTAL:-0}"
cargo build --quiet --profile test -p nenv-py
# Replace the module in one step (a running interpreter keeps the old file's inode).
install -m 755 target/debug/lib_nenv.so python/nenv/._nenv.abi3.so.tmp
mv -f python/nenv/._nenv.abi3.so.tmp python/nenv/_nenv.abi3.so
site="$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$root/python" > "$site/nenv-checkout.pth"
"$py" -c 'import nenv, sys; print(f"build_python.sh: nenv {nenv.__version__} in {sys.prefix}")'
