#!/usr/bin/env bash
# Per-thread throughput of nenv and Mitsuba 3 (llvm_ad_rgb envmap emitter) side by side, in one
# run, both pinned to CPU 0, on the shipped maps; prints the README's Markdown ratio table.
#
#   bash crates/nenv-bench/scripts/vs_mitsuba.sh [PEER_DIR] [N]
#
# PEER_DIR is the Mitsuba harness (default ../shared/peers/mitsuba next to the repo; run its
# install.sh once). N elements per run (default 1000000). nenv runs at batch 625 (a 25x25 tile).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../../.." && pwd)"
peer="$(cd "${1:-$root/../shared/peers/mitsuba}" && pwd)"
n="${2:-1000000}"
venv="${VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/mitsuba-venv}"
cd "$root"
cargo build --release --quiet --bin nenv
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
for map in assets/envmaps/*.hdr assets/envmaps/*.exr; do
  name="$(basename "$map")"
  taskset -c 0 target/release/nenv bench "$map" --threads 1 --batch 625 --n "$n" --json \
    > "$out/$name.nenv.json"
  (cd "$peer" && HOME="${XDG_CACHE_HOME:-$HOME/.cache}/mitsuba-peer-home" \
    taskset -c 0 "$venv/bin/python" throughput.py "$root/$map" "$n" 1 | tail -n 1) \
    > "$out/$name.mitsuba.json"
done
python3 - "$out" <<'PY'
import glob, json, os, sys
out = sys.argv[1]
rows = [("sample (direction + pdf)", "sample", "pc", "sample"),
        ("sample (direction + pdf)", "sample", "alias", "sample"),
        ("sample (direction + pdf)", "sample", "hier", "sample"),
        ("pdf of a direction", "pdf", "pc", "pdf"),
        ("radiance, bilinear", "radiance", "bilinear", "eval"),
        ("radiance, nearest", "radiance", "nearest", "eval")]
print("| map | operation | nenv method | nenv (M/s per thread) | Mitsuba 3 llvm (M/s per thread) | nenv / Mitsuba |")
print("|---|---|---|---:|---:|---:|")
for f in sorted(glob.glob(os.path.join(out, "*.nenv.json"))):
    name = os.path.basename(f)[: -len(".nenv.json")]
    ours = json.load(open(f))["figures"]
    theirs = json.load(open(os.path.join(out, name + ".mitsuba.json")))["t1"]
    for label, op, method, mop in rows:
        a, b = ours[op][method], theirs[mop]
        print(f"| {name} | {label} | {method} | {a:.1f} | {b:.1f} | {a / b:.2f}x |")
PY
