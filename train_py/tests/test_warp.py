"""The flow's coarse warp (nenv_train/warp.py): the warp and its inverse, its density, the
composed density, the manifest, and what it buys a flow trained on a map with a sharp horizon."""

import json

import numpy as np
import pytest
import torch

from nenv_train.configs import FlowConfig, TrainConfig, get_config, validate
from nenv_train.data import PixelDistribution
from nenv_train.flow import Flow
from nenv_train.metrics import flow_metrics, torch_log_pdf
from nenv_train.train import train_flow
from nenv_train.warp import CELL_FLOOR, BilinearWarp, CoarseWarp


def _horizon_weights(w=64, h=32, seed=0):
    """A bright sky above a dark ground, a glow at the horizon, texel noise."""
    rng = np.random.default_rng(seed)
    v = (np.arange(h) + 0.5) / h
    sky = np.where(v < 0.5, 1.0 + 30.0 * np.exp(-((0.5 - v) / 0.05)), 0.01)[:, None]
    return sky * rng.uniform(0.5, 1.5, (h, w)) * np.sin(np.pi * v)[:, None]


def _grid(n_u, n_v):
    u = (np.arange(n_u) + 0.5) / n_u
    v = (np.arange(n_v) + 0.5) / n_v
    vv, uu = np.meshgrid(v, u, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], 1)


@pytest.mark.parametrize("kind", [CoarseWarp, BilinearWarp])
def test_the_warp_is_invertible_keeps_the_edges_and_its_density_is_a_distribution(kind):
    warp = kind.from_weights(_horizon_weights(), 8, 4)
    assert warp.grid == (8, 4)
    # random points (off the cell edges, where rounding may pick either side), then the edges
    pts = np.random.default_rng(3).uniform(0, 1, (2000, 2))
    uv = torch.from_numpy(np.concatenate([pts, [[0, 0], [1, 1], [0, 0.3], [1, 0.3]]]))
    x, log_d = warp.forward(uv)
    back, log_d2 = warp.inverse(x.double())
    # x is float32 (the flow's input): the round trip is exact to its rounding, magnified by the
    # dark ground's cells (2e-3 of the weight: a float32 step of x is 1e-5 of v there)
    np.testing.assert_allclose(back.numpy(), uv.numpy(), atol=5e-5)
    # (the constant table's density is the same in the whole cell; the bilinear one moves with
    # the point, by at most its slope times that rounding)
    np.testing.assert_allclose(log_d2.numpy(), log_d.numpy(), atol=1e-9 if kind is CoarseWarp else 1e-3)
    # corners stay, and the seam: u = 0 and u = 1 go to x_u = 0 and 1 on every row
    assert x[-4].tolist() == [0.0, 0.0] and x[-3].tolist() == [1.0, 1.0]
    assert float(x[-2, 0]) == 0.0 and float(x[-1, 0]) == 1.0
    # the table's density integrates to 1 (the midpoint rule is exact for a constant and for a
    # bilinear density in each cell) and is the Jacobian of the warp (central differences inside
    # a cell; x is float32)
    d = np.exp(warp.forward(torch.from_numpy(_grid(160, 80)))[1].numpy())
    assert d.mean() == pytest.approx(1.0, abs=1e-12)
    e = 1e-3
    for p in torch.tensor([[0.31, 0.62]], dtype=torch.float64), torch.tensor([[0.07, 0.45]], dtype=torch.float64):
        du, dv = torch.tensor([[e, 0.0]], dtype=torch.float64), torch.tensor([[0.0, e]], dtype=torch.float64)
        jac_u = (warp.forward(p + du)[0].double() - warp.forward(p - du)[0].double()) / (2 * e)
        jac_v = (warp.forward(p + dv)[0].double() - warp.forward(p - dv)[0].double()) / (2 * e)
        jac = float(jac_u[0, 0] * jac_v[0, 1] - jac_u[0, 1] * jac_v[0, 0])
        assert jac == pytest.approx(float(torch.exp(warp.forward(p)[1][0])), rel=1e-2)


def test_cells_are_floored_the_manifest_round_trips_and_bad_tables_are_refused():
    w = _horizon_weights()
    w[20:, :] = 0.0  # a black ground
    warp = CoarseWarp.from_weights(w, 8, 4)
    assert warp.prob.min() >= CELL_FLOOR / 32 * 0.999
    again = CoarseWarp.from_manifest(json.loads(json.dumps(warp.to_manifest())))
    assert again.grid == warp.grid and np.array_equal(again.prob, warp.prob)
    assert CoarseWarp.from_manifest(None) is None
    # at most the grid's own cells; a map without energy gives the uniform table
    assert CoarseWarp.from_weights(w, 128, 64).grid == (64, 32)
    flat = CoarseWarp.from_weights(np.zeros((4, 8)), 4, 2)
    np.testing.assert_allclose(flat.prob, 1 / 8)
    with pytest.raises(ValueError, match="> 0"):
        CoarseWarp((2, 1), [1.0, 0.0])
    # the config's fields are checked like the others
    cfg = get_config("tiny")
    cfg.flow.warp_width = -1
    with pytest.raises(ValueError, match="warp_width"):
        validate(cfg)
    cfg.flow.warp_width = 64  # a width without a height is refused, not ignored
    with pytest.raises(ValueError, match="set both"):
        validate(cfg)
    cfg.flow.warp_height = 32
    validate(cfg)


@pytest.mark.parametrize("kind", [CoarseWarp, BilinearWarp])
def test_the_composed_density_integrates_to_one_and_an_untrained_flow_is_the_table(kind):
    weights = _horizon_weights()
    warp = kind.from_weights(weights, 8, 4)
    flow = Flow(FlowConfig(couplings=2, hidden=16, blocks=1, bins=8)).eval()
    flow.warp = warp
    with torch.no_grad():
        lp = warp.wrap_log_pdf(torch_log_pdf(flow))
        p = np.exp(lp(_grid(64 * 4, 32 * 4).astype(np.float32)))
    assert p.mean() == pytest.approx(1.0, abs=1e-6)
    # the untrained flow is the identity: the density is the table's (piecewise constant: the
    # cells' probabilities; bilinear: its own density)
    if kind is CoarseWarp:
        want = np.kron(warp.prob.reshape(4, 8) * 32, np.ones((32, 32))).ravel()
    else:
        want = np.exp(warp.forward(torch.from_numpy(_grid(64 * 4, 32 * 4)))[1].numpy())
    np.testing.assert_allclose(p, want, rtol=1e-5)


def test_a_warp_takes_the_horizon_off_the_flow():
    # The same tiny training without and with the warp, on a map whose weight falls by three
    # orders of magnitude at the horizon: the warp's table holds the step the flow smears.
    weights = _horizon_weights(64, 32)
    cfg = FlowConfig(couplings=2, hidden=16, blocks=1, bins=8)
    tc = TrainConfig(iterations=150, batch=1024, lr=3e-3, lr_halvings=2)
    plain, _ = train_flow(PixelDistribution(weights), cfg, tc, progress=False)
    kl_plain = flow_metrics(plain, weights)["kl"]
    warped, stats = train_flow(PixelDistribution(weights), cfg, tc, progress=False,
                               warp=CoarseWarp.from_weights(weights, 16, 8))
    m = flow_metrics(warped, weights)
    assert m["kl"] < 0.5 * kl_plain, (m["kl"], kl_plain)
    assert abs(m["integral"] - 1.0) < 1e-3 and np.isfinite(stats["final_nll"])


def test_the_bilinear_warp_is_continuous_round_trips_its_manifest_and_is_checked():
    warp = BilinearWarp.from_weights(_horizon_weights(), 16, 8)
    # continuous across the seam in u and across every cell edge (the table's steps are gone)
    v = torch.linspace(0.01, 0.99, 7, dtype=torch.float64)
    lo = torch.stack([torch.zeros_like(v), v], 1)
    hi = torch.stack([torch.ones_like(v), v], 1)
    assert torch.allclose(warp.forward(lo)[1], warp.forward(hi)[1], rtol=1e-12)
    e = 1e-9
    edges = [[c / 16, 0.3] for c in range(1, 16)] + [[0.55, r / 8] for r in range(1, 8)]
    edges = torch.tensor(edges, dtype=torch.float64)
    step = torch.tensor([[e, 0.0]] * 15 + [[0.0, e]] * 7, dtype=torch.float64)
    np.testing.assert_allclose(warp.forward(edges - step)[1].numpy(), warp.forward(edges + step)[1].numpy(), atol=1e-5)
    # the constant table of the same cells has steps there
    table = CoarseWarp.from_weights(_horizon_weights(), 16, 8)
    assert np.abs(table.forward(edges - step)[1].numpy() - table.forward(edges + step)[1].numpy()).max() > 0.1
    # the manifest keeps the kind; an unknown kind is refused, in a manifest and in a config
    again = CoarseWarp.from_manifest(json.loads(json.dumps(warp.to_manifest())))
    assert isinstance(again, BilinearWarp) and again.grid == warp.grid and np.array_equal(again.prob, warp.prob)
    assert warp.to_manifest()["kind"] == "bilinear" and "kind" not in table.to_manifest()
    with pytest.raises(ValueError, match="kind"):
        CoarseWarp.from_manifest({"kind": "bicubic", "grid": [1, 1], "prob": [1.0]})
    cfg = get_config("tiny")
    cfg.flow.warp_kind = "bicubic"
    with pytest.raises(ValueError, match="warp_kind"):
        validate(cfg)
