"""``nenv.json``, the manifest of a model folder: the one function that builds it (docs/FORMATS.md).

Used by the trainer's pipeline and by ``tools/make_fixture_model.py``, so that every model folder
has the same keys in the same order.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from pathlib import Path

FORMAT = "nenv-model"
FORMAT_VERSION = 1
PART_GRAPHS = {"flow": ("flow_sample", "flow_pdf"), "radiance": ("radiance",)}


def parts_of(parts: str) -> list[str]:
    """``flow``, ``radiance`` or ``both`` -> the list of parts."""
    if parts == "both":
        return ["flow", "radiance"]
    if parts in PART_GRAPHS:
        return [parts]
    raise ValueError(f"unknown parts {parts!r} (flow, radiance or both)")


def build_manifest(
    *,
    source: dict,
    training_resolution: list[int],
    u_offset: float,
    parts: list[str],
    export: dict,
    config: str | None = None,
    trainer: str | None = None,
    flow: dict | None = None,
    radiance: dict | None = None,
    training: dict | None = None,
    metrics: dict | None = None,
    extra: dict | None = None,
) -> dict:
    """The manifest of a model folder. ``source`` holds ``path``, ``sha256``, ``width``,
    ``height`` of the map; ``export`` is what ``export.export_graphs`` returned (files, opset,
    golden vectors and their tolerance); the rest describes how the networks were made."""
    for p in parts:
        for g in PART_GRAPHS[p]:
            if g not in export.get("files", {}):
                raise ValueError(f"part {p} has no {g} graph in the export")
    m = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "parts": list(parts),
        "source": {k: source.get(k, d) for k, d in (("path", ""), ("sha256", ""), ("width", 0), ("height", 0))},
        "training_resolution": [int(x) for x in training_resolution],
        "u_offset": float(u_offset),
        "opset": export["opset"],
        "files": dict(export["files"]),
    }
    if config is not None:
        m["config"] = config
    if trainer is not None:
        m["trainer"] = trainer
    m["flow"] = flow if flow is not None else {}
    m["radiance"] = radiance if radiance is not None else {}
    m["training"] = training if training is not None else {}
    m["metrics"] = metrics if metrics is not None else {}
    m.update(extra or {})
    m["golden"] = export["golden"]
    m["golden_tolerance"] = export["golden_tolerance"]
    if "golden_parity" in export:
        m["golden_parity"] = export["golden_parity"]
    return m


# A list of numbers only (no strings, objects or nested lists), as json.dumps(indent=1) writes it.
_NUMBER_LIST = re.compile(r"\[\s*(-?[0-9][-+0-9.eE]*(?:,\s*-?[0-9][-+0-9.eE]*)*)\s*\]")


def dumps(obj) -> str:
    """JSON with one key per line, and each list of numbers on one line (the bright-texel tables
    hold tens of thousands of numbers)."""
    return _NUMBER_LIST.sub(lambda m: "[" + re.sub(r",\s+", ", ", m.group(1)) + "]", json.dumps(obj, indent=1))


def write_json_atomic(path: Path, obj) -> None:
    """Writes ``obj`` as JSON (``dumps``) through a temporary sibling file and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(dumps(obj) + "\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
