#!/usr/bin/env python3
"""Rays per second of Mitsuba 3's ray tracing (Embree, llvm_ad_rgb, one thread) on the rays of the
parity scene, beside `cargo run --release -p nenv-render --example bvh_timing -- MESH.obj`:
camera rays through the 256x256 image (traversal only, full surface interaction, shadow test),
then diffuse bounce rays from their hits (cosine-distributed about the normal; traversal only and
shadow test). Best of 5 calls on 2^20 camera rays each; prints one line per kind.

usage: mitsuba_rays.py PEER_DIR ENVMAP OBJ
OBJ is the parity mesh (spot_on_floor.py writes it); run it with the harness's venv
(PEER_DIR/install.sh)."""
import sys
import time

peer, envmap, obj = sys.argv[1], sys.argv[2], sys.argv[3]
sys.path.insert(0, peer)
import envmap_peer as P  # noqa: E402  (picks a libLLVM >= 17 for drjit on import)
import mitsuba as mi  # noqa: E402
import drjit as dr  # noqa: E402
import numpy as np  # noqa: E402

mi.set_variant('llvm_ad_rgb')
dr.set_thread_count(1)
scene = mi.load_dict(P.scene_dict(envmap, obj, 16))
n = 1 << 20
rng = np.random.default_rng(1)
origin, target = np.array([0.0, 2.2, 6.5]), np.array([0.0, 0.8, 0.0])
fwd = (target - origin) / np.linalg.norm(target - origin)
right = np.cross(fwd, [0.0, 1.0, 0.0])
right /= np.linalg.norm(right)
up = np.cross(right, fwd)
half = np.tan(np.radians(40.0) / 2)
x, y = (rng.random(n) * 2 - 1) * half, (rng.random(n) * 2 - 1) * half
d = fwd[None] + x[:, None] * right[None] + y[:, None] * up[None]
d /= np.linalg.norm(d, axis=1)[:, None]


def rays(o, d):
    return mi.Ray3f(mi.Point3f(*(o[:, k].astype(np.float32) for k in range(3))),
                    mi.Vector3f(*(d[:, k].astype(np.float32) for k in range(3))))


def best_rate(count, call):
    best = float('inf')
    for _ in range(5):
        t0 = time.perf_counter()
        dr.eval(call())
        best = min(best, time.perf_counter() - t0)
    return count / best * 1e-6


camera = rays(np.repeat(origin[None], n, 0), d)
dr.eval(camera.o, camera.d)
print(f'camera, traversal: {best_rate(n, lambda: scene.ray_intersect_preliminary(camera).t):.2f} M rays/s')
print(f'camera, full interaction: {best_rate(n, lambda: scene.ray_intersect(camera).n):.2f} M rays/s')
print(f'camera, shadow test: {best_rate(n, lambda: scene.ray_test(camera)):.2f} M rays/s')

si = scene.ray_intersect(camera)
valid = np.array(si.is_valid())
# Dr.Jit's 3-vectors convert to (3, n) arrays.
p, nn = np.array(si.p).T[valid], np.array(si.n).T[valid]
m = p.shape[0]
z, phi = rng.random(m), rng.random(m) * 2 * np.pi
r = np.sqrt(z)
local = np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - z)], 1)
helper = np.where(np.abs(nn[:, 0:1]) > 0.9, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
t1 = np.cross(nn, helper)
t1 /= np.linalg.norm(t1, axis=1)[:, None]
t2 = np.cross(nn, t1)
bd = local[:, 0:1] * t1 + local[:, 1:2] * t2 + local[:, 2:3] * nn
bo = p + nn * 1e-4 * (1 + np.abs(p).max(1))[:, None]
bounce = rays(bo, bd)
dr.eval(bounce.o, bounce.d)
print(f'bounce, traversal: {best_rate(m, lambda: scene.ray_intersect_preliminary(bounce).t):.2f} M rays/s ({m} rays)')
print(f'bounce, shadow test: {best_rate(m, lambda: scene.ray_test(bounce)):.2f} M rays/s')
