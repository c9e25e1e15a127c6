import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import blob_map, write_prepared

from nenv_train import pipeline
from nenv_train.configs import FlowConfig, SirenConfig, TrainConfig, apply_override, get_config, resolve
from nenv_train.data import PixelDistribution, PreparedError, load_prepared, resample_rgb, resample_weights
from nenv_train.flow import Flow
from nenv_train.metrics import distribution_metrics, flow_metrics, radiance_metrics
from nenv_train.siren import Radiance, split_bright_texels
from nenv_train.train import train_flow, train_siren

TINY_FLOW = FlowConfig(couplings=2, hidden=32, blocks=1, bins=16)
TINY_TRAIN = TrainConfig(iterations=150, batch=2048, lr=3e-3, lr_halvings=2)
KL_BOUND = 0.15
ROOT = Path(__file__).resolve().parents[1]


def test_training_lowers_kl_below_a_bound_the_untrained_flow_fails(blob_prepared):
    weights = load_prepared(blob_prepared).weights
    untrained = flow_metrics(Flow(TINY_FLOW).eval(), weights)
    assert untrained["kl"] > KL_BOUND and untrained["kl_if"] > KL_BOUND
    flow, stats = train_flow(PixelDistribution(weights), TINY_FLOW, TINY_TRAIN, progress=False)
    m = flow_metrics(flow, weights)
    assert m["kl"] < KL_BOUND and m["kl_if"] < KL_BOUND, m
    assert m["chi2"] < untrained["chi2"]
    assert abs(m["integral"] - 1.0) < 1e-3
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


def test_area_resampling_keeps_mass_and_means():
    rng = np.random.default_rng(0)
    w = rng.random((16, 32)) ** 4
    # an integer factor is a block sum
    r = resample_weights(w, 8, 4)
    assert np.allclose(r, w.reshape(4, 4, 8, 4).sum(axis=(1, 3)))
    # any factor keeps the total
    for size in ((13, 7), (32, 16), (5, 3), (1, 1)):
        assert resample_weights(w, *size).sum() == pytest.approx(w.sum(), rel=1e-12)
    # a constant map stays constant, whatever the factor; a bright texel keeps its energy share
    rgb = np.full((16, 32, 3), 2.5, np.float32)
    assert np.allclose(resample_rgb(rgb, 12, 5), 2.5, rtol=1e-6)
    rgb[3, 7] = 1000.0
    small = resample_rgb(rgb, 8, 4)
    sin_in = np.sin((np.arange(16) + 0.5) / 16 * np.pi)
    # each coarse texel covers the solid angle of its 4 x 4 fine texels: the energy is kept exactly
    omega_out = sin_in.reshape(4, 4).sum(1) * 4
    e_in = (rgb[..., 0] * sin_in[:, None]).sum()
    e_out = (small[..., 0] * omega_out[:, None]).sum()
    assert e_out == pytest.approx(e_in, rel=1e-6)


def test_bright_texels_split_keeps_the_map():
    rgb = blob_map(32, 16, peak=500.0) * np.random.default_rng(1).uniform(0.9, 1.1, (16, 32, 1)).astype(np.float32)
    rgb[2, 5] = [4e4, 3e4, 2e4]
    clamped, idx, residual = split_bright_texels(rgb, 10)
    assert len(idx) == 10 and np.all(np.diff(idx) > 0)
    # texels tied with the clamp are not split (nothing above it to store)
    assert len(split_bright_texels(blob_map(32, 16), 10)[1]) <= 10
    back = clamped.reshape(-1, 3).copy()
    back[idx] += residual
    assert np.allclose(back.reshape(rgb.shape), rgb, rtol=1e-5)
    assert 2 * 32 + 5 in idx.tolist()
    y = 0.2126 * clamped[..., 0] + 0.7152 * clamped[..., 1] + 0.0722 * clamped[..., 2]
    y0 = 0.2126 * rgb[..., 0] + 0.7152 * rgb[..., 1] + 0.0722 * rgb[..., 2]
    c = np.sort(y0.ravel())[-11]
    assert y.max() <= c * (1 + 1e-5)
    assert np.all(residual >= 0)
    # colour is kept: the clamped sun texel has the sun's chromaticity
    s = clamped[2, 5]
    assert np.allclose(s / s.sum(), rgb[2, 5] / rgb[2, 5].sum(), rtol=1e-5)
    # k = 0: nothing is split off
    c0, i0, r0 = split_bright_texels(rgb, 0)
    assert len(i0) == 0 and np.array_equal(c0, rgb)


def test_bright_texels_keep_the_sun_energy():
    rgb = blob_map(64, 32, peak=5.0)
    rgb[10, 20] = [3e4, 3e4, 3e4]  # a one-texel sun with most of the energy
    tc = TrainConfig(iterations=150, batch=2048, lr=1e-3)
    plain = Radiance(train_siren(rgb, SirenConfig(hidden=32, layers=2), tc, progress=False)[0]).eval()
    clamped, idx, res = split_bright_texels(rgb, 8)
    siren, _ = train_siren(clamped, SirenConfig(hidden=32, layers=2), tc, progress=False)
    kept = Radiance(siren, (64, 32), idx, res).eval()
    mp, mk = radiance_metrics(plain, rgb), radiance_metrics(kept, rgb)
    assert abs(mk["energy_ratio"] - 1.0) < 0.02, mk
    assert abs(mp["energy_ratio"] - 1.0) > 0.2, mp
    assert mk["rel_l1"] < 0.5 * mp["rel_l1"]


def test_distribution_metrics():
    p = np.array([[0.25, 0.25], [0.25, 0.25]])
    assert distribution_metrics(p, p) == {"kl": 0.0, "kl_if": 0.0, "chi2": 0.0}
    f = np.array([[0.5, 0.5], [0.0, 0.0]])
    m = distribution_metrics(f, p)
    assert m["kl"] == pytest.approx(np.log(2.0)) and m["chi2"] == pytest.approx(1 / 3)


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
    cfg = FlowConfig(couplings=2, hidden=16, blocks=1, bins=8)
    flow, stats = train_flow(target, cfg, tc, progress=False)
    assert np.isfinite(stats["final_nll"])
    m = flow_metrics(flow, prep.weights)
    assert all(np.isfinite(v) for v in m.values() if not isinstance(v, list)), m
    if name == "all_zero":
        assert m["kl"] < 0.02  # stays near uniform
    else:
        assert m["kl_if"] < flow_metrics(Flow(cfg).eval(), prep.weights)["kl_if"]
    clamped, idx, res = split_bright_texels(prep.rgb, 4)
    siren, cstats = train_siren(clamped, SirenConfig(hidden=16, layers=2), tc, progress=False)
    assert np.isfinite(cstats["final_l1"])
    cm = radiance_metrics(Radiance(siren, (32, 16), idx, res), prep.rgb)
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
    apply_override(cfg, "flow.batch_norm=false")
    apply_override(cfg, "flow.circular_u=True")
    assert cfg.flow.bins == 4 and cfg.siren_train.lr == 0.5 and cfg.siren.space == "linear"
    assert cfg.flow.batch_norm is False and cfg.flow.circular_u is True
    for bad in ("flow.nope=1", "flow.batch_norm=flase", "flow.bins=4.5", "flow_train.lr=fast", "nope.x=1", "flow.bins"):
        with pytest.raises(ValueError):
            apply_override(cfg, bad)
    with pytest.raises(KeyError):
        get_config("huge")
    assert resolve("fast", ["flow.hidden=8"], "64x32").resolution == (64, 32)


def _cli(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "nenv_train", *args], cwd=ROOT, capture_output=True, text=True,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=timeout)


QUICK = ["--config", "tiny", "--quiet", "--set", "flow_train.iterations=20", "--set", "siren_train.iterations=20"]


def test_cli_writes_a_model_folder(tmp_path):
    prep = write_prepared(tmp_path / "prep", blob_map(16, 8), u_offset=0.25)
    out = tmp_path / "model"
    r = _cli("--prepared", str(prep), "--out", str(out), "--res", "16x8", *QUICK)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["config"] == "tiny" and summary["parts"] == ["flow", "radiance"]
    m = json.loads((out / "nenv.json").read_text())
    assert m["format"] == "nenv-model" and m["format_version"] == 1 and m["parts"] == ["flow", "radiance"]
    assert m["training_resolution"] == [16, 8] and m["u_offset"] == 0.25
    assert m["training"]["flow"]["iterations"] == 20
    for k in ("kl", "kl_native", "chi2", "psnr_db", "integral", "energy_ratio"):
        assert np.isfinite(m["metrics"][k])
    for f in m["files"].values():
        assert (out / f).is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model", "prep"]  # no checkpoint, no debris
    # the metrics are reproduced from the exported graphs by tools/eval_model.py
    sys.path.insert(0, str(ROOT / "tools"))
    from eval_model import evaluate

    again = evaluate(out, prep)
    for k in ("kl", "kl_native", "chi2", "integral", "psnr_db", "energy_ratio"):
        assert again[k] == pytest.approx(m["metrics"][k], abs=1e-4), k
    # an existing result is replaced only with --force
    r = _cli("--prepared", str(prep), "--out", str(out), *QUICK)
    assert r.returncode == 1 and "--force" in r.stderr and r.stderr.count("\n") == 1
    # a flow alone, with a table of its 4 brightest texels (texels.py), which eval_model reads too
    cfg = resolve("tiny", ["flow_train.iterations=10", "flow.bright_texels=4"], "16x8")
    pipeline.run(prep, cfg, out, parts="flow", progress=False, force=True)
    m = json.loads((out / "nenv.json").read_text())
    assert m["parts"] == ["flow"] and sorted(m["files"]) == ["flow_pdf", "flow_sample"]
    t = m["flow"]["texels"]
    assert t["grid"] == [16, 8] and len(t["index"]) == 4 and m["training"]["flow"]["bright_texels"] == 4
    assert sum(t["prob"]) == pytest.approx(1.0) and 0 < t["mass"] < 1
    again = evaluate(out, prep)
    for k in ("kl", "kl_native", "integral"):
        assert again[k] == pytest.approx(m["metrics"][k], abs=1e-4), k
    assert sorted(p.name for p in out.iterdir()) == ["flow_pdf.onnx", "flow_sample.onnx", "nenv.json"]
    assert m["training_resolution"] == [16, 8] and m["training"]["flow"]["iterations"] == 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model", "prep"]
    # a bad folder gives one error line and exit code 1
    r = _cli("--prepared", str(tmp_path / "nope"), "--out", str(tmp_path / "m2"))
    assert r.returncode == 1 and r.stderr.startswith("error: ") and "prepared.json" in r.stderr
    assert not (tmp_path / "m2").exists()


def test_overrides_outside_their_bounds_are_refused_with_the_field_name():
    for bad, what in (("flow.hidden=-5", "flow.hidden = -5: must be in 1..="),
                      ("flow.couplings=1000000000", "flow.couplings = 1000000000: must be in 1..=64"),
                      ("siren.layers=0", "siren.layers = 0: must be in 1..="),
                      ("flow_train.lr=nan", "flow_train.lr = nan: must be a finite number"),
                      ("siren_train.batch=0", "siren_train.batch = 0: must be in 1..="),
                      ("flow.encoding=wavelet", "flow.encoding = 'wavelet': must be one of linear, fourier")):
        with pytest.raises(ValueError) as e:
            resolve("tiny", [bad])
        assert what in str(e.value), str(e.value)
    # every named config is within the bounds
    for name in ("tiny", "fast", "paper", "xl"):
        resolve(name)


def test_force_replaces_only_a_model_folder(tmp_path):
    maps = tmp_path / "maps"
    maps.mkdir()
    (maps / "a.hdr").write_bytes(b"user data")
    notes = tmp_path / "notes.txt"
    notes.write_text("mine")
    for out, what in ((maps, "is not a model folder"), (notes, "is not a folder")):
        with pytest.raises(pipeline.OutputExists) as e:
            pipeline.check_output(out, force=True)
        assert what in str(e.value)
    assert (maps / "a.hdr").read_bytes() == b"user data" and notes.read_text() == "mine"
    model = tmp_path / "model"
    model.mkdir()
    (model / "nenv.json").write_text("{}")
    pipeline.check_output(model, force=True)
    with pytest.raises(pipeline.OutputExists):
        pipeline.check_output(model, force=False)


def test_cli_check_validates_without_training():
    r = _cli("--check", "--config", "fast", "--set", "flow.bins=32", "--parts", "flow")
    assert r.returncode == 0, r.stderr
    c = json.loads(r.stdout)
    assert c["config"]["flow"]["bins"] == 32 and c["parts"] == "flow"
    for bad, what in ((["--config", "huge"], "unknown config"), (["--set", "flow.batch_norm=flase"], "boolean"),
                      (["--parts", "sky"], "parts"), (["--res", "12"], "resolution")):
        r = _cli("--check", *bad)
        assert r.returncode == 1 and r.stderr.startswith("error: ") and what in r.stderr, r.stderr
        assert r.stderr.count("\n") == 1


def test_a_failed_export_keeps_the_training_and_resume_finishes_it(tmp_path, monkeypatch):
    prep = write_prepared(tmp_path / "prep", blob_map(16, 8))
    out = tmp_path / "model"
    ckpt = tmp_path / "model.checkpoint.pt"
    cfg = resolve("tiny", ["flow_train.iterations=15", "siren_train.iterations=15"])

    def broken(*a, **k):
        raise RuntimeError("export broke")

    monkeypatch.setattr(pipeline, "export_graphs", broken)
    with pytest.raises(RuntimeError, match="export broke"):
        pipeline.run(prep, cfg, out, progress=False, checkpoint=ckpt)
    assert ckpt.is_file() and not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.checkpoint.pt", "prep"]  # nothing half-written
    # the CLI refuses to train over a checkpoint it would lose, and says how to resume
    r = _cli("--prepared", str(prep), "--out", str(out), *QUICK)
    assert r.returncode == 1 and "--resume" in r.stderr
    monkeypatch.undo()
    r = _cli("--prepared", str(prep), "--out", str(out), "--resume", str(ckpt), "--quiet")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "nenv.json").read_text())
    assert m["training"]["flow"]["iterations"] == 15 and m["parts"] == ["flow", "radiance"]
    # a checkpoint of another map is refused
    other = write_prepared(tmp_path / "other", blob_map(16, 8))
    meta = json.loads((other / "prepared.json").read_text())
    meta["source_sha256"] = "1" * 64
    (other / "prepared.json").write_text(json.dumps(meta))
    r = _cli("--prepared", str(other), "--out", str(tmp_path / "m3"), "--resume", str(ckpt), "--quiet")
    assert r.returncode == 1 and "another map" in r.stderr
    assert os.path.exists(ckpt)


def test_refinement_finds_a_peak_between_the_points():
    """A bump much narrower than a texel: texel means from 8 x 8 points misjudge its mass, the
    refined ones get the integral right."""
    from nenv_train import metrics

    w, h = 64, 32
    c, sig = np.array([0.3017, 0.4431]), 1.5e-3

    def log_pdf(uv):
        d2 = ((uv.astype(np.float64) - c) ** 2).sum(1)
        return np.log(0.5 + 0.5 * np.exp(-d2 / (2 * sig * sig)) / (2 * np.pi * sig * sig))

    weights = np.ones((h, w))
    m = metrics.flow_metrics_from(log_pdf, weights)
    assert abs(m["integral"] - 1.0) < 1e-3, m["integral"]
    s = metrics.points_per_texel(w)
    dens = metrics.density_on_points(log_pdf, w * s, h * s)
    assert abs(dens.mean() - 1.0) > 3e-3  # what the plain average says


def test_a_budget_that_cuts_a_training_short_says_so(tmp_path):
    prep = write_prepared(tmp_path / "prep", blob_map(16, 8))
    out = tmp_path / "model"
    # the step budget alone: every step runs, nothing is flagged
    r = _cli("--prepared", str(prep), "--out", str(out), "--res", "16x8", *QUICK)
    assert r.returncode == 0, r.stderr
    t = json.loads((out / "nenv.json").read_text())["training"]
    for part in ("flow", "radiance"):
        assert t[part]["stopped_by"] == "iterations" and t[part]["cut_short"] is False
        assert t[part]["iterations"] == t[part]["planned_iterations"] == 20
    assert "WARNING" not in r.stderr
    # a CPU budget far below what the steps cost stops the flow early: a warning and the field
    cut = ["--set", "flow_train.iterations=1000000", "--set", "flow_train.cpu_budget_s=0.2"]
    r = _cli("--prepared", str(prep), "--out", str(out), "--res", "16x8", *QUICK, *cut, "--force")
    assert r.returncode == 0, r.stderr
    t = json.loads((out / "nenv.json").read_text())["training"]
    assert t["flow"]["stopped_by"] == "cpu_budget_s" and t["flow"]["cut_short"] is True
    assert 0 < t["flow"]["iterations"] < t["flow"]["planned_iterations"] == 1000000
    assert t["radiance"]["cut_short"] is False
    assert "WARNING: the flow training" in r.stderr and "flow_train.cpu_budget_s" in r.stderr


def test_step_budgeted_recipes_have_no_wall_clock_stop():
    # A wall-clock budget makes the model depend on the machine's load; the safety stop of a
    # step-budgeted recipe is in CPU seconds and far above what its steps cost.
    for name in ("fast",):
        cfg = get_config(name)
        for tc in (cfg.flow_train, cfg.siren_train):
            assert tc.time_budget_s == 0, name
            assert tc.cpu_budget_s == 0 or tc.cpu_budget_s >= 0.05 * tc.iterations, name
