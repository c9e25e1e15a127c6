"""Reading a prepared map (the output of ``nenv prepare``) and sampling its exact distribution.

A prepared folder holds ``rgb.npy`` (float32 [H, W, 3], linear RGB in the model's rotated frame),
``weights.npy`` (float64 [H, W], luminance times sin(theta) of each pixel, unnormalised) and
``prepared.json``. The target density on the unit square is piecewise constant: pixel (i, j) covers
``[j/W, (j+1)/W] x [i/H, (i+1)/H]`` and gets probability ``w_ij / sum(w)``, so its density is
``W H w_ij / sum(w)``. A map with no energy (all weights zero) has the uniform density.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch


class PreparedError(ValueError):
    """A prepared folder is missing a file or holds data of the wrong shape or value."""


@dataclass
class Prepared:
    folder: Path
    rgb: np.ndarray  # float32 [H, W, 3]
    weights: np.ndarray  # float64 [H, W]
    meta: dict

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])


def _load_npy(path: Path) -> np.ndarray:
    if not path.is_file():
        raise PreparedError(f"{path}: file not found")
    try:
        return np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001 - numpy raises several types for bad files
        raise PreparedError(f"{path}: cannot read .npy: {e}") from e


def load_prepared(folder: str | Path) -> Prepared:
    folder = Path(folder)
    meta_path = folder / "prepared.json"
    if not meta_path.is_file():
        raise PreparedError(f"{meta_path}: file not found")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise PreparedError(f"{meta_path}: {e}") from e
    if meta.get("format") != "nenv-prepared" or meta.get("format_version") != 1:
        raise PreparedError(f"{meta_path}: not a nenv-prepared format_version 1 file")
    rgb = _load_npy(folder / "rgb.npy")
    weights = _load_npy(folder / "weights.npy")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise PreparedError(f"{folder / 'rgb.npy'}: expected shape [H, W, 3], got {list(rgb.shape)}")
    if weights.shape != rgb.shape[:2]:
        raise PreparedError(
            f"{folder / 'weights.npy'}: shape {list(weights.shape)} does not match rgb.npy {list(rgb.shape[:2])}"
        )
    h, w = rgb.shape[:2]
    if meta.get("width") != w or meta.get("height") != h:
        raise PreparedError(f"{meta_path}: width/height {meta.get('width')}x{meta.get('height')} != arrays {w}x{h}")
    rgb = rgb.astype(np.float32)
    weights = weights.astype(np.float64)
    if not np.all(np.isfinite(rgb)) or np.any(rgb < 0):
        raise PreparedError(f"{folder / 'rgb.npy'}: holds NaN, infinite or negative values")
    if not np.all(np.isfinite(weights)) or np.any(weights < 0):
        raise PreparedError(f"{folder / 'weights.npy'}: holds NaN, infinite or negative values")
    if not isinstance(meta.get("u_offset"), (int, float)) or not math.isfinite(meta["u_offset"]):
        raise PreparedError(f"{meta_path}: u_offset must be a finite number")
    return Prepared(folder=folder, rgb=rgb, weights=weights, meta=meta)


def normalized_pixel_probs(weights: np.ndarray) -> np.ndarray:
    """Pixel probabilities (float64, sum 1); uniform when the weights have no energy."""
    w = np.asarray(weights, dtype=np.float64)
    m = float(w.max()) if w.size else 0.0
    if not (m > 0.0) or not math.isfinite(m):
        return np.full(w.shape, 1.0 / w.size)
    w = w / m  # scale first: sums of values near 1e300 cannot overflow
    return w / w.sum()


class PixelDistribution:
    """The exact piecewise-constant distribution of a weight grid: sampling and density."""

    def __init__(self, weights: np.ndarray):
        self.height, self.width = weights.shape
        self.probs = normalized_pixel_probs(weights)
        cdf = np.cumsum(self.probs.ravel())
        cdf /= cdf[-1]
        self.cdf = torch.from_numpy(cdf)  # float64: 1e-30 ratios stay resolvable
        self.n = self.probs.size

    def pdf_grid(self) -> np.ndarray:
        """Density on the unit square of each pixel, [H, W] float64 (integrates to 1)."""
        return self.probs * self.n

    def sample(self, n: int, gen: torch.Generator) -> torch.Tensor:
        """n points, float32 [n, 2] (u, v): a pixel by inverse-cdf search, jittered uniformly in it."""
        r = torch.rand(n, generator=gen, dtype=torch.float64)
        idx = torch.searchsorted(self.cdf, r, right=True).clamp_(0, self.n - 1)
        # The first i with cdf[i] > r: a pixel of zero probability has cdf[i] == cdf[i - 1] and is
        # never chosen, and r < 1 == cdf[-1] keeps the index in range (the clamp is a safeguard).
        row = torch.div(idx, self.width, rounding_mode="floor")
        col = idx - row * self.width
        jit = torch.rand(n, 2, generator=gen, dtype=torch.float64)
        u = (col.double() + jit[:, 0]) / self.width
        v = (row.double() + jit[:, 1]) / self.height
        uv = torch.stack([u, v], dim=1).float()
        return uv.clamp_(0.0, 1.0)


def pixel_centres(width: int, height: int) -> torch.Tensor:
    """float32 [H * W, 2] uv of pixel centres, row-major."""
    u = (torch.arange(width, dtype=torch.float64) + 0.5) / width
    v = (torch.arange(height, dtype=torch.float64) + 0.5) / height
    vv, uu = torch.meshgrid(v, u, indexing="ij")
    return torch.stack([uu.ravel(), vv.ravel()], dim=1).float()


def _overlap(n_in: int, n_out: int) -> np.ndarray:
    """[n_out, n_in]: the fraction of input cell I that lies in output cell i (columns sum to 1)."""
    r = n_in / n_out
    lo = np.arange(n_out)[:, None] * r
    hi = lo + r
    i = np.arange(n_in)[None, :]
    return (np.clip(np.minimum(i + 1, hi) - np.maximum(i, lo), 0.0, None)).astype(np.float64)


def row_sines(height: int) -> np.ndarray:
    """sin(theta) at the centre of each of ``height`` rows (float64 [height])."""
    return np.sin((np.arange(height) + 0.5) / height * math.pi)


def resample_weights(weights: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-resamples sampling weights (Y sin(theta) per texel, an extensive quantity): each output
    texel gets the sum of the input texels' weights in proportion to their overlap, so the total is
    kept and the result is the exact distribution of the coarser grid."""
    h, w = weights.shape
    if (w, h) == (width, height):
        return np.asarray(weights, np.float64)
    m = float(np.max(weights)) if weights.size else 0.0
    scale = m if m > 0 and math.isfinite(m) else 1.0
    out = _overlap(h, height) @ (np.asarray(weights, np.float64) / scale) @ _overlap(w, width).T
    return out * scale


def resample_rgb(rgb: np.ndarray, width: int, height: int) -> np.ndarray:
    """Area-resamples linear RGB with solid-angle weights: each output texel is the mean of the input
    texels it covers, weighted by overlap and sin(theta) (float32 [height, width, 3])."""
    h, w = rgb.shape[:2]
    if (w, h) == (width, height):
        return np.asarray(rgb, np.float32)
    ah = _overlap(h, height) * row_sines(h)[None, :]
    aw = _overlap(w, width)
    num = np.einsum("iI,IJc,jJ->ijc", ah, np.asarray(rgb, np.float64), aw, optimize=True)
    den = (ah.sum(1)[:, None] * aw.sum(1)[None, :])[..., None]
    return (num / den).astype(np.float32)
