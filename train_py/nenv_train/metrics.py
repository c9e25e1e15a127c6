"""Quality metrics of a trained model against the prepared map, on the training grid.

Flow (paper eq. 7, evaluated on the pixel grid): the flow density is evaluated at every pixel
centre and both it and the exact distribution are normalised into discrete distributions ``f`` and
``p`` over pixels. Then
- ``kl``   = KL(F || I) = sum f log(f / p), with p floored at ``KL_FLOOR`` (pixels with no energy
  would otherwise make it infinite; real maps have none, since every pixel has some luminance),
- ``kl_if`` = KL(I || F) = sum p log(p / f), what maximum likelihood minimises (always finite),
- ``chi2`` = the chi-square distance 0.5 sum (f - p)^2 / (f + p), in [0, 1].
Radiance: ``psnr_db`` is the PSNR of log(1 + rgb) at pixel centres, with the peak of the map's
log(1 + rgb) as the signal range (an HDR map in linear RGB is dominated by its brightest pixels);
``psnr_linear_db`` is the PSNR of linear rgb with the map's maximum as peak, and
``rel_l1`` the mean absolute error of linear rgb relative to the map's mean.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from .data import PixelDistribution, pixel_centres

KL_FLOOR = 1e-12


@torch.no_grad()
def flow_log_pdf_grid(flow, width: int, height: int, batch: int = 65536) -> np.ndarray:
    flow.eval()
    uv = pixel_centres(width, height)
    out = [flow.log_prob(uv[i : i + batch]) for i in range(0, uv.shape[0], batch)]
    return torch.cat(out).double().numpy().reshape(height, width)


def flow_metrics(flow, target: PixelDistribution) -> dict:
    lp = flow_log_pdf_grid(flow, target.width, target.height)
    lp = lp - lp.max()
    f = np.exp(lp)
    f /= f.sum()
    p = target.probs
    pf = np.maximum(p, KL_FLOOR)
    fpos = f > 0
    kl = float(np.sum(f[fpos] * (np.log(f[fpos]) - np.log(pf[fpos]))))
    ppos = p > 0
    kl_if = float(np.sum(p[ppos] * (np.log(p[ppos]) - np.log(np.maximum(f[ppos], 1e-300)))))
    s = f + p
    spos = s > 0
    chi2 = float(0.5 * np.sum((f[spos] - p[spos]) ** 2 / s[spos]))
    return {"kl": kl, "kl_if": kl_if, "chi2": chi2}


@torch.no_grad()
def radiance_metrics(siren, rgb: np.ndarray, batch: int = 65536) -> dict:
    siren.eval()
    h, w = rgb.shape[:2]
    uv = pixel_centres(w, h)
    pred = torch.cat([siren(uv[i : i + batch]) for i in range(0, uv.shape[0], batch)]).double().numpy()
    ref = rgb.reshape(-1, 3).astype(np.float64)
    lp, lr = np.log1p(pred), np.log1p(ref)
    mse_log = float(np.mean((lp - lr) ** 2))
    peak_log = float(lr.max())
    peak_lin = float(ref.max())
    mse_lin = float(np.mean((pred - ref) ** 2))

    def psnr(peak, mse):
        if peak <= 0:
            return 0.0
        return float(10.0 * math.log10(peak * peak / max(mse, 1e-30)))

    mean = float(ref.mean())
    return {
        "psnr_db": psnr(peak_log, mse_log),
        "psnr_linear_db": psnr(peak_lin, mse_lin),
        "rel_l1": float(np.mean(np.abs(pred - ref)) / mean) if mean > 0 else float(np.mean(np.abs(pred - ref))),
    }
