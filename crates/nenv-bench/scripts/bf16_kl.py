"""The trainer's flow metrics (KL, integral) of a model's flow on the native engine, in float32 or
with the bfloat16 dense layers of docs/benchmarks.md ("Half precision"):

    cargo build --release -p nenv-bench --features nenv-core/bf16-experiment --example bf16
    nenv prepare assets/envmaps/noon_grass_1k.hdr --res 1024x512 --out /tmp/noon_1k
    PYTHONPATH=train_py .venv/bin/python crates/nenv-bench/scripts/bf16_kl.py \
        assets/models/noon_grass_1k-fast /tmp/noon_1k f32|bf16

One JSON line: `kl` on the trainer's coarse cells, `kl_native` on the prepared map's texels, of the
sampler: the flow (through the example, in float32 or bfloat16) mixed with the model's bright-texel
table where it has one (the table is exact and not in the dense layers), as the trainer measures it.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from nenv_train.data import load_prepared
from nenv_train.metrics import flow_metrics_from
from nenv_train.texels import BrightTable

EXAMPLE = Path("target/release/examples/bf16")


def main() -> int:
    if len(sys.argv) != 4 or sys.argv[3] not in ("f32", "bf16"):
        print("usage: bf16_kl.py MODEL PREPARED f32|bf16", file=sys.stderr)
        return 2
    model, prepared, mode = sys.argv[1:]
    if not EXAMPLE.is_file():
        print(f"{EXAMPLE}: not built (see this script's notes)", file=sys.stderr)
        return 1
    weights = load_prepared(Path(prepared)).weights
    server = subprocess.Popen([str(EXAMPLE), "--serve-pdf", model, mode], stdin=subprocess.PIPE, stdout=subprocess.PIPE)

    def log_pdf(uv: np.ndarray) -> np.ndarray:
        uv = np.ascontiguousarray(uv, np.float32)
        server.stdin.write(np.uint64(len(uv)).tobytes() + uv.tobytes())
        server.stdin.flush()
        out = server.stdout.read(4 * len(uv))
        if len(out) != 4 * len(uv):
            raise SystemExit(f"{EXAMPLE}: stopped answering (exit status {server.wait()})")
        return np.frombuffer(out, np.float32).astype(np.float64)

    manifest = json.loads((Path(model) / "nenv.json").read_text())
    table = BrightTable.from_manifest((manifest.get("flow") or {}).get("texels"))
    with np.errstate(all="ignore"):
        metrics = flow_metrics_from(table.mix_log_pdf(log_pdf), weights)
    server.stdin.close()
    server.wait()
    rounded = {k: round(v, 6) if isinstance(v, float) else v for k, v in metrics.items()}
    print(json.dumps({"model": model, "mode": mode, **rounded}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
