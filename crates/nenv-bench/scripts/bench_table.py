#!/usr/bin/env python3
"""Turns criterion's results for the `samplers` benchmark into Markdown (docs/benchmarks.md).

Usage: python3 crates/nenv-bench/scripts/bench_table.py [target/criterion]
Reads every `new/benchmark.json` + `new/estimates.json` under the folder; prints one row per
(map, sampler, operation, threads) and one column per batch size, in million elements per second
(batch size / median time per call). Threads: t1 and tN are wall-clock, t1cpu thread CPU time.
"""
import json
import sys
from pathlib import Path

root = Path(sys.argv[1] if len(sys.argv) > 1 else "target/criterion")
rows = {}
batches = set()
for bench in root.rglob("new/benchmark.json"):
    meta = json.loads(bench.read_text())
    est = json.loads((bench.parent / "estimates.json").read_text())
    group = meta["group_id"]  # e.g. 1k/pc/sample
    if group.count("/") != 2:
        continue
    threads = meta["function_id"]  # t1 or tN
    batch = int(meta["value_str"])
    elements = meta["throughput"]["Elements"]
    ns = est["median"]["point_estimate"]
    mps = elements / ns * 1e3  # million elements per second
    mapname, sampler, op = group.split("/")
    rows.setdefault((mapname, sampler, op, threads), {})[batch] = mps
    batches.add(batch)

cols = sorted(batches)
print("| map | sampler | op | threads | " + " | ".join(f"batch {b}" for b in cols) + " |")
print("|---|---|---|---|" + "---:|" * len(cols))
def thread_order(t):
    return (t.endswith("cpu"), int("".join(ch for ch in t[1:] if ch.isdigit()) or 0))


for key in sorted(rows, key=lambda k: (k[0], k[2], k[1], thread_order(k[3]))):
    vals = rows[key]
    cells = [f"{vals[b]:.1f}" if b in vals else "-" for b in cols]
    print("| " + " | ".join(key) + " | " + " | ".join(cells) + " |")
print()
print("Million elements (samples or densities) per second (t1cpu: per second of the thread's CPU "
      "time); median of criterion's samples.")
