"""Prepared folder -> trained, measured and exported model folder."""

from __future__ import annotations

import time
from pathlib import Path

import torch

from . import __version__
from .configs import Config
from .data import PixelDistribution, load_prepared
from .export import export_model
from .metrics import flow_metrics, radiance_metrics
from .train import train_flow, train_siren


def run(prepared_dir: str | Path, cfg: Config, out: str | Path, progress: bool = True, threads: int = 0) -> dict:
    if threads > 0:
        torch.set_num_threads(threads)
    t0 = time.perf_counter()
    prep = load_prepared(prepared_dir)
    target = PixelDistribution(prep.weights)
    flow, fstats = train_flow(target, cfg.flow, cfg.flow_train, progress=progress)
    siren, cstats = train_siren(prep.rgb, cfg.siren, cfg.siren_train, progress=progress)
    fm = flow_metrics(flow, target)
    cm = radiance_metrics(siren, prep.rgb)
    meta = prep.meta
    manifest = {
        "format": "nenv-model",
        "format_version": 1,
        "source": {
            "path": meta.get("source", ""),
            "sha256": meta.get("source_sha256", ""),
            "width": meta.get("source_width", prep.width),
            "height": meta.get("source_height", prep.height),
        },
        "training_resolution": [prep.width, prep.height],
        "u_offset": float(meta["u_offset"]),
        "config": cfg.name,
        "trainer": f"nenv_train {__version__}, torch {torch.__version__}",
        "flow": {**cfg.flow.to_dict(), "train": cfg.flow_train.to_dict()},
        "radiance": {**cfg.siren.to_dict(), "train": cfg.siren_train.to_dict()},
        "training": {
            "flow": {k: v for k, v in fstats.items() if k != "history"},
            "radiance": {k: v for k, v in cstats.items() if k != "history"},
        },
        "metrics": {**fm, **cm},
    }
    manifest = export_model(Path(out), flow, siren, manifest)
    manifest["_total_wall_s"] = time.perf_counter() - t0
    return manifest
