"""The Python API against the command line's numbers, and the tables' contract."""

import math

import nenv
import numpy as np
import pytest
from conftest import unit_dirs, write_hdr


def test_a_map_loads_with_the_numbers_of_nenv_info(cli_json, grass, small_map):
    for path in (grass, small_map):
        m = nenv.EnvMap.load(path)
        info = cli_json("info", path, "--json")
        assert (m.width, m.height) == (info["width"], info["height"])
        assert m.energy == info["energy"]
        s = m.summary()
        for key in ("min", "max", "mean", "weight_sum", "invalid"):
            got = s[key]
            want = info[key]
            if isinstance(want, list):
                assert list(got) == pytest.approx(want, rel=1e-6), key
            else:
                assert got == want, key
        b, want = m.brightest, info["brightest"]
        assert (b["row"], b["col"]) == (want["row"], want["col"])
        assert s["map"] == str(path)
        assert m.pixels().shape == (m.height, m.width, 3)


@pytest.mark.parametrize("kind", ["pc", "alias", "hier", "sh", "uniform"])
def test_samples_and_densities_are_those_of_the_cli(cli, tmp_path, small_map, kind):
    n, seed = 5000, 7
    args = ["--sampler", kind]
    out = tmp_path / "s.npy"
    cli("sample", small_map, *args, "--n", n, "--seed", seed, "--out", out)
    rows = np.load(out)
    s = nenv.Sampler(nenv.EnvMap.load(small_map), kind)
    dirs, pdf = s.sample(nenv.sample_points(n, seed))
    assert dirs.dtype == np.float32 and dirs.shape == (n, 3) and pdf.shape == (n,)
    assert np.array_equal(dirs, rows[:, :3]) and np.array_equal(pdf, rows[:, 3])

    d = unit_dirs(3000, seed=3)
    d[0] = [0, 0, 0]
    d[1] = [0, 1, 0]
    d[2] = [2.0, 0.5, -1.0]  # not unit length
    np.save(tmp_path / "d.npy", d)
    cli(
        "pdf",
        small_map,
        *args,
        "--dirs",
        tmp_path / "d.npy",
        "--out",
        tmp_path / "p.npy",
    )
    assert np.array_equal(s.pdf(d), np.load(tmp_path / "p.npy"))
    assert s.pdf(d)[0] == 0.0


def test_sizes_of_the_baselines_are_chosen_with_a_colon(small_map):
    m = nenv.EnvMap.load(small_map)
    u = nenv.sample_points(500, 1)
    a = nenv.Sampler(m, "sh:2").sample(u)[1]
    b = nenv.Sampler(m, "sh:4").sample(u)[1]
    assert not np.array_equal(a, b)
    assert np.array_equal(
        nenv.Sampler(m, "sh").sample(u)[1], nenv.Sampler(m, "sh:32").sample(u)[1]
    )
    for bad in ("pc:3", "sh:0", "sh:x", "sobol"):
        with pytest.raises(nenv.ArgumentError):
            nenv.Sampler(m, bad)


def test_threads_and_batches_do_not_change_the_bits(grass):
    s = nenv.Sampler(nenv.EnvMap.load(grass), "pc")
    u = nenv.sample_points(200_000, 5)
    try:
        nenv.set_threads(1)
        assert nenv.get_threads() == 1
        d1, p1 = s.sample(u)
        q1 = s.pdf(d1)
        nenv.set_threads(0)
        d0, p0 = s.sample(u)
        dh, ph = s.sample(u[:1000])
    finally:
        nenv.set_threads(0)
    assert np.array_equal(d1, d0) and np.array_equal(p1, p0) and np.array_equal(q1, p1)
    assert np.array_equal(dh, d0[:1000]) and np.array_equal(ph, p0[:1000])


def test_inputs_of_other_dtypes_and_layouts_are_converted(small_map):
    s = nenv.Sampler(nenv.EnvMap.load(small_map), "alias")
    u = nenv.sample_points(300, 2)
    d, p = s.sample(u)
    assert np.array_equal(s.sample(u.astype(np.float64))[0], d)
    assert np.array_equal(s.sample(u.tolist())[1], p)
    wide = np.zeros((300, 4), np.float32)
    wide[:, 1:4] = d
    strided = wide[:, 1:4]
    assert not strided.flags.c_contiguous
    assert np.array_equal(s.pdf(strided), p)
    fortran = np.asfortranarray(d)
    assert np.array_equal(s.pdf(fortran), p)
    ro = d.copy()
    ro.flags.writeable = False
    assert np.array_equal(s.pdf(ro), p)
    assert s.pdf(np.zeros((0, 3), np.float32)).shape == (0,)


@pytest.mark.parametrize(
    ("call", "arg", "shape"),
    [
        ("sample", np.zeros((4, 3), np.float32), "[N, 2]"),
        ("sample", np.zeros(8, np.float32), "[N, 2]"),
        ("pdf", np.zeros((4, 2), np.float32), "[N, 3]"),
        ("pdf", np.zeros((2, 4, 3), np.float32), "[N, 3]"),
    ],
)
def test_wrong_shapes_are_a_value_error_naming_the_shape(small_map, call, arg, shape):
    s = nenv.Sampler(nenv.EnvMap.load(small_map), "pc")
    with pytest.raises(ValueError, match=shape.replace("[", r"\[").replace("]", r"\]")):
        getattr(s, call)(arg)
    with pytest.raises(nenv.ArgumentError):
        s.pdf([["a", "b", "c"]])


def test_invert_maps_samples_back_and_marks_what_has_no_preimage(small_map):
    m = nenv.EnvMap.load(small_map)
    u = nenv.sample_points(2000, 9)
    for kind in ("pc", "hier"):
        s = nenv.Sampler(m, kind)
        assert s.is_invertible
        d, _ = s.sample(u)
        back = s.invert(d)
        assert back.shape == (2000, 2) and back.dtype == np.float32
        assert np.abs(back - u).max() < 1e-5
        nan = s.invert(np.zeros((2, 3), np.float32))
        assert np.isnan(nan).all()
    a = nenv.Sampler(m, "alias")
    assert not a.is_invertible
    with pytest.raises(NotImplementedError, match="alias does not support invert"):
        a.invert(np.zeros((1, 3), np.float32))


def lookup_density(t, dirs):
    """pdf_omega from the tables' density, as the docstring of `tables()` states it."""
    x, y, z = dirs[:, 0].astype(np.float64), dirs[:, 1], dirs[:, 2]
    u = np.mod(np.arctan2(x, -z), 2 * np.pi) / (2 * np.pi)
    theta = np.arctan2(np.hypot(x, z), y)
    v = theta / np.pi
    h, w = t["height"], t["width"]
    row = np.clip((v * h).astype(int), 0, h - 1)
    col = np.clip((u * w).astype(int), 0, w - 1)
    return t["density"][row, col] / np.maximum(np.sin(theta), t["sin_theta_min"])


def alias_pick(q, alias, x):
    n = len(q)
    y = x * n
    i = np.minimum(y.astype(int), n - 1)
    f = y - i
    own = (f < q[i]) | (q[i] >= 1)
    return np.where(own, i, alias[i])


@pytest.mark.parametrize("compensation", ["off", "mean"])
def test_tables_give_the_samplers_density_and_choices(grass, compensation):
    m = nenv.EnvMap.load(grass)
    dirs = unit_dirs(20000, seed=4)
    for kind in ("pc", "alias"):
        s = nenv.Sampler(m, kind, compensation=compensation)
        t = s.tables()
        assert t["kind"] == kind and not t["fallback"]
        h, w = t["height"], t["width"]
        assert (h, w) == (m.height, m.width)
        assert t["density"].dtype == np.float32 and t["density"].shape == (h, w)
        # Away from pixel edges and poles the documented lookup is the sampler's pdf.
        p = s.pdf(dirs)
        look = lookup_density(t, dirs)
        assert np.allclose(look, p, rtol=2e-5, atol=0)
        # The density integrates to 1 over the sphere (pixels' solid angles).
        v0, v1 = np.arange(h) / h, np.arange(1, h + 1) / h
        ring = 2 * np.pi * (np.cos(np.pi * v0) - np.cos(np.pi * v1)) / w
        sin_c = np.sin(np.pi * (np.arange(h) + 0.5) / h)
        integral = (t["density"] / sin_c[:, None] * ring[:, None]).sum()
        assert abs(integral - 1) < 2e-3
        u = nenv.sample_points(5000, 11)
        sd, _ = s.sample(u)
        th = np.arctan2(np.hypot(sd[:, 0], sd[:, 2]), sd[:, 1])
        rows = np.clip((th / np.pi * h).astype(int), 0, h - 1)
        if kind == "pc":
            mc, cc = t["marginal_cdf"], t["conditional_cdf"]
            assert mc.dtype == np.float64 and mc.shape == (h + 1,)
            assert cc.shape == (h, w + 1) and np.all(np.diff(cc, axis=1) >= 0)
            assert mc[0] == 0 and mc[-1] == 1 and np.allclose(cc[:, -1], 1)
            want = np.searchsorted(mc, u[:, 1].astype(np.float64), side="right") - 1
        else:
            assert t["row_q"].dtype == np.float32 and t["row_alias"].dtype == np.uint32
            assert t["col_q"].shape == (h, w) and t["col_alias"].shape == (h, w)
            want = alias_pick(t["row_q"], t["row_alias"], u[:, 1].astype(np.float64))
        # The row each sample lands in is the table's choice (but for points on a row's edge).
        assert np.mean(rows == np.clip(want, 0, h - 1)) > 0.999


def test_hier_and_the_methods_without_tables_raise(small_map):
    m = nenv.EnvMap.load(small_map)
    for kind in ("hier", "uniform", "sh"):
        with pytest.raises(NotImplementedError, match="pc, alias"):
            nenv.Sampler(m, kind).tables()


def test_compensation_samples_the_map_above_the_level(small_map):
    m = nenv.EnvMap.load(small_map)
    off = nenv.Sampler(m, "pc")
    assert off.compensation_level is None and not off.compensated
    mean = nenv.Sampler(m, "pc", compensation="mean")
    assert mean.compensated and mean.compensation_level > 0
    level = nenv.Sampler(m, "pc", compensation=mean.compensation_level)
    d = unit_dirs(4000, 1)
    assert level.compensation_level == float(np.float32(mean.compensation_level))
    assert np.allclose(level.pdf(d), mean.pdf(d), rtol=1e-5, atol=0)
    # Below the level the compensated density is zero; the full one is not.
    assert (mean.pdf(d) == 0).any() and (off.pdf(d) > 0).all()
    t = mean.tables()
    assert (t["density"] == 0).any()
    # A level above the brightest pixel: nothing left, the full distribution is used.
    high = nenv.Sampler(m, "alias", compensation=1e9)
    assert not high.compensated and high.compensation_level == 1e9
    assert np.array_equal(high.pdf(d), nenv.Sampler(m, "alias").pdf(d))
    for bad in ("median", -1.0, float("nan")):
        with pytest.raises(nenv.ArgumentError, match="compensation"):
            nenv.Sampler(m, "pc", compensation=bad)
    with pytest.raises(nenv.ArgumentError, match="built from the map's pixels"):
        nenv.Sampler(m, "uniform", compensation="mean")


def test_auto_compensation_is_the_renderers_rule(small_map, tmp_path):
    m = nenv.EnvMap.load(small_map)
    auto = nenv.Sampler(m, "pc", compensation="auto")
    mean = nenv.Sampler(m, "pc", compensation="mean")
    assert auto.compensated and auto.compensation_level == mean.compensation_level
    # A flat sky with a little pixel noise is near-uniform: off.
    rng = np.random.default_rng(3)
    flat = 1.0 + 0.02 * rng.standard_normal((32, 64))
    path = write_hdr(tmp_path / "flat.hdr", np.stack([flat] * 3, axis=2))
    f = nenv.EnvMap.load(path)
    off = nenv.Sampler(f, "alias", compensation="auto")
    assert off.compensation_level is None and not off.compensated
    d = unit_dirs(1000, 2)
    assert np.array_equal(off.pdf(d), nenv.Sampler(f, "alias").pdf(d))
    # Samplers not built from pixels accept it and stay off.
    assert nenv.Sampler(m, "uniform", compensation="auto").compensation_level is None


def test_a_map_without_energy_samples_uniformly_and_says_so(black_map):
    m = nenv.EnvMap.load(black_map)
    with pytest.warns(nenv.NenvWarning, match="no energy"):
        s = nenv.Sampler(m, "alias")
    assert s.is_fallback
    t = s.tables()
    assert t["fallback"] and "density" not in t
    _, pdf = s.sample(nenv.sample_points(10))
    assert np.allclose(pdf, 1 / (4 * math.pi))


def test_results_can_be_written_into_the_callers_arrays(small_map):
    s = nenv.Sampler(nenv.EnvMap.load(small_map), "pc")
    u = nenv.sample_points(400, 3)
    d, p = s.sample(u)
    dirs, pdf = np.empty((400, 3), np.float32), np.empty(400, np.float32)
    got = s.sample(u, out=(dirs, pdf))
    assert got[0] is dirs and got[1] is pdf
    assert np.array_equal(dirs, d) and np.array_equal(pdf, p)
    q = np.empty(400, np.float32)
    assert s.pdf(d, out=q) is q and np.array_equal(q, p)
    for bad in (
        np.empty(399, np.float32),
        np.empty(400, np.float64),
        np.empty((400, 2))[:, 0],
    ):
        with pytest.raises(nenv.ArgumentError, match=r"out: expected .* shape \[400\]"):
            s.pdf(d, out=bad)
    ro = np.empty(400, np.float32)
    ro.flags.writeable = False
    with pytest.raises(nenv.ArgumentError, match="read-only"):
        s.pdf(d, out=ro)
