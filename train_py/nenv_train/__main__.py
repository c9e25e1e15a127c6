"""python -m nenv_train --prepared DIR --config NAME --out DIR"""

from __future__ import annotations

import argparse
import json
import sys

from .configs import CONFIG_NAMES, apply_override, get_config


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="nenv_train", description=__doc__)
    ap.add_argument("--prepared", required=True, help="folder written by `nenv prepare`")
    ap.add_argument("--config", default="fast", choices=CONFIG_NAMES)
    ap.add_argument("--out", required=True, help="model folder to write")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a config field (sections: flow, flow_train, siren, siren_train)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch CPU threads (default 1: on a loaded 2-core machine more threads run slower; "
                    "0: torch's default)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    try:
        cfg = get_config(args.config)
        for s in args.set:
            apply_override(cfg, s)
        from .pipeline import run

        m = run(args.prepared, cfg, args.out, progress=not args.quiet, threads=args.threads)
    except Exception as e:  # noqa: BLE001 - one line for the user, like the Rust front end
        print(f"error: {e}", file=sys.stderr)
        return 1
    t = m["training"]
    summary = {
        "out": args.out,
        "config": cfg.name,
        "flow_wall_s": round(t["flow"]["wall_s"], 2),
        "radiance_wall_s": round(t["radiance"]["wall_s"], 2),
        "total_wall_s": round(m["_total_wall_s"], 2),
        "final_nll": t["flow"]["final_nll"],
        **m["metrics"],
    }
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
