"""Rational-quadratic splines on [0, 1] (Durkan et al. 2019, "Neural Spline Flows"), bounded and
circular.

The spline maps [0, 1] onto [0, 1] through K bins. Bin k spans ``[x_k, x_{k+1}]`` in the input and
``[y_k, y_{k+1}]`` in the output, with positive derivatives ``d_k`` at the K + 1 knots, so the map is
monotone and C1. Its value inside a bin is a ratio of quadratics in the bin coordinate ``theta``.

A circular spline (Rezende et al. 2020, "Normalizing Flows on Tori and Spheres") is the same map
with ``d_K = d_0``: 0 and 1 are one point of the circle, the map fixes it, and its derivative (the
density it induces) is continuous across it. It takes K derivative parameters instead of K + 1.

Written for ONNX export as much as for PyTorch:
- The knots are built with ``cat`` (no in-place edits), and the first and last knots are exactly 0
  and 1 (no epsilon added to the last knot).
- The bin search is a sum of comparisons against the interior knots, so it needs no
  ``searchsorted``; the result is always a valid index in ``[0, K - 1]``, and the index is clamped
  all the same. An input exactly on a knot lands in the bin on its right (theta = 0), which is
  equivalent since the spline is C1 at knots.
- The arithmetic runs in the ``dtype`` the caller passes (inputs and parameters are cast up,
  results cast back down). The exported graphs and evaluation use float64: knots are cumulative
  sums, and in float32 a bin 1e-3 wide near 1 keeps only three or four significant digits of its
  width, which moved log-derivatives by up to 1e-1 between PyTorch and onnxruntime at x = 1 for
  steep splines. Training uses float32 (faster; see docs/training.md); the function is the same
  up to round-off.
- ``theta``, the discriminant of the inverse and the denominator of its root are clamped, so 0, 1,
  and inputs exactly on a knot give finite values and log-derivatives.
"""

from __future__ import annotations

import math

import torch


def identity_derivative_bias(min_derivative: float) -> float:
    """Raw derivative parameter for which ``min_derivative + softplus(raw) == 1``."""
    return math.log(math.expm1(1.0 - min_derivative))


def n_params(bins: int, circular: bool) -> int:
    """Number of unconstrained parameters of one spline: K widths, K heights, K (+1) derivatives."""
    return 3 * bins + (0 if circular else 1)


def _knots(raw: torch.Tensor, min_size: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Bin sizes (softmax, floored at ``min_size``) and the K + 1 knots, first 0 and last 1."""
    k = int(raw.shape[-1])  # a constant in the exported graph
    if min_size * k >= 1.0:
        raise ValueError(f"minimum bin size {min_size} is too large for {k} bins")
    sizes = min_size + (1.0 - min_size * k) * torch.softmax(raw, dim=-1)
    inner = torch.cumsum(sizes, dim=-1)[..., :-1]
    zeros = torch.zeros_like(inner[..., :1])
    knots = torch.cat([zeros, inner, zeros + 1.0], dim=-1)
    # Sizes as differences of knots, so that theta is exactly 0 and 1 on knots and at 0 and 1.
    sizes = knots[..., 1:] - knots[..., :-1]
    return sizes, knots


def _bin_index(x: torch.Tensor, knots: torch.Tensor) -> torch.Tensor:
    """Index of the bin that holds ``x`` (shape ``[N]``), by counting interior knots <= x."""
    k = int(knots.shape[-1]) - 1
    inner = knots[..., 1:-1]
    idx = (x.unsqueeze(-1) >= inner).to(torch.int64).sum(dim=-1)
    return torch.clamp(idx, 0, k - 1).unsqueeze(-1)


def _gather(t: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    return torch.gather(t, -1, idx).squeeze(-1)


def spline_params(raw_w, raw_h, raw_d, min_bin_width: float, min_bin_height: float, min_derivative: float):
    """Turns unconstrained network outputs into widths, x knots, heights, y knots and the K + 1
    knot derivatives. ``raw_w`` and ``raw_h`` are ``[N, K]``; ``raw_d`` is ``[N, K + 1]`` for a
    bounded spline or ``[N, K]`` for a circular one (whose last derivative repeats the first)."""
    k = int(raw_w.shape[-1])
    widths, xk = _knots(raw_w, min_bin_width)
    heights, yk = _knots(raw_h, min_bin_height)
    if int(raw_d.shape[-1]) == k:
        raw_d = torch.cat([raw_d, raw_d[..., :1]], dim=-1)
    # softplus written out: onnxruntime has no float64 Softplus kernel.
    derivs = min_derivative + torch.relu(raw_d) + torch.log(1.0 + torch.exp(-torch.abs(raw_d)))
    return widths, xk, heights, yk, derivs


_TINY = 1e-30  # representable in float32 and float64


def _log_derivative(s, d0, d1, theta, one_m, den):
    num = s * s * (d1 * theta * theta + 2.0 * s * theta * one_m + d0 * one_m * one_m)
    return torch.log(torch.clamp(num, min=_TINY)) - 2.0 * torch.log(torch.clamp(den, min=_TINY))


def _bin_params(t, on_y, raw_w, raw_h, raw_d, mins, dtype):
    """The spline's bin that holds ``t`` (an x if not ``on_y``, else a y), in ``dtype``: ``t``
    clamped to [0, 1], and the bin's x0, width, y0, height, end derivatives and slope."""
    dt = torch.promote_types(dtype, t.dtype)
    t, raw_w, raw_h, raw_d = (a.to(dt) for a in (t, raw_w, raw_h, raw_d))
    widths, xk, heights, yk, derivs = spline_params(raw_w, raw_h, raw_d, *mins)
    t = torch.clamp(t, 0.0, 1.0)
    idx = _bin_index(t, yk if on_y else xk)
    w = _gather(widths, idx)
    h = _gather(heights, idx)
    return t, _gather(xk, idx), w, _gather(yk, idx), h, _gather(derivs, idx), _gather(derivs, idx + 1), h / w


def rq_forward(x, raw_w, raw_h, raw_d, min_bin_width, min_bin_height, min_derivative, dtype=torch.float64):
    """y = s(x) and log |dy/dx| for ``x`` of shape ``[N]`` in [0, 1] (clamped); arithmetic in
    ``dtype`` (or the input's, if wider)."""
    out_dtype = x.dtype
    mins = (min_bin_width, min_bin_height, min_derivative)
    x, x0, w, y0, h, d0, d1, s = _bin_params(x, False, raw_w, raw_h, raw_d, mins, dtype)
    theta = torch.clamp((x - x0) / w, 0.0, 1.0)
    one_m = 1.0 - theta
    t1m = theta * one_m
    den = s + (d0 + d1 - 2.0 * s) * t1m
    y = y0 + h * (s * theta * theta + d0 * t1m) / den
    y = torch.clamp(y, 0.0, 1.0)
    return y.to(out_dtype), _log_derivative(s, d0, d1, theta, one_m, den).to(out_dtype)


def rq_inverse(y, raw_w, raw_h, raw_d, min_bin_width, min_bin_height, min_derivative, dtype=torch.float64):
    """x = s^-1(y) and log |dx/dy| for ``y`` of shape ``[N]`` in [0, 1] (clamped); arithmetic in
    ``dtype`` (or the input's, if wider)."""
    out_dtype = y.dtype
    mins = (min_bin_width, min_bin_height, min_derivative)
    y, x0, w, y0, h, d0, d1, s = _bin_params(y, True, raw_w, raw_h, raw_d, mins, dtype)
    dy = y - y0
    dsum = d0 + d1 - 2.0 * s
    a = h * (s - d0) + dy * dsum
    b = h * d0 - dy * dsum
    c = -s * dy
    disc = torch.clamp(b * b - 4.0 * a * c, min=0.0)
    # The root 2c / (-b - sqrt(disc)) avoids cancellation; its denominator is <= -b < 0 whenever
    # a solution exists, and the clamp keeps it away from zero in float32 round-off.
    root_den = torch.clamp(-b - torch.sqrt(disc), max=-_TINY)
    theta = torch.clamp(2.0 * c / root_den, 0.0, 1.0)
    x = torch.clamp(x0 + theta * w, 0.0, 1.0)
    one_m = 1.0 - theta
    den = s + dsum * theta * one_m
    return x.to(out_dtype), (-_log_derivative(s, d0, d1, theta, one_m, den)).to(out_dtype)
