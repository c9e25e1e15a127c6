"""Shared helpers: synthetic prepared folders in the format `nenv prepare` writes (docs/FORMATS.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

torch.set_num_threads(1)


def weights_of(rgb: np.ndarray) -> np.ndarray:
    h = rgb.shape[0]
    y = 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]
    sin_c = np.sin((np.arange(h) + 0.5) / h * math.pi)[:, None]
    return (y.astype(np.float64) * sin_c).astype(np.float64)


def write_prepared(folder: Path, rgb: np.ndarray, u_offset: float = 0.0) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rgb = np.asarray(rgb, dtype=np.float32)
    h, w = rgb.shape[:2]
    np.save(folder / "rgb.npy", rgb)
    np.save(folder / "weights.npy", weights_of(rgb))
    meta = {
        "format": "nenv-prepared", "format_version": 1, "source": "synthetic", "source_sha256": "0" * 64,
        "source_width": w, "source_height": h, "width": w, "height": h, "u_offset": u_offset,
    }
    (folder / "prepared.json").write_text(json.dumps(meta))
    return folder


def blob_map(w: int = 32, h: int = 16, peak: float = 50.0) -> np.ndarray:
    """A sky-like map: a bright Gaussian 'sun' near the centre over a smooth gradient."""
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    vv, uu = np.meshgrid(v, u, indexing="ij")
    sun = peak * np.exp(-((uu - 0.5) ** 2 + (vv - 0.3) ** 2) / (2 * 0.06**2))
    sky = 0.5 + 0.5 * (1 - vv)
    rgb = np.stack([sky + sun, sky * 1.1 + sun, sky * 1.3 + 0.9 * sun], axis=-1)
    return rgb.astype(np.float32)


@pytest.fixture
def blob_prepared(tmp_path):
    return write_prepared(tmp_path / "blob", blob_map())


def perturbed_flow(cfg, scale: float = 0.3, seed: int = 0):
    """A flow with random (non-identity) weights and batch-norm statistics, in eval mode."""
    from nenv_train.flow import Flow

    torch.manual_seed(seed)
    flow = Flow(cfg)
    with torch.no_grad():
        for _name, p in flow.named_parameters():
            p.add_(scale * torch.randn_like(p))
        for m in flow.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.normal_(0.0, 0.1)
                m.running_var.uniform_(0.5, 2.0)
    return flow.eval()
