"""``nenv_envmap`` against Mitsuba 3's stock ``envmap`` on the parity scene, on nenv's
default scene and on its diffuse corner (``away``; ``python/scenes/mitsuba_scenes.py``), in one run: the kernel time per sample
per pixel of each emitter and the relMSE of renders made in equal time.

    .venv/bin/python python/scripts/mitsuba_compare.py [--scenes parity,default] [--reps 4]
        [--base-spp 32] [--ref-spp 2048] [--json OUT.json]

Emitters compared (``--configs`` picks a subset by name):

- ``envmap``: Mitsuba's, as it ships (``Hierarchical2D`` warp, bilinear density, no MIS
  compensation);
- ``envmap+comp``: Mitsuba's with its own ``mis_compensation = true``;
- ``nenv-pc``, ``nenv-alias``: ``nenv_envmap`` with compensation on (its default);
- ``nenv-pc-off``, ``nenv-alias-off``: ``nenv_envmap`` without compensation;
- ``nenv-product``, ``nenv-product-off``: ``sampler = "product"`` (the map times the cosine
  at each surface point), with and without compensation;
- ``nenv-pc-uvmean``: ``nenv_envmap`` compensated at Mitsuba's level (the mean luminance of
  the pixels, unweighted, where nenv's ``mean`` is over the sphere).

Method. Every scene of every emitter is loaded once and rendered (``path`` integrator) once to
compile its kernels. Time: ``--reps`` renders of ``--base-spp`` samples per pixel per emitter,
the emitters alternating within each round, each timed by Dr.Jit's kernel history (the
execution time of the render's kernels, compilation excluded) and by the wall clock; the
median per spp is what the equal-time renders use. Error: each emitter renders ``--reps``
images with its equal-time sample count, ``spp = base_spp * t(envmap) / t(emitter)`` (so all
take the time of ``envmap`` at ``base_spp``), against a reference of ``--ref-spp`` made with
the same radiance function (the stock ``envmap``'s for the first two, ``nenv_envmap``'s for
the others: their texels sit at slightly different rows, which would otherwise count as error
of one side). relMSE is ``mean((x - r)^2 / (r^2 + 0.01))`` over pixels and channels, as nenv's
evaluator computes it; the table gives its mean over the reps and the ratio of ``envmap``'s to
the emitter's (above 1: the emitter wins).
"""

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "scenes"))

CONFIGS = {
    "envmap": ("envmap", {}),
    "envmap+comp": ("envmap", {"mis_compensation": True}),
    "nenv-pc": ("nenv_envmap", {"sampler": "pc", "compensation": True}),
    "nenv-alias": ("nenv_envmap", {"sampler": "alias", "compensation": True}),
    "nenv-pc-off": ("nenv_envmap", {"sampler": "pc", "compensation": False}),
    "nenv-alias-off": ("nenv_envmap", {"sampler": "alias", "compensation": False}),
    "nenv-product": ("nenv_envmap", {"sampler": "product", "compensation": True}),
    "nenv-product-off": ("nenv_envmap", {"sampler": "product", "compensation": False}),
    # nenv's sampler at the level Mitsuba's mis_compensation subtracts (the mean luminance
    # over the pixel grid, not over the sphere): tells the level apart from the sampler.
    "nenv-pc-uvmean": ("nenv_envmap", {"sampler": "pc", "compensation": "UVMEAN"}),
}


def uv_mean_luminance(path):
    """The mean luminance of the map's pixels, unweighted (Mitsuba's compensation level)."""
    import mitsuba as mi
    import numpy as np

    a = np.array(mi.Bitmap(path).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32,
                                         False), dtype=np.float64)
    y = a @ np.array([0.212671, 0.715160, 0.072169])
    return float(np.mean(np.where(np.isfinite(y) & (y > 0), y, 0.0)))


def machine():
    info = {"python": platform.python_version(), "cpus": os.cpu_count()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in lscpu.splitlines():
            k, _, v = line.partition(":")
            if k.strip() in ("Model name", "Flags"):
                v = v.strip()
                if k.strip() == "Flags":
                    v = "avx512f" if "avx512f" in v.split() else ("avx2" if "avx2" in v else "")
                    k = "vector"
                info[k.strip()] = v
    except OSError:
        pass
    info["load_before"] = loadavg()
    return info


def loadavg():
    try:
        with open("/proc/loadavg") as f:
            return f.read().split()[:3]
    except OSError:
        return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="parity,default", help="parity, default, away")
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--reps", type=int, default=4)
    ap.add_argument("--base-spp", type=int, default=32)
    ap.add_argument("--ref-spp", type=int, default=2048)
    ap.add_argument("--scale-size", type=float, default=1.0,
                    help="film size factor (0.25 for a quick run)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args()

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    mi.set_variant(args.variant)
    import mitsuba_scenes as ms
    import nenv.mitsuba

    nenv.mitsuba.register()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    names = [c for c in args.configs.split(",") if c]
    if "envmap" not in names:
        names.insert(0, "envmap")
    out = {"machine": machine(), "variant": args.variant, "mitsuba": mi.__version__,
           "threads": dr.thread_count(), "reps": args.reps, "base_spp": args.base_spp,
           "ref_spp": args.ref_spp, "scenes": {}}

    def render(scene, spp, seed):
        dr.kernel_history()  # clears it
        t0 = time.perf_counter()
        img = mi.render(scene, spp=spp, seed=seed)
        a = np.array(img, dtype=np.float64)
        wall = time.perf_counter() - t0
        kernels = sum(k["execution_time"] for k in dr.kernel_history()
                      if k["type"] == dr.KernelType.JIT) / 1000.0
        return a, kernels, wall

    def relmse(x, r):
        return float(np.mean((x - r) ** 2 / (r * r + 1e-2)))

    for sname in [s for s in args.scenes.split(",") if s]:
        size = {}
        if args.scale_size != 1.0:
            w, h = {"parity": (256, 256), "away": (320, 200)}.get(sname, (480, 300))
            size = {"width": max(8, int(w * args.scale_size)),
                    "height": max(8, int(h * args.scale_size))}
        scenes = {}
        level = uv_mean_luminance(ms.SCENES[sname][1])
        for name in names:
            kind, params = CONFIGS[name]
            if params.get("compensation") == "UVMEAN":
                params = dict(params, compensation=level)
            scenes[name] = nenv.mitsuba.load_dict(
                ms.build(sname, kind, spp=args.base_spp, **size, **params))
            render(scenes[name], args.base_spp, 0)  # compile
        # References, one per radiance function.
        refs = {}
        for kind, name in (("envmap", "envmap"), ("nenv_envmap", "nenv-pc-off")):
            sc = scenes.get(name) or nenv.mitsuba.load_dict(
                ms.build(sname, kind, spp=args.base_spp, **size, **CONFIGS[name][1]))
            img, k, wall = render(sc, args.ref_spp, 10_000)
            if not np.all(np.isfinite(img)):
                raise SystemExit(f"mitsuba_compare: the {kind} reference has non-finite pixels")
            refs[kind] = img
            print(f"{sname}: reference {kind} {args.ref_spp} spp in {wall:.1f} s", flush=True)
        # Time per spp, the emitters alternating.
        times = {n: [] for n in names}
        walls = {n: [] for n in names}
        for rep in range(args.reps):
            for name in names:
                _, k, wall = render(scenes[name], args.base_spp, 100 + rep)
                times[name].append(k / args.base_spp)
                walls[name].append(wall / args.base_spp)
        t_ref = statistics.median(times["envmap"])
        rows = {}
        for name in names:
            t = statistics.median(times[name])
            rows[name] = {"kernel_ms_per_spp": 1000 * t,
                          "wall_ms_per_spp": 1000 * statistics.median(walls[name]),
                          "equal_time_spp": max(1, round(args.base_spp * t_ref / t))}
        # Error at equal time, the emitters alternating.
        errs = {n: [] for n in names}
        for rep in range(args.reps):
            for name in names:
                kind = CONFIGS[name][0]
                img, _, _ = render(scenes[name], rows[name]["equal_time_spp"], 1000 + rep)
                if not np.all(np.isfinite(img)):
                    raise SystemExit(f"mitsuba_compare: {name} rendered non-finite pixels")
                errs[name].append(relmse(img, refs[kind]))
        base = statistics.mean(errs["envmap"])
        for name in names:
            e = statistics.mean(errs[name])
            rows[name].update({"relmse": e, "relmse_reps": errs[name],
                               "relmse_ratio_vs_envmap": base / e})
        out["scenes"][sname] = {
            "rows": rows, "uv_mean_luminance": level,
            "references_relmse_to_each_other": relmse(refs["nenv_envmap"], refs["envmap"]),
            "reference_means": {k: v.reshape(-1, 3).mean(0).tolist() for k, v in refs.items()},
        }
        print(f"\n{sname}: {args.reps} reps, equal time = envmap at {args.base_spp} spp")
        print("| emitter | kernel ms/spp | wall ms/spp | spp at equal time | relMSE | "
              "envmap relMSE / this |")
        print("|---|---|---|---|---|---|")
        for name in names:
            r = rows[name]
            print(f"| {name} | {r['kernel_ms_per_spp']:.2f} | {r['wall_ms_per_spp']:.2f} | "
                  f"{r['equal_time_spp']} | {r['relmse']:.4g} | "
                  f"{r['relmse_ratio_vs_envmap']:.2f} |", flush=True)
    out["load_after"] = loadavg()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
