"""Neural models, radiance, error paths, and nenv.train / nenv.evaluate against the CLI."""

import json
import threading
import time

import nenv
import numpy as np
import pytest
from conftest import MODELS, ROOT, corrupt_hdr, unit_dirs

ANALYTIC = ROOT / "tests" / "fixtures" / "neural" / "analytic"
BAD_GOLDEN = ROOT / "tests" / "fixtures" / "neural" / "bad-golden"
TINY = MODELS / "noon_grass_1k-tiny"


@pytest.mark.parametrize("engine", ["native", "ort"])
def test_neural_samples_and_densities_are_those_of_the_cli(
    cli, tmp_path, grass, engine
):
    n, seed = 3000, 4
    model = ["--model", TINY, "--engine", engine]
    cli(
        "sample",
        grass,
        "--sampler",
        "neural",
        *model,
        "--n",
        n,
        "--seed",
        seed,
        "--out",
        tmp_path / "s.npy",
    )
    rows = np.load(tmp_path / "s.npy")
    with _no_warning():
        s = nenv.Sampler(nenv.EnvMap.load(grass), "neural", model=TINY, engine=engine)
    dirs, pdf = s.sample(nenv.sample_points(n, seed))
    assert np.array_equal(dirs, rows[:, :3]) and np.array_equal(pdf, rows[:, 3])
    d = unit_dirs(2000, 8)
    np.save(tmp_path / "d.npy", d)
    cli(
        "pdf",
        grass,
        "--sampler",
        "neural",
        *model,
        "--dirs",
        tmp_path / "d.npy",
        "--out",
        tmp_path / "p.npy",
    )
    assert np.array_equal(s.pdf(d), np.load(tmp_path / "p.npy"))
    # The flow inverts: the preimages map back to the directions.
    uv = s.invert(dirs[:200])
    again, _ = s.sample(uv)
    assert np.abs(again - dirs[:200]).max() < 1e-3
    # Without a map the model still samples.
    alone = nenv.Sampler(None, "neural", model=TINY, engine=engine)
    assert np.array_equal(alone.pdf(d), s.pdf(d))


class _no_warning:
    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("error", nenv.NenvWarning)

    def __exit__(self, *exc):
        self._w.__exit__(*exc)
        return False


def test_a_model_failing_its_golden_vectors_raises(grass):
    with pytest.raises(nenv.ModelError, match="golden flow_pdf.log_pdf_uv"):
        nenv.Sampler(None, "neural", model=BAD_GOLDEN, engine="ort")
    with pytest.raises(nenv.ArgumentError, match="needs model=DIR"):
        nenv.Sampler(nenv.EnvMap.load(grass), "neural")
    with pytest.raises(nenv.ArgumentError, match="model= is only for"):
        nenv.Sampler(nenv.EnvMap.load(grass), "pc", model=TINY)
    with pytest.raises(nenv.ArgumentError, match="unknown engine"):
        nenv.Sampler(None, "neural", model=TINY, engine="gpu")


def test_a_model_of_another_map_warns(small_map):
    with pytest.warns(nenv.NenvWarning, match="trained on another file"):
        nenv.Sampler(nenv.EnvMap.load(small_map), "neural", model=ANALYTIC)


def test_radiance_is_the_image_at_pixel_centres_and_follows_the_methods(grass):
    m = nenv.EnvMap.load(grass)
    px = m.pixels()
    h, w = m.height, m.width
    rows, cols = np.meshgrid(np.arange(0, h, 37), np.arange(0, w, 53), indexing="ij")
    u = (cols.ravel() + 0.5) / w
    v = (rows.ravel() + 0.5) / h
    phi, theta = 2 * np.pi * u, np.pi * v
    d = np.stack(
        [np.sin(phi) * np.sin(theta), np.cos(theta), -np.cos(phi) * np.sin(theta)],
        axis=1,
    ).astype(np.float32)
    want = px[rows.ravel(), cols.ravel()]
    for kind in ("nearest", "bilinear"):
        rgb = nenv.Radiance(m, kind).eval(d)
        assert rgb.dtype == np.float32 and rgb.shape == d.shape
        assert np.allclose(rgb, want, rtol=1e-4, atol=1e-6), kind
    sh4 = nenv.Radiance(m, "sh:4").eval(d)
    assert np.isfinite(sh4).all() and not np.array_equal(
        sh4, nenv.Radiance(m, "sh:8").eval(d)
    )
    assert np.array_equal(
        nenv.Radiance(m, "sh").eval(d), nenv.Radiance(m, "sh:32").eval(d)
    )
    sg = nenv.Radiance(m, "sg:8").eval(d)
    assert np.isfinite(sg).all() and (sg >= 0).all()
    neural = nenv.Radiance(None, "neural", model=TINY).eval(d)
    assert neural.shape == d.shape and np.isfinite(neural).all()
    assert np.array_equal(nenv.Radiance(None, "constant").eval(d), np.ones_like(d))
    with pytest.raises(nenv.ArgumentError, match="unknown radiance"):
        nenv.Radiance(m, "cubic")


def test_a_bad_map_raises_the_cli_message(cli, tmp_path, black_map):
    bad = corrupt_hdr(tmp_path / "bad.hdr")
    p = cli("info", bad, check=False)
    cli_line = p.stderr.strip().splitlines()[-1].removeprefix("error: ")
    with pytest.raises(nenv.FormatError) as e:
        nenv.EnvMap.load(bad)
    assert str(e.value) == cli_line and str(bad) in cli_line
    assert isinstance(e.value, ValueError) and isinstance(e.value, nenv.NenvError)
    with pytest.raises(nenv.FileError) as e:
        nenv.EnvMap.load(tmp_path / "missing.exr")
    assert isinstance(e.value, OSError) and "missing.exr: no such map file" in str(
        e.value
    )
    (tmp_path / "empty.hdr").write_bytes(b"")
    with pytest.raises(nenv.NenvError):
        nenv.EnvMap.load(tmp_path / "empty.hdr")


def test_invalid_pixels_raise_or_are_replaced_with_a_warning(tmp_path):
    px = np.ones((8, 16, 3), np.float32)
    px[2, 3, 1] = np.nan
    path = tmp_path / "nan.exr"
    _write_exr(path, px)
    with pytest.raises(nenv.FormatError, match="replace_invalid=True"):
        nenv.EnvMap.load(path)
    with pytest.warns(nenv.NenvWarning, match="nan.exr"):
        m = nenv.EnvMap.load(path, replace_invalid=True)
    assert m.invalid["nan"] == 1 and m.invalid["replaced"]
    assert m.pixels()[2, 3, 1] == 0


def _write_exr(path, px):
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    mi.Bitmap(px.astype(np.float32)).write(str(path))


def test_the_lock_is_released_while_sampling(grass):
    s = nenv.Sampler(nenv.EnvMap.load(grass), "pc")
    u = nenv.sample_points(1 << 20, 1)
    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(time.perf_counter())
            time.sleep(0.001)

    t = threading.Thread(target=tick)
    t.start()
    try:
        time.sleep(0.01)
        before = len(ticks)
        t0 = time.perf_counter()
        for _ in range(3):
            s.sample(u)
        spent = time.perf_counter() - t0
        during = len(ticks) - before
    finally:
        stop.set()
        t.join()
    # Another Python thread ran while the batches were sampled (it could not hold the lock).
    assert spent > 0.02 and during >= 5, (spent, during)


def test_train_runs_the_cli_trainer_and_checks_its_options(tmp_path, grass):
    with pytest.raises(nenv.NenvError, match="unknown config"):
        nenv.train(grass, tmp_path / "m", config="huge")
    with pytest.raises(nenv.ArgumentError, match="unexpected argument"):
        nenv.train(grass, tmp_path / "m", colour=True)
    out = nenv.train(
        grass,
        tmp_path / "m",
        config="tiny",
        parts="flow",
        res=(32, 16),
        quiet=True,
        set={"flow_train.iterations": 10},
    )
    manifest = json.loads((out / "nenv.json").read_text())
    assert manifest["source"]["sha256"]
    s = nenv.Sampler(nenv.EnvMap.load(grass), "neural", model=out)
    _, pdf = s.sample(nenv.sample_points(100))
    assert np.isfinite(pdf).all() and (pdf > 0).all()


@pytest.mark.parametrize("kind", ["constant", "bilinear"])
def test_a_warped_flow_has_the_trainers_density_in_rust(tmp_path, grass, kind):
    # A tiny training composed with a coarse warp (flow.warp_width x warp_height, of either
    # flow.warp_kind): the Rust sampler's density is the trainer's f(T(uv)) d(uv) (warp.py), the
    # flow graph run through onnxruntime at the warped point, in world directions per solid angle.
    import sys

    import onnxruntime as ort

    sys.path.insert(0, str(ROOT / "train_py"))
    from nenv_train.warp import WARPS, CoarseWarp

    out = nenv.train(grass, tmp_path / "w", config="tiny", parts="flow", res=(32, 16), quiet=True,
                     set={"flow_train.iterations": 60, "flow.warp_width": 8, "flow.warp_height": 4,
                          "flow.warp_kind": kind})
    m = json.loads((out / "nenv.json").read_text())
    warp = CoarseWarp.from_manifest(m["flow"]["warp"])
    assert warp.grid == (8, 4) and not m["flow"]["texels"]["index"]
    assert m["flow"]["warp"].get("kind", "constant") == kind and type(warp) is WARPS[kind]
    uv = np.random.default_rng(2).uniform(0.02, 0.98, (500, 2))
    import torch

    x, log_d = warp.forward(torch.from_numpy(uv))
    graph = ort.InferenceSession(str(out / m["files"]["flow_pdf"]), providers=["CPUExecutionProvider"])
    lf = graph.run(["log_pdf_uv"], {"uv": x.numpy()})[0].astype(np.float64)
    p_uv = np.exp(lf + log_d.numpy())
    phi = 2 * np.pi * ((uv[:, 0] - m["u_offset"]) % 1.0)
    theta = np.pi * uv[:, 1]
    d = np.stack([np.sin(phi) * np.sin(theta), np.cos(theta), -np.cos(phi) * np.sin(theta)], 1)
    want = p_uv / (2 * np.pi**2 * np.sin(theta))
    got = nenv.Sampler(None, "neural", model=out).pdf(d.astype(np.float32))
    np.testing.assert_allclose(got, want, rtol=2e-3)
    # ... and the warp is not the identity: the density differs from the flow graph's alone
    alone = np.exp(graph.run(["log_pdf_uv"], {"uv": uv.astype(np.float32)})[0]) / (2 * np.pi**2 * np.sin(theta))
    assert np.max(np.abs(got / alone - 1)) > 0.1


def test_evaluate_returns_the_rows_of_the_report(tmp_path, small_map):
    opts = {"methods": ["pc", "alias"], "recon_size": (32, 16), "speed_time_s": 0.02}
    r = nenv.evaluate(small_map, **opts)
    assert r.out is None
    assert [row["method"] for row in r.rows] == ["pc", "alias"]
    assert not r.failed()
    out = tmp_path / "report"
    kept = nenv.evaluate([small_map], out=out, **opts)
    on_disk = json.loads((out / "report.json").read_text())
    assert [x["method"] for x in on_disk["rows"]] == ["pc", "alias"]
    assert kept.out == out and (out / "index.html").is_file()
    with pytest.raises(nenv.NenvError, match="--force"):
        nenv.evaluate([small_map], out=out, **opts)
    with pytest.raises(nenv.NenvError, match="--spp 0"):
        nenv.evaluate([small_map], spp=0)
