"""Measures training variants on prepared maps: one JSON line per (variant, map) with the metrics of
docs/training.md and the iterations and CPU seconds spent. docs/training.md records the results.

A variant is a name and a list of overrides of a config (default `fast`), e.g.
    --variant base= --variant bins128=flow.bins=128 --variant c3=flow.couplings=3,flow.bins=48

    ./target/release/nenv prepare MAP --res 1024x512 --out /tmp/prep/STEM     # for each map
    PYTHONPATH=train_py nice -n 10 .venv/bin/python train_py/tools/tune.py --part flow \\
        --prepared /tmp/prep/noon_grass_1k /tmp/prep/dikhololo_night_1k \\
        --variant base= --variant bins128=flow.bins=128 --out tune.jsonl
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from nenv_train.configs import resolve
from nenv_train.data import load_prepared
from nenv_train.metrics import flow_metrics, radiance_metrics
from nenv_train.pipeline import save_checkpoint, train


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--prepared", nargs="+", required=True, type=Path)
    ap.add_argument("--part", choices=["flow", "radiance"], required=True)
    ap.add_argument("--config", default="fast")
    ap.add_argument("--variant", action="append", required=True, metavar="NAME=OVERRIDE,OVERRIDE")
    ap.add_argument("--set", action="append", default=[], help="overrides applied to every variant")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--save", type=Path, help="folder for a checkpoint of each trained network (VARIANT-MAP.pt)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    for spec in args.variant:
        name, _, ovr = spec.partition("=")
        overrides = args.set + [o for o in ovr.split(",") if o]
        for prep_dir in args.prepared:
            cfg = resolve(args.config, overrides)
            prep = load_prepared(prep_dir)
            t0, c0 = time.perf_counter(), time.process_time()
            flow, radiance, stats = train(prep, cfg, [args.part], progress=False)
            if args.save:
                args.save.mkdir(parents=True, exist_ok=True)
                save_checkpoint(args.save / f"{name}-{prep_dir.name}.pt", cfg, [args.part], prep.meta, flow,
                                radiance, stats)
            m = flow_metrics(flow, prep.weights) if flow is not None else radiance_metrics(radiance, prep.rgb)
            row = {
                "part": args.part, "variant": name, "overrides": overrides, "map": prep_dir.name,
                **{k: v for k, v in stats[args.part].items() if k in ("iterations", "wall_s", "cpu_s",
                                                                     "final_nll", "final_l1", "skipped_steps")},
                "total_cpu_s": time.process_time() - c0, "total_wall_s": time.perf_counter() - t0,
                **{k: v for k, v in m.items() if not isinstance(v, list)},
            }
            row = {k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items()}
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
