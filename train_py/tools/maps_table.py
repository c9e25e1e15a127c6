"""Prints a markdown table of trained model folders from their manifests (nenv.json): the
sampler's KL(F||I) against the full-resolution map on 512x256 cells and on the map's own texels,
KL(I||F), the density's integral (the sampler: the flow mixed with its bright-texel table where it
has one), the table's texels and share of the sampling, the SIREN's PSNR and the CPU time of
training. Ends with the median and
the maximum of the cell KL, the figures the `fast` recipe is judged by (docs/training.md).

    python3 train_py/tools/maps_table.py MODEL_DIR [MODEL_DIR ...]
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__.strip(), file=sys.stderr)
        return 2
    rows, cells = [], "512x256"
    for d in map(Path, argv):
        try:
            m = json.loads((d / "nenv.json").read_text())
        except (OSError, ValueError) as e:
            print(f"{d}: {e}", file=sys.stderr)
            return 1
        x, t = m.get("metrics", {}), m.get("training", {})
        cells = "x".join(map(str, x.get("kl_cells", [512, 256])))
        cpu = sum(t.get(p, {}).get("cpu_s", 0.0) for p in ("flow", "radiance"))
        tex = (m.get("flow") or {}).get("texels") or {}
        table = f"{len(tex.get('index', []))} ({tex.get('mass', 0.0):.2f})"
        rows.append((d.name, x.get("kl"), x.get("kl_native"), x.get("kl_if"), x.get("integral"), table,
                     x.get("psnr_db"), cpu))

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    kl = "KL(F\\|\\|I)"
    print(
        f"| model | {kl}, {cells} cells | {kl}, texels | KL(I\\|\\|F) | integral | table texels (share) "
        "| SIREN log-PSNR (dB) | training CPU (s) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, kl, kln, klif, integ, table, psnr, cpu in rows:
        cols = [f(kl, ".4f"), f(kln, ".4f"), f(klif, ".4f"), f(integ, ".5f"), table, f(psnr, ".2f"), f"{cpu:.0f}"]
        print(f"| {name} | " + " | ".join(cols) + " |")
    kls = [r[1] for r in rows if r[1] is not None]
    if kls:
        print(f"\nmedian KL(F||I) on cells {statistics.median(kls):.4f}, max {max(kls):.4f} ({len(kls)} maps)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
