#!/usr/bin/env bash
# The main job on the shipped assets: describe a map, draw its sampling density, and render the
# default scene with every sampler.
# Writes its pictures to out/ (replacing those of an earlier run: --force).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh runtime
export ORT_DYLIB_PATH="$(cat .venv/ort-dylib-path)"
cargo build --release --quiet
mkdir -p out
./target/release/nenv conventions
./target/release/nenv info assets/envmaps/noon_grass_1k.hdr
# The sampling density (solid angle) as a picture: linear EXR, and PNG on a log scale.
./target/release/nenv pdf assets/envmaps/noon_grass_1k.hdr --sampler pc --res 1024x512 \
  --out out/noon_grass_pdf.exr --force
./target/release/nenv pdf assets/envmaps/noon_grass_1k.hdr --sampler pc --res 1024x512 \
  --out out/noon_grass_pdf.png --force
# Path tracing (assets/scenes/default.toml: two Spots on a floor lit by noon_grass): the same scene
# with each sampler; the neural model (sampler and radiance) at fewer samples, as it is slower on a CPU.
for s in pc hier; do
  ./target/release/nenv render assets/scenes/default.toml --sampler "$s" --out "out/default_$s" --force
done
./target/release/nenv render assets/scenes/default.toml --sampler neural --radiance image --spp 16 \
  --out out/default_neural_image --force
./target/release/nenv render assets/scenes/default.toml --sampler neural --radiance neural --spp 16 \
  --out out/default_neural --force
