#!/usr/bin/env bash
# The measurements behind the default MIS compensation rule (Compensation::Auto, docs/product.md,
# "The default strategy"): `nenv eval` of pc, alias and product, each plain and with `+comp`, on
# three low-contrast maps (pedestrian_overpass_1k, the most uniform real map of the set; a smooth
# sky gradient 1 + 0.5 cos(theta); a flat sky with 5% pixel noise, both 512x256, written here) and
# the three scenes of scripts/product_study.sh; then each map's share of luminance above the mean
# and the equal-time efficiency of compensated over plain.
# Usage: scripts/compensation_rule_study.sh [OUT] (default out/compensation_rule).
# Settings through the environment: SIZE (200x125), SPP (32), REF_SPP (512), THREADS (0).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-out/compensation_rule}
# shellcheck source=study_settings.sh
source scripts/study_settings.sh
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT/maps"
"$PY" - "$OUT/maps" <<'PY'
import sys
import numpy as np

def write_hdr(path, rgb):
    h, w, _ = rgb.shape
    m = rgb.max(axis=2)
    out = np.zeros((h, w, 4), dtype=np.uint8)
    pos = m > 1e-32
    mant, expo = np.frexp(m[pos])
    out[pos, :3] = np.clip(rgb[pos] * (mant * 256.0 / m[pos])[:, None], 0, 255).astype(np.uint8)
    out[pos, 3] = (expo + 128).astype(np.uint8)
    with open(path, "wb") as f:
        f.write(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n" + f"-Y {h} +X {w}\n".encode() + out.tobytes())

h, w = 256, 512
theta = (np.arange(h) + 0.5) / h * np.pi
g = np.repeat((1 + 0.5 * np.cos(theta))[:, None], w, axis=1)
write_hdr(f"{sys.argv[1]}/sky_gradient.hdr", np.stack([0.9 * g, g, 1.1 * g], axis=2))
f = 1 + 0.05 * np.random.default_rng(1).standard_normal((h, w))
write_hdr(f"{sys.argv[1]}/overcast_flat.hdr", np.stack([f, f, f], axis=2))
PY
MAPS=("$DATA/pedestrian_overpass_1k.hdr" "$OUT/maps/sky_gradient.hdr" "$OUT/maps/overcast_flat.hdr")
for scene in default diffuse glossy; do
  "$NENV" eval "${MAPS[@]}" --scene "assets/scenes/$scene.toml" \
    --methods pc,pc+comp,alias,alias+comp,product,product+comp \
    --spp "$SPP" --reference-spp "$REF_SPP" --render-size "$SIZE" --threads "$THREADS" \
    --speed-time-s 0.3 --cache "$OUT/cache" -o "$OUT/$scene" --force -q
done
DATA="$DATA" "$PY" - "$OUT" "${MAPS[@]}" <<'PY'
import json, os, sys
import numpy as np
import nenv

out, maps = sys.argv[1], sys.argv[2:]
def share_above_mean(m):
    """integral max(Y - mean, 0) / integral Y over the sphere (Compensation::Auto's measure)."""
    rgb = np.asarray(m.pixels(), dtype=np.float64)
    y = np.nan_to_num(rgb @ [0.2126, 0.7152, 0.0722], nan=0.0, posinf=0.0).clip(0)
    h = y.shape[0]
    sa = np.cos(np.pi * np.arange(h) / h) - np.cos(np.pi * np.arange(1, h + 1) / h)
    mean = (y * sa[:, None]).sum() / (sa.sum() * y.shape[1])
    return (np.maximum(y - mean, 0) * sa[:, None]).sum() / max((y * sa[:, None]).sum(), 1e-300)

share = {}
for p in maps:
    m = nenv.EnvMap.load(p)
    s = nenv.Sampler(m, "pc", compensation="auto")
    share[os.path.basename(p)] = "on" if s.compensated else "off"
    print(f"{os.path.basename(p)}: share above the mean {share_above_mean(m):.3f}, auto {share[os.path.basename(p)]}")
data = os.environ.get("DATA")
if data and os.path.isdir(data):
    for f in sorted(os.listdir(data)):
        if f.endswith((".hdr", ".exr")):
            print(f"{f}: share above the mean {share_above_mean(nenv.EnvMap.load(os.path.join(data, f))):.3f}")
lines = ["| scene | map | auto | pc+comp / pc | alias+comp / alias | product+comp / product |",
         "|---|---|---|---:|---:|---:|"]
for scene in ["default", "diffuse", "glossy"]:
    rep = json.load(open(os.path.join(out, scene, "report.json")))
    for m in dict.fromkeys(r["map"] for r in rep["rows"]):
        eff = {r["method"]: r["efficiency"] for r in rep["rows"] if r["map"] == m}
        ratios = " | ".join(f"{eff[k + '+comp'] / eff[k]:.2f}x" for k in ("pc", "alias", "product"))
        lines.append(f"| {scene} | {m} | {share.get(m, '?')} | {ratios} |")
text = "\n".join(lines) + "\n"
open(os.path.join(out, "summary.md"), "w").write(text)
print(text)
PY
