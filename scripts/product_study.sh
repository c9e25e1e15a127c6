#!/usr/bin/env bash
# The product-sampling study of docs/product.md: `nenv eval` at equal spp and equal time of
# pc, alias (each with and without MIS compensation) and product (likewise) on three maps (a low
# sun, a studio, an overcast square) and three scenes (the default scene, a diffuse corner with
# surfaces facing away from the light, glossy metals at GGX alpha 0.05-0.3); then the table of
# efficiency ratios. Usage: scripts/product_study.sh [OUT] (default out/product_study).
# Settings through the environment: SIZE (200x125), SPP (32), REF_SPP (512), THREADS (0).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-out/product_study}
# shellcheck source=study_settings.sh
source scripts/study_settings.sh
MAPS=("$DATA/venice_sunset_1k.hdr" assets/envmaps/studio_small_09_1k.exr assets/envmaps/potsdamer_platz_1k.hdr)
METHODS=pc,alias,pc+comp,alias+comp,product,product+comp
mkdir -p "$OUT"
for scene in default diffuse glossy; do
  "$NENV" eval "${MAPS[@]}" --scene "assets/scenes/$scene.toml" --methods "$METHODS" \
    --spp "$SPP" --reference-spp "$REF_SPP" --render-size "$SIZE" --threads "$THREADS" \
    --speed-time-s 0.3 --cache "$OUT/cache" -o "$OUT/$scene" --force -q
done
python3 - "$OUT" <<'PY'
import json, sys, os
out = sys.argv[1]
tab = ["pc", "alias", "pc+comp", "alias+comp"]
lines = ["| scene | map | best tabular | its efficiency | product | product+comp | ratio (best product / best tabular) | relMSE equal spp: pc / product |",
         "|---|---|---|---:|---:|---:|---:|---:|"]
for scene in ["default", "diffuse", "glossy"]:
    rep = json.load(open(os.path.join(out, scene, "report.json")))
    maps = []
    for r in rep["rows"]:
        if r["map"] not in maps:
            maps.append(r["map"])
    for m in maps:
        rows = {r["method"]: r for r in rep["rows"] if r["map"] == m}
        eff = {k: rows[k]["efficiency"] for k in rows if rows[k].get("efficiency")}
        best_t = max((k for k in tab if k in eff), key=lambda k: eff[k])
        best_p = max(eff.get("product", 0), eff.get("product+comp", 0))
        lines.append(f"| {scene} | {m} | {best_t} | {eff[best_t]:.4g} | {eff.get('product', float('nan')):.4g} | "
                     f"{eff.get('product+comp', float('nan')):.4g} | {best_p / eff[best_t]:.2f}x | "
                     f"{rows['pc']['render_relmse_equal_spp']:.4g} / {rows['product']['render_relmse_equal_spp']:.4g} |")
cost = ["| map | pc sample ns | product ns per shading point | product pdf ns | pc memory MiB | product memory MiB |", "|---|---:|---:|---:|---:|---:|"]
rep = json.load(open(os.path.join(out, "default", "report.json")))
for m in dict.fromkeys(r["map"] for r in rep["rows"]):
    rows = {r["method"]: r for r in rep["rows"] if r["map"] == m}
    pc, pr = rows["pc"], rows["product"]
    cost.append(f"| {m} | {1e3 / pc['sample_mps']:.1f} | {1e3 / pr['sample_mps']:.1f} | {1e3 / pr['pdf_mps']:.1f} | "
                f"{pc['sampler_memory_bytes'] / 2**20:.2f} | {pr['sampler_memory_bytes'] / 2**20:.2f} |")
text = "\n".join(lines) + "\n\n" + "\n".join(cost) + "\n"
open(os.path.join(out, "summary.md"), "w").write(text)
print(text)
PY
