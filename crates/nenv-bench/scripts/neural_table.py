#!/usr/bin/env python3
"""Turns criterion's results for the `neural` benchmark into Markdown (docs/benchmarks.md).

Usage: python3 crates/nenv-bench/scripts/neural_table.py [target/criterion]
Reads the groups `neural/sample`, `neural/pdf` and `neural/radiance`; prints one row per
(operation, method, threads) and one column per batch size, in million elements per second
(batch size / median time per call), then the neural/tabular ratio of the `t1` rows.
"""
import json
import sys
from pathlib import Path

root = Path(sys.argv[1] if len(sys.argv) > 1 else "target/criterion")
rows = {}
batches = set()
for bench in root.rglob("new/benchmark.json"):
    meta = json.loads(bench.read_text())
    group = meta["group_id"]
    if not group.startswith("neural/"):
        continue
    est = json.loads((bench.parent / "estimates.json").read_text())
    op = group.split("/", 1)[1]
    method, threads = meta["function_id"].split("/")
    batch = int(meta["value_str"])
    mps = meta["throughput"]["Elements"] / est["median"]["point_estimate"] * 1e3
    rows.setdefault((op, method, threads), {})[batch] = mps
    batches.add(batch)

cols = sorted(batches)
order = {"sample": 0, "pdf": 1, "radiance": 2}
print("| op | method | threads | " + " | ".join(f"batch {b}" for b in cols) + " |")
print("|---|---|---|" + "---:|" * len(cols))
for key in sorted(rows, key=lambda k: (order.get(k[0], 9), k[1], int(k[2][1:]))):
    vals = rows[key]
    cells = [f"{vals[b]:.3g}" if b in vals else "-" for b in cols]
    print("| " + " | ".join(key) + " | " + " | ".join(cells) + " |")
print()
print("Million elements (samples, densities or radiance values) per second; median of criterion's samples.")
for op, base in (("sample", "pc"), ("pdf", "pc"), ("radiance", "bilinear")):
    net = "siren" if op == "radiance" else "neural"
    for new in (f"{net}-ort", f"{net}-native"):
        a, b = rows.get((op, new, "t1")), rows.get((op, base, "t1"))
        if a and b:
            ratios = ", ".join(f"{n}: {b[n] / a[n]:.1f}x" for n in cols if n in a and n in b)
            print(f"- {op}: {base} is faster than {new} by (one thread, per batch size) {ratios}")
    a, b = rows.get((op, f"{net}-native", "t1")), rows.get((op, f"{net}-ort", "t1"))
    if a and b:
        ratios = ", ".join(f"{n}: {a[n] / b[n]:.1f}x" for n in cols if n in a and n in b)
        print(f"- {op}: native is faster than ONNX Runtime by (one thread, per batch size) {ratios}")
