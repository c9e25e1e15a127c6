#!/usr/bin/env bash
# Prepares a fresh checkout: a local .venv with the Python packages and the ONNX Runtime library.
#   scripts/setup.sh runtime   onnxruntime + numpy (enough to run trained models)
#   scripts/setup.sh dev       + torch, onnx, pytest (training and the Python tests), Mitsuba 3 and
#                              Dask (the Python package's plugin and batch runner), and libLLVM >= 17
#                              for Mitsuba's LLVM variants (Debian's libllvm19, where apt-get may run)
# Idempotent: a stamp records which requirements are installed, so a second run takes a second.
# Prints nothing but progress; the ONNX Runtime library path is written to .venv/ort-dylib-path.
set -euo pipefail
level="${1:-runtime}"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
case "$level" in
  runtime) req=train_py/requirements-runtime.txt ;;
  dev) req=train_py/requirements.txt ;;
  *) echo "usage: scripts/setup.sh runtime|dev" >&2; exit 2 ;;
esac
py="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $("$py" --version)" >&2
  "$py" -m venv .venv
fi
stamp=".venv/.nenv-$level-$(cat train_py/requirements*.txt | sha256sum | cut -c1-16)"
dev_stamp=".venv/.nenv-dev-$(cat train_py/requirements*.txt | sha256sum | cut -c1-16)"
# The dev requirements include the runtime ones.
if [ ! -f "$stamp" ] && [ ! -f "$dev_stamp" ]; then
  echo "setup: installing $req into .venv (the first time takes a few minutes)" >&2
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -r "$req"
  touch "$stamp"
fi
# Mitsuba's llvm_* variants need libLLVM >= 17; without it its tests fall back to scalar_rgb and
# say so (python/nenv/mitsuba.py finds the library).
has_llvm() {
  local f
  for f in /usr/lib/*/libLLVM.so.1[7-9]* /usr/lib/*/libLLVM.so.[2-9][0-9]* /usr/lib/*/libLLVM-1[7-9].so \
    /usr/lib/*/libLLVM-[2-9][0-9].so; do
    [ -e "$f" ] && return 0
  done
  return 1
}
if [ "$level" = dev ] && ! has_llvm; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing libllvm19 (Mitsuba's LLVM backend)" >&2
    { apt-get install -y -q libllvm19 || { apt-get update -q && apt-get install -y -q libllvm19; }; } \
      >/dev/null 2>&1 || echo "setup: could not install libllvm19; Mitsuba tests use scalar_rgb" >&2
  else
    echo "setup: no libLLVM >= 17 (install libllvm19); Mitsuba tests use scalar_rgb" >&2
  fi
fi
lib=$(.venv/bin/python - <<'PY'
import glob, os, onnxruntime
d = os.path.join(os.path.dirname(onnxruntime.__file__), "capi")
libs = sorted(glob.glob(os.path.join(d, "libonnxruntime.so.*")) + glob.glob(os.path.join(d, "libonnxruntime.*.dylib")))
print(libs[0] if libs else "")
PY
)
if [ -z "$lib" ]; then
  echo "setup: the onnxruntime wheel in .venv has no shared library" >&2
  exit 1
fi
echo "$lib" > .venv/ort-dylib-path
