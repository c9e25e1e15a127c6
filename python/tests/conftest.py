"""Fixtures of the Python package's tests: the checkout, the `nenv` command line, small maps.

The package must be installed in the checkout's `.venv` (scripts/build_python.sh). The command
line the tests compare against is `target/debug/nenv`, built here by `cargo build --profile
test` (the profile `cargo test` builds it with, so after the Rust tests nothing is compiled),
unless NENV_BIN names another binary.
"""

import json
import os
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
MAPS = ROOT / "assets" / "envmaps"
MODELS = ROOT / "assets" / "models"


@pytest.fixture(scope="session")
def root():
    return ROOT


@pytest.fixture(scope="session")
def nenv_bin():
    """The `nenv` binary of this checkout."""
    explicit = os.environ.get("NENV_BIN")
    if explicit:
        return Path(explicit)
    subprocess.run(
        [
            "cargo",
            "build",
            "--quiet",
            "--profile",
            "test",
            "-p",
            "nenv",
            "--bin",
            "nenv",
        ],
        cwd=ROOT,
        check=True,
    )
    return ROOT / "target" / "debug" / "nenv"


@pytest.fixture(scope="session")
def cli(nenv_bin):
    """Runs `nenv ARGS...`; returns the completed process (check=False: the caller checks)."""

    def run(*args, check=True):
        p = subprocess.run(
            [str(nenv_bin), *map(str, args)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=False,
        )
        if check and p.returncode != 0:
            raise AssertionError(f"nenv {' '.join(map(str, args))} failed: {p.stderr}")
        return p

    return run


@pytest.fixture(scope="session")
def cli_json(cli):
    def run(*args):
        return json.loads(cli(*args).stdout)

    return run


def write_hdr(path, rgb):
    """Writes float RGB [H, W, 3] as a Radiance .hdr (flat RGBE, no run-length coding)."""
    rgb = np.asarray(rgb, dtype=np.float64)
    h, w, _ = rgb.shape
    m = rgb.max(axis=2)
    out = np.zeros((h, w, 4), dtype=np.uint8)
    pos = m > 1e-32
    mant, expo = np.frexp(m[pos])
    scale = mant * 256.0 / m[pos]
    out[pos, :3] = np.clip(rgb[pos] * scale[:, None], 0, 255).astype(np.uint8)
    out[pos, 3] = (expo + 128).astype(np.uint8)
    with open(path, "wb") as f:
        f.write(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n")
        f.write(f"-Y {h} +X {w}\n".encode())
        f.write(out.tobytes())
    return path


@pytest.fixture(scope="session")
def small_map(tmp_path_factory):
    """A 64 x 32 map: a smooth sky with a bright spot (a small sun)."""
    h, w = 32, 64
    v = (np.arange(h) + 0.5) / h
    u = (np.arange(w) + 0.5) / w
    sky = (
        0.2
        + 0.8 * np.cos(np.pi * v)[:, None].clip(0)
        + 0.1 * np.sin(2 * np.pi * u)[None, :]
    )
    rgb = np.stack([sky, 0.9 * sky, 1.2 * sky], axis=2)
    rgb[8, 40] = [500.0, 450.0, 400.0]
    path = tmp_path_factory.mktemp("maps") / "small.hdr"
    return write_hdr(path, rgb)


@pytest.fixture(scope="session")
def black_map(tmp_path_factory):
    path = tmp_path_factory.mktemp("maps") / "black.hdr"
    return write_hdr(path, np.zeros((8, 16, 3)))


@pytest.fixture(scope="session")
def grass():
    return MAPS / "noon_grass_1k.hdr"


def unit_dirs(n, seed=0):
    """`n` random unit directions, float32 [n, 3]."""
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)


def corrupt_hdr(path):
    """A file with a Radiance header and a truncated body."""
    with open(path, "wb") as f:
        f.write(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 8 +X 16\n")
        f.write(struct.pack("4B", 2, 2, 0, 16))
    return path
