"""Measures flow and radiance variants under a fixed wall-clock budget on one prepared map.

Each variant starts from the `fast` config with some overrides, trains the flow (or the SIREN) for
at most --budget-s seconds (the learning-rate halvings are spread over the budget), and appends one
JSON line with its measured numbers to --out. docs/training.md records the results.

    PYTHONPATH=train_py .venv/bin/python train_py/tools/config_search.py \
        --prepared /tmp/prep/noon_grass_1k-256x128 --part flow --budget-s 180 --out search.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch

from nenv_train.configs import apply_override, get_config
from nenv_train.data import PixelDistribution, load_prepared
from nenv_train.metrics import flow_metrics, radiance_metrics
from nenv_train.siren import Radiance
from nenv_train.train import train_flow, train_siren

FLOW_VARIANTS = {
    "h64-b32-batch8k": ["flow.hidden=64", "flow.blocks=2", "flow.bins=32", "flow_train.batch=8192"],
    "h128-b64-batch4k": ["flow.hidden=128", "flow.blocks=2", "flow.bins=64", "flow_train.batch=4096"],
    "h128-b64-batch1k": ["flow.hidden=128", "flow.blocks=2", "flow.bins=64", "flow_train.batch=1024"],
    "h64-b64-batch1k": ["flow.hidden=64", "flow.blocks=2", "flow.bins=64", "flow_train.batch=1024"],
    "h128-b64-batch1k-fourier4": ["flow.hidden=128", "flow.blocks=2", "flow.bins=64", "flow.encoding=fourier",
                                  "flow.fourier_features=4", "flow_train.batch=1024"],
    "h128-b128-batch2k": ["flow.hidden=128", "flow.blocks=2", "flow.bins=128", "flow_train.batch=2048"],
    "h256-b64-blocks1-batch1k": ["flow.hidden=256", "flow.blocks=1", "flow.bins=64", "flow_train.batch=1024"],
    # second round, around the best of the first
    "h64-b64-batch512": ["flow.hidden=64", "flow.blocks=2", "flow.bins=64", "flow_train.batch=512"],
    "h64-b128-batch1k": ["flow.hidden=64", "flow.blocks=2", "flow.bins=128", "flow_train.batch=1024"],
    "h64-b64-blocks1-batch1k": ["flow.hidden=64", "flow.blocks=1", "flow.bins=64", "flow_train.batch=1024"],
}
RADIANCE_VARIANTS = {
    "siren64x3-log": ["siren.hidden=64", "siren.layers=3", "siren.space=log"],
    "siren128x3-log": ["siren.hidden=128", "siren.layers=3", "siren.space=log"],
    "siren128x3-linear": ["siren.hidden=128", "siren.layers=3", "siren.space=linear"],
    "siren256x3-log": ["siren.hidden=256", "siren.layers=3", "siren.space=log"],
    "siren64x3-log-batch2k": ["siren.hidden=64", "siren.layers=3", "siren.space=log", "siren_train.batch=2048"],
    "siren64x3-log-lr3e-3": ["siren.hidden=64", "siren.layers=3", "siren.space=log", "siren_train.lr=0.003"],
    "siren96x4-log-batch4k": ["siren.hidden=96", "siren.layers=4", "siren.space=log", "siren_train.batch=4096"],
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--prepared", required=True)
    ap.add_argument("--part", choices=["flow", "radiance"], required=True)
    ap.add_argument("--budget-s", type=float, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--only", nargs="*", default=None, help="variant names (default: all)")
    ap.add_argument("--lr", type=float, default=0.0, help="override the learning rate")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    prep = load_prepared(args.prepared)
    target = PixelDistribution(prep.weights)
    variants = FLOW_VARIANTS if args.part == "flow" else RADIANCE_VARIANTS
    for name, overrides in variants.items():
        if args.only and name not in args.only:
            continue
        cfg = get_config("fast")
        sec = "flow_train" if args.part == "flow" else "siren_train"
        overrides = overrides + [f"{sec}.iterations=1000000", f"{sec}.time_budget_s={args.budget_s}"]
        if args.lr > 0:
            overrides.append(f"{sec}.lr={args.lr}")
        for o in overrides:
            apply_override(cfg, o)
        t0 = time.perf_counter()
        if args.part == "flow":
            model, stats = train_flow(target, cfg.flow, cfg.flow_train, progress=False)
            metrics = flow_metrics(model, prep.weights)
        else:
            model, stats = train_siren(prep.rgb, cfg.siren, cfg.siren_train, progress=False)
            metrics = radiance_metrics(Radiance(model), prep.rgb)
        row = {
            "part": args.part, "variant": name, "map": os.path.basename(os.path.normpath(args.prepared)),
            "overrides": overrides[:-2], "iterations": stats["iterations"], "train_s": round(stats["wall_s"], 1),
            "total_s": round(time.perf_counter() - t0, 1),
            "lr": (cfg.flow_train if args.part == "flow" else cfg.siren_train).lr,
            **{k: (round(v, 5) if isinstance(v, float) else v) for k, v in metrics.items() if not isinstance(v, list)},
        }
        if args.part == "flow":
            row["final_nll"] = round(stats["final_nll"], 5)
        with open(args.out, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
