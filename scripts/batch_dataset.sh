#!/usr/bin/env bash
# The dataset run of docs/batch.md: every map of MAPS trained with one recipe (CONFIG, `fast`
# by default) on a local Dask cluster (the held-out maps of docs/training.md first: they are the
# recipe's evidence; then the tuning ones), then every map whose model is done evaluated on the
# default scene; the libraries go to OUT/models and OUT/evals, the dataset report to
# OUT/evals/report.
#
#   bash scripts/batch_dataset.sh [MAPS] [OUT]   (WORKERS=2, CONFIG=fast, PHASE=train|eval|both,
#                                                 NICE=10: the niceness of the whole run)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
maps="$(cd "${1:-$root/../shared/data/envmaps}" && pwd)"
out="${2:-/tmp/nenv_dataset}"
workers="${WORKERS:-2}"
phase="${PHASE:-both}"
config="${CONFIG:-fast}"
nice="${NICE:-10}"
nenv="${NENV_BIN:-$root/target/release/nenv}"
mkdir -p "$out"
# The held-out maps first (the recipe's evidence, so that a run cut short still has some), then
# the tuning ones; any other map of MAPS last.
list="$out/maps.txt"
: > "$list"
for m in dancing_hall empty_warehouse_01 immenstadter_horn kiara_1_dawn leadenhall_market \
  pedestrian_overpass studio_small_03 venice_sunset noon_grass potsdamer_platz studio_small_09 \
  dikhololo_night; do
  for f in "$maps/${m}_1k".{hdr,exr}; do [ -f "$f" ] && echo "$f" >> "$list"; done
done
for f in "$maps"/*.hdr "$maps"/*.exr; do
  [ -f "$f" ] && ! grep -qxF "$f" "$list" && echo "$f" >> "$list"
done
cd "$root"
if [ "$phase" != eval ]; then
  # A failed map is a row of the summary; the evaluation goes on with the others.
  nice -n "$nice" "$nenv" batch train "$list" --out "$out/models" --workers "$workers" -- \
    --config "$config" || true
fi
if [ "$phase" != train ]; then
  done_list="$out/maps_trained.txt"
  python3 -c 'import json,sys; [print(r["map"]) for r in json.load(open(sys.argv[1]))["rows"] if r["status"] == "done"]' \
    "$out/models/batch.json" > "$done_list"
  nice -n "$nice" "$nenv" batch eval "$done_list" --out "$out/evals" --workers "$workers" -- \
    --scene assets/scenes/default.toml --model-search "$out/models" \
    --render-size 160x100 --spp 16 --reference-spp 256 --threads 1 --speed-time-s 0.1 --quiet
fi
