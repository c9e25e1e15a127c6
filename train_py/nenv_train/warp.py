"""The flow's coarse warp: the flow learns the map relative to a piecewise-constant table of a few
cells (``FlowConfig.warp_width`` x ``warp_height``, e.g. 32 x 16).

The table's cells ``P[r, c] > 0`` (row-major, row 0 at ``v in [0, 1/H)``, summing to 1) define the
two-step inverse-CDF warp read forwards, ``x = T(uv)``: ``x_v`` is the marginal CDF of the rows at
``v`` and ``x_u`` the conditional CDF of row ``r = floor(v H)`` at ``u``, both linear inside a cell;
its Jacobian determinant is the table's density ``d(uv) = P[r, c] W H``. The flow is trained on
``T(uv)`` of the target's samples, and the sampler's flow part is

    q(uv) = f(T(uv)) d(uv),

``f`` the flow graphs' density: a distribution on the square whatever the flow learned, the table
itself when the flow is the identity (as it starts). The large-scale, sharp structure of a map (a
horizon with a bright sky above dark ground, a low sun) is the table's; the flow's splines only
correct it. The warp keeps u = 0 and u = 1 on x_u = 0 and 1, so the circular u still closes.

The manifest stores ``flow.warp``: ``grid`` [W, H] and ``prob`` (W H cell probabilities, 9
significant digits; the Rust sampler normalizes them and rebuilds the same CDFs in float64:
crates/nenv-core/src/neural/warp.rs). ``CoarseWarp.from_manifest(warp.to_manifest())`` is the
warp the trainer used, so training, metrics and the Rust sampler agree.
"""

from __future__ import annotations

import numpy as np
import torch

from .data import resample_weights

# Every cell keeps at least this share of a uniform cell's probability: the warp is invertible and
# the density positive wherever the flow's is.
CELL_FLOOR = 1e-6


class CoarseWarp:
    def __init__(self, grid: tuple[int, int], prob):
        w, h = int(grid[0]), int(grid[1])
        p = np.asarray(prob, np.float64).reshape(h, w)
        if not (np.all(np.isfinite(p)) and np.all(p > 0)):
            raise ValueError("coarse warp: cell probabilities must be finite and > 0")
        self.grid = (w, h)
        self.prob = p.ravel()
        p = p / p.sum()
        row = p.sum(1)
        cond = p / row[:, None]
        row_cdf = np.concatenate([[0.0], np.cumsum(row)])
        row_cdf[-1] = 1.0
        cond_cdf = np.concatenate([np.zeros((h, 1)), np.cumsum(cond, 1)], 1)
        cond_cdf[:, -1] = 1.0
        self._row, self._row_cdf = torch.from_numpy(row), torch.from_numpy(row_cdf)
        self._cond, self._cond_cdf = torch.from_numpy(cond), torch.from_numpy(cond_cdf)
        self._log_d = torch.from_numpy(np.log(row[:, None] * cond * (w * h)))

    @classmethod
    def from_weights(cls, weights: np.ndarray, width: int, height: int) -> "CoarseWarp":
        """The warp of a weight grid (float64 [H, W]) area-resampled to ``width x height`` cells (at
        most the grid's own), each cell floored at ``CELL_FLOOR`` of a uniform cell."""
        h, w = weights.shape
        cw, ch = min(int(width), w), min(int(height), h)
        cells = resample_weights(np.asarray(weights, np.float64), cw, ch)
        total = float(cells.sum())
        cells = cells / total if total > 0 and np.isfinite(total) else np.ones_like(cells) / cells.size
        cells = np.maximum(cells, CELL_FLOOR / cells.size)
        cells /= cells.sum()
        # Rounded as the manifest stores them, so that training and every reader use one table.
        return cls((cw, ch), [float(f"{x:.9g}") for x in cells.ravel()])

    def _cell(self, uv: torch.Tensor):
        w, h = self.grid
        u = uv[:, 0].double().clamp(0.0, 1.0)
        v = uv[:, 1].double().clamp(0.0, 1.0)
        y, x = v * h, u * w
        r = y.floor().clamp(0, h - 1).long()
        c = x.floor().clamp(0, w - 1).long()
        return r, c, y - r, x - c

    def forward(self, uv: torch.Tensor):
        """``(x, log d)``: ``T(uv)`` as float32 [N, 2] (the flow's input) and the log of the table's
        density at ``uv`` (float64 [N])."""
        r, c, fy, fx = self._cell(uv)
        xv = self._row_cdf[r] + fy * self._row[r]
        xu = self._cond_cdf[r, c] + fx * self._cond[r, c]
        return torch.stack([xu, xv], 1).clamp(0.0, 1.0).float(), self._log_d[r, c]

    def inverse(self, x: torch.Tensor):
        """``(uv, log d)``: ``T^-1(x)`` as float64 [N, 2] and the log density there (for tests)."""
        w, h = self.grid
        xu = x[:, 0].double().clamp(0.0, 1.0)
        xv = x[:, 1].double().clamp(0.0, 1.0)
        r = (torch.searchsorted(self._row_cdf, xv, right=True) - 1).clamp(0, h - 1)
        fy = ((xv - self._row_cdf[r]) / self._row[r]).clamp(0.0, 1.0)
        cdf = self._cond_cdf[r]
        c = (torch.searchsorted(cdf, xu.unsqueeze(1), right=True).squeeze(1) - 1).clamp(0, w - 1)
        fx = ((xu - cdf.gather(1, c.unsqueeze(1)).squeeze(1)) / self._cond[r, c]).clamp(0.0, 1.0)
        uv = torch.stack([(c + fx) / w, (r + fy) / h], 1).clamp(0.0, 1.0)
        return uv, self._log_d[r, c]

    def wrap_log_pdf(self, flow_log_pdf):
        """log q for the flow graphs' log f (a function of float32 [N, 2] -> [N]): the flow part's
        log-density at model-frame points."""

        def f(uv):
            x, log_d = self.forward(torch.from_numpy(np.asarray(uv, np.float32)))
            return np.asarray(flow_log_pdf(x.numpy()), np.float64) + log_d.numpy()

        return f

    def to_manifest(self) -> dict:
        return {"grid": list(self.grid), "prob": [float(p) for p in self.prob]}

    @classmethod
    def from_manifest(cls, d: dict | None) -> "CoarseWarp | None":
        if not d:
            return None
        return cls(tuple(d["grid"]), d["prob"])
