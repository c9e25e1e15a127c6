"""Train or evaluate a library of maps on a Dask cluster, one task per map.

The work is the nenv command line's per-map contract (``nenv train MAPS --out LIB --index I``,
``nenv eval --each MAPS --out LIB --index I``; see docs/batch.md): each task runs the nenv binary
on one map, so a worker needs only the binary, the maps and, for training, the Python trainer of
the checkout. This module needs nothing but the standard library and ``distributed``; the tasks
themselves are ``subprocess.run`` calls, so workers import nothing of ours.

- A map already done is skipped (its folder exists: the listing says so before any task starts).
- A failed map is a row with its error; the others go on.
- A map whose worker died (killed, out of memory) is run again on another worker by the
  scheduler (``distributed.scheduler.allowed-failures`` times); the run it interrupted stops
  with its worker and leaves no half-written folder.
- At the end ``nenv ... --summary`` merges the rows into ``LIB/batch.json`` / ``LIB/batch.md``
  and, for ``eval``, the dataset report ``LIB/report/``.

From Python::

    from nenv import batch
    summary = batch.train(["maps/"], "lib/models", args=["--config", "fast"])
    summary = batch.evaluate(["maps/"], "lib/evals", args=["--model-search", "lib/models"])

From the shell: ``nenv batch train maps/ --out lib/models -- --config fast``, or
``python -m nenv.batch train maps/ --out lib/models -- --config fast``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import CancelledError
from pathlib import Path

__all__ = ["BatchError", "evaluate", "find_nenv", "list_maps", "main", "run", "train"]

KINDS = ("train", "eval")


class BatchError(RuntimeError):
    """A batch run that could not start or whose maps failed; the message is the CLI's."""


def find_nenv(explicit: str | None = None) -> str:
    """The nenv binary: ``explicit``, else ``$NENV_BIN``, else ``nenv`` on ``PATH``, else the
    checkout's ``target/release/nenv`` or ``target/debug/nenv`` (this file's checkout)."""
    for cand in (explicit, os.environ.get("NENV_BIN")):
        if cand:
            if not os.access(cand, os.X_OK):
                raise BatchError(f"{cand}: not an executable nenv binary")
            return str(cand)
    found = shutil.which("nenv")
    if found:
        return found
    root = Path(__file__).resolve().parents[2]
    for profile in ("release", "debug"):
        p = root / "target" / profile / "nenv"
        if os.access(p, os.X_OK):
            return str(p)
    raise BatchError(
        "the nenv binary is not found: pass nenv=..., set NENV_BIN, or put it on PATH"
    )


def _command(kind: str) -> list[str]:
    if kind not in KINDS:
        raise BatchError(f"unknown kind {kind!r} (expected train or eval)")
    return ["train"] if kind == "train" else ["eval", "--each"]


def _last_error(stderr: str) -> str:
    for line in reversed(stderr.splitlines()):
        line = line.strip()
        if line.startswith("error: "):
            return line[len("error: ") :]
    tail = stderr.strip().splitlines()
    return tail[-1] if tail else "failed"


def _base(
    nenv: str, kind: str, maps: Sequence[str], out: str, args: Sequence[str]
) -> list[str]:
    return [nenv, *_command(kind), *[str(m) for m in maps], "--out", str(out), *args]


def list_maps(
    kind: str,
    maps: Sequence[str],
    out: str,
    args: Sequence[str] = (),
    nenv: str | None = None,
) -> list[dict]:
    """The list as the CLI resolves it (``--list``): one dict per map with ``index``, ``map``,
    ``name``, ``folder``, ``done`` and ``error``."""
    nenv = find_nenv(nenv)
    p = subprocess.run(
        _base(nenv, kind, maps, out, args) + ["--list"],
        check=False,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    if p.returncode != 0:
        raise BatchError(_last_error(p.stderr))
    return [json.loads(line) for line in p.stdout.splitlines() if line.strip()]


#: What each map's command runs under on a worker: without ``MALLOC_TRIM_THRESHOLD_``. Dask's
#: nanny starts its workers with it (65536, to return memory to the system sooner); set at all,
#: it turns off glibc's adaptive mmap threshold, so every allocation of the trainer over 128 KiB
#: is mapped and unmapped anew, page faults and all: 2.2x the CPU time of a whole training, 2.9x
#: that of the flow's steps (docs/batch.md).
TASK_ENV = ["env", "-u", "MALLOC_TRIM_THRESHOLD_"]


def _client(scheduler: str | None, workers: int | None):
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    n = workers or os.cpu_count() or 1
    # One single-threaded worker process per core: each map's nenv run is one process.
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
    )
    return Client(cluster), cluster


def run(
    kind: str,
    maps: Sequence[str],
    out: str,
    args: Sequence[str] = (),
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    client=None,
    nenv: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Runs ``nenv train`` (``kind="train"``) or ``nenv eval --each`` (``"eval"``) for every map of
    ``maps`` (files, folders, globs, manifests) into the library folder ``out`` on a Dask cluster:
    ``client`` if given, else the scheduler at ``scheduler``, else a local cluster of ``workers``
    processes (one per core by default). ``args`` are the per-map command's arguments
    (``["--config", "fast"]``). Returns the summary (``LIB/batch.json``); raises
    :class:`BatchError` when a map failed (after every other map ran and the summary was
    written), with the CLI's message."""
    from distributed import KilledWorker, as_completed

    say = progress or (lambda line: print(line, file=sys.stderr, flush=True))
    nenv = find_nenv(nenv)
    args = [str(a) for a in args]
    entries = list_maps(kind, maps, out, args, nenv)
    todo = [e for e in entries if e["done"] is False and e["error"] is None]
    for e in entries:
        if e["done"]:
            say(f"[{e['index']}] skipped {e['map']}: done")
    own = None
    if todo:
        if client is None:
            client, own = _client(scheduler, workers)
            say(
                f"Dask scheduler {client.scheduler.address}, {len(client.nthreads())} workers"
            )
        try:
            futures = {}
            quiet = [] if {"--quiet", "-q"} & set(args) else ["--quiet"]
            for e in todo:
                argv = TASK_ENV + _base(nenv, kind, maps, out, args) + [
                    "--index",
                    str(e["index"]),
                    *quiet,
                ]
                fut = client.submit(
                    subprocess.run,
                    argv,
                    capture_output=True,
                    text=True,
                    stdin=subprocess.DEVNULL,
                    key=f"nenv-{kind}-{e['index']}-{e['name']}-{time.time_ns()}",
                    pure=False,
                )
                futures[fut] = e
            t0 = time.monotonic()
            for k, fut in enumerate(as_completed(list(futures)), 1):
                e = futures[fut]
                try:
                    p = fut.result()
                    status = (
                        "done"
                        if p.returncode == 0
                        else "failed: " + _last_error(p.stderr)
                    )
                except (KilledWorker, CancelledError, OSError) as exc:
                    # The scheduler gave up on it (its workers kept dying), or it was cancelled.
                    status = f"failed: {type(exc).__name__}: {exc}"
                elapsed = time.monotonic() - t0
                say(
                    f"[{k}/{len(todo)}] {e['map']}: {status} ({elapsed:.0f} s since the start)"
                )
        finally:
            if own is not None:
                client.close()
                own.close()
    p = subprocess.run(
        _base(nenv, kind, maps, out, args) + ["--summary"],
        check=False,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
    )
    for line in p.stdout.splitlines():
        if progress is None:
            print(line, flush=True)
        else:
            progress(line)
    summary_path = Path(out) / "batch.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    if p.returncode != 0:
        raise BatchError(_last_error(p.stderr))
    return summary


def train(maps: Sequence[str], out: str, args: Sequence[str] = (), **kw) -> dict:
    """``run("train", ...)``: one model folder per map in ``out``."""
    return run("train", maps, out, args, **kw)


def evaluate(maps: Sequence[str], out: str, args: Sequence[str] = (), **kw) -> dict:
    """``run("eval", ...)``: one report folder per map in ``out`` and the dataset report
    ``out/report``."""
    return run("eval", maps, out, args, **kw)


def main(argv: Iterable[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    rest: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, rest = argv[:i], argv[i + 1 :]
    ap = argparse.ArgumentParser(
        prog="nenv batch",
        description="Train or evaluate a list of maps on a Dask cluster.",
    )
    ap.add_argument("kind", choices=KINDS)
    ap.add_argument(
        "maps", nargs="+", help="maps: files, folders, globs, manifest files"
    )
    ap.add_argument("--out", required=True, help="the library folder")
    ap.add_argument(
        "--scheduler", help="a Dask scheduler's address (default: a local cluster)"
    )
    ap.add_argument("--workers", type=int, help="local workers (default: one per core)")
    ap.add_argument(
        "--nenv", help="the nenv binary (default: $NENV_BIN, PATH, the checkout's)"
    )
    a = ap.parse_args(argv)
    # SIGTERM (nenv batch interrupted) ends the run through its clean-up: the local cluster is
    # closed, and each map's nenv run stops with its worker, leaving no half-written folder.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    if a.workers is not None and a.workers < 1:
        print("error: --workers must be at least 1", file=sys.stderr)
        return 1
    try:
        run(
            a.kind,
            a.maps,
            a.out,
            rest,
            scheduler=a.scheduler,
            workers=a.workers,
            nenv=a.nenv,
        )
    except BatchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except OSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
