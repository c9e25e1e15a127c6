"""Radiance C: a SIREN (Sitzmann et al. 2020) from uv to linear RGB (paper, section 5).

``rgb = decode(MLP(2 uv - 1))`` with sine activations ``sin(omega_0 (W x + b))`` and the SIREN
initialisation (first layer U(-1/n, 1/n), later layers U(-sqrt(6/n)/omega_0, sqrt(6/n)/omega_0)).

HDR maps span many decades (a sun near 6e4 next to a sky near 1), so the network can be trained on
``log(1 + rgb)`` (``space = "log"``) and the exported graph decodes with ``exp(y) - 1``; with
``space = "linear"`` it predicts rgb directly. Either way the graph ends in a ReLU, so rgb >= 0.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass
class SirenConfig:
    hidden: int = 64
    layers: int = 3  # hidden sine layers
    omega_0: float = 30.0
    space: str = "log"  # "log" or "linear"

    def to_dict(self) -> dict:
        return asdict(self)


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
        layers = [SineLayer(2, cfg.hidden, cfg.omega_0, first=True)]
        layers += [SineLayer(cfg.hidden, cfg.hidden, cfg.omega_0, first=False) for _ in range(cfg.layers - 1)]
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(cfg.hidden, 3)
        bound = math.sqrt(6.0 / cfg.hidden) / cfg.omega_0
        with torch.no_grad():
            self.head.weight.uniform_(-bound, bound)
            self.head.bias.zero_()

    def raw(self, uv: torch.Tensor) -> torch.Tensor:
        """Network output in the training space (log(1 + rgb) or rgb)."""
        return self.head(self.body(2.0 * uv - 1.0))

    def encode_target(self, rgb: torch.Tensor) -> torch.Tensor:
        return torch.log1p(rgb) if self.cfg.space == "log" else rgb

    def forward(self, uv: torch.Tensor) -> torch.Tensor:
        """Linear RGB >= 0."""
        y = self.raw(torch.clamp(uv, 0.0, 1.0))
        if self.cfg.space == "log":
            # Clamp before exp so that no input overflows float32 (log(3.4e38) is about 88.7).
            y = torch.exp(torch.clamp(y, max=80.0)) - 1.0
        return torch.relu(y)
