"""Named training configurations, and the one place that defines them.

The Rust front end (`nenv train`) repeats none of this: it passes the name, the overrides and the
parts through and lets ``python -m nenv_train --check`` validate them before any work starts.
This module imports no torch, so that check takes milliseconds. docs/training.md records how each
config was chosen and what it costs.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field, fields


@dataclass
class FlowConfig:
    couplings: int = 2
    hidden: int = 64
    blocks: int = 2
    bins: int = 32
    min_bin_width: float = 1e-3
    min_bin_height: float = 1e-3
    min_derivative: float = 1e-3
    # Conditioner input: "linear" feeds the other coordinate as 2x - 1 (the paper); "fourier"
    # adds sin/cos(2 pi k x) for k = 1..fourier_features. The conditioners that read u always see
    # it through functions of period 1 when `circular_u` is set (see flow.py).
    encoding: str = "linear"
    fourier_features: int = 0
    batch_norm: bool = True
    # The couplings that transform u use a circular spline (u = 0 and u = 1 are the same azimuth):
    # the density is continuous across the seam. v keeps a bounded spline.
    circular_u: bool = True
    # The brightest texels (by sampling weight, at the map's resolution) whose weight above a clamp
    # is sampled from an exact table beside the flow (0: none); see texels.py.
    bright_texels: int = 0
    # The flow is composed with the inverse-CDF warp of a table of the (clamped) map at
    # warp_width x warp_height cells (0 x 0: none), piecewise-constant ("constant") or
    # piecewise-bilinear on the cells' corners ("bilinear"); see warp.py.
    warp_width: int = 0
    warp_height: int = 0
    warp_kind: str = "constant"

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class SirenConfig:
    hidden: int = 64
    layers: int = 3  # hidden sine layers
    omega_0: float = 30.0
    space: str = "log"  # "log" or "linear"
    # The brightest texels (at the map's resolution) whose radiance above a clamp is stored
    # explicitly beside the SIREN (0: none); see siren.py.
    bright_texels: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class TrainConfig:
    iterations: int = 1000
    batch: int = 8192
    lr: float = 1e-3
    # The learning rate halves `lr_halvings` times, evenly spread over training: at progress
    # k / (lr_halvings + 1), where progress is the larger of iterations done / iterations and,
    # with a time budget, seconds spent / time_budget_s (and the same for cpu_budget_s).
    lr_halvings: int = 0
    # Stop after this many seconds even if `iterations` are not done (0: no budget): wall-clock
    # seconds, and CPU seconds of the training process (which, unlike wall time, hardly depend on
    # how many other jobs share the machine; for comparing variants at equal cost).
    time_budget_s: float = 0.0
    cpu_budget_s: float = 0.0
    clip_grad_norm: float = 1.0
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Config:
    name: str
    flow: FlowConfig
    flow_train: TrainConfig
    siren: SirenConfig
    siren_train: TrainConfig
    # Resolutions (width, height) the flow and the SIREN are trained at, area-resampled from the
    # prepared map; None: the prepared map's own resolution. Metrics are always taken against the
    # prepared map itself.
    resolution: tuple[int, int] | None = None
    siren_resolution: tuple[int, int] | None = None
    notes: str = ""
    extra: dict = field(default_factory=dict)


SECTIONS = ("flow", "flow_train", "siren", "siren_train")
PARTS = ("flow", "radiance", "both")


def _configs() -> dict[str, Config]:
    return {
        "tiny": Config(
            name="tiny",
            flow=FlowConfig(couplings=2, hidden=32, blocks=1, bins=16),
            flow_train=TrainConfig(iterations=400, batch=2048, lr=3e-3, lr_halvings=2),
            siren=SirenConfig(hidden=48, layers=3, bright_texels=16),
            siren_train=TrainConfig(iterations=400, batch=2048, lr=1e-3, lr_halvings=2),
            resolution=(128, 64),
            notes="for tests and the shipped test models; seconds on a CPU",
        ),
        "fast": Config(
            name="fast",
            # Chosen by measurement (docs/training.md). Step-budgeted: the same training on any
            # machine, whatever its load, about 5 minutes of CPU. The CPU budgets are only a safety
            # stop, far above what the steps cost (flow ~200 s idle, up to 4 times more on a
            # thrashed 2-core machine; SIREN ~50 s); a training they cut short says so (stderr,
            # `training.*.cut_short` in nenv.json).
            # The flow learns the clamped map relative to its 64 x 32 table (warp.py), bilinear on
            # the cells' corners (lower KL than the piecewise-constant table on all 12 maps tried),
            # from a lower learning rate than without the warp (the untrained flow is already the
            # table).
            flow=FlowConfig(couplings=2, hidden=64, blocks=2, bins=64, encoding="fourier", fourier_features=16,
                            bright_texels=16384, warp_width=64, warp_height=32, warp_kind="bilinear"),
            flow_train=TrainConfig(iterations=8000, batch=1024, lr=5e-4, lr_halvings=3, cpu_budget_s=3600.0),
            siren=SirenConfig(hidden=96, layers=4, bright_texels=256),
            siren_train=TrainConfig(iterations=1500, batch=4096, lr=1e-3, lr_halvings=3, cpu_budget_s=900.0),
            resolution=None,
            siren_resolution=(512, 256),
            notes="best quality found for about 5 minutes of a 2-core CPU per map (docs/training.md)",
        ),
        "paper": Config(
            name="paper",
            flow=FlowConfig(couplings=2, hidden=256, blocks=2, bins=256),
            flow_train=TrainConfig(iterations=15000, batch=100000, lr=5e-4, lr_halvings=2),
            siren=SirenConfig(hidden=512, layers=3, bright_texels=256),
            siren_train=TrainConfig(iterations=15000, batch=100000, lr=1e-4, lr_halvings=2),
            resolution=None,
            notes="the paper's recipe, for a GPU (docs/training.md)",
        ),
        "xl": Config(
            name="xl",
            flow=FlowConfig(couplings=4, hidden=512, blocks=4, bins=512),
            flow_train=TrainConfig(iterations=15000, batch=100000, lr=5e-4, lr_halvings=2),
            siren=SirenConfig(hidden=1024, layers=6, bright_texels=256),
            siren_train=TrainConfig(iterations=15000, batch=100000, lr=1e-4, lr_halvings=2),
            resolution=None,
            notes="twice the paper's layers, width and bins; for a GPU",
        ),
    }


CONFIG_NAMES = tuple(_configs().keys())


def get_config(name: str) -> Config:
    cfgs = _configs()
    if name not in cfgs:
        raise KeyError(f"unknown config {name!r}; choose one of {', '.join(cfgs)}")
    return copy.deepcopy(cfgs[name])


_TRUE = ("true", "1", "yes", "on")
_FALSE = ("false", "0", "no", "off")


def parse_bool(text: str) -> bool:
    t = text.strip().lower()
    if t in _TRUE:
        return True
    if t in _FALSE:
        return False
    raise ValueError(f"{text!r} is not a boolean (use true or false)")


def apply_override(cfg: Config, assignment: str) -> None:
    """Applies ``section.key=value`` (sections: flow, flow_train, siren, siren_train); a value that
    does not parse as the field's type is an error."""
    if "=" not in assignment or "." not in assignment.split("=", 1)[0]:
        raise ValueError(f"override {assignment!r} is not of the form section.key=value")
    lhs, value = assignment.split("=", 1)
    section, key = lhs.split(".", 1)
    if section not in SECTIONS:
        raise ValueError(f"override {assignment!r}: unknown section {section!r} (one of {', '.join(SECTIONS)})")
    obj = getattr(cfg, section)
    names = [f.name for f in fields(obj)]
    if key not in names:
        raise ValueError(f"override {assignment!r}: {section} has no field {key!r} (fields: {', '.join(names)})")
    cur = getattr(obj, key)
    try:
        if isinstance(cur, bool):
            val = parse_bool(value)
        elif isinstance(cur, int):
            val = int(value)
        elif isinstance(cur, float):
            val = float(value)
        else:
            val = value
    except ValueError as e:
        kind = {bool: "boolean", int: "integer", float: "number"}.get(type(cur), type(cur).__name__)
        raise ValueError(f"override {assignment!r}: {value!r} is not a {kind}") from e
    setattr(obj, key, val)


# The range each numeric field accepts, (low, high) inclusive: what the trainer can build and run
# in memory. A value outside is refused by ``--check`` with the field's name, before any work.
_BIG = 1 << 30
BOUNDS: dict[str, dict[str, tuple[float, float]]] = {
    "flow": {
        "couplings": (1, 64),
        "hidden": (1, 1 << 16),
        "blocks": (1, 64),
        "bins": (2, 1 << 16),
        "min_bin_width": (1e-9, 0.5),
        "min_bin_height": (1e-9, 0.5),
        "min_derivative": (1e-9, 1.0),
        "fourier_features": (0, 1024),
        "bright_texels": (0, 1 << 26),
        "warp_width": (0, 4096),
        "warp_height": (0, 4096),
    },
    "siren": {
        "hidden": (1, 1 << 16),
        "layers": (1, 64),
        "omega_0": (1e-6, 1e4),
        "bright_texels": (0, 1 << 26),
    },
    "train": {
        "iterations": (1, _BIG),
        "batch": (1, 1 << 26),
        "lr": (1e-12, 10.0),
        "lr_halvings": (0, 64),
        "time_budget_s": (0.0, 1e9),
        "cpu_budget_s": (0.0, 1e9),
        "clip_grad_norm": (0.0, 1e12),
        "seed": (0, (1 << 63) - 1),
    },
}
CHOICES = {("flow", "encoding"): ("linear", "fourier"), ("flow", "warp_kind"): ("constant", "bilinear"),
           ("siren", "space"): ("log", "linear")}


def validate(cfg: Config) -> None:
    """Every field of every section within its bounds (``BOUNDS``, ``CHOICES``); numbers finite."""
    import math

    for section in SECTIONS:
        obj = getattr(cfg, section)
        table = BOUNDS["train" if section.endswith("_train") else section]
        for f in fields(obj):
            v = getattr(obj, f.name)
            choices = CHOICES.get((section.removesuffix("_train"), f.name))
            if choices is not None and v not in choices:
                raise ValueError(f"{section}.{f.name} = {v!r}: must be one of {', '.join(choices)}")
            if f.name not in table or isinstance(v, bool):
                continue
            lo, hi = table[f.name]
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"{section}.{f.name} = {v}: must be a finite number")
            if not lo <= v <= hi:
                raise ValueError(f"{section}.{f.name} = {v}: must be in {lo:g}..={hi:g}")
    w, h = cfg.flow.warp_width, cfg.flow.warp_height
    if (w > 0) != (h > 0):
        raise ValueError(f"flow.warp_width = {w}, flow.warp_height = {h}: set both (a warp) or neither")


def parse_resolution(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        w, h = int(w), int(h)
    except ValueError as e:
        raise ValueError(f"bad resolution {text!r} (expected WxH, e.g. 256x128)") from e
    if w < 1 or h < 1:
        raise ValueError(f"bad resolution {text!r} (width and height must be positive)")
    return w, h


def resolve(name: str, overrides: list[str] = (), res: str | None = None) -> Config:
    """The named config with the overrides applied and the flow resolution from ``res`` (``WxH``)."""
    cfg = get_config(name)
    for s in overrides:
        apply_override(cfg, s)
    validate(cfg)
    if res:
        cfg.resolution = parse_resolution(res)
    return cfg
