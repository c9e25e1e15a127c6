#!/usr/bin/env bash
# The main job on the shipped assets: describe a map and draw its sampling density.
# Writes its pictures to out/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh runtime
export ORT_DYLIB_PATH="$(cat .venv/ort-dylib-path)"
cargo build --release --quiet
mkdir -p out
./target/release/nenv conventions
./target/release/nenv info assets/envmaps/noon_grass_1k.hdr
