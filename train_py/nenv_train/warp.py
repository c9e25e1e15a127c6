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

``BilinearWarp`` (``flow.warp_kind = "bilinear"``, manifest ``flow.warp.kind``) is the warp of a
*piecewise-bilinear* density built from the same cells: values on the cells' corners (each the mean
of the four cells around it, wrapped in u, clamped in v) interpolated bilinearly, so the density has
no step at the cells' edges for the flow to undo and is continuous across the seam. ``x_v`` is its
marginal CDF in v and ``x_u`` its conditional CDF in u at that v, both piecewise quadratic; the
inverse solves the two quadratics (docs/FORMATS.md).
"""

from __future__ import annotations

import numpy as np
import torch

from .data import resample_weights

# Every cell keeps at least this share of a uniform cell's probability: the warp is invertible and
# the density positive wherever the flow's is.
CELL_FLOOR = 1e-6


def _cells(grid, prob) -> tuple[tuple[int, int], np.ndarray]:
    """``((W, H), P)``: a table's grid and its cells as float64 [H, W], checked finite and > 0."""
    w, h = int(grid[0]), int(grid[1])
    p = np.asarray(prob, np.float64).reshape(h, w)
    if not (np.all(np.isfinite(p)) and np.all(p > 0)):
        raise ValueError("coarse warp: cell probabilities must be finite and > 0")
    return (w, h), p


class CoarseWarp:
    def __init__(self, grid: tuple[int, int], prob):
        (w, h), p = _cells(grid, prob)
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
    def from_manifest(cls, d: dict | None) -> "CoarseWarp | BilinearWarp | None":
        """The warp of a manifest's ``flow.warp`` (either kind; ``None`` without one)."""
        if not d:
            return None
        kind = d.get("kind", "constant")
        if kind not in WARPS:
            raise ValueError(f"flow.warp.kind = {kind!r}: must be one of {', '.join(WARPS)}")
        return WARPS[kind](tuple(d["grid"]), d["prob"])


def _quadratic_root(p, q, y):
    """``t`` in [0, 1] with ``p t + (q - p) t^2 / 2 = y`` (``p, q > 0``, ``y >= 0``), without
    cancellation (as crates/nenv-core/src/neural/warp.rs)."""
    disc = (p * p + 2.0 * (q - p) * y).clamp(min=0.0)
    return (2.0 * y / (p + disc.sqrt())).clamp(0.0, 1.0)


class BilinearWarp:
    """The warp of the piecewise-bilinear density of the cells' corner values (module notes)."""

    def __init__(self, grid: tuple[int, int], prob):
        (w, h), cells = _cells(grid, prob)
        self.grid = (w, h)
        self.prob = cells.ravel()
        r0 = np.clip(np.arange(h + 1) - 1, 0, h - 1)
        r1 = np.clip(np.arange(h + 1), 0, h - 1)
        c0 = (np.arange(w + 1) - 1) % w
        c1 = np.arange(w + 1) % w
        # The four cells around each corner, summed in one order (the Rust reader's).
        g = (cells[np.ix_(r0, c0)] + cells[np.ix_(r0, c1)] + cells[np.ix_(r1, c0)] + cells[np.ix_(r1, c1)]) / 4.0
        # s[r, c]: the integral over u in [0, c / W] of corner row r's linear interpolation.
        seg = (g[:, :-1] + g[:, 1:]) / (2 * w)
        s = np.concatenate([np.zeros((h + 1, 1)), np.cumsum(seg, 1)], 1)
        a = s[:, -1]
        mc = np.concatenate([[0.0], np.cumsum((a[:-1] + a[1:]) / (2 * h))])
        self._g, self._s, self._a = (torch.from_numpy(x) for x in (g, s, a))
        self._mc, self._z = torch.from_numpy(mc), float(mc[-1])

    @classmethod
    def from_weights(cls, weights: np.ndarray, width: int, height: int) -> "BilinearWarp":
        """The warp of the cells ``CoarseWarp.from_weights`` makes of these weights."""
        table = CoarseWarp.from_weights(weights, width, height)
        return cls(table.grid, table.prob)

    def _density(self, r, c, s, t):
        g = self._g
        hc = (1 - t) * g[r, c] + t * g[r + 1, c]
        hc1 = (1 - t) * g[r, c + 1] + t * g[r + 1, c + 1]
        return (hc * (1 - s) + hc1 * s) / self._z, hc, hc1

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
        dens, hc, hc1 = self._density(r, c, s, t)
        sc = self._s
        hu = (1 - t) * sc[r, c] + t * sc[r + 1, c] + (hc * s + (hc1 - hc) * s * s / 2) / w
        xu = (hu / m).clamp(0.0, 1.0)
        # The square's edges stay on its edges (the seam: u = 0 and 1 on x_u = 0 and 1).
        xu = torch.where(u <= 0, 0.0, torch.where(u >= 1, 1.0, xu))
        xv = torch.where(v <= 0, 0.0, torch.where(v >= 1, 1.0, xv.clamp(0.0, 1.0)))
        return torch.stack([xu, xv], 1).float(), torch.log(dens)

    def inverse(self, x: torch.Tensor):
        """``(uv, log d)``: ``T^-1(x)`` as float64 [N, 2] and the log density there (for tests)."""
        w, h = self.grid
        xu = x[:, 0].double().clamp(0.0, 1.0)
        xv = x[:, 1].double().clamp(0.0, 1.0)
        target = xv * self._z
        r = (torch.searchsorted(self._mc[:h].contiguous(), target, right=True) - 1).clamp(0, h - 1)
        a0, a1 = self._a[r], self._a[r + 1]
        t = _quadratic_root(a0, a1, (target - self._mc[r]).clamp(min=0.0) * h)
        rows = (1 - t)[:, None] * self._s[r] + t[:, None] * self._s[r + 1]  # [N, W + 1]
        tu = xu * ((1 - t) * a0 + t * a1)
        c = (torch.searchsorted(rows[:, :w].contiguous(), tu[:, None], right=True).squeeze(1) - 1).clamp(0, w - 1)
        _, hc, hc1 = self._density(r, c, torch.zeros_like(t), t)
        s = _quadratic_root(hc, hc1, (tu - rows.gather(1, c[:, None]).squeeze(1)).clamp(min=0.0) * w)
        uv = torch.stack([(c + s) / w, (r + t) / h], 1).clamp(0.0, 1.0)
        return uv, torch.log(self._density(r, c, s, t)[0])

    def wrap_log_pdf(self, flow_log_pdf):
        """log q for the flow graphs' log f (as ``CoarseWarp.wrap_log_pdf``)."""

        def f(uv):
            x, log_d = self.forward(torch.from_numpy(np.asarray(uv, np.float32)))
            return np.asarray(flow_log_pdf(x.numpy()), np.float64) + log_d.numpy()

        return f

    def to_manifest(self) -> dict:
        return {"kind": "bilinear", "grid": list(self.grid), "prob": [float(p) for p in self.prob]}


WARPS = {"constant": CoarseWarp, "bilinear": BilinearWarp}
