"""Where a model's KL(F||I) comes from, and what a coarse table alone would read.

    ./target/release/nenv prepare MAP --res 1024x512 --out /tmp/prep     # the map's own resolution
    PYTHONPATH=train_py .venv/bin/python train_py/tools/kl_where.py --prepared /tmp/prep [--model DIR]

With ``--model``: the model's sampler density (eval_model.py's: its flow graph through
onnxruntime, with its warp and its bright-texel table; 2 x 2 points a texel, without the
metrics' refinement, so a little below the manifest's figures) against the map on 512 x 256
cells, KL(F||I) and KL(I||F), then KL(F||I)'s terms and the ratio of the model's mass to the
map's over 16 x 8 blocks (docs/training.md, "The coarse warp"). Always: KL(F||I) of the coarse
table alone (the map's bright-texel table of ``--bright`` texels plus a piecewise-constant table
of the clamped rest) at 16 x 8 to 128 x 64 cells, what a warped flow starts from.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from eval_model import onnx_sampler_log_pdf

from nenv_train.data import load_prepared, normalized_pixel_probs, resample_weights
from nenv_train.metrics import distribution_metrics, kl_terms
from nenv_train.texels import BrightTable


def model_texel_probs(model: Path, prep) -> np.ndarray:
    lp = onnx_sampler_log_pdf(model, json.loads((model / "nenv.json").read_text()))
    h, w = prep.weights.shape
    n = 2
    ys, xs = np.meshgrid((np.arange(h * n) + 0.5) / (h * n), (np.arange(w * n) + 0.5) / (w * n), indexing="ij")
    uv = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32)
    d = np.concatenate([np.exp(lp(uv[i : i + 65536])) for i in range(0, len(uv), 65536)])
    return d.reshape(h, n, w, n).mean((1, 3)) / (w * h)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--prepared", required=True, type=Path)
    ap.add_argument("--model", type=Path)
    ap.add_argument("--bright", type=int, default=16384, help="bright texels of the table-alone figures")
    a = ap.parse_args()
    prep = load_prepared(a.prepared)
    p = normalized_pixel_probs(prep.weights)
    big = resample_weights(p, 512, 256)
    np.set_printoptions(precision=3, suppress=True, linewidth=200)
    if a.model:
        q = resample_weights(model_texel_probs(a.model, prep), 512, 256)
        m = distribution_metrics(q, big)
        print(f"on 512x256 cells (2x2 points a texel): KL(F||I) {m['kl']:.5f}, KL(I||F) {m['kl_if']:.5f}")
        print("KL(F||I)'s terms over 16 x 8 blocks:\n", kl_terms(q, big).reshape(8, 32, 16, 32).sum((1, 3)))
        pb = (big / big.sum()).reshape(8, 32, 16, 32).sum((1, 3))
        qb = (q / q.sum()).reshape(8, 32, 16, 32).sum((1, 3))
        print("the model's mass / the map's over 16 x 8 blocks:\n", qb / np.maximum(pb, 1e-12))
    table, clamped = BrightTable.from_weights(prep.weights, a.bright)
    a_mass = table.mass
    pcl = clamped / clamped.sum()
    excess = resample_weights(np.maximum(p - (1 - a_mass) * pcl, 0.0), 512, 256)
    out = []
    for cw, ch in [(16, 8), (32, 16), (64, 32), (128, 64)]:
        cells = resample_weights(pcl, cw, ch)
        up = np.kron(cells / cells.sum(), np.ones((256 // ch, 512 // cw))) / ((256 // ch) * (512 // cw))
        q = (1 - a_mass) * up + (a_mass * excess / excess.sum() if a_mass > 0 else 0.0)
        out.append(f"{cw}x{ch} {distribution_metrics(q, big)['kl']:.4f}")
    print(f"KL(F||I) of the coarse table alone (bright-texel share {a_mass:.3f}):", ", ".join(out))


if __name__ == "__main__":
    main()
