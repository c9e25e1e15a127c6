"""Named training configurations. See docs/training.md for how `fast` was chosen and what each costs."""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field, fields

from .flow import FlowConfig
from .siren import SirenConfig


@dataclass
class TrainConfig:
    iterations: int = 1000
    batch: int = 8192
    lr: float = 1e-3
    # The learning rate halves `lr_halvings` times, evenly spread over training: at progress
    # k / (lr_halvings + 1), where progress is the larger of iterations done / iterations and,
    # with a time budget, seconds spent / time_budget_s.
    lr_halvings: int = 0
    # Stop after this many seconds even if `iterations` are not done (0: no budget). For searches.
    time_budget_s: float = 0.0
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
    resolution: tuple[int, int] = (256, 128)  # default --res of `nenv train`
    notes: str = ""
    extra: dict = field(default_factory=dict)


def _configs() -> dict[str, Config]:
    return {
        "tiny": Config(
            name="tiny",
            flow=FlowConfig(couplings=2, hidden=32, blocks=1, bins=16),
            flow_train=TrainConfig(iterations=400, batch=2048, lr=3e-3, lr_halvings=2),
            siren=SirenConfig(hidden=48, layers=3),
            siren_train=TrainConfig(iterations=400, batch=2048, lr=1e-3, lr_halvings=2),
            resolution=(128, 64),
            notes="for tests and the shipped test models; seconds on a CPU",
        ),
        "fast": Config(
            name="fast",
            # Chosen by measurement (docs/training.md): many small steps of a small flow beat fewer
            # large ones on this CPU. Time-budgeted so a map takes about 5 minutes however loaded
            # the machine is; `iterations` caps it on a faster one. The manifest records both.
            flow=FlowConfig(couplings=2, hidden=64, blocks=2, bins=64),
            flow_train=TrainConfig(iterations=20000, batch=1024, lr=2e-3, lr_halvings=3, time_budget_s=200.0),
            siren=SirenConfig(hidden=96, layers=4),
            siren_train=TrainConfig(iterations=20000, batch=4096, lr=1e-3, lr_halvings=3, time_budget_s=75.0),
            resolution=(256, 128),
            notes="best quality found for about 5 minutes of a 2-core CPU per map (docs/training.md)",
        ),
        "paper": Config(
            name="paper",
            flow=FlowConfig(couplings=2, hidden=256, blocks=2, bins=256),
            flow_train=TrainConfig(iterations=15000, batch=100000, lr=5e-4, lr_halvings=2),
            siren=SirenConfig(hidden=512, layers=3),
            siren_train=TrainConfig(iterations=15000, batch=100000, lr=1e-4, lr_halvings=2),
            resolution=(1024, 512),
            notes="the paper's recipe: a GPU recipe (24-32 s per flow step at batch 100k on this CPU, 1 thread)",
        ),
        "xl": Config(
            name="xl",
            flow=FlowConfig(couplings=4, hidden=512, blocks=4, bins=512),
            flow_train=TrainConfig(iterations=15000, batch=100000, lr=5e-4, lr_halvings=2),
            siren=SirenConfig(hidden=1024, layers=6),
            siren_train=TrainConfig(iterations=15000, batch=100000, lr=1e-4, lr_halvings=2),
            resolution=(1024, 512),
            notes="twice the paper's layers, width and bins; GPU only",
        ),
    }


CONFIG_NAMES = tuple(_configs().keys())


def get_config(name: str) -> Config:
    cfgs = _configs()
    if name not in cfgs:
        raise KeyError(f"unknown config {name!r}; choose one of {', '.join(cfgs)}")
    return copy.deepcopy(cfgs[name])


def apply_override(cfg: Config, assignment: str) -> None:
    """Applies ``section.key=value`` (sections: flow, flow_train, siren, siren_train)."""
    if "=" not in assignment or "." not in assignment.split("=", 1)[0]:
        raise ValueError(f"override {assignment!r} is not of the form section.key=value")
    lhs, value = assignment.split("=", 1)
    section, key = lhs.split(".", 1)
    if section not in ("flow", "flow_train", "siren", "siren_train"):
        raise ValueError(f"override {assignment!r}: unknown section {section!r}")
    obj = getattr(cfg, section)
    types = {f.name: f.type for f in fields(obj)}
    if key not in types:
        raise ValueError(f"override {assignment!r}: {section} has no field {key!r}")
    cur = getattr(obj, key)
    if isinstance(cur, bool):
        val = value.lower() in ("1", "true", "yes")
    elif isinstance(cur, int):
        val = int(value)
    elif isinstance(cur, float):
        val = float(value)
    else:
        val = value
    setattr(obj, key, val)
