#!/usr/bin/env python3
"""Renders the Mitsuba parity scene (the Mitsuba harness's own scene_dict: Spot on a floor, 256x256,
path tracer with max_depth 8) with llvm_ad_rgb, after a 1 spp warm-up that compiles the kernels, and
prints one JSON line: wall seconds, process CPU seconds (all threads) and the image mean.

usage: mitsuba_render.py PEER_DIR ENVMAP OBJ SPP OUT.exr [WIDTH HEIGHT MAX_DEPTH]
WIDTH, HEIGHT and MAX_DEPTH (Mitsuba's: path segments, one more than nenv's bounces) replace the
harness's film size and path length (paper_protocol.sh: 1920 1080 17).
Run it with the harness's venv (PEER_DIR/install.sh)."""
import json
import os
import sys
import time

peer, envmap, obj, spp, out = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), sys.argv[5]
sys.path.insert(0, peer)
import envmap_peer as P  # noqa: E402  (picks a libLLVM >= 17 for drjit on import)
import mitsuba as mi  # noqa: E402
import drjit as dr  # noqa: E402
import numpy as np  # noqa: E402

mi.set_variant('llvm_ad_rgb')
desc = P.scene_dict(os.path.abspath(envmap), os.path.abspath(obj), spp)
if len(sys.argv) > 6:
    width, height, depth = (int(a) for a in sys.argv[6:9])
    desc['sensor']['film']['width'], desc['sensor']['film']['height'] = width, height
    desc['integrator']['max_depth'] = depth
scene = mi.load_dict(desc)
img = mi.render(scene, spp=1, seed=12345)
dr.eval(img)
P.sync()
w0, c0 = time.perf_counter(), time.process_time()
img = mi.render(scene, spp=spp, seed=spp)
dr.eval(img)
P.sync()
wall, cpu = time.perf_counter() - w0, time.process_time() - c0
a = np.array(img)
mi.Bitmap(a.astype(np.float32)).write(out)
print(json.dumps({'spp': spp, 'wall_s': wall, 'cpu_s': cpu, 'threads': dr.thread_count(),
                  'mean': [float(x) for x in a.reshape(-1, 3).mean(0)]}))
