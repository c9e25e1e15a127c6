"""Kernel time of one light sample (``sample_direction`` then ``pdf_direction`` for the same
reference point) of Mitsuba's ``envmap`` and of ``nenv_envmap``'s samplers, in one run.

    .venv/bin/python python/scripts/mitsuba_sample_cost.py [--map assets/envmaps/noon_grass_1k.hdr]
        [--samples 2000000] [--rounds 5]

Each round evaluates, for every emitter in turn, ``--samples`` samples at reference points with
random unit normals (``it.n``; ``envmap`` and ``pc`` / ``alias`` ignore it) and the density of
the sampled directions, timed by Dr.Jit's kernel history (execution only, compilation excluded:
a first round compiles and is not counted). Printed: the median ns per sample over the rounds
and the ratio to ``envmap``'s (in the same run).
"""

import argparse
import os
import platform
import statistics
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

CONFIGS = {
    "envmap": {"type": "envmap"},
    "nenv-pc": {"type": "nenv_envmap", "sampler": "pc"},
    "nenv-alias": {"type": "nenv_envmap", "sampler": "alias"},
    "nenv-product": {"type": "nenv_envmap", "sampler": "product"},
}


def cpu_line():
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return platform.processor()
    model = next((ln.split(":", 1)[1].strip() for ln in out.splitlines()
                  if ln.startswith("Model name")), "?")
    flags = next((ln for ln in out.splitlines() if ln.startswith("Flags")), "")
    vec = "AVX-512" if "avx512f" in flags.split() else ("AVX2" if "avx2" in flags else "?")
    return f"{model}, {vec}, {os.cpu_count()} CPUs"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--map", default=os.path.join(REPO, "assets", "envmaps", "noon_grass_1k.hdr"))
    ap.add_argument("--samples", type=int, default=2_000_000)
    ap.add_argument("--rounds", type=int, default=5)
    args = ap.parse_args()

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    mi.set_variant("llvm_ad_rgb")
    import nenv.mitsuba

    nenv.mitsuba.register()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    ems = {k: mi.load_dict(dict(v, filename=args.map)) for k, v in CONFIGS.items()}
    rng = np.random.default_rng(1)
    n = args.samples
    u = rng.random((n, 2), dtype=np.float32)
    nrm = rng.normal(size=(n, 3)).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    it = dr.zeros(mi.Interaction3f, n)
    it.n = mi.Normal3f(*nrm.T)
    it.p = mi.Point3f(0.0)
    pts = mi.Point2f(*u.T)
    dr.eval(it, pts)

    def once(em):
        dr.kernel_history()
        ds, w = em.sample_direction(it, pts)
        p = em.pdf_direction(it, ds)
        dr.eval(ds, w, p)
        return sum(k["execution_time"] for k in dr.kernel_history()
                   if k["type"] == dr.KernelType.JIT) * 1e6 / n  # ms -> ns per sample

    times = {k: [] for k in ems}
    for r in range(args.rounds + 1):
        for k, em in ems.items():
            t = once(em)
            if r:
                times[k].append(t)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"{cpu_line()}; llvm_ad_rgb, {dr.thread_count()} threads; load {load}; "
          f"{n} samples, {args.rounds} rounds; map {os.path.basename(args.map)}")
    base = statistics.median(times["envmap"])
    print("| emitter | ns per sample (sample_direction + pdf_direction) | / envmap |")
    print("|---|---|---|")
    for k, v in times.items():
        m = statistics.median(v)
        print(f"| {k} | {m:.1f} | {m / base:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
