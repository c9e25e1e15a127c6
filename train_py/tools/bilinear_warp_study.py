"""An experiment for the flow's coarse warp: the flow composed with the two-step warp of a
*piecewise-bilinear* density instead of the piecewise-constant table of ``nenv_train/warp.py``.

The piecewise-constant table has a step at every cell edge, which the flow must undo (on smooth
maps it costs KL, docs/training.md "The coarse warp"). Here the density is the bilinear
interpolation of node values on the cell corners (``W + 1`` x ``H + 1`` nodes, each the mean of
the table cells around it, wrapped in u, clamped in v), so it has no steps and is continuous
across the seam. Its warp ``T(uv)`` is the marginal CDF in v (piecewise quadratic) and the
conditional CDF in u at that v (piecewise quadratic), in closed form; its Jacobian determinant is
the density. Only the trainer's side exists (training and metrics in Python): no manifest field,
no Rust sampler, so the models of this experiment are measured, not exported.

    ./target/release/nenv prepare MAP --res 1024x512 --out /tmp/prep/STEM     # for each map
    PYTHONPATH=train_py .venv/bin/python train_py/tools/bilinear_warp_study.py \\
        --prepared /tmp/prep/noon_grass_1k --out study.jsonl [--set flow_train.iterations=8000]

One JSON line per map, as ``tune.py`` writes (variant ``bilinear``), with the flow metrics of the
sampler (KL(F||I) on 512 x 256 cells as ``kl``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from nenv_train import pipeline
from nenv_train.configs import resolve
from nenv_train.data import load_prepared
from nenv_train.metrics import flow_metrics
from nenv_train.warp import CoarseWarp


class BilinearWarp:
    """The warp of the piecewise-bilinear density through node values ``g`` ([H + 1, W + 1])."""

    def __init__(self, cells: np.ndarray):
        h, w = cells.shape
        self.grid = (w, h)
        rows = [np.clip(np.array([r - 1, r]), 0, h - 1) for r in range(h + 1)]
        g = np.empty((h + 1, w + 1))
        for r in range(h + 1):
            for c in range(w + 1):
                g[r, c] = cells[np.ix_(rows[r], [(c - 1) % w, c % w])].mean()
        # S[r, c]: integral of node row r's linear interpolation over [0, c / W]; A[r] = S[r, W].
        seg = (g[:, :-1] + g[:, 1:]) / (2 * w)
        s = np.concatenate([np.zeros((h + 1, 1)), np.cumsum(seg, 1)], 1)
        a = s[:, -1]
        band = (a[:-1] + a[1:]) / (2 * h)
        mc = np.concatenate([[0.0], np.cumsum(band)])
        self._g, self._s, self._a = (torch.from_numpy(x) for x in (g, s, a))
        self._mc, self._z = torch.from_numpy(mc), float(mc[-1])

    @classmethod
    def from_weights(cls, weights: np.ndarray, width: int, height: int) -> "BilinearWarp":
        table = CoarseWarp.from_weights(weights, width, height)
        w, h = table.grid
        return cls(np.asarray(table.prob, np.float64).reshape(h, w))

    def forward(self, uv: torch.Tensor):
        """``(x, log d)``: ``T(uv)`` as float32 [N, 2] and the log density at ``uv`` (float64)."""
        w, h = self.grid
        u = uv[:, 0].double().clamp(0.0, 1.0)
        v = uv[:, 1].double().clamp(0.0, 1.0)
        r = (v * h).floor().clamp(0, h - 1).long()
        t = v * h - r
        c = (u * w).floor().clamp(0, w - 1).long()
        s = u * w - c
        a0, a1 = self._a[r], self._a[r + 1]
        m = (1 - t) * a0 + t * a1
        xv = (self._mc[r] + (a0 * t + (a1 - a0) * t * t / 2) / h) / self._z
        g, sc = self._g, self._s
        hc = (1 - t) * g[r, c] + t * g[r + 1, c]
        hc1 = (1 - t) * g[r, c + 1] + t * g[r + 1, c + 1]
        hu = (1 - t) * sc[r, c] + t * sc[r + 1, c] + (hc * s + (hc1 - hc) * s * s / 2) / w
        xu = hu / m
        dens = (hc * (1 - s) + hc1 * s) / self._z
        return torch.stack([xu, xv], 1).clamp(0.0, 1.0).float(), torch.log(dens)

    def wrap_log_pdf(self, flow_log_pdf):
        def f(uv):
            x, log_d = self.forward(torch.from_numpy(np.asarray(uv, np.float32)))
            return np.asarray(flow_log_pdf(x.numpy()), np.float64) + log_d.numpy()

        return f

    def to_manifest(self) -> dict:
        raise NotImplementedError("the bilinear warp is an experiment: it has no manifest form")


def self_check():
    """The density integrates to 1, T maps the square onto itself, and its Jacobian is the density."""
    rng = np.random.default_rng(0)
    warp = BilinearWarp(rng.gamma(0.5, size=(8, 16)) + 1e-3)
    n = 400
    g = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    uv = torch.stack(torch.meshgrid(g, g, indexing="xy"), -1).reshape(-1, 2)
    _, log_d = warp.forward(uv)
    total = float(log_d.exp().mean())
    assert abs(total - 1) < 1e-3, total
    e = 1e-4
    p = torch.tensor([[0.31, 0.47], [0.02, 0.93], [0.77, 0.12]], dtype=torch.float64)
    x0, ld = warp.forward(p)
    xu, _ = warp.forward(p + torch.tensor([e, 0.0], dtype=torch.float64))
    xv, _ = warp.forward(p + torch.tensor([0.0, e], dtype=torch.float64))
    jac = ((xu - x0)[:, 0] * (xv - x0)[:, 1] - (xu - x0)[:, 1] * (xv - x0)[:, 0]).double() / e**2
    assert torch.allclose(jac, ld.exp(), rtol=2e-2), (jac, ld.exp())
    ends = warp.forward(torch.tensor([[0.0, 0.0], [1.0, 1.0]], dtype=torch.float64))[0]
    assert torch.equal(ends, torch.tensor([[0.0, 0.0], [1.0, 1.0]])), ends


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--prepared", nargs="+", required=True, type=Path)
    ap.add_argument("--config", default="fast")
    ap.add_argument("--set", action="append", default=[], help="overrides of the config")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    self_check()
    torch.set_num_threads(args.threads)
    pipeline.CoarseWarp = BilinearWarp  # the trainer builds this warp instead of the table's
    for prep_dir in args.prepared:
        cfg = resolve(args.config, args.set)
        prep = load_prepared(prep_dir)
        t0, c0 = time.perf_counter(), time.process_time()
        flow, _, stats = pipeline.train(prep, cfg, ["flow"], progress=False)
        m = flow_metrics(flow, prep.weights)
        row = {
            "part": "flow", "variant": "bilinear", "overrides": args.set, "map": prep_dir.name,
            **{k: v for k, v in stats["flow"].items() if k in ("iterations", "wall_s", "cpu_s", "final_nll")},
            "total_cpu_s": time.process_time() - c0, "total_wall_s": time.perf_counter() - t0,
            **{k: v for k, v in m.items() if not isinstance(v, list)},
        }
        row = {k: (round(v, 5) if isinstance(v, float) else v) for k, v in row.items()}
        with open(args.out, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
