"""python -m nenv_train --prepared DIR --config NAME --out DIR [--parts flow|radiance|both]

Trains NEnv's flow and/or SIREN on a folder written by `nenv prepare` and exports the model folder
(docs/training.md). With --check, only validates the arguments (config name, overrides, parts,
resolution) and exits: `nenv train` runs that before it prepares anything. Errors are one line on
stderr, `error: ...`, with exit code 1 (130 on an interrupt).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from .configs import CONFIG_NAMES, PARTS, resolve


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="nenv_train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--prepared", help="folder written by `nenv prepare`")
    ap.add_argument("--config", default="fast", help=f"one of {', '.join(CONFIG_NAMES)} (default fast)")
    ap.add_argument("--out", help="model folder to write")
    ap.add_argument("--parts", default="both", help=f"what to train: {', '.join(PARTS)} (default both)")
    ap.add_argument("--res", help="train at this resolution, WxH (default: the config's)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="override a config field (sections: flow, flow_train, siren, siren_train)")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch CPU threads (default 1: on a loaded 2-core machine more threads run slower; "
                         "0: torch's default)")
    ap.add_argument("--checkpoint",
                    help="where the trained networks are saved after training (default OUT.checkpoint.pt)")
    ap.add_argument("--keep-checkpoint", action="store_true", help="keep the checkpoint after a successful export")
    ap.add_argument("--resume", metavar="CHECKPOINT",
                    help="skip training: measure and export the networks of a checkpoint")
    ap.add_argument("--force", action="store_true", help="replace an existing model folder")
    ap.add_argument("--check", action="store_true",
                    help="only validate the arguments, print the resolved config as JSON")
    ap.add_argument("--list", action="store_true", help="print the config names as JSON and exit")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    return ap


def _sigterm(signum, frame):  # noqa: ARG001
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.list:
        print(json.dumps(list(CONFIG_NAMES)))
        return 0
    ckpt = None
    try:
        cfg = resolve(args.config, args.set, args.res)
        if args.res:
            cfg.siren_resolution = cfg.resolution
        if args.parts not in PARTS:
            raise ValueError(f"unknown --parts {args.parts!r} (one of {', '.join(PARTS)})")
        if args.check:
            from dataclasses import asdict

            print(json.dumps({"config": asdict(cfg), "parts": args.parts}))
            return 0
        if not args.prepared or not args.out:
            raise ValueError("--prepared and --out are required")
        out = Path(args.out)
        ckpt = Path(args.checkpoint) if args.checkpoint else out.with_name(out.name + ".checkpoint.pt")
        if out.exists() and not args.force and (not out.is_dir() or any(out.iterdir())):
            raise ValueError(f"{out}: already exists; pass --force to replace it")
        if ckpt.exists() and not args.resume:
            raise ValueError(f"{ckpt}: a checkpoint of an earlier training is in the way; export it with "
                             f"--resume {ckpt}, or remove it")
        signal.signal(signal.SIGTERM, _sigterm)
        from .pipeline import run

        m = run(args.prepared, cfg, out, parts=args.parts, progress=not args.quiet, threads=args.threads,
                checkpoint=ckpt, keep_checkpoint=args.keep_checkpoint, resume=args.resume, force=args.force)
    except KeyboardInterrupt:
        print(f"error: interrupted{_checkpoint_hint(args, ckpt)}", file=sys.stderr)
        return 130
    except Exception as e:  # noqa: BLE001 - one line for the user, like the Rust front end
        msg = str(e).replace("\n", " ")
        print(f"error: {msg}{_checkpoint_hint(args, ckpt)}", file=sys.stderr)
        return 1
    t = m["training"]
    summary = {
        "out": args.out,
        "config": cfg.name,
        "parts": m["parts"],
        "total_wall_s": round(m["_total_wall_s"], 2),
        **{f"{p}_wall_s": round(t[p]["wall_s"], 2) for p in ("flow", "radiance") if p in t},
        **{k: v for k, v in m["metrics"].items() if not isinstance(v, list)},
    }
    print(json.dumps(summary))
    return 0


def _checkpoint_hint(args, ckpt) -> str:
    if ckpt is None or args.resume or not Path(ckpt).is_file():
        return ""
    return f"; training had finished and the trained networks are saved in {ckpt}: retry with --resume {ckpt}"


if __name__ == "__main__":
    sys.exit(main())
