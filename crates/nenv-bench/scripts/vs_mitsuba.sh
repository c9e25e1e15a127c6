#!/usr/bin/env bash
# Per-thread throughput of nenv and Mitsuba 3 (llvm_ad_rgb envmap emitter) side by side, in one
# run, both pinned to CPU 0, on the shipped maps; prints the ratio table of docs/benchmarks.md.
#
#   bash crates/nenv-bench/scripts/vs_mitsuba.sh [PEER_DIR] [N] [ROUNDS]
#
# PEER_DIR is the Mitsuba harness (default ../shared/peers/mitsuba next to the repo; run its
# install.sh once). N elements per run (default 1000000); nenv at batch 625 (a 25x25 tile).
# Both sides are timed by CPU time (`nenv bench`, scripts/mitsuba_throughput.py), best of 5 runs
# each; the two programs alternate ROUNDS times (default 3) and the best figure of each counts, so
# that load from other work on the machine hits both alike. MAPS (a space-separated list) chooses
# the maps; the default is the shipped .hdr maps, because Mitsuba's llvm variant hangs loading the
# shipped EXR (every try so far; a hung run is dropped after 5 minutes).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
peer="$(cd "${1:-$root/../shared/peers/mitsuba}" && pwd)"
n="${2:-1000000}"
rounds="${3:-3}"
venv="${VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/mitsuba-venv}"
cd "$root"
cargo build --release --quiet --bin nenv
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
for map in ${MAPS:-assets/envmaps/*.hdr}; do
  name="$(basename "$map")"
  for r in $(seq "$rounds"); do
    taskset -c 0 target/release/nenv bench "$map" --threads 1 --batch 625 --n "$n" --json \
      > "$out/$name.nenv.$r.json"
    # A Mitsuba run that hangs (seen once in drjit's thread pool) is dropped after 5 minutes.
    HOME="${XDG_CACHE_HOME:-$HOME/.cache}/mitsuba-peer-home" timeout 300 taskset -c 0 \
      "$venv/bin/python" "$here/mitsuba_throughput.py" "$peer" "$root/$map" "$n" \
      > "$out/$name.mitsuba.$r.json" || rm -f "$out/$name.mitsuba.$r.json"
  done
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
names = sorted({os.path.basename(f).split(".nenv.")[0] for f in glob.glob(os.path.join(out, "*.nenv.*.json"))})
print("| map | operation | nenv method | nenv (M/s per thread) | Mitsuba 3 llvm (M/s per thread) | nenv / Mitsuba |")
print("|---|---|---|---:|---:|---:|")
for name in names:
    ours = [json.load(open(f))["figures"] for f in glob.glob(os.path.join(out, name + ".nenv.*.json"))]
    theirs = [json.loads(open(f).read().strip().splitlines()[-1])["cpu"]
              for f in glob.glob(os.path.join(out, name + ".mitsuba.*.json"))]
    if not theirs:
        continue
    for label, op, method, mop in rows:
        a = max(o[op][method] for o in ours)
        b = max(t[mop] for t in theirs)
        print(f"| {name} | {label} | {method} | {a:.1f} | {b:.1f} | {a / b:.2f}x |")
PY
