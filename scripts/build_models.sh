#!/usr/bin/env bash
# Rebuilds the shipped models: a `fast` model for every map in assets/envmaps, into
# assets/models/<map-stem>-fast (replacing the old ones only when the new one has passed every
# check). About 5 minutes of CPU per map on this 2-core machine (docs/training.md); run it when the
# trainer, its recipe or the model format changes, and commit the folders. The tiny test model is
# made the same way: scripts/build_models.sh tiny (config name as the only argument).
#   bash scripts/build_models.sh [CONFIG]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
config="${1:-fast}"
bash scripts/setup.sh dev
export ORT_DYLIB_PATH="$(cat .venv/ort-dylib-path)"
cargo build --release --quiet
maps=(assets/envmaps/*.hdr assets/envmaps/*.exr)
if [ "$config" = tiny ]; then
  maps=(assets/envmaps/noon_grass_1k.hdr)
fi
for map in "${maps[@]}"; do
  [ -f "$map" ] || continue
  stem="$(basename "${map%.*}")"
  out="assets/models/$stem-$config"
  echo "== $map -> $out" >&2
  nice -n 10 ./target/release/nenv train "$map" --config "$config" --out "$out" --force
done
du -ch assets/models/*-"$config" | tail -1 | sed "s/total/total size of the $config models/"
