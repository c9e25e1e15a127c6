#!/usr/bin/env python3
"""Mitsuba 3 llvm throughput on one map, timed like `nenv bench`: per second of CPU time.

The same measurement as the peer harness's throughput.py (envmap emitter sample_direction with
its pdf, pdf_direction and eval of uniform sphere directions, best of 5 warm runs at one thread),
but timed with the process CPU time, which other work sharing the machine distorts much less than
wall-clock time; both are printed. usage: mitsuba_throughput.py PEER_DIR MAP N"""
import json, sys, time

import numpy as np

sys.path.insert(0, sys.argv[1])
import envmap_peer as ep  # noqa: E402  (picks libLLVM >= 17 on import)

dr, mi = ep.dr, ep.mi


def best(fn, reps=5):
    fn(); ep.sync()
    cpu, wall = [], []
    for _ in range(reps):
        c, w = time.process_time(), time.perf_counter()
        fn(); ep.sync()
        cpu.append(time.process_time() - c); wall.append(time.perf_counter() - w)
    return min(cpu), min(wall)


def main():
    path, n = sys.argv[2], int(sys.argv[3])
    mi.set_variant('llvm_ad_rgb')
    # Load with the default pool (loading an EXR with one thread hangs), then time on one.
    em = mi.load_dict({'type': 'envmap', 'filename': path})
    dr.set_thread_count(1)
    it = dr.zeros(mi.Interaction3f)
    rng = np.random.default_rng(1)
    s = rng.random((2, n)).astype(np.float32)
    g = rng.standard_normal((3, n)).astype(np.float32)
    g /= np.linalg.norm(g, axis=0, keepdims=True)
    S = mi.Point2f(mi.Float(s[0]), mi.Float(s[1]))
    D = mi.Vector3f(mi.Float(g[0]), mi.Float(g[1]), mi.Float(g[2]))
    dr.eval(S, D); ep.sync()
    out = {'n': n, 'mitsuba': mi.__version__, 'cpu': {}, 'wall': {}}
    for name, fn in [('sample', lambda: ep._sample_dpdf(em, it, S)),
                     ('pdf', lambda: ep._pdf(em, it, D)),
                     ('eval', lambda: ep._eval(em, D))]:
        cpu, wall = best(fn)
        out['cpu'][name] = n / cpu / 1e6
        out['wall'][name] = n / wall / 1e6
    print(json.dumps(out))


if __name__ == '__main__':
    main()
