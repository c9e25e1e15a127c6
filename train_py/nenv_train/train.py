"""Training loops for the flow F (maximum likelihood) and the SIREN C (L1).

No NaN can come out of training, for any map the loader accepts:
- the target is sampled in float64 from weights scaled by their maximum (a 1e30 range stays
  resolvable) and a map with no energy is replaced by the uniform distribution;
- every spline has bins no narrower or lower than the configured minimum and derivatives no smaller
  than the minimum derivative, so each log-derivative is bounded; the spline clamps its inputs,
  bin coordinate, discriminant and logarithm arguments;
- a step whose loss or gradient norm is not finite is skipped (counted in the statistics), the
  gradient norm is clipped, and Adam only ever sees finite, bounded gradients;
- the model that is returned is checked for finite parameters.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from tqdm import tqdm

from .configs import FlowConfig, SirenConfig, TrainConfig
from .data import PixelDistribution, pixel_centres
from .flow import Flow
from .siren import Siren


class TrainingError(RuntimeError):
    pass


def _progress(tc: TrainConfig, it: int, elapsed: float, cpu: float) -> tuple[float, str]:
    """(progress in [0, 1+), what drives it: "iterations", "time_budget_s" or "cpu_budget_s")."""
    p, by = it / max(tc.iterations, 1), "iterations"
    if tc.time_budget_s > 0 and elapsed / tc.time_budget_s > p:
        p, by = elapsed / tc.time_budget_s, "time_budget_s"
    if tc.cpu_budget_s > 0 and cpu / tc.cpu_budget_s > p:
        p, by = cpu / tc.cpu_budget_s, "cpu_budget_s"
    return p, by


def _lr_at(tc: TrainConfig, progress: float) -> float:
    k = min(int(progress * (tc.lr_halvings + 1)), tc.lr_halvings)
    return tc.lr * 0.5**k


def _step(model, opt, loss, tc: TrainConfig) -> bool:
    """Backward, clip and step; returns False (and skips the update) if anything is not finite."""
    opt.zero_grad(set_to_none=True)
    if not torch.isfinite(loss):
        return False
    loss.backward()
    clip = tc.clip_grad_norm if tc.clip_grad_norm > 0 else float("inf")
    norm = torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    if not torch.isfinite(norm):
        opt.zero_grad(set_to_none=True)
        return False
    opt.step()
    return True


def _check_finite(model, what: str) -> None:
    for name, p in model.state_dict().items():
        if torch.is_floating_point(p) and not torch.all(torch.isfinite(p)):
            raise TrainingError(f"{what}: parameter {name} is not finite after training")


def _optimize(model, tc: TrainConfig, desc: str, metric: str, batch_loss, progress: bool, log_every: int):
    """The training loop both networks share: Adam with the learning-rate schedule, clipped steps,
    non-finite steps skipped and counted, an EMA of the loss on the progress bar, an optional
    history. ``batch_loss()`` draws one batch and returns its loss. Returns (iterations, wall
    seconds, CPU seconds of this process, skipped steps, history, stop): ``stop`` is
    "iterations" when every step ran, else the budget that cut the run short ("time_budget_s"
    or "cpu_budget_s")."""
    opt = torch.optim.Adam(model.parameters(), lr=tc.lr)
    skipped = 0
    ema = None
    history = []
    t0 = time.perf_counter()
    c0 = time.process_time()
    bar = tqdm(range(tc.iterations), desc=desc, disable=not progress, dynamic_ncols=True)
    done = 0
    stop = "iterations"
    for it in bar:
        prog, by = _progress(tc, it, time.perf_counter() - t0, time.process_time() - c0)
        if prog >= 1.0:
            stop = by
            break
        lr = _lr_at(tc, prog)
        for g in opt.param_groups:
            g["lr"] = lr
        done = it + 1
        loss = batch_loss()
        if _step(model, opt, loss, tc):
            lv = float(loss.detach())
            ema = lv if ema is None else 0.95 * ema + 0.05 * lv
        else:
            skipped += 1
        if progress and it % 10 == 0 and ema is not None:
            bar.set_postfix({metric: f"{ema:.4f}", "lr": f"{lr:.1e}"})
        if log_every and (it + 1) % log_every == 0:
            history.append({"iteration": it + 1, "wall_s": time.perf_counter() - t0, metric: ema})
    return done, time.perf_counter() - t0, time.process_time() - c0, skipped, history, stop


def train_flow(target: PixelDistribution, cfg: FlowConfig, tc: TrainConfig, progress: bool = True, log_every: int = 0,
               warp=None):
    """Fits a flow to ``target``; with a ``warp`` (warp.py) the flow is fitted to the target's
    samples moved by the warp (the flow part of the sampler is then ``f(T(uv)) d(uv)``)."""
    torch.manual_seed(tc.seed)
    gen = torch.Generator().manual_seed(tc.seed + 1)
    flow = Flow(cfg)
    flow.warp = warp
    flow.train()

    def points(n):
        uv = target.sample(n, gen)
        return uv if warp is None else warp.forward(uv)[0]

    def batch_loss():
        return -flow.log_prob(points(tc.batch)).mean()

    # Float32 splines while training (faster); float64 again for evaluation and export.
    with flow.spline_precision(torch.float32):
        done, wall, cpu, skipped, history, stop = _optimize(flow, tc, "flow", "nll", batch_loss, progress, log_every)
    flow.eval()
    _check_finite(flow, "flow")
    final_nll = _eval_nll(flow, points, tc.batch)
    return flow, {
        "iterations": done,
        "planned_iterations": tc.iterations,
        "stopped_by": stop,
        "wall_s": wall,
        "cpu_s": cpu,
        "final_nll": final_nll,
        "skipped_steps": skipped,
        "history": history,
    }


@torch.no_grad()
def _eval_nll(flow, points, batch: int, total: int = 1 << 16) -> float:
    """Mean negative log-likelihood (eval mode) over fresh samples of the target (``points(n)``:
    the flow's input; with a warp, the NLL of the flow on the warped square)."""
    flow.eval()
    acc, n = 0.0, 0
    while n < total:
        m = min(batch, total - n)
        acc += float(-flow.log_prob(points(m)).double().sum())
        n += m
    return acc / n


@torch.no_grad()
def _eval_l1(siren, target_all, w: int, h: int, batch: int = 65536) -> float:
    """Mean L1 (training space) over every pixel centre."""
    uv = pixel_centres(w, h)
    acc = 0.0
    for i in range(0, uv.shape[0], batch):
        acc += float((siren.raw(uv[i : i + batch]) - target_all[i : i + batch]).abs().double().sum())
    return acc / (3 * uv.shape[0])


def train_siren(rgb: np.ndarray, cfg: SirenConfig, tc: TrainConfig, progress: bool = True, log_every: int = 0):
    """Fits a SIREN to ``rgb`` (float32 [H, W, 3]; the clamped map when bright texels are kept
    apart) by L1 in the config's space on uniformly drawn texel centres."""
    torch.manual_seed(tc.seed)
    gen = torch.Generator().manual_seed(tc.seed + 2)
    h, w = rgb.shape[:2]
    siren = Siren(cfg)
    flat = torch.from_numpy(np.ascontiguousarray(rgb.reshape(-1, 3), dtype=np.float32))
    target_all = siren.encode_target(flat)

    def batch_loss():
        idx = torch.randint(0, h * w, (tc.batch,), generator=gen)
        row = torch.div(idx, w, rounding_mode="floor")
        col = idx - row * w
        uv = torch.stack([(col.float() + 0.5) / w, (row.float() + 0.5) / h], dim=1)
        return (siren.raw(uv) - target_all[idx]).abs().mean()

    done, wall, cpu, skipped, history, stop = _optimize(siren, tc, "radiance", "l1", batch_loss, progress, log_every)
    siren.eval()
    _check_finite(siren, "radiance")
    return siren, {
        "iterations": done,
        "planned_iterations": tc.iterations,
        "stopped_by": stop,
        "wall_s": wall,
        "cpu_s": cpu,
        "final_l1": _eval_l1(siren, target_all, w, h),
        "l1_space": cfg.space,
        "skipped_steps": skipped,
        "history": history,
    }
