"""Speed of the Python API against the same calls in Rust (`nenv bench`), side by side.

For `pc` and `alias`, `sample` and `pdf` of 2^20 points per call, on one thread and on every
thread: through Python (`nenv.Sampler`, `nenv.set_threads`) and through `nenv bench` (the
library's batched calls, one call of the whole batch per thread). The two sides alternate, round
after round, and each keeps its best round. Rates are M elements per second of CPU time per
thread (the rule of `nenv bench`: less distorted by other work on a busy machine), with the wall
clock beside them.

    .venv/bin/python python/scripts/bench_api.py assets/envmaps/noon_grass_1k.hdr [--rounds 5]

Prints a Markdown table (the one in docs/python.md).
"""

import argparse
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import nenv
import numpy as np

N = 1 << 20
ROOT = Path(__file__).resolve().parents[2]


def python_round(s, u, dirs, threads, op, out):
    """(CPU rate per thread, wall rate per thread) of one call, M/s. `out`: the output arrays to
    reuse (None: new arrays each call)."""
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    if op == "sample":
        s.sample(u, out=out[0] if out else None)
    else:
        s.pdf(dirs, out=out[1] if out else None)
    wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
    # Process CPU time is summed over the threads: N / cpu is the rate per thread.
    return N / cpu / 1e6, N / wall / 1e6 / threads


def rust_round(nenv_bin, path, threads):
    out = subprocess.run(
        [
            str(nenv_bin),
            "bench",
            str(path),
            "--threads",
            str(threads),
            "--batch",
            str(N // threads),
            "--n",
            str(N),
            "--round-s",
            "0.05",
            "--json",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("map")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--nenv", default=str(ROOT / "target" / "debug" / "nenv"))
    a = ap.parse_args()
    cores = os.cpu_count() or 1
    m = nenv.EnvMap.load(a.map)
    u = nenv.sample_points(N, 1)
    best = {}
    for threads in (1, cores):
        nenv.set_threads(threads)
        for kind in ("pc", "alias"):
            s = nenv.Sampler(m, kind)
            dirs, _ = s.sample(u)
            for op in ("sample", "pdf"):
                python_round(s, u, dirs, threads, op, None)  # warm-up
        for _ in range(a.rounds):
            for kind in ("pc", "alias"):
                s = nenv.Sampler(m, kind)
                dirs, _ = s.sample(u)
                bufs = (
                    (np.ones((N, 3), np.float32), np.ones(N, np.float32)),
                    np.ones(N, np.float32),
                )
                for op in ("sample", "pdf"):
                    k = (threads, kind, op)
                    b = best.setdefault(
                        k, {"py": (0, 0), "py_out": (0, 0), "rs": (0, 0)}
                    )
                    for side, out in (("py", None), ("py_out", bufs)):
                        cpu, wall = python_round(s, u, dirs, threads, op, out)
                        b[side] = (max(b[side][0], cpu), max(b[side][1], wall))
            r = rust_round(a.nenv, a.map, threads)
            for kind in ("pc", "alias"):
                for op in ("sample", "pdf"):
                    b = best[(threads, kind, op)]
                    cpu, wall = r["figures"][op][kind], r["wall_clock"][op][kind]
                    b["rs"] = (max(b["rs"][0], cpu), max(b["rs"][1], wall))
    nenv.set_threads(0)
    cpu_model = platform.processor()
    with open("/proc/cpuinfo") as f:
        for ln in f:
            if ln.startswith("model name"):
                cpu_model = ln.split(":", 1)[1].strip()
                break
    print(
        f"{a.map}, {m.width}x{m.height}, {N} points per call; {cpu_model}, {cores} cores; "
        f"load {os.getloadavg()[0]:.1f}; best of {a.rounds} alternating rounds"
    )
    print()
    print(
        "| threads | sampler | op | Python M/s | Python, out= M/s | Rust M/s | ratio | ratio, out= "
        "| wall M/s: Python, out=, Rust |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for (threads, kind, op), b in sorted(best.items()):
        (pc_, pw), (oc, ow), (rc_, rw) = b["py"], b["py_out"], b["rs"]
        print(
            f"| {threads} | {kind} | {op} | {pc_:.2f} | {oc:.2f} | {rc_:.2f} | {pc_ / rc_:.2f} | "
            f"{oc / rc_:.2f} | {pw:.2f}, {ow:.2f}, {rw:.2f} |"
        )


if __name__ == "__main__":
    main()
