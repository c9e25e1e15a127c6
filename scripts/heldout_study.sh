#!/usr/bin/env bash
# Trains the `fast` recipe on maps it was not tuned on and prints the per-map table of
# docs/training.md ("Maps the recipe was not tuned on"):
# KL(F||I) against each full-resolution map, the integral, the
# SIREN's PSNR, the training time. About 5 minutes of CPU per map on a 2-core machine.
#   [PARTS=flow] bash scripts/heldout_study.sh OUT_DIR MAP [MAP ...]
# PARTS=flow trains the flow only (the sampler's columns; a minute less per map).
# The held-out maps of docs/training.md are in ../shared/data/envmaps (not shipped).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
[ $# -ge 2 ] || { echo "usage: bash scripts/heldout_study.sh OUT_DIR MAP [MAP ...]" >&2; exit 2; }
out="$1"; shift
maps=()
for m in "$@"; do maps+=("$(cd "$(dirname "$m")" && pwd)/$(basename "$m")"); done
mkdir -p "$out"; out="$(cd "$out" && pwd)"
cd "$root"
bash scripts/setup.sh dev
export ORT_DYLIB_PATH="$(cat .venv/ort-dylib-path)"
cargo build --release --quiet
dirs=()
for map in "${maps[@]}"; do
  stem="$(basename "${map%.*}")"
  if [ ! -f "$out/$stem/nenv.json" ]; then
    echo "== $map -> $out/$stem" >&2
    nice -n 10 ./target/release/nenv train "$map" --config fast --parts "${PARTS:-both}" --out "$out/$stem" --quiet
  fi
  dirs+=("$out/$stem")
done
.venv/bin/python train_py/tools/maps_table.py "${dirs[@]}"
