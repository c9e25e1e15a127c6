"""The Dask runner (python/nenv/batch.py) on tiny recipes: three maps on a two-worker local
cluster, one worker killed in the middle of a training, a rerun that skips all three."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "--config", "tiny", "--res", "32x16",
    "--set", "flow_train.iterations=20", "--set", "siren_train.iterations=20",
]  # fmt: skip


def _load_batch():
    # The file itself (as `nenv batch` runs it), whatever else the nenv package holds.
    spec = importlib.util.spec_from_file_location(
        "nenv_batch_under_test", ROOT / "python/nenv/batch.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


batch = _load_batch()


def _nenv() -> str:
    p = os.environ.get("NENV_BIN") or str(ROOT / "target/debug/nenv")
    assert os.access(p, os.X_OK), f"{p}: build the nenv binary first (cargo build)"
    return p


def _write_hdr(path: Path, w: int, h: int, sun_u: float, sun_v: float) -> None:
    """A small Radiance map (flat RGBE scanlines): a sky gradient and one bright sun."""
    data = bytearray()
    for y in range(h):
        for x in range(w):
            u, v = (x + 0.5) / w, (y + 0.5) / h
            val = (
                0.2
                + 0.8 * (1 - v)
                + 200.0 * math.exp(-((u - sun_u) ** 2 + (v - sun_v) ** 2) / 0.002)
            )
            rgb = (val, 0.9 * val, 0.8 * val)
            e = math.frexp(max(rgb))[1]
            data += bytes([int(c * 256.0 / 2.0**e) for c in rgb] + [e + 128])
    path.write_bytes(
        b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y %d +X %d\n" % (h, w) + bytes(data)
    )


@pytest.fixture
def maps(tmp_path):
    d = tmp_path / "maps"
    d.mkdir()
    for i, (u, v) in enumerate([(0.2, 0.3), (0.6, 0.4), (0.85, 0.2)]):
        _write_hdr(d / f"m{i}.hdr", 64, 32, u, v)
    return d


def test_three_maps_on_two_workers_survive_a_killed_worker_and_a_rerun_skips_them(
    maps, tmp_path
):
    from distributed import Client, LocalCluster

    lib = tmp_path / "lib"
    lines: list[str] = []
    result: dict = {}
    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    client = Client(cluster)
    try:

        def go():
            try:
                result["summary"] = batch.train(
                    [str(maps)],
                    str(lib),
                    TINY,
                    client=client,
                    nenv=_nenv(),
                    progress=lines.append,
                )
            except batch.BatchError as e:  # reported below
                result["error"] = e

        th = threading.Thread(target=go)
        th.start()
        # Wait until a training is under way: a map's working folder holds its prepared data.
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if lib.is_dir() and any(
                p.name.startswith(".") and (p / "prepared").is_dir()
                for p in lib.iterdir()
            ):
                break
            time.sleep(0.1)
        else:
            pytest.fail(f"no training started: {lines}")
        time.sleep(1.0)
        pids = client.run(os.getpid)
        busy = [addr for addr, keys in client.processing().items() if keys]
        assert busy, "no worker is running a map"
        os.kill(pids[busy[0]], signal.SIGKILL)
        th.join(timeout=300)
        assert not th.is_alive(), lines
        assert "error" not in result, (result.get("error"), lines)
        s = result["summary"]
        assert (s["maps"], s["done"], s["failed"]) == (3, 3, 0), lines
        # Three valid models (each was checked against its golden vectors before it was
        # published), no half-written folder, no checkpoint left behind.
        names = sorted(p.name for p in lib.iterdir())
        assert [n for n in names if n.startswith(".") or n.endswith(".pt")] == [], names
        for row in s["rows"]:
            folder = Path(row["folder"])
            assert sorted(p.name for p in folder.iterdir()) == [
                "flow_pdf.onnx", "flow_sample.onnx", "nenv.json", "radiance.onnx",
            ]  # fmt: skip
            manifest = json.loads((folder / "nenv.json").read_text())
            assert manifest["source"]["sha256"] == row["sha256"]
            assert (
                math.isfinite(row["model"]["kl"])
                and row["cpu_s"] > 0
                and row["output_bytes"] > 0
            )
            # every step of the recipe ran: no budget cut the training short
            assert row["model"]["cut_short"] is False
            assert row["model"]["flow_iterations"] == 20
        # The folders' key holds the trainer's resolved settings, not only the config's name.
        assert s["resolved"]["config"]["flow_train"]["iterations"] == 20
        assert s["resolved"]["config"]["name"] == "tiny"
        # The rerun starts no task: every map is done.
        lines.clear()
        again = batch.train(
            [str(maps)],
            str(lib),
            TINY,
            client=client,
            nenv=_nenv(),
            progress=lines.append,
        )
        assert sum("skipped" in ln for ln in lines) == 3, lines
        assert [r["status"] for r in again["rows"]] == ["done"] * 3
        assert sorted(p.name for p in lib.iterdir()) == names
        # A map's command runs without the malloc setting Dask's nanny gives its workers
        # (MALLOC_TRIM_THRESHOLD_=65536 in distributed 2026.8): it made trainings 2.2x dearer.
        probe = ["sh", "-c", 'echo "${MALLOC_TRIM_THRESHOLD_-unset}"']
        seen = client.submit(
            subprocess.run, batch.TASK_ENV + probe, capture_output=True, text=True, pure=False
        ).result()
        assert seen.stdout.strip() == "unset", seen
    finally:
        client.close()
        cluster.close()


def test_errors_are_the_clis_one_line_messages(tmp_path):
    with pytest.raises(batch.BatchError, match="none.txt: no such manifest file"):
        batch.list_maps(
            "train", [str(tmp_path / "none.txt")], str(tmp_path / "lib"), nenv=_nenv()
        )
    with pytest.raises(batch.BatchError, match="unknown kind"):
        batch.run("render", ["x"], str(tmp_path), nenv=_nenv())
    p = subprocess.run(
        [
            sys.executable,
            str(ROOT / "python/nenv/batch.py"),
            "train",
            "m.hdr",
            "--out",
            "o",
            "--workers",
            "0",
        ],
        check=False,
        capture_output=True,
        text=True,
    )
    assert (
        p.returncode == 1 and p.stderr.strip() == "error: --workers must be at least 1"
    )
