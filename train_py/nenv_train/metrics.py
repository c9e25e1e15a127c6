"""Quality metrics of a trained model, always against the prepared map at its own resolution.

Flow (paper eq. 7, on cells). The flow density is evaluated at the centres of a fine grid of points,
``s x s`` per texel of the map (``s = points_per_texel``: enough for at least 2048 points across),
and averaged over each cell, so that a cell's value is (up to quadrature error) the flow's
probability of the cell, not its density at one point. Both the flow's and the map's cell
probabilities are then normalised into distributions ``f`` and ``p``, and
- ``kl`` = KL(F || I) = sum f log(f / p), with p floored at ``KL_FLOOR`` (cells with no energy would
  otherwise make it infinite),
- ``kl_if`` = KL(I || F) = sum p log(p / f), what maximum likelihood minimises,
- ``chi2`` = the chi-square distance 0.5 sum (f - p)^2 / (f + p), in [0, 1],
on ``COARSE_CELLS`` = 512 x 256 cells (width x height; 2 x 2 texels of a 1k map, comparable across
map resolutions), and the same three with the suffix ``_native`` on the map's own texels.
A density peak narrower than the point spacing (a sun) is missed by such averages, so the
``REFINE_TEXELS`` texels whose points differ most are averaged over ``REFINE_POINTS`` x
``REFINE_POINTS`` points instead. ``integral`` is the integral of the flow density over the unit
square from these texel means (1 for an exact flow).

Radiance, at the centres of the map's texels: ``psnr_db`` is the PSNR of log(1 + rgb) with the
peak of the map's log(1 + rgb) as the signal range; ``psnr_linear_db`` is the PSNR of linear rgb
with the map's maximum as peak; ``rel_l1`` the mean absolute error of linear rgb relative to the
map's mean; ``energy_ratio`` the model's total radiant energy (rgb luminance times sin(theta),
summed) over the map's.

``train_py/tools/eval_model.py`` computes the same numbers from an exported model folder through
onnxruntime.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch

from .data import normalized_pixel_probs, pixel_centres, resample_weights, row_sines

KL_FLOOR = 1e-12
COARSE_CELLS = (512, 256)
MIN_POINTS_ACROSS = 2048
MAX_POINTS_PER_TEXEL = 8
REFINE_TEXELS = 2048
REFINE_POINTS = 16


def points_per_texel(width: int) -> int:
    return max(1, min(MAX_POINTS_PER_TEXEL, math.ceil(MIN_POINTS_ACROSS / width)))


def _normalized(f: np.ndarray, p: np.ndarray):
    f = np.asarray(f, np.float64)
    p = np.asarray(p, np.float64)
    fs, ps = f.sum(), p.sum()
    f = f / fs if fs > 0 else np.full(f.shape, 1.0 / f.size)
    p = p / ps if ps > 0 else np.full(p.shape, 1.0 / p.size)
    return f, p


def kl_terms(f: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Each cell's term of KL(F||I), ``f log(f / max(p, KL_FLOOR))`` (0 where f is), of two
    non-negative grids normalised here: they sum to ``distribution_metrics(f, p)["kl"]``."""
    f, p = _normalized(f, p)
    pf = np.maximum(p, KL_FLOOR)
    out = np.zeros_like(f)
    fpos = f > 0
    out[fpos] = f[fpos] * (np.log(f[fpos]) - np.log(pf[fpos]))
    return out


def distribution_metrics(f: np.ndarray, p: np.ndarray) -> dict:
    """KL(F||I), KL(I||F) and the chi-square distance of two non-negative grids (normalised here)."""
    kl = float(np.sum(kl_terms(f, p)))
    f, p = _normalized(f, p)
    ppos = p > 0
    kl_if = float(np.sum(p[ppos] * (np.log(p[ppos]) - np.log(np.maximum(f[ppos], 1e-300)))))
    s = f + p
    spos = s > 0
    chi2 = float(0.5 * np.sum((f[spos] - p[spos]) ** 2 / s[spos]))
    return {"kl": max(kl, 0.0), "kl_if": max(kl_if, 0.0), "chi2": chi2}


def density_on_points(log_pdf: Callable[[np.ndarray], np.ndarray], nx: int, ny: int, batch: int = 65536) -> np.ndarray:
    """exp(log_pdf) at the centres of an nx x ny grid of the unit square, float64 [ny, nx]."""
    out = np.empty(nx * ny, np.float64)
    u = (np.arange(nx, dtype=np.float64) + 0.5) / nx
    for r0 in range(0, ny, max(1, batch // nx)):
        r1 = min(ny, r0 + max(1, batch // nx))
        v = (np.arange(r0, r1, dtype=np.float64) + 0.5) / ny
        vv, uu = np.meshgrid(v, u, indexing="ij")
        uv = np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float32)
        out[r0 * nx : r1 * nx] = np.exp(np.asarray(log_pdf(uv), np.float64))
    return out.reshape(ny, nx)


def _blocks(a: np.ndarray, s: int) -> np.ndarray:
    h, w = a.shape
    return a.reshape(h // s, s, w // s, s).transpose(0, 2, 1, 3).reshape(h // s, w // s, s * s)


def refined_texel_means(log_pdf, dens: np.ndarray, w: int, h: int, s: int,
                        refine: int = REFINE_TEXELS, sub: int = REFINE_POINTS) -> np.ndarray:
    """Mean density of each texel from its s x s points, and from ``sub`` x ``sub`` points for the
    ``refine`` texels whose points differ most (a sharp peak between points is what the coarse
    average misses)."""
    pts = _blocks(dens, s)
    means = pts.mean(axis=2)
    spread = (pts.max(axis=2) - pts.min(axis=2)).ravel()
    n = min(refine, spread.size)
    if n == 0 or sub <= s:
        return means
    idx = np.argpartition(-spread, n - 1)[:n]
    offs = (np.arange(sub, dtype=np.float64) + 0.5) / sub
    ou, ov = np.meshgrid(offs, offs, indexing="xy")
    ou, ov = ou.ravel(), ov.ravel()
    flat = means.ravel().copy()
    per = max(1, 65536 // (sub * sub))
    for i in range(0, n, per):
        chunk = idx[i : i + per]
        col, row = chunk % w, chunk // w
        uv = np.stack([((col[:, None] + ou[None, :]) / w).ravel(), ((row[:, None] + ov[None, :]) / h).ravel()], 1)
        d = np.exp(np.asarray(log_pdf(uv.astype(np.float32)), np.float64)).reshape(len(chunk), sub * sub)
        flat[chunk] = d.mean(axis=1)
    return flat.reshape(h, w)


def flow_metrics_from(log_pdf: Callable[[np.ndarray], np.ndarray], weights: np.ndarray) -> dict:
    """The flow metrics (module notes) for any evaluator of log p(uv) (float32 [N, 2] -> [N])."""
    h, w = weights.shape
    s = points_per_texel(w)
    dens = density_on_points(log_pdf, w * s, h * s)
    texel = refined_texel_means(log_pdf, dens, w, h, s)  # mean density per texel
    p = normalized_pixel_probs(weights)
    native = distribution_metrics(texel, p)
    cw, ch = min(COARSE_CELLS[0], w), min(COARSE_CELLS[1], h)
    coarse = distribution_metrics(resample_weights(texel, cw, ch), resample_weights(p, cw, ch))
    out = dict(coarse)
    out.update({f"{k}_native": v for k, v in native.items()})
    out["integral"] = float(texel.mean())
    out["kl_cells"] = [cw, ch]
    out["native_cells"] = [w, h]
    out["points_per_texel"] = s
    return out


def torch_log_pdf(flow) -> Callable[[np.ndarray], np.ndarray]:
    flow.eval()
    return lambda uv: flow.log_prob(torch.from_numpy(uv)).double().numpy()


def sampler_log_pdf(flow_log_pdf, table=None, warp=None):
    """The sampler's log-density at model-frame points from the flow graph's (a function of float32
    [N, 2] -> [N]): composed with its coarse warp (warp.py) and mixed with its bright-texel table
    (texels.py), each where the model has one."""
    lp = warp.wrap_log_pdf(flow_log_pdf) if warp is not None else flow_log_pdf
    return table.mix_log_pdf(lp) if table is not None else lp


def flow_metrics(flow, weights: np.ndarray) -> dict:
    """The flow metrics of the sampler (``sampler_log_pdf``: the flow with its warp and its
    bright-texel table), with float32 splines (twice as fast on millions of points; the metrics
    move by less than 1e-4: tools/eval_model.py measures the exported float64 graph)."""
    with torch.no_grad(), flow.spline_precision(torch.float32):
        lp = sampler_log_pdf(torch_log_pdf(flow), getattr(flow, "bright_table", None), getattr(flow, "warp", None))
        return flow_metrics_from(lp, weights)


def radiance_metrics_from(rgb_fn: Callable[[np.ndarray], np.ndarray], rgb: np.ndarray, batch: int = 65536) -> dict:
    """The radiance metrics (module notes) for any evaluator of rgb(uv) (float32 [N, 2] -> [N, 3])."""
    h, w = rgb.shape[:2]
    uv = pixel_centres(w, h).numpy()
    pred = np.concatenate([np.asarray(rgb_fn(uv[i : i + batch]), np.float64) for i in range(0, len(uv), batch)])
    ref = rgb.reshape(-1, 3).astype(np.float64)
    lp, lr = np.log1p(np.maximum(pred, 0.0)), np.log1p(ref)
    mse_log = float(np.mean((lp - lr) ** 2))
    peak_log = float(lr.max())
    peak_lin = float(ref.max())
    mse_lin = float(np.mean((pred - ref) ** 2))

    def psnr(peak, mse):
        if peak <= 0:
            return 0.0
        return float(10.0 * math.log10(peak * peak / max(mse, 1e-30)))

    mean = float(ref.mean())
    sines = np.repeat(row_sines(h), w)
    lum = lambda a: a @ np.array([0.2126, 0.7152, 0.0722])
    e_ref = float(np.sum(lum(ref) * sines))
    return {
        "psnr_db": psnr(peak_log, mse_log),
        "psnr_linear_db": psnr(peak_lin, mse_lin),
        "rel_l1": float(np.mean(np.abs(pred - ref)) / mean) if mean > 0 else float(np.mean(np.abs(pred - ref))),
        "energy_ratio": float(np.sum(lum(pred) * sines) / e_ref) if e_ref > 0 else 1.0,
    }


def radiance_metrics(radiance, rgb: np.ndarray) -> dict:
    radiance.eval()
    with torch.no_grad():
        return radiance_metrics_from(lambda uv: radiance(torch.from_numpy(uv)).double().numpy(), rgb)
