#!/usr/bin/env bash
# The Mitsuba parity scene (Spot on a floor, 256x256, potsdamer_platz_1k, 7 bounces) rendered by nenv
# and by Mitsuba 3 llvm_ad_rgb back to back, ROUNDS times, 2 threads each; prints the table of
# docs/rendering.md ("Next to Mitsuba 3"):
# best wall and CPU seconds of each renderer, their ratio, and the image means (compare.py).
#
#   bash crates/nenv-render/scripts/mitsuba_parity.sh [PEER_DIR] [SPP] [ROUNDS] [-- NENV_RENDER_ARGS...]
#
# PEER_DIR is the Mitsuba harness (default ../shared/peers/mitsuba next to the repo; run its
# install.sh once). SPP defaults to 1024, ROUNDS to 2. Mitsuba's time excludes its kernel compilation
# (a 1 spp render runs first); nenv's is the render itself (its printed wall time; CPU time by
# /usr/bin/time, which also counts the scene set-up, a fraction of a second). Before the table it
# prints the CPU model, its vector width (AVX-512 or AVX2, from /proc/cpuinfo: Mitsuba's JIT runs
# 16 or 8 lanes accordingly) and the load (`uptime`) at the start and at the end.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
peer="$(cd "${1:-$root/../shared/peers/mitsuba}" && pwd)"
spp="${2:-1024}"
rounds="${3:-2}"
shift $(( $# < 3 ? $# : 3 ))
[ "${1:-}" = "--" ] && shift
venv="${VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/mitsuba-venv}"
cd "$root"
cargo build --release --quiet --bin nenv
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# shellcheck source=../../../scripts/machine.sh
source "$root/scripts/machine.sh"
load_start="$(uptime | sed 's/.*load average/load average/')"
map="$(cd "$peer/../../data/envmaps" && pwd)/potsdamer_platz_1k.hdr"
# The parity mesh, as the harness's parity/make_mesh.py writes it (Spot x1.6 standing on y = 0),
# and the parity scene with its paths made absolute and MIS compensation off, as in Mitsuba's
# `envmap` (a scene that names none gets nenv's default, compensated on this map).
python3 "$here/spot_on_floor.py" "$peer/../../data/meshes/spot.obj" "$work/spot_on_floor.obj"
sed -e "s|^map = .*|map = \"$map\"|" -e 's|^\[environment\]$|[environment]\ncompensation = "off"|' \
  "$peer/parity/spot_on_floor.toml" > "$work/spot_on_floor.toml"
export PEER_HOME="${PEER_HOME:-$work/mitsuba-home}"
mkdir -p "$PEER_HOME"
for r in $(seq "$rounds"); do
  HOME="$PEER_HOME" "$venv/bin/python" "$here/mitsuba_render.py" "$peer" "$map" "$work/spot_on_floor.obj" \
    "$spp" "$work/mitsuba.exr" | tail -n 1 > "$work/mitsuba.$r.json"
  /usr/bin/time -f '%U %S' -o "$work/nenv.$r.cpu" target/release/nenv render "$work/spot_on_floor.toml" \
    --threads 2 --spp "$spp" -q --force -o "$work/nenv" "$@" > "$work/nenv.$r.txt"
  echo "round $r: mitsuba $(cat "$work/mitsuba.$r.json"); nenv $(grep -o 'render [0-9.]* s wall' "$work/nenv.$r.txt") cpu $(cat "$work/nenv.$r.cpu")" >&2
done
"$venv/bin/python" "$peer/compare.py" "$work/nenv.exr" "$work/mitsuba.exr" > "$work/compare.json"
machine
echo "load at the start: $load_start; at the end: $(uptime | sed 's/.*load average/load average/')"
echo
python3 - "$work" "$rounds" "$spp" <<'PY'
import json, re, sys
work, rounds, spp = sys.argv[1], int(sys.argv[2]), sys.argv[3]
m = [json.load(open(f'{work}/mitsuba.{r}.json')) for r in range(1, rounds + 1)]
nw = [float(re.search(r'render ([0-9.]+) s wall', open(f'{work}/nenv.{r}.txt').read()).group(1)) for r in range(1, rounds + 1)]
nc = [sum(map(float, open(f'{work}/nenv.{r}.cpu').read().split())) for r in range(1, rounds + 1)]
c = json.load(open(f'{work}/compare.json'))
mw, mc = min(x['wall_s'] for x in m), min(x['cpu_s'] for x in m)
print(f"| renderer | spp | best wall s | best CPU s | image mean (RGB) |")
print(f"|---|---:|---:|---:|---|")
print(f"| Mitsuba 3.9.1 llvm_ad_rgb | {spp} | {mw:.2f} | {mc:.2f} | {' '.join(f'{x:.4f}' for x in c['mean_ref'])} |")
print(f"| nenv | {spp} | {min(nw):.2f} | {min(nc):.2f} | {' '.join(f'{x:.4f}' for x in c['mean_test'])} |")
print(f"| nenv / Mitsuba | | {min(nw) / mw:.2f}x | {min(nc) / mc:.2f}x | mean differs by {100 * c['mean_rel_diff']:.2f}% (relMSE {c['relmse']:.4f}, after 4x4 averaging {c['relmse_4x4']:.5f}) |")
PY
