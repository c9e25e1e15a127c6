#!/usr/bin/env bash
# The NEnv paper's render protocol, timed: 1920x1080, 32 spp, up to 16 bounces, the parity scene
# (a Spot on a 40 x 40 floor, potsdamer_platz_1k, diffuse) rendered by nenv with each method that
# samples the map (pc, alias, neural: the shipped potsdamer_platz_1k-fast model on the native
# engine; radiance from the image for all three) and by Mitsuba 3 llvm_ad_rgb (its envmap emitter),
# the programs alternating, ROUNDS rounds, each pinned to the same CPUs (`taskset -c $CPUS`, all of
# them by default) with as many threads. Prints the table of docs/rendering.md ("The paper's
# protocol"): best wall and CPU seconds of each, per sample per pixel, and against Mitsuba's.
#
#   bash crates/nenv-render/scripts/paper_protocol.sh [PEER_DIR] [SPP] [ROUNDS]
#
# PEER_DIR is the Mitsuba harness (default ../shared/peers/mitsuba next to the repo; run its
# install.sh once). SPP defaults to 32, ROUNDS to 1. The neural sampler costs far more per sample
# than the tables: it renders NEURAL_SPP samples per pixel (default 2) and its figures are given
# per spp like the others'. The scene comes from the repository (assets/: the map, the mesh, the
# model), the same one for both renderers: the camera, mesh, floor and materials of the Mitsuba
# harness's parity scene, Mitsuba's max_depth 17 (path segments) being nenv's 16 bounces, Russian
# roulette from bounce 5 in both. Mitsuba's time excludes its kernel compilation (a 1 spp render
# runs first); nenv's is its printed render time and the CPU time of the process (/usr/bin/time,
# which also counts loading the scene, a fraction of a second; for neural, loading the model).
# Before the table: the CPU model, its vector width and the load at the start and at the end.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../../.." && pwd)"
peer="$(cd "${1:-$root/../shared/peers/mitsuba}" && pwd)"
spp="${2:-32}"
rounds="${3:-1}"
nspp="${NEURAL_SPP:-2}"
cpus="${CPUS:-0-$(($(nproc) - 1))}"
threads="$(taskset -c "$cpus" nproc)"
venv="${VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/mitsuba-venv}"
width=1920 height=1080 bounces=16
cd "$root"
cargo build --release --quiet --bin nenv
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# shellcheck source=../../../scripts/machine.sh
source "$root/scripts/machine.sh"
load_start="$(uptime | sed 's/.*load average/load average/')"
map="$root/assets/envmaps/potsdamer_platz_1k.hdr"
# The parity mesh (Spot x1.6 standing on y = 0), from the repository's Spot.
python3 "$here/spot_on_floor.py" "$root/assets/meshes/spot.obj" "$work/spot_on_floor.obj"
cat > "$work/scene.toml" <<TOML
[camera]
origin = [0.0, 2.2, 6.5]
target = [0.0, 0.8, 0.0]
up = [0.0, 1.0, 0.0]
fov = 40.0
width = $width
height = $height

[[objects]]
mesh = "spot_on_floor.obj"
material = { type = "diffuse", albedo = [0.8, 0.8, 0.8] }

[[objects]]
shape = "quad"
size = [40.0, 40.0]
material = { type = "diffuse", albedo = [0.5, 0.5, 0.5] }

[environment]
map = "$map"
model = "$root/assets/models/potsdamer_platz_1k-fast"
sampler = "pc"
compensation = "off"    # as in Mitsuba's envmap, and the same for every method
radiance = "image"
filter = "bilinear"
scale = 1.0

[integrator]
spp = $spp
max_depth = $bounces
russian_roulette = true
rr_depth = 5
seed = 7
TOML
export PEER_HOME="${PEER_HOME:-$work/mitsuba-home}"
mkdir -p "$PEER_HOME"
for r in $(seq "$rounds"); do
  HOME="$PEER_HOME" taskset -c "$cpus" "$venv/bin/python" "$here/mitsuba_render.py" "$peer" "$map" \
    "$work/spot_on_floor.obj" "$spp" "$work/mitsuba.exr" "$width" "$height" "$((bounces + 1))" \
    | tail -n 1 > "$work/mitsuba.$r.json"
  echo "round $r: mitsuba $(cat "$work/mitsuba.$r.json")" >&2
  for method in pc alias neural; do
    s="$spp"; extra=()
    if [ "$method" = neural ]; then s="$nspp"; extra=(--engine native); fi
    /usr/bin/time -f '%U %S' -o "$work/$method.$r.cpu" taskset -c "$cpus" target/release/nenv render \
      "$work/scene.toml" --sampler "$method" "${extra[@]}" --threads "$threads" --spp "$s" -q --force \
      -o "$work/$method" > "$work/$method.$r.txt"
    echo "round $r: $method $(grep -o 'render [0-9.]* s wall' "$work/$method.$r.txt") cpu $(cat "$work/$method.$r.cpu")" >&2
  done
done
for method in pc alias neural; do
  "$venv/bin/python" "$peer/compare.py" "$work/$method.exr" "$work/mitsuba.exr" > "$work/$method.compare.json"
done
machine
echo "load at the start: $load_start; at the end: $(uptime | sed 's/.*load average/load average/')"
echo "${width}x${height}, up to $bounces bounces (Mitsuba max_depth $((bounces + 1))), $threads threads pinned to CPUs $cpus, best of $rounds round(s)"
echo
python3 - "$work" "$rounds" "$spp" "$nspp" <<'PY'
import json, re, sys
work, rounds, spp, nspp = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
rs = range(1, rounds + 1)
m = [json.load(open(f'{work}/mitsuba.{r}.json')) for r in rs]
mw, mc = min(x['wall_s'] for x in m), min(x['cpu_s'] for x in m)
print("| renderer | method | spp | best wall s | best CPU s | wall s per spp | CPU s per spp | per spp / Mitsuba (wall, CPU) | image mean (RGB) |")
print("|---|---|---:|---:|---:|---:|---:|---|---|")
mean = ' '.join(f'{x:.4f}' for x in m[0]['mean'])
print(f"| Mitsuba 3.9.1 llvm_ad_rgb | envmap | {spp} | {mw:.2f} | {mc:.2f} | {mw / spp:.3f} | {mc / spp:.3f} | 1 | {mean} |")
for method in ('pc', 'alias', 'neural'):
    s = nspp if method == 'neural' else spp
    w = min(float(re.search(r'render ([0-9.]+) s wall', open(f'{work}/{method}.{r}.txt').read()).group(1)) for r in rs)
    c = min(sum(map(float, open(f'{work}/{method}.{r}.cpu').read().split())) for r in rs)
    cmp = json.load(open(f'{work}/{method}.compare.json'))
    mean = ' '.join(f'{x:.4f}' for x in cmp['mean_test'])
    print(f"| nenv | {method} | {s} | {w:.2f} | {c:.2f} | {w / s:.3f} | {c / s:.3f} | {w / s / (mw / spp):.2f}x, {c / s / (mc / spp):.2f}x | {mean} (differs by {100 * cmp['mean_rel_diff']:.2f}%) |")
PY
