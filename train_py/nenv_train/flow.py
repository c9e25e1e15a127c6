"""Flow F: a coupling flow on the unit square with a uniform base distribution (paper, section 4).

Density direction (used for training): ``z = T(uv)``, where each coupling replaces one coordinate by
a rational-quadratic spline of it whose knots are predicted from the other coordinate; couplings
alternate which coordinate they transform. Because every spline maps [0, 1] onto [0, 1] and the base
is uniform on [0, 1]^2, ``log p(uv) = sum of the log-derivatives`` (the base density is 1).
Sampling direction: ``uv = T^-1(z)``, the couplings inverted in reverse order.

The conditioners are residual MLPs with batch norm (nflows' ``ResidualNet`` layout); the exporter
puts the model in eval mode, so batch norm uses its running statistics and is a fixed affine map.
The last layer of each conditioner starts at zero with the derivative bias chosen so that the
untrained flow is exactly the identity (uniform density).
"""

from __future__ import annotations

import contextlib
import math

import torch
from torch import nn

from . import spline
from .configs import FlowConfig
from .texels import BrightTable


class ResidualBlock(nn.Module):
    def __init__(self, width: int, batch_norm: bool):
        super().__init__()
        self.bn0 = nn.BatchNorm1d(width, momentum=0.05) if batch_norm else nn.Identity()
        self.lin0 = nn.Linear(width, width)
        self.bn1 = nn.BatchNorm1d(width, momentum=0.05) if batch_norm else nn.Identity()
        self.lin1 = nn.Linear(width, width)
        # Start each block near the identity.
        nn.init.uniform_(self.lin1.weight, -1e-3, 1e-3)
        nn.init.uniform_(self.lin1.bias, -1e-3, 1e-3)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        t = self.lin0(torch.relu(self.bn0(h)))
        t = self.lin1(torch.relu(self.bn1(t)))
        return h + t


class Conditioner(nn.Module):
    """Residual MLP: one conditioning coordinate -> the unconstrained parameters of one spline.

    The coordinate enters as ``2x - 1`` (the paper), or, when it is the azimuth u of a flow with
    ``circular_u``, as ``(cos 2 pi u, sin 2 pi u)``, so that everything computed from it has period
    1. ``encoding = "fourier"`` with ``fourier_features = F`` adds ``sin/cos(2 pi k x)``, k = 1..F
    (for u, k = 2..F, since k = 1 is already there)."""

    def __init__(self, cfg: FlowConfig, periodic: bool, out_circular: bool):
        super().__init__()
        if cfg.encoding not in ("linear", "fourier"):
            raise ValueError(f"unknown conditioner encoding {cfg.encoding!r}")
        self.cfg = cfg
        self.periodic = periodic
        k = cfg.bins
        f = cfg.fourier_features if cfg.encoding == "fourier" else 0
        ks = list(range(2 if periodic else 1, f + 1))
        self.n_in = (2 if periodic else 1) + 2 * len(ks)
        self.register_buffer("freqs", 2.0 * math.pi * torch.tensor(ks, dtype=torch.float32), persistent=False)
        self.inp = nn.Linear(self.n_in, cfg.hidden)
        self.blocks = nn.ModuleList(ResidualBlock(cfg.hidden, cfg.batch_norm) for _ in range(cfg.blocks))
        n_out = spline.n_params(k, out_circular)
        self.out = nn.Linear(cfg.hidden, n_out)
        nn.init.zeros_(self.out.weight)
        bias = torch.zeros(n_out)
        bias[2 * k :] = spline.identity_derivative_bias(cfg.min_derivative)
        with torch.no_grad():
            self.out.bias.copy_(bias)

    def encode(self, c: torch.Tensor) -> torch.Tensor:
        cc = c.unsqueeze(-1)
        if self.periodic:
            arg = (2.0 * math.pi) * cc
            feats = [torch.cos(arg), torch.sin(arg)]
        else:
            feats = [2.0 * cc - 1.0]
        if self.freqs.numel():
            arg = cc * self.freqs
            feats += [torch.sin(arg), torch.cos(arg)]
        return torch.cat(feats, dim=-1) if len(feats) > 1 else feats[0]

    def forward(self, c: torch.Tensor):
        h = self.inp(self.encode(c))
        for b in self.blocks:
            h = b(h)
        p = self.out(h)
        k = self.cfg.bins
        return p[:, :k], p[:, k : 2 * k], p[:, 2 * k :]


class Coupling(nn.Module):
    """Replaces coordinate ``transformed`` (0: u, 1: v) by a spline of it whose parameters the
    conditioner predicts from the other coordinate. With ``circular_u`` the spline of u is circular
    and the conditioner reads u periodically. ``spline_dtype`` is the spline's arithmetic (float64
    by default; the training loop switches it to float32, see ``Flow.spline_precision``)."""

    def __init__(self, cfg: FlowConfig, transformed: int):
        super().__init__()
        self.cfg = cfg
        self.transformed = transformed
        self.circular = bool(cfg.circular_u and transformed == 0)
        self.cond = Conditioner(cfg, periodic=bool(cfg.circular_u and transformed == 1), out_circular=self.circular)
        self.spline_dtype = torch.float64

    def _mins(self):
        c = self.cfg
        return c.min_bin_width, c.min_bin_height, c.min_derivative

    def _split(self, x: torch.Tensor):
        t = self.transformed
        return x[:, t], x[:, 1 - t]

    def _join(self, moved: torch.Tensor, kept: torch.Tensor) -> torch.Tensor:
        cols = [moved, kept] if self.transformed == 0 else [kept, moved]
        return torch.stack(cols, dim=1)

    def forward(self, x: torch.Tensor):
        """Density direction: returns (x', log |det dx'/dx|)."""
        moved, kept = self._split(x)
        rw, rh, rd = self.cond(kept)
        y, ld = spline.rq_forward(moved, rw, rh, rd, *self._mins(), dtype=self.spline_dtype)
        return self._join(y, kept), ld

    def inverse(self, y: torch.Tensor):
        """Sampling direction: returns (x, log |det dx/dy|)."""
        moved, kept = self._split(y)
        rw, rh, rd = self.cond(kept)
        x, ld = spline.rq_inverse(moved, rw, rh, rd, *self._mins(), dtype=self.spline_dtype)
        return self._join(x, kept), ld


class Flow(nn.Module):
    def __init__(self, cfg: FlowConfig):
        super().__init__()
        if cfg.couplings < 1:
            raise ValueError("a flow needs at least one coupling")
        self.cfg = cfg
        # The first coupling (density direction) transforms v given u, the next u given v, and so on.
        self.couplings = nn.ModuleList(Coupling(cfg, transformed=(1 + i) % 2) for i in range(cfg.couplings))
        # The exact table beside the flow (texels.py); the trainer sets it, empty: the flow alone.
        self.bright_table = BrightTable.empty()
        # The coarse table whose warp the flow is composed with (warp.py); None: the flow alone.
        self.warp = None

    @contextlib.contextmanager
    def spline_precision(self, dtype: torch.dtype):
        """Runs the splines' arithmetic in ``dtype`` inside the block (float64 outside it)."""
        prev = [c.spline_dtype for c in self.couplings]
        for c in self.couplings:
            c.spline_dtype = dtype
        try:
            yield self
        finally:
            for c, d in zip(self.couplings, prev, strict=False):
                c.spline_dtype = d

    def transform(self, uv: torch.Tensor):
        """Density direction: z = T(uv) and log p(uv), for uv of shape [N, 2] (clamped)."""
        x = torch.clamp(uv, 0.0, 1.0)
        total = torch.zeros_like(x[:, 0])
        for c in self.couplings:
            x, ld = c(x)
            total = total + ld
        return x, total

    def log_prob(self, uv: torch.Tensor) -> torch.Tensor:
        """log p(uv) for uv of shape [N, 2] (clamped to the unit square)."""
        return self.transform(uv)[1]

    def sample(self, z: torch.Tensor):
        """uv = T^-1(z) and log p(uv) for z of shape [N, 2] in the unit square (clamped)."""
        x = torch.clamp(z, 0.0, 1.0)
        total = torch.zeros_like(x[:, 0])
        for c in reversed(self.couplings):
            x, ld = c.inverse(x)
            total = total + ld
        # log p(uv) = log p(z) + log |dz/duv| = -log |duv/dz|.
        return x, -total


class FlowSample(nn.Module):
    """Export wrapper: z [N, 2] -> (uv [N, 2], log_pdf_uv [N])."""

    def __init__(self, flow: Flow):
        super().__init__()
        self.flow = flow

    def forward(self, z):
        return self.flow.sample(z)


class FlowPdf(nn.Module):
    """Export wrapper: uv [N, 2] -> (log_pdf_uv [N], z [N, 2]), z = T(uv) the point that
    ``FlowSample`` maps to uv (the sampler's inverse)."""

    def __init__(self, flow: Flow):
        super().__init__()
        self.flow = flow

    def forward(self, uv):
        z, lp = self.flow.transform(uv)
        return lp, z
