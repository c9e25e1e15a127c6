"""Radiance C: a SIREN (Sitzmann et al. 2020) from uv to linear RGB (paper, section 5), plus the
map's brightest texels stored explicitly.

``siren(uv) = decode(MLP(x))`` with sine activations ``sin(omega_0 (W x + b))`` and the SIREN
initialisation (first layer U(-1/n, 1/n), later layers U(-sqrt(6/n)/omega_0, sqrt(6/n)/omega_0)).
The input is ``x = (cos 2 pi u, sin 2 pi u, 2 v - 1)``, so the radiance is continuous across the
seam u = 0 = 1.

HDR maps span many decades (a sun near 6e4 next to a sky near 1), so the network is trained on
``log(1 + rgb)`` (``space = "log"``) and the exported graph decodes with ``exp(y) - 1``; with
``space = "linear"`` it predicts rgb directly. Either way the SIREN ends in a ReLU, so rgb >= 0.

A SIREN of the sizes we can afford smooths a sun of a few texels over its neighbourhood and loses
most of its energy (the map's linear-RGB error is then almost all in the sun). So the ``K``
brightest texels of the map (at its own resolution) are kept apart: the SIREN learns the map with
every texel's luminance clamped at the (K + 1)-th largest, ``rgb * min(1, c / Y)``, and the graph
adds back, for a query that falls in one of those K texels, the part above the clamp:

    rgb(uv) = siren(uv) + sum_k [texel(uv) == index_k] * residual_k,
    texel(uv) = min(floor(v H), H - 1) * W + min(floor(u W), W - 1)

(docs/FORMATS.md states it for other evaluators). The stored residuals are exact, so the total
energy of the model differs from the map's only by the SIREN's error on the clamped map.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .configs import SirenConfig


class SineLayer(nn.Module):
    def __init__(self, n_in: int, n_out: int, omega_0: float, first: bool):
        super().__init__()
        self.omega_0 = omega_0
        self.lin = nn.Linear(n_in, n_out)
        bound = 1.0 / n_in if first else math.sqrt(6.0 / n_in) / omega_0
        with torch.no_grad():
            self.lin.weight.uniform_(-bound, bound)
            self.lin.bias.uniform_(-bound, bound)

    def forward(self, x):
        return torch.sin(self.omega_0 * self.lin(x))


class Siren(nn.Module):
    def __init__(self, cfg: SirenConfig):
        super().__init__()
        if cfg.space not in ("log", "linear"):
            raise ValueError(f"unknown radiance space {cfg.space!r}")
        if cfg.layers < 1:
            raise ValueError("a SIREN needs at least one hidden layer")
        self.cfg = cfg
        layers = [SineLayer(3, cfg.hidden, cfg.omega_0, first=True)]
        layers += [SineLayer(cfg.hidden, cfg.hidden, cfg.omega_0, first=False) for _ in range(cfg.layers - 1)]
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(cfg.hidden, 3)
        bound = math.sqrt(6.0 / cfg.hidden) / cfg.omega_0
        with torch.no_grad():
            self.head.weight.uniform_(-bound, bound)
            self.head.bias.zero_()

    @staticmethod
    def encode_input(uv: torch.Tensor) -> torch.Tensor:
        a = (2.0 * math.pi) * uv[:, :1]
        return torch.cat([torch.cos(a), torch.sin(a), 2.0 * uv[:, 1:2] - 1.0], dim=1)

    def raw(self, uv: torch.Tensor) -> torch.Tensor:
        """Network output in the training space (log(1 + rgb) or rgb)."""
        return self.head(self.body(self.encode_input(uv)))

    def encode_target(self, rgb: torch.Tensor) -> torch.Tensor:
        return torch.log1p(rgb) if self.cfg.space == "log" else rgb

    def forward(self, uv: torch.Tensor) -> torch.Tensor:
        """Linear RGB >= 0."""
        y = self.raw(torch.clamp(uv, 0.0, 1.0))
        if self.cfg.space == "log":
            # Clamp before exp so that no input overflows float32 (log(3.4e38) is about 88.7).
            y = torch.exp(torch.clamp(y, max=80.0)) - 1.0
        return torch.relu(y)


def luminance(rgb: np.ndarray) -> np.ndarray:
    return 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]


def split_bright_texels(rgb: np.ndarray, k: int):
    """Splits a map into a clamped map and its ``k`` brightest texels' excess.

    Returns ``(clamped, index, residual)``: ``clamped`` float32 [H, W, 3] with every luminance at
    most the (k + 1)-th largest (colour kept: ``rgb * min(1, c / Y)``), ``index`` int64 [m] (row-major
    texel indices, m <= k: only texels above the clamp) and ``residual`` float32 [m, 3] >= 0 with
    ``clamped + residual == rgb`` on those texels."""
    rgb = np.asarray(rgb, np.float32)
    h, w = rgb.shape[:2]
    if k <= 0 or h * w <= k:
        return rgb.copy(), np.zeros(0, np.int64), np.zeros((0, 3), np.float32)
    flat = rgb.reshape(-1, 3).astype(np.float64)
    y = luminance(flat)
    order = np.argpartition(-y, k)
    c = float(y[order[k]])  # the (k + 1)-th largest luminance
    top = order[:k]
    top = top[y[top] > c]
    scale = np.ones(len(y))
    scale[top] = c / y[top]
    clamped = flat * scale[:, None]
    residual = (flat[top] - clamped[top]).clip(min=0.0)
    top_sorted = np.argsort(top)
    idx = top[top_sorted].astype(np.int64)
    return (clamped.reshape(h, w, 3).astype(np.float32), idx, residual[top_sorted].astype(np.float32))


class Radiance(nn.Module):
    """The exported radiance: SIREN plus the stored bright texels (see the module notes)."""

    def __init__(self, siren: Siren, grid: tuple[int, int] = (1, 1), index=None, residual=None):
        super().__init__()
        self.siren = siren
        self.grid = (int(grid[0]), int(grid[1]))  # (W, H) of the texel grid
        index = np.zeros(0, np.int64) if index is None else np.asarray(index, np.int64)
        residual = np.zeros((0, 3), np.float32) if residual is None else np.asarray(residual, np.float32)
        self.register_buffer("texel_index", torch.from_numpy(index.copy()))
        self.register_buffer("texel_rgb", torch.from_numpy(residual.copy()))

    @property
    def n_texels(self) -> int:
        return int(self.texel_index.numel())

    def texel_of(self, uv: torch.Tensor) -> torch.Tensor:
        """Row-major texel index of each uv (int64 [N]), clamped into the grid."""
        w, h = self.grid
        uv = torch.clamp(uv, 0.0, 1.0)
        col = torch.clamp(torch.floor(uv[:, 0] * w), max=w - 1).to(torch.int64)
        row = torch.clamp(torch.floor(uv[:, 1] * h), max=h - 1).to(torch.int64)
        return row * w + col

    def forward(self, uv: torch.Tensor) -> torch.Tensor:
        rgb = self.siren(uv)
        if self.n_texels == 0:
            return rgb
        hit = (self.texel_of(uv).unsqueeze(1) == self.texel_index.unsqueeze(0)).to(rgb.dtype)
        return rgb + hit @ self.texel_rgb

    def extra_state(self) -> dict:
        return {"grid": list(self.grid)}
