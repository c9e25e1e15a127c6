"""The flow's bright-texel table: the part of a map's sampling distribution that a small flow
cannot learn, kept exact beside it.

A sun, a lamp or a window covers a few texels of a 1k map and can hold most of its energy. A
normalizing flow smears such features over many texels (docs/training.md, "Maps the recipe was not
tuned on"). With ``FlowConfig.bright_texels = k``, the sampling weights ``w`` (luminance times
sin(theta) per texel) are split at ``c``, the (k + 1)-th largest weight:

    w = min(w, c) + max(w - c, 0)

The flow is trained on the clamped part ``min(w, c)``; the excess, nonzero on at most ``k`` texels,
is a table. The sampler is the mixture

    p(uv) = (1 - a) q(uv) + a t(uv),   a = sum(max(w - c, 0)) / sum(w),

where ``q`` is the flow's density and ``t`` the table's: piecewise constant, ``W H r_i / sum(r)``
on the texel of entry ``i`` (excess ``r_i``) and 0 elsewhere. Both parts are exact distributions,
so ``p`` integrates to 1 whatever the flow learned; it is exact where the flow is.

The manifest stores the table under ``flow.texels`` (docs/FORMATS.md): ``grid`` [W, H], ``index``
(row-major texel indices, ascending), ``prob`` (each entry's probability within the table, summing
to 1) and ``mass`` (``a``).
"""

from __future__ import annotations

import math

import numpy as np
import torch


def split_bright_weights(weights: np.ndarray, k: int):
    """``(clamped, index, excess)``: ``clamped`` float64 [H, W] with every weight at most the
    (k + 1)-th largest, ``index`` int64 [m] (row-major, ascending, m <= k: only texels above the
    clamp), ``excess`` float64 [m] > 0 with ``clamped + excess == weights`` on those texels."""
    w = np.asarray(weights, np.float64)
    h, wd = w.shape
    if k <= 0 or w.size <= k:
        return w.copy(), np.zeros(0, np.int64), np.zeros(0, np.float64)
    flat = w.ravel()
    order = np.argpartition(-flat, k)
    c = float(flat[order[k]])
    top = order[:k]
    top = np.sort(top[flat[top] > c])
    clamped = flat.copy()
    clamped[top] = c
    return clamped.reshape(h, wd), top.astype(np.int64), flat[top] - c


class BrightTable:
    """The table of a map's bright texels (module notes): its density on the unit square."""

    def __init__(self, grid: tuple[int, int], index, prob, mass: float):
        self.grid = (int(grid[0]), int(grid[1]))
        self.index = np.asarray(index, np.int64)
        self.prob = np.asarray(prob, np.float64)
        self.mass = float(mass)
        if self.index.size != self.prob.size:
            raise ValueError("bright texels: index and prob differ in length")
        if self.index.size and np.any(np.diff(self.index) <= 0):
            raise ValueError("bright texels: index is not strictly ascending")
        if not (0.0 <= self.mass < 1.0) or (self.index.size == 0 and self.mass != 0.0):
            raise ValueError(f"bright texels: mass {self.mass} outside [0, 1)")

    @classmethod
    def empty(cls) -> "BrightTable":
        return cls((1, 1), [], [], 0.0)

    @classmethod
    def from_weights(cls, weights: np.ndarray, k: int):
        """(table, clamped weights) of a weight grid (``split_bright_weights``)."""
        h, w = weights.shape
        clamped, index, excess = split_bright_weights(weights, k)
        total = float(np.sum(np.asarray(weights, np.float64) / max(float(np.max(weights)), 1e-300)))
        ex = float(np.sum(excess / max(float(np.max(weights)), 1e-300)))
        if index.size == 0 or not (ex > 0.0) or not math.isfinite(ex) or not (total > 0.0):
            return cls.empty(), np.asarray(weights, np.float64)
        mass = min(ex / total, 1.0 - 1e-6)  # the flow keeps a share: its density stays positive
        return cls((w, h), index, excess / excess.sum(), mass), clamped

    def __len__(self) -> int:
        return int(self.index.size)

    def density(self, uv: np.ndarray) -> np.ndarray:
        """t(uv), float64 [N] (0 off the table's texels)."""
        uv = np.asarray(uv, np.float64)
        if len(self) == 0:
            return np.zeros(len(uv))
        w, h = self.grid
        col = np.clip(np.floor(uv[:, 0] * w), 0, w - 1).astype(np.int64)
        row = np.clip(np.floor(uv[:, 1] * h), 0, h - 1).astype(np.int64)
        key = row * w + col
        pos = np.clip(np.searchsorted(self.index, key), 0, len(self) - 1)
        hit = self.index[pos] == key
        return np.where(hit, self.prob[pos] * (w * h), 0.0)

    def mix_log_pdf(self, flow_log_pdf):
        """log p for a flow's log q (a function of float32 [N, 2] -> [N]): the mixture's log-density."""
        if len(self) == 0:
            return flow_log_pdf
        a = self.mass

        def f(uv):
            lq = np.asarray(flow_log_pdf(uv), np.float64)
            return np.log((1.0 - a) * np.exp(lq) + a * self.density(uv))

        return f

    def to_manifest(self) -> dict:
        """The manifest form; ``prob`` to 9 significant digits (what float32 holds; each value moves
        by at most 5e-10 of itself, the sum by less than 1e-9)."""
        return {"grid": list(self.grid), "index": self.index.tolist(),
                "prob": [float(f"{p:.9g}") for p in self.prob], "mass": self.mass}

    @classmethod
    def from_manifest(cls, d: dict | None) -> "BrightTable":
        if not d:
            return cls.empty()
        return cls(tuple(d["grid"]), d["index"], d["prob"], d["mass"])

    def to_state(self) -> dict:
        return {"grid": list(self.grid), "index": self.index, "prob": self.prob, "mass": self.mass}

    def sample(self, n: int, gen: torch.Generator) -> torch.Tensor:
        """n points of the table's distribution, float32 [n, 2] (for tests)."""
        cdf = torch.from_numpy(np.cumsum(self.prob))
        r = torch.rand(n, generator=gen, dtype=torch.float64) * cdf[-1]
        pos = torch.searchsorted(cdf, r, right=True).clamp_(0, len(self) - 1).numpy()
        key = self.index[pos]
        w, h = self.grid
        jit = torch.rand(n, 2, generator=gen, dtype=torch.float64).numpy()
        uv = np.stack([(key % w + jit[:, 0]) / w, (key // w + jit[:, 1]) / h], 1)
        return torch.from_numpy(uv).float()
