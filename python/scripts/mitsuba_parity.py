"""The parity check of the ``nenv_envmap`` plugin: the converged parity scene (Spot on a floor,
``python/scenes/mitsuba_scenes.py``) rendered with ``nenv_envmap`` against Mitsuba's stock
``envmap``; their image means must agree within ``--tolerance`` (0.5%).

    .venv/bin/python python/scripts/mitsuba_parity.py [--spp 1024] [--variant llvm_ad_rgb]

Prints one JSON line (the means, their relative difference per channel, the times) and exits
with 1 when a channel differs by more than the tolerance. The two emitters place the map's rows
differently (nenv: texel centres at v = (i + 0.5) / H; Mitsuba: v = i / (H - 1)), which moves
the converged mean by about 0.1-0.2% on a 1k map; the rest is noise.
"""

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "scenes"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--size", type=int, default=256, help="film width = height")
    ap.add_argument("--variant", default="llvm_ad_rgb")
    ap.add_argument("--sampler", default="alias", choices=["alias", "pc"])
    ap.add_argument("--compensation", default="true")
    ap.add_argument("--tolerance", type=float, default=0.005)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", help="folder for the two EXR images")
    args = ap.parse_args()

    import drjit as dr
    import mitsuba as mi
    import numpy as np

    mi.set_variant(args.variant)
    import mitsuba_scenes as ms
    import nenv.mitsuba

    nenv.mitsuba.register()
    comp = args.compensation.lower() in ("1", "true", "on", "mean")
    result = {"spp": args.spp, "size": args.size, "variant": args.variant,
              "sampler": args.sampler, "compensation": comp}
    means = {}
    for kind in ("envmap", "nenv_envmap"):
        params = {"sampler": args.sampler, "compensation": comp} if kind == "nenv_envmap" else {}
        scene = nenv.mitsuba.load_dict(ms.build("parity", kind, spp=args.spp, width=args.size,
                                                height=args.size, **params))
        t0 = time.perf_counter()
        img = mi.render(scene, spp=args.spp, seed=args.seed)
        a = np.array(img, dtype=np.float64)
        dt = time.perf_counter() - t0
        if not np.all(np.isfinite(a)):
            print(f"mitsuba_parity: the {kind} render has non-finite pixels", file=sys.stderr)
            return 1
        means[kind] = a.reshape(-1, 3).mean(0)
        result[kind] = {"mean_rgb": means[kind].tolist(), "render_s": round(dt, 3)}
        if args.out:
            os.makedirs(args.out, exist_ok=True)
            mi.Bitmap(a.astype(np.float32)).write(os.path.join(args.out, f"parity_{kind}.exr"))
        dr.flush_malloc_cache()
    rel = means["nenv_envmap"] / means["envmap"] - 1.0
    result["relative_difference_rgb"] = rel.tolist()
    result["pass"] = bool(np.all(np.abs(rel) <= args.tolerance))
    print(json.dumps(result))
    return 0 if result["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
