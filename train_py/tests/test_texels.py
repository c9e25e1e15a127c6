"""The flow's bright-texel table (nenv_train/texels.py): the split, the table's density and
sampling, the mixture, the manifest, and what it buys a flow trained on a map with a sharp sun."""

import json

import numpy as np
import pytest
import torch

from nenv_train.configs import FlowConfig, TrainConfig
from nenv_train.data import PixelDistribution
from nenv_train.flow import Flow
from nenv_train.metrics import flow_metrics, torch_log_pdf
from nenv_train.texels import BrightTable, split_bright_weights
from nenv_train.train import train_flow


def _sun_weights(w=64, h=32, seed=0):
    rng = np.random.default_rng(seed)
    weights = rng.uniform(0.5, 1.5, (h, w))
    weights[h * 9 // 32, w * 40 // 64] = 5e4  # a one-texel sun with most of the weight
    weights[h * 20 // 32, 3:6] = 2e3  # a small lamp
    return weights


def test_the_split_keeps_the_map_and_clamps_at_the_k_plus_first_weight():
    weights = _sun_weights()
    clamped, index, excess = split_bright_weights(weights, 8)
    assert len(index) <= 8 and np.all(np.diff(index) > 0) and np.all(excess > 0)
    c = np.sort(weights.ravel())[::-1][8]
    assert clamped.max() == pytest.approx(c)
    back = clamped.ravel().copy()
    back[index] += excess
    np.testing.assert_allclose(back, weights.ravel(), rtol=1e-12)
    assert {9 * 64 + 40, 20 * 64 + 3, 20 * 64 + 4, 20 * 64 + 5} <= set(index.tolist())
    # nothing to split: k = 0, or a map of at most k texels
    for k, wts in ((0, weights), (4, np.ones((2, 2)))):
        c2, i2, e2 = split_bright_weights(wts, k)
        assert len(i2) == 0 and len(e2) == 0 and np.array_equal(c2, wts)


def test_the_table_is_a_distribution_on_its_texels():
    weights = _sun_weights()
    table, clamped = BrightTable.from_weights(weights, 8)
    total = weights.sum()
    assert table.mass == pytest.approx((weights.sum() - clamped.sum()) / total)
    assert 0.5 < table.mass < 1.0
    # density integrates to 1 (midpoint rule, 4x4 points per texel) and is 0 off the table
    n = 4
    u = (np.arange(64 * n) + 0.5) / (64 * n)
    v = (np.arange(32 * n) + 0.5) / (32 * n)
    vv, uu = np.meshgrid(v, u, indexing="ij")
    d = table.density(np.stack([uu.ravel(), vv.ravel()], 1))
    assert d.mean() == pytest.approx(1.0, abs=1e-12)
    assert np.count_nonzero(d) == len(table) * n * n
    # samples land on the table's texels in proportion to their probabilities
    pts = table.sample(200_000, torch.Generator().manual_seed(1)).numpy()
    assert np.all(table.density(pts) > 0)
    key = np.floor(pts[:, 1] * 32).astype(int) * 64 + np.floor(pts[:, 0] * 64).astype(int)
    counts = np.array([np.sum(key == i) for i in table.index])
    expect = table.prob * len(pts)
    assert np.sum((counts - expect) ** 2 / expect) < len(table) + 6 * np.sqrt(2 * len(table))
    # the manifest form round-trips; bad tables are refused
    again = BrightTable.from_manifest(json.loads(json.dumps(table.to_manifest())))
    assert np.array_equal(again.index, table.index) and again.mass == table.mass
    with pytest.raises(ValueError, match="ascending"):
        BrightTable((64, 32), [5, 3], [0.5, 0.5], 0.3)
    with pytest.raises(ValueError, match="mass"):
        BrightTable((64, 32), [3, 5], [0.5, 0.5], 1.0)
    assert len(BrightTable.from_manifest(None)) == 0
    # a map without energy has no table
    empty, same = BrightTable.from_weights(np.zeros((4, 8)), 3)
    assert len(empty) == 0 and empty.mass == 0.0 and np.array_equal(same, np.zeros((4, 8)))


def test_the_mixture_integrates_to_one():
    weights = _sun_weights()
    table, _ = BrightTable.from_weights(weights, 8)
    flow = Flow(FlowConfig(couplings=2, hidden=16, blocks=1, bins=8)).eval()
    lp = table.mix_log_pdf(torch_log_pdf(flow))
    n = 8
    u = (np.arange(64 * n) + 0.5) / (64 * n)
    v = (np.arange(32 * n) + 0.5) / (32 * n)
    vv, uu = np.meshgrid(v, u, indexing="ij")
    with torch.no_grad():
        p = np.exp(lp(np.stack([uu.ravel(), vv.ravel()], 1).astype(np.float32)))
    assert p.mean() == pytest.approx(1.0, abs=1e-6)


def test_a_table_takes_the_sun_off_the_flow():
    # A map with a one-texel sun (60% of the weight) and a small lamp: the same tiny training,
    # without and with the table. The flow smears the sun over many texels; the mixture does not.
    weights = _sun_weights(32, 16)
    cfg = FlowConfig(couplings=2, hidden=32, blocks=1, bins=16)
    tc = TrainConfig(iterations=100, batch=1024, lr=3e-3, lr_halvings=2)
    plain, _ = train_flow(PixelDistribution(weights), cfg, tc, progress=False)
    kl_plain = flow_metrics(plain, weights)["kl"]
    table, clamped = BrightTable.from_weights(weights, 16)
    mixed, _ = train_flow(PixelDistribution(clamped), cfg, tc, progress=False)
    mixed.bright_table = table
    m = flow_metrics(mixed, weights)
    assert m["kl"] < 0.25 * kl_plain, (m["kl"], kl_plain)
    assert abs(m["integral"] - 1.0) < 1e-3
