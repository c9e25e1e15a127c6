#!/usr/bin/env bash
# The main job on the shipped assets: describe a map, draw its sampling density, and compare the
# tabular `pc` sampler with the shipped `fast` neural model (flow + SIREN) on the default scene at
# equal time, both against a converged `pc` reference.
# Writes its pictures to out/ (replacing those of an earlier run); the reference render is kept in
# out/cache and reused by the next run. A few minutes on a 2-core machine (the first run renders
# the reference).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh runtime
export ORT_DYLIB_PATH="$(cat .venv/ort-dylib-path)"
cargo build --release --quiet
nenv=./target/release/nenv
map=assets/envmaps/noon_grass_1k.hdr
scene=assets/scenes/default.toml
model=assets/models/noon_grass_1k-fast
size=320x200
mkdir -p out
$nenv conventions
$nenv info "$map"
# The sampling density (solid angle) as a picture: linear EXR, and PNG on a log scale.
$nenv pdf "$map" --sampler pc --res 1024x512 --out out/noon_grass_pdf.exr --force
$nenv pdf "$map" --sampler pc --res 1024x512 --out out/noon_grass_pdf.png --force
$nenv pdf "$map" --sampler neural --model "$model" --res 1024x512 --out out/noon_grass_pdf_neural.png --force
# pc and the neural model (its flow as the sampler with the map's radiance, and flow + SIREN),
# each at equal spp and at equal time (the time pc takes at 64 spp), against pc at 1024 spp
# (nenv eval; its report and pictures are in out/eval).
rm -rf out/eval
# The models are found under assets/models by the map's SHA-256: the fast one and the tiny test one.
$nenv eval "$map" --scene "$scene" --methods pc,neural/image,neural --render-size "$size" \
  --spp 64 --reference-spp 1024 --out out/eval --cache out/cache --quiet
read -r pc_spp neural_spp < <(.venv/bin/python - <<'PY'
import json
import sys

rows = json.load(open("out/eval/report.json"))["rows"]
def row(method):
    # Model rows are named "METHOD [MODEL]": the fast model's.
    return next(r for r in rows if r["method"] in (method, f"{method} [noon_grass_1k-fast]"))
print("method            spp at equal time   relMSE at equal time   relMSE at 64 spp   bias measure at 64 spp",
      file=sys.stderr)
for m, label in (("pc", "pc"), ("neural/image", "neural/image"), ("neural", "neural (+SIREN)")):
    r = row(m)
    print(f"{label:17} {r['render_spp_equal_time']:>17}   {r['render_relmse_equal_time']:>20.5f}   "
          f"{r['render_relmse_equal_spp']:>16.5f}   {r['render_bias_equal_spp']:>22.5f}", file=sys.stderr)
print("(relMSE against pc at 1024 spp; the bias measure is the relMSE of 8x8-pixel block means, where\n"
      " noise averages out and a smooth systematic error stays: see docs/evaluation.md)",
      file=sys.stderr)
print(row("pc")["render_spp_equal_time"], row("neural")["render_spp_equal_time"])
PY
)
# The two equal-time renders side by side: pc (left), neural sampler and radiance (right).
w=${size%x*}; h=${size#*x}
$nenv render "$scene" --sampler pc --spp "$pc_spp" --width "$w" --height "$h" --out out/equal_time_pc --force --quiet
$nenv render "$scene" --sampler neural --radiance neural --spp "$neural_spp" --width "$w" --height "$h" \
  --out out/equal_time_neural --force --quiet
.venv/bin/python scripts/side_by_side.py out/equal_time_pc.png out/equal_time_neural.png out/pc_vs_neural.png
echo "wrote out/pc_vs_neural.png (left: pc at $pc_spp spp; right: neural at $neural_spp spp, same time) and out/eval/index.html"
