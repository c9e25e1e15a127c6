"""Measures an exported model folder against a prepared map through onnxruntime: the metrics of
the trainer's manifest (nenv_train/metrics.py, docs/training.md "Metrics"), from the graphs as
exported (float64 splines). Prints one JSON object.

    ./target/release/nenv prepare MAP --res 1024x512 --out /tmp/prep   # the map's own resolution
    PYTHONPATH=train_py .venv/bin/python train_py/tools/eval_model.py MODEL_DIR /tmp/prep
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from nenv_train.data import load_prepared
from nenv_train.metrics import flow_metrics_from, radiance_metrics_from, sampler_log_pdf
from nenv_train.texels import BrightTable
from nenv_train.warp import CoarseWarp


def session(path: Path):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])


def onnx_sampler_log_pdf(model: Path, m: dict):
    """The sampler's log-density of an exported model (its manifest ``m``): the flow_pdf graph
    through onnxruntime, with the model's warp and bright-texel table (metrics.sampler_log_pdf)."""
    s = session(model / m["files"]["flow_pdf"])
    flow = m.get("flow", {})
    return sampler_log_pdf(lambda uv: s.run(["log_pdf_uv"], {"uv": uv})[0],
                           BrightTable.from_manifest(flow.get("texels")), CoarseWarp.from_manifest(flow.get("warp")))


def evaluate(model: Path, prepared: Path) -> dict:
    m = json.loads((model / "nenv.json").read_text())
    prep = load_prepared(prepared)
    if m["source"].get("sha256") and prep.meta.get("source_sha256") != m["source"]["sha256"]:
        raise SystemExit(f"{prepared}: not the map {model} was trained on")
    out = {"model": str(model), "map": prep.meta.get("source", "")}
    files = m.get("files", {})
    if "flow_pdf" in files:
        out.update(flow_metrics_from(onnx_sampler_log_pdf(model, m), prep.weights))
    if "radiance" in files:
        s = session(model / files["radiance"])
        out.update(radiance_metrics_from(lambda uv: s.run(["rgb"], {"uv": uv})[0], prep.rgb))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", type=Path)
    ap.add_argument("prepared", type=Path, help="the map prepared at its own resolution")
    args = ap.parse_args()
    r = evaluate(args.model, args.prepared)
    print(json.dumps({k: (round(v, 6) if isinstance(v, float) else v) for k, v in r.items()}))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
