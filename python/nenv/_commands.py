"""``nenv.train`` and ``nenv.evaluate``: the ``nenv train`` and ``nenv eval`` commands, in process.

Keyword arguments are the commands' flags with ``_`` for ``-`` (``keep_checkpoint=True`` is
``--keep-checkpoint``; ``res=(256, 128)`` or ``"256x128"`` is ``--res 256x128``); the commands'
own parser checks them, so defaults, ranges and messages are those of the command line.
"""

import json
import shutil
import tempfile
from dataclasses import dataclass, field
from os import PathLike, fspath
from pathlib import Path

from . import _nenv

# Flags whose list is one comma-separated value (the others repeat the flag).
_COMMA_LISTS = {"methods", "scales"}


def _value(v):
    if isinstance(v, tuple) and len(v) == 2 and all(isinstance(x, int) for x in v):
        return f"{v[0]}x{v[1]}"
    if isinstance(v, PathLike):
        return fspath(v)
    return str(v)


def _flags(options):
    argv = []
    for key, v in options.items():
        flag = "--" + key.replace("_", "-")
        if v is None or v is False:
            continue
        if v is True:
            argv.append(flag)
        elif isinstance(v, dict):
            for k, x in v.items():
                argv += [flag, f"{k}={x}"]
        elif isinstance(v, (list, tuple)) and not (
            key in ("res", "recon_size", "render_size")
        ):
            if key in _COMMA_LISTS:
                argv += [flag, ",".join(_value(x) for x in v)]
            else:
                for x in v:
                    argv += [flag, _value(x)]
        else:
            argv += [flag, _value(v)]
    return argv


def train(map, out, config="fast", **options):
    """Trains a NEnv model of ``map`` into the folder ``out``, as ``nenv train MAP --out OUT
    --config CONFIG`` does (the PyTorch trainer of the checkout, the export, the golden-vector
    check, the output policy: nothing is left half-written). Options: ``parts`` ("flow",
    "radiance", "both"), ``res`` ((W, H) or "WxH"), ``set`` ({"section.key": value}),
    ``python``, ``threads``, ``force``, ``resume``, ``keep_checkpoint``, ``keep_prepared``,
    ``replace_invalid``, ``quiet``. Returns ``out`` as a Path; raises a ``nenv.NenvError`` with
    the command's message on failure.
    """
    argv = [
        _value(map),
        "--out",
        _value(out),
        "--config",
        str(config),
        *_flags(options),
    ]
    _nenv._train(argv)
    return Path(out)


@dataclass
class EvalReport:
    """What ``nenv eval`` measured: ``rows`` (one dict per map and method, the keys of
    report.json's rows), ``recommendations``, ``warnings``, ``wall_s``, everything else of
    report.json in ``raw``, and the folder it was written to (``out``, None when not kept)."""

    rows: list
    recommendations: list
    warnings: list
    wall_s: float
    raw: dict = field(repr=False)
    out: Path | None = None

    def failed(self):
        """The rows that failed (their ``error`` says why)."""
        return [r for r in self.rows if r.get("error")]


def evaluate(maps, out=None, **options):
    """Measures methods on maps as ``nenv eval MAPS... --out OUT`` does and returns an
    :class:`EvalReport`. ``maps``: a path or a list of paths. With ``out`` the report folder is
    written there (report.json, report.md, index.html, plots; ``force=True`` replaces an old
    one); without, it is written to a temporary folder and removed. Options are the command's
    flags: ``methods`` (list or "pc,alias,..."), ``model`` (a folder or a list), ``scene``,
    ``spp``, ``reference_spp``, ``budget_s``, ``render_size``, ``recon_size``, ``tolerance``,
    ``scales``, ``speed_time_s``, ``threads``, ``cache``, ``no_mask``, ``quiet`` (default True
    here). Rows that failed are in the report (unlike the command, this is not an error)."""
    if isinstance(maps, (str, PathLike)):
        maps = [maps]
    options.setdefault("quiet", True)
    if "models" in options:
        options["model"] = options.pop("models")
    tmp = None
    if out is None:
        tmp = tempfile.mkdtemp(prefix="nenv-eval-")
        target = Path(tmp) / "report"
    else:
        target = Path(out)
    try:
        argv = [*(_value(m) for m in maps), "--out", fspath(target), *_flags(options)]
        raw = json.loads(_nenv._evaluate(argv))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return EvalReport(
        rows=raw.get("rows", []),
        recommendations=raw.get("recommendations", []),
        warnings=raw.get("warnings", []),
        wall_s=raw.get("wall_s", 0.0),
        raw=raw,
        out=None if out is None else Path(out),
    )
