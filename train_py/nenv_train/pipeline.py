"""Prepared folder -> trained, measured and exported model folder, with a checkpoint in between.

Nothing is written half-way: the graphs and the manifest are written into a hidden sibling of the
output folder, which is renamed into place only when everything has been checked (an existing folder
is replaced only when ``force`` is given). Right after training, the trained networks are saved to a
checkpoint, so that a failure later (measuring, exporting, an interrupt) loses no training:
``resume`` picks it up and redoes only what follows.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from . import __version__
from .configs import Config, FlowConfig, SirenConfig, TrainConfig
from .data import PixelDistribution, load_prepared, resample_rgb, resample_weights
from .export import export_graphs
from .flow import Flow
from .manifest import build_manifest, parts_of, write_json_atomic
from .metrics import flow_metrics, radiance_metrics
from .siren import Radiance, Siren, split_bright_texels
from .texels import BrightTable
from .train import train_flow, train_siren
from .warp import WARPS, CoarseWarp

CHECKPOINT_FORMAT = "nenv-checkpoint"


class OutputExists(RuntimeError):
    pass


def check_output(out: Path, force: bool) -> None:
    """An existing, non-empty output is replaced only with ``force``, and only if it is a model
    folder (it holds a ``nenv.json``): never a plain file or a folder of anything else."""
    out = Path(out)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise OutputExists(f"{out}: exists and is not a folder; give a new folder name for the model")
    if out.exists() and any(out.iterdir()):
        if not force:
            raise OutputExists(f"{out}: already exists; pass --force to replace it")
        if not (out / "nenv.json").is_file():
            raise OutputExists(f"{out}: is not a model folder (it has no nenv.json); --force replaces only a "
                               "model folder: choose another output")


def _config_from_dict(d: dict) -> Config:
    return Config(
        name=d["name"],
        flow=FlowConfig(**d["flow"]),
        flow_train=TrainConfig(**d["flow_train"]),
        siren=SirenConfig(**d["siren"]),
        siren_train=TrainConfig(**d["siren_train"]),
        resolution=tuple(d["resolution"]) if d.get("resolution") else None,
        siren_resolution=tuple(d["siren_resolution"]) if d.get("siren_resolution") else None,
        notes=d.get("notes", ""),
        extra=d.get("extra", {}),
    )


def save_checkpoint(path: Path, cfg: Config, parts: list[str], meta: dict, flow, radiance, stats: dict) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    ck = {
        "format": CHECKPOINT_FORMAT,
        "format_version": 1,
        "config": asdict(cfg),
        "parts": parts,
        "prepared": meta,
        "flow": flow.state_dict() if flow is not None else None,
        "flow_texels": flow.bright_table.to_state() if flow is not None else None,
        "flow_warp": flow.warp.to_manifest() if flow is not None and flow.warp is not None else None,
        "radiance": None,
        "training": stats,
    }
    if radiance is not None:
        ck["radiance"] = {
            "siren": radiance.siren.state_dict(),
            "grid": list(radiance.grid),
            "index": radiance.texel_index.numpy(),
            "rgb": radiance.texel_rgb.numpy(),
        }
    try:
        torch.save(ck, tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load_checkpoint(path: Path, meta: dict):
    """(config, parts, flow, radiance, stats) from a checkpoint of the same map."""
    path = Path(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - torch raises several types for bad files
        raise ValueError(f"{path}: cannot read checkpoint: {e}") from e
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a nenv_train checkpoint")
    want = ck["prepared"].get("source_sha256")
    if want and meta.get("source_sha256") and want != meta["source_sha256"]:
        raise ValueError(f"{path}: trained on another map (sha256 {want[:12]}..., "
                         f"this map {meta['source_sha256'][:12]}...)")
    cfg = _config_from_dict(ck["config"])
    flow = radiance = None
    if ck["flow"] is not None:
        flow = Flow(cfg.flow)
        flow.load_state_dict(ck["flow"])
        flow.eval()
        flow.bright_table = BrightTable.from_manifest(ck.get("flow_texels"))
        flow.warp = CoarseWarp.from_manifest(ck.get("flow_warp"))
    if ck["radiance"] is not None:
        r = ck["radiance"]
        siren = Siren(cfg.siren)
        siren.load_state_dict(r["siren"])
        radiance = Radiance(siren, tuple(r["grid"]), np.asarray(r["index"]), np.asarray(r["rgb"])).eval()
    return cfg, ck["parts"], flow, radiance, ck["training"]


def _publish(tmp: Path, out: Path, force: bool) -> None:
    """Renames the finished folder ``tmp`` to ``out`` (replacing it only with ``force``)."""
    check_output(out, force)
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        if old.is_dir():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.unlink(missing_ok=True)
    else:
        os.replace(tmp, out)


def train(prep, cfg: Config, parts: list[str], progress: bool):
    """Trains the requested parts on a loaded prepared map; returns (flow, radiance, stats)."""
    w, h = prep.width, prep.height
    flow = radiance = None
    stats: dict = {}
    if "flow" in parts:
        fw, fh = cfg.resolution or (w, h)
        # The bright texels' excess is a table beside the flow; the flow learns the rest.
        table, clamped = BrightTable.from_weights(prep.weights, cfg.flow.bright_texels)
        target = PixelDistribution(resample_weights(clamped, fw, fh))
        # The clamped map's coarse table, whose warp the flow is composed with (warp.py).
        warp = None
        if cfg.flow.warp_width > 0:  # validate() holds both or neither
            warp = WARPS[cfg.flow.warp_kind].from_weights(clamped, cfg.flow.warp_width, cfg.flow.warp_height)
        flow, fstats = train_flow(target, cfg.flow, cfg.flow_train, progress=progress, warp=warp)
        flow.bright_table = table
        stats["flow"] = {"resolution": [fw, fh], **{k: v for k, v in fstats.items() if k != "history"},
                         "bright_texels": len(table), "bright_mass": table.mass}
        _flag_cut_short("flow", stats["flow"], cfg)
    if "radiance" in parts:
        sw, sh = cfg.siren_resolution or cfg.resolution or (w, h)
        clamped, index, residual = split_bright_texels(prep.rgb, cfg.siren.bright_texels)
        siren, cstats = train_siren(resample_rgb(clamped, sw, sh), cfg.siren, cfg.siren_train, progress=progress)
        radiance = Radiance(siren, (w, h), index, residual).eval()
        stats["radiance"] = {"resolution": [sw, sh], **{k: v for k, v in cstats.items() if k != "history"}}
        _flag_cut_short("radiance", stats["radiance"], cfg)
    return flow, radiance, stats


def _flag_cut_short(part: str, st: dict, cfg: Config) -> None:
    """Records in the part's statistics whether a budget stopped it before its step budget
    (``cut_short``), and says so loudly on stderr: such a model is not the recipe's."""
    st["cut_short"] = st["stopped_by"] != "iterations"
    if st["cut_short"]:
        section = "flow_train" if part == "flow" else "siren_train"
        budget = getattr(getattr(cfg, section), st["stopped_by"])
        print(
            f"WARNING: the {part} training of config {cfg.name!r} was cut short by "
            f"{section}.{st['stopped_by']} = {budget:g} s after {st['iterations']} of "
            f"{st['planned_iterations']} steps: this model is not the recipe's "
            f"(training.{part}.cut_short = true in nenv.json)",
            file=sys.stderr,
            flush=True,
        )


def run(
    prepared_dir: str | Path,
    cfg: Config,
    out: str | Path,
    parts: str = "both",
    progress: bool = True,
    threads: int = 0,
    checkpoint: str | Path | None = None,
    keep_checkpoint: bool = False,
    resume: str | Path | None = None,
    force: bool = False,
) -> dict:
    """Trains (or resumes), measures and exports; returns the manifest written to ``out``.

    ``checkpoint`` (default ``OUT.checkpoint.pt``) receives the trained networks as soon as
    training ends; it is removed once the model folder is in place unless ``keep_checkpoint``."""
    if threads > 0:
        torch.set_num_threads(threads)
    t0 = time.perf_counter()
    out = Path(out)
    check_output(out, force)
    prep = load_prepared(prepared_dir)
    ckpt = Path(checkpoint) if checkpoint else out.with_name(out.name + ".checkpoint.pt")
    if resume:
        cfg, plist, flow, radiance, stats = load_checkpoint(Path(resume), prep.meta)
    else:
        plist = parts_of(parts)
        flow, radiance, stats = train(prep, cfg, plist, progress)
        save_checkpoint(ckpt, cfg, plist, prep.meta, flow, radiance, stats)
    metrics = {}
    if flow is not None:
        metrics.update(flow_metrics(flow, prep.weights))
    if radiance is not None:
        metrics.update(radiance_metrics(radiance, prep.rgb))
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp.mkdir()
    try:
        export = export_graphs(tmp, flow, radiance)
        meta = prep.meta
        first = "flow" if flow is not None else "radiance"
        radiance_info = {}
        if radiance is not None:
            radiance_info = {
                **cfg.siren.to_dict(),
                "train": cfg.siren_train.to_dict(),
                "texels": {
                    "grid": list(radiance.grid),
                    "index": radiance.texel_index.tolist(),
                    "rgb": radiance.texel_rgb.tolist(),
                },
            }
        manifest = build_manifest(
            source={
                "path": meta.get("source", ""),
                "sha256": meta.get("source_sha256", ""),
                "width": meta.get("source_width", prep.width),
                "height": meta.get("source_height", prep.height),
            },
            training_resolution=stats[first]["resolution"],
            u_offset=float(meta["u_offset"]),
            parts=plist,
            export=export,
            config=cfg.name,
            trainer=f"nenv_train {__version__}, torch {torch.__version__}",
            flow=({**cfg.flow.to_dict(), "train": cfg.flow_train.to_dict(), "texels": flow.bright_table.to_manifest(),
                   "warp": flow.warp.to_manifest() if flow.warp is not None else None}
                  if flow is not None else None),
            radiance=radiance_info if radiance is not None else None,
            training=stats,
            metrics=metrics,
        )
        write_json_atomic(tmp / "nenv.json", manifest)
        _publish(tmp, out, force)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    if not keep_checkpoint and not resume:
        ckpt.unlink(missing_ok=True)
    manifest["_total_wall_s"] = time.perf_counter() - t0
    manifest["_checkpoint"] = str(ckpt)
    return manifest
