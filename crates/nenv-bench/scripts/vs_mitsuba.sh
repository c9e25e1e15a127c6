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
#
# BASELINE=PATH (optional) is another nenv binary (say, one built from an older commit): it runs in
# the same alternation, pinned the same way, and a last column gives nenv's speed-up over it
# (CPU time on both sides, so it holds whatever the load). Before the table the script prints the
# CPU model, its vector width (AVX-512 or AVX2, from /proc/cpuinfo) and the load (`uptime`) at the
# start and at the end: a reader needs all three to know which regime a figure comes from.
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
baseline="${BASELINE:-}"
if [ -n "$baseline" ]; then baseline="$(cd "$(dirname "$baseline")" && pwd)/$(basename "$baseline")"; fi
# shellcheck source=../../../scripts/machine.sh
source "$root/scripts/machine.sh"
load_start="$(uptime | sed 's/.*load average/load average/')"
for map in ${MAPS:-assets/envmaps/*.hdr}; do
  name="$(basename "$map")"
  case "$map" in /*) mpath="$map" ;; *) mpath="$root/$map" ;; esac
  for r in $(seq "$rounds"); do
    taskset -c 0 target/release/nenv bench "$map" --threads 1 --batch 625 --n "$n" --json \
      > "$out/$name.nenv.$r.json"
    if [ -n "$baseline" ]; then
      taskset -c 0 "$baseline" bench "$map" --threads 1 --batch 625 --n "$n" --json \
        > "$out/$name.baseline.$r.json"
    fi
    # A Mitsuba run that hangs (seen once in drjit's thread pool) is dropped after 5 minutes.
    HOME="${XDG_CACHE_HOME:-$HOME/.cache}/mitsuba-peer-home" timeout 300 taskset -c 0 \
      "$venv/bin/python" "$here/mitsuba_throughput.py" "$peer" "$mpath" "$n" \
      > "$out/$name.mitsuba.$r.json" || rm -f "$out/$name.mitsuba.$r.json"
  done
done
machine
echo "load at the start: $load_start; at the end: $(uptime | sed 's/.*load average/load average/')"
echo "nenv at batch 625 and Mitsuba 3 llvm_ad_rgb, one thread each, both pinned to CPU 0, CPU time, best of $rounds alternating rounds (each the best of 5 runs), $n elements a run"
echo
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
base = bool(glob.glob(os.path.join(out, "*.baseline.*.json")))
head = "| map | operation | nenv method | nenv (M/s per thread) | Mitsuba 3 llvm (M/s per thread) | nenv / Mitsuba |"
rule = "|---|---|---|---:|---:|---:|"
if base:
    head += " baseline nenv (M/s per thread) | nenv / baseline |"
    rule += "---:|---:|"
print(head)
print(rule)
for name in names:
    ours = [json.load(open(f))["figures"] for f in glob.glob(os.path.join(out, name + ".nenv.*.json"))]
    theirs = [json.loads(open(f).read().strip().splitlines()[-1])["cpu"]
              for f in glob.glob(os.path.join(out, name + ".mitsuba.*.json"))]
    if not theirs:
        continue
    for label, op, method, mop in rows:
        a = max(o[op][method] for o in ours)
        b = max(t[mop] for t in theirs)
        row = f"| {name} | {label} | {method} | {a:.1f} | {b:.1f} | {a / b:.2f}x |"
        if base:
            olds = [json.load(open(f))["figures"] for f in glob.glob(os.path.join(out, name + ".baseline.*.json"))]
            c = max(o[op][method] for o in olds)
            row += f" {c:.1f} | {a / c:.2f}x |"
        print(row)
PY
