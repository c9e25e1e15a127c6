import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import blob_map, write_prepared

from nenv_train.configs import TrainConfig, apply_override, get_config
from nenv_train.data import PixelDistribution, PreparedError, load_prepared
from nenv_train.flow import Flow, FlowConfig
from nenv_train.metrics import flow_metrics, radiance_metrics
from nenv_train.siren import SirenConfig
from nenv_train.train import train_flow, train_siren

TINY_FLOW = FlowConfig(couplings=2, hidden=32, blocks=1, bins=16)
TINY_TRAIN = TrainConfig(iterations=150, batch=2048, lr=3e-3, lr_halvings=2)
KL_BOUND = 0.15


def test_training_lowers_kl_below_a_bound_the_untrained_flow_fails(blob_prepared):
    target = PixelDistribution(load_prepared(blob_prepared).weights)
    untrained = flow_metrics(Flow(TINY_FLOW).eval(), target)
    assert untrained["kl"] > KL_BOUND and untrained["kl_if"] > KL_BOUND
    flow, stats = train_flow(target, TINY_FLOW, TINY_TRAIN, progress=False)
    m = flow_metrics(flow, target)
    assert m["kl"] < KL_BOUND and m["kl_if"] < KL_BOUND, m
    assert m["chi2"] < untrained["chi2"]
    assert stats["skipped_steps"] == 0 and np.isfinite(stats["final_nll"])


def test_sampler_follows_exact_piecewise_constant_distribution():
    w = np.zeros((4, 8))
    w[1, 2] = 3.0
    w[3, 7] = 1.0
    d = PixelDistribution(w)
    uv = d.sample(200000, torch.Generator().manual_seed(0)).numpy()
    col = np.minimum((uv[:, 0] * 8).astype(int), 7)
    row = np.minimum((uv[:, 1] * 4).astype(int), 3)
    counts = np.zeros((4, 8))
    np.add.at(counts, (row, col), 1)
    assert counts[1, 2] / len(uv) == pytest.approx(0.75, abs=0.005)
    assert counts[3, 7] / len(uv) == pytest.approx(0.25, abs=0.005)
    assert counts.sum() == counts[1, 2] + counts[3, 7]
    # jittered uniformly inside the pixel
    inside = uv[(row == 1) & (col == 2)]
    assert inside[:, 0].min() < 2 / 8 + 0.01 and inside[:, 0].max() > 3 / 8 - 0.01


def _worst_maps():
    one = np.zeros((16, 32, 3), np.float32)
    one[5, 9] = 1.0
    huge = np.full((16, 32, 3), 1e-30, np.float32)
    huge[8, 16] = 1e30 / 3  # still finite in float32
    huge[2, 3] = 1.0
    zero = np.zeros((16, 32, 3), np.float32)
    return {"one_bright_pixel": one, "range_1e30": huge, "all_zero": zero}


@pytest.mark.parametrize("name", list(_worst_maps()))
def test_worst_maps_train_without_nan(tmp_path, name):
    rgb = _worst_maps()[name]
    prep = load_prepared(write_prepared(tmp_path, rgb))
    target = PixelDistribution(prep.weights)
    if name == "all_zero":
        assert np.allclose(target.probs, 1.0 / target.probs.size)
    tc = TrainConfig(iterations=60, batch=1024, lr=5e-3, lr_halvings=1)
    flow, stats = train_flow(target, FlowConfig(couplings=2, hidden=16, blocks=1, bins=8), tc, progress=False)
    assert np.isfinite(stats["final_nll"])
    m = flow_metrics(flow, target)
    assert all(np.isfinite(v) for v in m.values()), m
    if name == "all_zero":
        assert m["kl"] < 0.02  # stays near uniform
    else:
        untrained = Flow(FlowConfig(couplings=2, hidden=16, blocks=1, bins=8)).eval()
        assert m["kl_if"] < flow_metrics(untrained, target)["kl_if"]
    siren, cstats = train_siren(prep.rgb, SirenConfig(hidden=16, layers=2), tc, progress=False)
    assert np.isfinite(cstats["final_l1"])
    cm = radiance_metrics(siren, prep.rgb)
    assert all(np.isfinite(v) for v in cm.values()), cm
    for p in list(flow.parameters()) + list(siren.parameters()):
        assert torch.all(torch.isfinite(p))


def test_loader_rejects_bad_folders(tmp_path):
    with pytest.raises(PreparedError, match="prepared.json"):
        load_prepared(tmp_path / "missing")
    d = write_prepared(tmp_path / "nan", blob_map(8, 4))
    w = np.load(d / "weights.npy")
    w[0, 0] = np.nan
    np.save(d / "weights.npy", w)
    with pytest.raises(PreparedError, match="weights.npy"):
        load_prepared(d)
    d = write_prepared(tmp_path / "shape", blob_map(8, 4))
    np.save(d / "weights.npy", np.ones((3, 8)))
    with pytest.raises(PreparedError, match="does not match"):
        load_prepared(d)


def test_overrides():
    cfg = get_config("tiny")
    apply_override(cfg, "flow.bins=4")
    apply_override(cfg, "siren_train.lr=0.5")
    apply_override(cfg, "siren.space=linear")
    assert cfg.flow.bins == 4 and cfg.siren_train.lr == 0.5 and cfg.siren.space == "linear"
    with pytest.raises(ValueError):
        apply_override(cfg, "flow.nope=1")
    with pytest.raises(KeyError):
        get_config("huge")


def test_cli_writes_a_model_folder(tmp_path):
    prep = write_prepared(tmp_path / "prep", blob_map(16, 8), u_offset=0.25)
    out = tmp_path / "model"
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(
        [sys.executable, "-m", "nenv_train", "--prepared", str(prep), "--config", "tiny", "--out", str(out),
         "--quiet", "--set", "flow_train.iterations=20", "--set", "siren_train.iterations=20"],
        cwd=root, capture_output=True, text=True, env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["config"] == "tiny"
    m = json.loads((out / "nenv.json").read_text())
    assert m["format"] == "nenv-model" and m["format_version"] == 1
    assert m["training_resolution"] == [16, 8] and m["u_offset"] == 0.25
    assert m["training"]["flow"]["iterations"] == 20
    for k in ("kl", "chi2", "psnr_db"):
        assert np.isfinite(m["metrics"][k])
    for f in m["files"].values():
        assert (out / f).is_file()
    # a bad folder gives one error line and exit code 1
    r = subprocess.run([sys.executable, "-m", "nenv_train", "--prepared", str(tmp_path / "nope"), "--out", str(out)],
                       cwd=root, capture_output=True, text=True, env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 1 and r.stderr.startswith("error: ") and "prepared.json" in r.stderr
