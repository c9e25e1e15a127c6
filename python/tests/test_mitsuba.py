"""The Mitsuba 3 plugin ``nenv_envmap`` (``nenv.mitsuba``).

Runs in ``llvm_ad_rgb`` where Dr.Jit finds a libLLVM it can use, in ``scalar_rgb`` otherwise
(the reason is printed); a few tests run ``scalar_rgb`` as well, to show that the code is the
same in both. ``cuda_ad_rgb`` is not tested (no GPU here); the code has no variant-specific
path besides scalar-vs-JIT gathers.
"""

import math
import os
import sys
import warnings

import drjit as dr
import mitsuba as mi
import nenv
import nenv.mitsuba as nm
import numpy as np
import pytest
from nenv._mitsuba_chi2 import emitter_chi2
from nenv._mitsuba_emitter import _tangents, box_filtered, product_tables

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ENVMAPS = os.path.join(REPO, "assets", "envmaps")
sys.path.insert(0, os.path.join(REPO, "python", "scenes"))
import mitsuba_scenes as ms


def _jit_variant():
    """llvm_ad_rgb where its kernels run: probed in a child process, because an unsuitable
    libLLVM (< 17) aborts the process on the first kernel with a min or max."""
    import subprocess

    probe = ("import drjit as dr, mitsuba as mi; mi.set_variant('llvm_ad_rgb'); "
             "x = dr.minimum(mi.Float([1, 2]), 1.5); dr.eval(x); print(x)")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                       check=False, timeout=120)
    if r.returncode == 0:
        return "llvm_ad_rgb"
    print("nenv.mitsuba tests: llvm_ad_rgb does not run here (Dr.Jit needs libLLVM >= 17, "
          "e.g. Debian's libllvm19): using scalar_rgb; the chi-square tests need a JIT variant")
    return "scalar_rgb"


VARIANT = _jit_variant()
JIT = VARIANT != "scalar_rgb"


def use(variant=VARIANT):
    mi.set_variant(variant)
    nm.register()


def _downsample(src, dst, width, height):
    mi.set_variant("scalar_rgb")
    a = np.array(mi.Bitmap(src).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32,
                                        False), dtype=np.float64)
    h, w = a.shape[:2]
    b = a.reshape(height, h // height, width, w // width, 3).mean(axis=(1, 3))
    mi.Bitmap(b.astype(np.float32)).write(dst)
    return dst


W, H = 64, 32


@pytest.fixture(scope="module")
def maps(tmp_path_factory):
    """Tiny (64 x 32) versions of the shipped maps: a sun (noon_grass: the sun pixel is
    about 2000 times the mean) and a studio (studio_small_09: soft boxes on black)."""
    d = tmp_path_factory.mktemp("maps")
    out = {
        "sun": _downsample(os.path.join(ENVMAPS, "noon_grass_1k.hdr"), str(d / "sun.exr"), W, H),
        "studio": _downsample(os.path.join(ENVMAPS, "studio_small_09_1k.exr"),
                              str(d / "studio.exr"), W, H),
    }
    black = np.zeros((8, 16, 3), np.float32)
    mi.Bitmap(black).write(str(d / "black.exr"))
    out["black"] = str(d / "black.exr")
    use()
    return out


def emitter(path, **params):
    return mi.load_dict({"type": "nenv_envmap", "filename": path, **params})


def sample(em, u):
    it = dr.zeros(mi.Interaction3f)
    ds, w = em.sample_direction(it, mi.Point2f(u[:, 0], u[:, 1]))
    return ds, w


def pdf(em, d):
    it = dr.zeros(mi.Interaction3f)
    ds = dr.zeros(mi.DirectionSample3f, len(d))
    ds.d = mi.Vector3f(d[:, 0], d[:, 1], d[:, 2])
    return np.array(em.pdf_direction(it, ds))


def vec(x):
    return np.array(x).T if JIT else np.array(x)[None, :]


@pytest.mark.parametrize("name", ["sun", "studio"])
@pytest.mark.parametrize("kind", ["pc", "alias"])
@pytest.mark.parametrize("comp", [True, False])
def test_chi2(maps, name, kind, comp):
    """Mitsuba's chi-square harness on the map's pixels, 2 x 2 cells each (see
    nenv._mitsuba_chi2 for why the cells follow the pixels): what sample_direction draws is
    what pdf_direction says, the compensated density when compensation is on."""
    use()
    if not JIT:
        pytest.fail("the chi-square tests need llvm_ad_rgb (libLLVM >= 17: libllvm19)")
    em = emitter(maps[name], sampler=kind, compensation=comp)
    test = emitter_chi2(em, W, H, sample_count=1_000_000, seed=7)
    ok = test.run(0.01, test_count=8, quiet=True)
    assert ok, test.messages
    assert abs(test.pdf_sum[0] - 1.0) < 1e-4, test.messages


def test_chi2_rejects_a_wrong_density(maps):
    """The harness has the power to see the difference between the compensated density and
    the full one (a plugin that sampled one and reported the other)."""
    use()
    full = emitter(maps["studio"], compensation=False)
    comp = emitter(maps["studio"], compensation=True)
    test = emitter_chi2(full, W, H, sample_count=1_000_000)
    test.pdf_func = emitter_chi2(comp, W, H).pdf_func
    assert not test.run(0.01, quiet=True)


def _sun_dir(path):
    """The direction of the brightest pixel's centre."""
    px = np.array(nenv.EnvMap.load(path).pixels(), dtype=np.float64)
    i, j = np.unravel_index(np.argmax(px.sum(2)), px.shape[:2])
    th, ph = np.pi * (i + 0.5) / px.shape[0], 2 * np.pi * (j + 0.5) / px.shape[1]
    return np.array([np.sin(ph) * np.sin(th), np.cos(th), -np.cos(ph) * np.sin(th)])


def _normals(path):
    """Reference normals for the product sampler: both poles, the seam (u = 0), and one
    facing away from the brightest pixel."""
    seam = np.array([0.0, 0.3, -1.0])
    return {"zenith": np.array([0.0, 1.0, 0.0]), "nadir": np.array([0.0, -1.0, 0.0]),
            "seam": seam / np.linalg.norm(seam), "away": -_sun_dir(path)}


def _it(normal, n=1):
    it = dr.zeros(mi.Interaction3f, n)
    if normal is not None and np.ndim(normal) == 2:
        it.n = mi.Normal3f(*normal)
    elif normal is not None:
        it.n = mi.Normal3f(*[float(c) for c in normal])
    return it


@pytest.mark.parametrize("name", ["sun", "studio"])
@pytest.mark.parametrize("normal", ["zenith", "nadir", "seam", "away"])
def test_product_chi2(maps, name, normal):
    """sampler = "product": for a reference point with normal n, what sample_direction draws
    is what pdf_direction says (the map times the patches' cosine bounds), and it integrates
    to 1 (8 tests, Sidak-corrected at 1%; the compensated density in one of each map)."""
    use()
    if not JIT:
        pytest.fail("the chi-square tests need llvm_ad_rgb (libLLVM >= 17: libllvm19)")
    em = emitter(maps[name], sampler="product", compensation=normal == "seam")
    n = _normals(maps[name])[normal]
    test = emitter_chi2(em, W, H, sample_count=1_000_000, seed=11, normal=n)
    ok = test.run(0.01, test_count=8, quiet=True)
    assert ok, test.messages
    assert abs(test.pdf_sum[0] - 1.0) < 1e-4, test.messages


def test_product_chi2_rejects_the_map_alone(maps):
    """The harness tells the product density from the map's (a plugin that drew from the
    product and reported pc's density would fail)."""
    use()
    n = _normals(maps["sun"])["away"]
    prod = emitter(maps["sun"], sampler="product", compensation=False)
    test = emitter_chi2(prod, W, H, sample_count=1_000_000, normal=n)
    test.pdf_func = emitter_chi2(emitter(maps["sun"], sampler="pc", compensation=False),
                                 W, H).pdf_func
    assert not test.run(0.01, quiet=True)


@pytest.mark.parametrize("name", ["sun", "studio"])
def test_product_sample_and_pdf_agree(maps, name):
    """ds.pdf is pdf_direction(it, ds) bit for bit, for normals in every direction (one per
    sample; up to the rotation's rounding for a rotated emitter), and points without a normal (the map alone: then the same
    density as pc's up to the rounding of S = sum of the shares); weight = radiance / pdf."""
    use()
    rot = mi.ScalarTransform4f().rotate(mi.ScalarVector3f(1, 2, 3) / math.sqrt(14), 70.0)
    rng = np.random.default_rng(21)
    m = 100000
    u = rng.random((m, 2), dtype=np.float32)
    nrm = rng.normal(size=(m, 3)).astype(np.float32)
    nrm[:10] = [0, 1, 0]
    nrm[10:20] = [0, -1, 0]
    for params in ({}, {"to_world": rot}):
        em = emitter(maps[name], sampler="product", **params)
        it = _it(nrm.T, m)
        ds, w = em.sample_direction(it, mi.Point2f(*u.T))
        p = np.array(ds.pdf)
        assert np.all(p > 0)
        q = np.array(em.pdf_direction(it, ds))
        if params:
            # The rotation's rounding moves d by about 1e-7 rad (see test_to_world_...).
            assert np.mean(np.abs(q / p - 1) < 1e-3) > 0.999
            continue
        np.testing.assert_array_equal(q, p)
        si = dr.zeros(mi.SurfaceInteraction3f)
        si.wi = -ds.d
        np.testing.assert_allclose(vec(w) * p[:, None], vec(em.eval(si)), rtol=1e-5,
                                   atol=1e-7)
    em = emitter(maps[name], sampler="product")
    pc = emitter(maps[name], sampler="pc")
    ds, _ = em.sample_direction(_it(None), mi.Point2f(*u.T))
    p = np.array(ds.pdf)
    np.testing.assert_array_equal(np.array(em.pdf_direction(_it(None), ds)), p)
    np.testing.assert_allclose(p, pdf(pc, vec(ds.d)), rtol=1e-5)


def test_product_estimates_irradiance_without_bias(maps):
    """The mean of weight * max(0, n . d) over product samples is the irradiance at a point
    with normal n (a quadrature over 8 x 8 points of each pixel of the nearest-filtered map),
    within 4 standard errors, for the test normals of the sun map and a grazing one: the
    density is positive wherever map x cosine is."""
    use()
    px = np.array(nenv.EnvMap.load(maps["sun"]).pixels(), dtype=np.float64)
    k = 8
    t = (np.arange(k) + 0.5) / k
    v = (np.arange(H)[:, None] + t[None]).ravel() / H
    uu = (np.arange(W)[:, None] + t[None]).ravel() / W
    th, ph = np.meshgrid(np.pi * v, 2 * np.pi * uu, indexing="ij")
    d = np.stack([np.sin(ph) * np.sin(th), np.cos(th), -np.cos(ph) * np.sin(th)], -1)
    domega = np.sin(th) * (np.pi / (H * k)) * (2 * np.pi / (W * k))
    rad = np.repeat(np.repeat(px, k, 0), k, 1)
    em = emitter(maps["sun"], sampler="product", compensation=False, filter="nearest")
    m = 400000
    u = np.random.default_rng(5).random((m, 2), dtype=np.float32)
    normals = dict(_normals(maps["sun"]))
    g = np.array([0.05, 0.02, 1.0])
    normals["grazing"] = g / np.linalg.norm(g)
    for label, n in normals.items():
        want = (rad * (np.maximum(d @ n, 0) * domega)[..., None]).sum((0, 1))
        ds, w = em.sample_direction(_it(n), mi.Point2f(*u.T))
        x = vec(w) * np.maximum(vec(ds.d) @ n, 0)[:, None]
        err = x.std(0) / math.sqrt(m)
        assert np.all(np.abs(x.mean(0) - want) < 4 * err + 1e-3 * want), (label, x.mean(0), want)


def test_product_cones_hold_their_patches():
    """Every patch of product_tables lies inside its bounding cone (dense points of each
    patch, its edges and corners included), so each patch's bound is at least the largest
    cosine over it; on odd sizes and tiny maps too."""
    rng = np.random.default_rng(13)
    for w, h in ((64, 32), (37, 19), (3, 2), (1, 1)):
        tab = product_tables(rng.random((h, w)) + 0.1)
        ce, re_ = tab["col_edges"], tab["row_edges"]
        for p in range(tab["cols"] * tab["rows"]):
            pr, pc = divmod(p, tab["cols"])
            t = np.concatenate([[0, 1], rng.random(400)])
            uu = (ce[pc] + (ce[pc + 1] - ce[pc]) * t[:, None]) / w
            vv = (re_[pr] + (re_[pr + 1] - re_[pr]) * t[None, :]) / h
            th, ph = np.pi * vv, 2 * np.pi * uu
            d = np.stack(np.broadcast_arrays(np.sin(ph) * np.sin(th), np.cos(th),
                                             -np.cos(ph) * np.sin(th)), -1)
            assert np.all(d @ tab["axis"][p] >= tab["cos_half"][p] - 1e-12), (w, h, p)
        np.testing.assert_allclose(tab["share"].sum(), 1.0, rtol=1e-12)


def test_product_tangent_lines_bound_the_cone_maximum():
    """max(0, min(1, tangent lines)) in c = cos(angle to the axis) is at least the largest
    max(0, cos) over a cone of half-angle h seen from that angle (1 inside, cos(angle - h)
    outside, 0 past pi/2 + h), for every half-angle up to pi, and within 0.04 of it for the
    half-angles of the 16 x 8 grid's cones (0.20 to 0.28 rad)."""
    c = np.linspace(-1.0, 1.0, 20001)
    alpha = np.arccos(c)
    for h in np.concatenate([[0.0, 1e-4], np.linspace(0.01, math.pi, 80)]):
        lines = _tangents(math.cos(h), math.sin(h))
        bound = np.maximum(0.0, np.minimum(1.0, np.min([s * c + b for s, b in lines], axis=0)))
        exact = np.where(alpha <= h, 1.0, np.maximum(0.0, np.cos(alpha - h)))
        assert np.all(bound >= exact - 1e-12), (h, float((exact - bound).max()))
        if h <= 0.28:
            assert float((bound - exact).max()) <= 0.04, h
    tab = product_tables(np.ones((64, 128)))
    half = np.arctan2(tab["sin_half"], tab["cos_half"])
    assert 0.15 < half.min() and half.max() <= 0.28, (half.min(), half.max())


def test_product_bounds_are_at_least_the_cosine(maps):
    """In the kernel: each patch's B_p is at least max(0, n . d) at points of the patch, for
    random normals."""
    use()
    em = emitter(maps["studio"], sampler="product")
    prod = em.product
    tab = product_tables(em.sampler.tables()["density"])
    rng = np.random.default_rng(17)
    for _ in range(5):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        bounds, _ = prod.bounds(*prod.normal(mi.Vector3f(*map(float, n))))
        for p, b, _ in bounds:
            pr, pc = divmod(p, tab["cols"])
            uu = (tab["col_edges"][pc] + (tab["col_edges"][pc + 1] - tab["col_edges"][pc])
                  * rng.random(300)) / W
            vv = (tab["row_edges"][pr] + (tab["row_edges"][pr + 1] - tab["row_edges"][pr])
                  * rng.random(300)) / H
            th, ph = np.pi * vv, 2 * np.pi * uu
            d = np.stack([np.sin(ph) * np.sin(th), np.cos(th), -np.cos(ph) * np.sin(th)], 1)
            bv = float(dr.ravel(b)[0]) if JIT else float(b)
            assert bv >= max(0.0, float((d @ n).max())) - 1e-6
            assert bv >= em.product_floor


def test_product_scalar_variant_gives_the_same_samples(maps):
    """The product sampler's code in scalar_rgb and the JIT variant: the same directions and
    densities (to the rounding of float32 against float64), with and without a normal."""
    u = np.random.default_rng(6).random((32, 2), dtype=np.float32)
    n = np.array([0.3, -0.8, 0.52])
    n /= np.linalg.norm(n)
    out = {}
    for variant in ("scalar_rgb", VARIANT):
        use(variant)
        em = emitter(maps["studio"], sampler="product")
        for label, normal in (("n", n), ("none", None)):
            it = _it(normal)
            if variant == "scalar_rgb":
                res = [em.sample_direction(it, mi.Point2f(*map(float, x))) for x in u]
                d = np.array([list(r[0].d) for r in res])
                p = np.array([r[0].pdf for r in res])
                q = np.array([em.pdf_direction(it, r[0]) for r in res])
            else:
                ds, _ = em.sample_direction(it, mi.Point2f(*u.T))
                d, p = vec(ds.d), np.array(ds.pdf)
                q = np.array(em.pdf_direction(it, ds))
            out[variant, label] = (d, p, q)
    use()
    for label in ("n", "none"):
        (da, pa, qa), (db, pb, _) = out["scalar_rgb", label], out[VARIANT, label]
        np.testing.assert_array_equal(pa.astype(np.float32), qa.astype(np.float32))
        # scalar_rgb's Float is a Python float (float64) where the JIT variant's patch walk is
        # float32: the point inside the chosen pixel moves by about 1e-3 of a pixel (6e-6 rad).
        np.testing.assert_allclose(da, db, atol=2e-5)
        np.testing.assert_allclose(pa, pb, rtol=1e-5)


@pytest.mark.parametrize("kind", ["pc", "alias"])
@pytest.mark.parametrize("comp", ["mean", "off"])
@pytest.mark.parametrize("filt", ["nearest", "bilinear"])
def test_same_numbers_as_the_bindings(maps, kind, comp, filt):
    """sample_direction / pdf_direction give nenv's directions and densities for the same
    points (the Rust samplers, through the bindings), up to float32 trigonometry: over the
    map itself with the nearest filter, over each pixel's mean of the bilinear lookup with
    the bilinear one."""
    use()
    em = emitter(maps["sun"], sampler=kind, compensation=comp == "mean", filter=filt)
    m = nenv.EnvMap.load(maps["sun"])
    if filt == "bilinear":
        m = em.sampling_map
        px = np.array(m.pixels(), dtype=np.float64)
        want = box_filtered(np.array(nenv.EnvMap.load(maps["sun"]).pixels(), dtype=np.float64))
        np.testing.assert_allclose(px, want, rtol=1e-6, atol=1e-30)
    s = nenv.Sampler(m, kind, compensation=comp)
    rng = np.random.default_rng(3)
    u = rng.random((20000, 2), dtype=np.float32)
    want_d, want_p = s.sample(u)
    if JIT:
        ds, _ = sample(em, u)
        d, p = vec(ds.d), np.array(ds.pdf)
    else:
        got = [sample(em, u[i]) for i in range(200)]
        d = np.array([list(g[0].d) for g in got])
        p = np.array([g[0].pdf for g in got])
        want_d, want_p = want_d[:200], want_p[:200]
    assert np.abs(d - want_d).max() < 2e-5
    # Points within float rounding of a pixel edge may be placed differently (both rules keep
    # them in the chosen pixel): at most a handful.
    close = np.abs(p / want_p - 1) < 1e-4
    assert close.mean() > 0.999, (close.mean(), p[~close][:5], want_p[~close][:5])
    dirs = rng.normal(size=(20000, 3)).astype(np.float32)
    got_p = pdf(em, dirs) if JIT else np.array([pdf(em, dirs[i:i + 1])[0] for i in range(200)])
    ref_p = s.pdf(dirs)[: len(got_p)]
    assert np.mean(np.abs(got_p - ref_p) <= 1e-4 * np.abs(ref_p)) > 0.999


@pytest.mark.parametrize("kind", ["pc", "alias"])
def test_sample_and_pdf_agree(maps, kind):
    """ds.pdf is pdf_direction(ds.d) for every sample (also within rounding of pixel edges),
    and weight = radiance / pdf."""
    use()
    em = emitter(maps["studio"], sampler=kind)
    u = np.random.default_rng(5).random((200000, 2), dtype=np.float32)
    ds, w = sample(em, u)
    p = np.array(ds.pdf)
    assert np.all(p > 0)
    np.testing.assert_array_equal(pdf(em, vec(ds.d)), p)
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = -ds.d
    np.testing.assert_allclose(vec(w) * p[:, None], vec(em.eval(si)), rtol=1e-5, atol=1e-7)


def test_density_is_constant_on_pixels(maps):
    """pdf_direction * sin(theta) is the pixel's density table entry anywhere inside it (what
    the chi-square test's exact cell integrals rest on)."""
    use()
    em = emitter(maps["sun"], compensation=False)
    table = em.sampler.tables()["density"]
    rng = np.random.default_rng(9)
    n = 50000
    row, col = rng.integers(0, H, n), rng.integers(0, W, n)
    t = rng.uniform(1e-3, 1 - 1e-3, (n, 2))
    u, v = (col + t[:, 0]) / W, (row + t[:, 1]) / H
    th, ph = np.pi * v, 2 * np.pi * u
    d = np.stack([np.sin(ph) * np.sin(th), np.cos(th), -np.cos(ph) * np.sin(th)], 1)
    got = pdf(em, d.astype(np.float32)) * np.sin(th)
    np.testing.assert_allclose(got, table[row, col], rtol=2e-5)


def test_eval_is_nenvs_bilinear_lookup(maps):
    """eval: bilinear between texel centres ((j + 0.5) / W, (i + 0.5) / H), wrapping in u,
    clamped in v, times scale; nearest: the pixel's value."""
    use()
    px = np.array(nenv.EnvMap.load(maps["studio"]).pixels(), dtype=np.float64)
    rng = np.random.default_rng(11)
    n = 20000
    uv = rng.random((n, 2))
    uv[:100, 1] = rng.random(100) * 0.5 / H  # above the first row's centres
    uv[100:200, 0] = rng.random(100) * 0.5 / W  # across the seam
    th, ph = np.pi * uv[:, 1], 2 * np.pi * uv[:, 0]
    d = np.stack([np.sin(ph) * np.sin(th), np.cos(th), -np.cos(ph) * np.sin(th)], 1)
    x = uv[:, 0] * W - 0.5
    y = np.clip(uv[:, 1] * H - 0.5, 0, H - 1)
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    c0, c1 = x0.astype(int) % W, (x0.astype(int) + 1) % W
    r0, r1 = y0.astype(int), np.minimum(y0.astype(int) + 1, H - 1)
    want = ((px[r0, c0] * (1 - fx) + px[r0, c1] * fx) * (1 - fy)
            + (px[r1, c0] * (1 - fx) + px[r1, c1] * fx) * fy)
    for filt, ref in (("bilinear", want), ("nearest", px[(uv[:, 1] * H).astype(int),
                                                         (uv[:, 0] * W).astype(int)])):
        em = emitter(maps["studio"], scale=2.5, filter=filt)
        si = dr.zeros(mi.SurfaceInteraction3f, n)
        si.wi = mi.Vector3f(*(-d.astype(np.float32)).T)
        got = vec(em.eval(si))
        assert np.mean(np.abs(got - 2.5 * ref) <= 1e-4 * (1 + 2.5 * ref)) > 0.998, filt


def test_sampling_map_is_the_pixel_mean_of_the_lookup(maps):
    """The bilinear filter's sampling map holds, for each pixel, the mean of eval over it
    (a 16 x 16 midpoint rule: exact for the lookup, bilinear between texel centres)."""
    use()
    em = emitter(maps["studio"])
    k = 16
    rng = np.random.default_rng(12)
    rows = np.concatenate([[0, H - 1], rng.integers(0, H, 30)])
    cols = np.concatenate([[0, W - 1], rng.integers(0, W, 30)])
    t = (np.arange(k) + 0.5) / k
    tu, tv = np.meshgrid(t, t)
    u = ((cols[:, None] + tu.ravel()[None]) / W).ravel()
    v = ((rows[:, None] + tv.ravel()[None]) / H).ravel()
    th, ph = np.pi * v, 2 * np.pi * u
    d = np.stack([np.sin(ph) * np.sin(th), np.cos(th), -np.cos(ph) * np.sin(th)], 1)
    si = dr.zeros(mi.SurfaceInteraction3f, len(u))
    si.wi = mi.Vector3f(*(-d.astype(np.float32)).T)
    got = vec(em.eval(si)).reshape(len(rows), k * k, 3).mean(1)
    want = np.array(em.sampling_map.pixels(), dtype=np.float64)[rows, cols]
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-6)


def test_to_world_rotates_everything(maps):
    """With to_world = R, sampled directions are R times the unrotated ones, and pdf and eval
    follow (the same as Mitsuba's envmap's to_world)."""
    use()
    T = mi.ScalarTransform4f
    rot = T().rotate(mi.ScalarVector3f(1, 2, 3) / math.sqrt(14), 70.0)
    a = emitter(maps["sun"])
    b = emitter(maps["sun"], to_world=rot)
    u = np.random.default_rng(1).random((5000, 2), dtype=np.float32)
    da, _ = sample(a, u)
    db, _ = sample(b, u)
    R = np.array(rot.matrix)[:3, :3]
    np.testing.assert_allclose(vec(db.d), vec(da.d) @ R.T, atol=2e-6)
    np.testing.assert_allclose(np.array(db.pdf), np.array(da.pdf), rtol=1e-6)
    # The rotation's rounding (about 1e-7 rad) is a relative error of 1e-7 / sin(theta) in the
    # density: up to 1e-4 near the zenith, where this map's sun is.
    assert np.mean(np.abs(pdf(b, vec(db.d)) / np.array(db.pdf) - 1) < 1e-3) > 0.999


def test_black_map_samples_the_sphere_uniformly(maps):
    use()
    with pytest.warns(nenv.NenvWarning, match=r"black\.exr: the map has no energy"):
        em = emitter(maps["black"])
    u = np.random.default_rng(2).random((1000, 2), dtype=np.float32)
    ds, w = sample(em, u)
    np.testing.assert_allclose(np.array(ds.pdf), 1 / (4 * math.pi), rtol=1e-6)
    assert np.all(vec(w) == 0)
    np.testing.assert_allclose(np.linalg.norm(vec(ds.d), axis=1), 1, atol=1e-6)


def test_scalar_variant_gives_the_same_samples(maps):
    """The same code in scalar_rgb (one Python call per sample) and the JIT variant."""
    u = np.random.default_rng(4).random((64, 2), dtype=np.float32)
    out = {}
    for variant in ("scalar_rgb", VARIANT):
        use(variant)
        for kind in ("pc", "alias"):
            em = emitter(maps["sun"], sampler=kind)
            it = dr.zeros(mi.Interaction3f)
            if variant == "scalar_rgb":
                res = [em.sample_direction(it, mi.Point2f(*map(float, x))) for x in u]
                out[variant, kind] = (np.array([list(r[0].d) for r in res]),
                                      np.array([r[0].pdf for r in res]))
            else:
                ds, _ = sample(em, u)
                out[variant, kind] = (vec(ds.d), np.array(ds.pdf))
    use()
    for kind in ("pc", "alias"):
        (da, pa), (db, pb) = out["scalar_rgb", kind], out[VARIANT, kind]
        np.testing.assert_allclose(da, db, atol=1e-6)
        np.testing.assert_allclose(pa, pb, rtol=1e-5)


def test_scene_bounding_sphere(maps):
    """attach (and nenv.mitsuba.load_dict) give the emitter the scene's bounding sphere by
    Mitsuba's rule; before that, a far sphere that shadow rays still cross the scene under."""
    use()
    d = ms.parity({"type": "nenv_envmap", "filename": maps["sun"]}, spp=1, width=8, height=8)
    raw = mi.load_dict(d)
    em = raw.environment()
    assert isinstance(em, nm.emitter_class()) and not em.attached
    it = dr.zeros(mi.Interaction3f)
    ds, _ = em.sample_direction(it, mi.Point2f(0.3, 0.6))
    assert np.allclose(np.array(ds.dist), 2 * nm.FALLBACK_RADIUS)
    scene = nm.attach(raw)
    sphere = scene.bbox().bounding_sphere()
    assert em.attached
    assert math.isclose(float(dr.ravel(em.bsphere_radius)[0]),
                        float(sphere.radius) * (1 + float(mi.math.RayEpsilon)), rel_tol=1e-6)
    ds, _ = em.sample_direction(it, mi.Point2f(0.3, 0.6))
    assert np.allclose(np.array(ds.dist), 2 * float(dr.ravel(em.bsphere_radius)[0]))
    # ds.p lies outside the scene's sphere, seen from a point inside it.
    assert float(np.linalg.norm(vec(ds.p)[0] - np.array(sphere.center))) > float(sphere.radius)


def _mean(scene, spp, seed):
    return np.array(mi.render(scene, spp=spp, seed=seed), dtype=np.float64).reshape(-1, 3).mean(0)


def test_parity_render_small(maps):
    """The parity scene (64 x 64) with nenv_envmap (pc and alias, compensation on; 32 spp)
    and with Mitsuba's envmap (128 spp): the image means agree within 1% (texel placement
    moves the converged mean by about 0.1%, the noise of a mean is about 0.1%), also without
    attach."""
    use()
    path = os.path.join(ENVMAPS, "potsdamer_platz_1k.hdr")
    size = {"width": 64, "height": 64}
    ref = _mean(mi.load_dict(ms.parity(ms.emitter("envmap", path), spp=32, **size)), 128, 1)
    for kind in ("pc", "alias"):
        d = ms.parity(ms.emitter("nenv_envmap", path, sampler=kind), spp=32, **size)
        got = _mean(nm.load_dict(d), 32, 2)
        assert np.all(np.abs(got / ref - 1) < 0.01), (kind, got, ref)
    # The product sampler (the cosine at each surface point), compensated and not.
    for comp in (True, False):
        d = ms.parity(ms.emitter("nenv_envmap", path, sampler="product", compensation=comp),
                      spp=32, **size)
        got = _mean(nm.load_dict(d), 32, 4)
        assert np.all(np.abs(got / ref - 1) < 0.01), ("product", comp, got, ref)
    # Not attached: the fallback sphere renders the same image.
    got = _mean(mi.load_dict(ms.parity(ms.emitter("nenv_envmap", path), spp=32, **size)), 32, 3)
    assert np.all(np.abs(got / ref - 1) < 0.01), (got, ref)


def test_traverse_scale(maps):
    use()
    em = emitter(maps["studio"], scale=1.0)
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.wi = mi.Vector3f(0.3, -0.8, 0.52)
    a = vec(em.eval(si))
    params = mi.traverse(em)
    assert "scale" in params
    params["scale"] = 3.0
    params.update()
    np.testing.assert_allclose(vec(em.eval(si)), 3 * a, rtol=1e-6)


def test_sample_ray_needs_and_uses_the_sphere(maps):
    """sample_ray (light tracing): rays start on the disk of the scene's sphere towards the
    scene; the flux weight integrates the map over the disk (its mean over many rays is
    pi r^2 times the integral of the radiance, the same for both distributions)."""
    use()
    d = ms.parity({"type": "nenv_envmap", "filename": maps["studio"]}, spp=1, width=8, height=8)
    raw = mi.load_dict(d)
    em = raw.environment()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        em.sample_ray(0.0, mi.Float(0.5), mi.Point2f(0.5, 0.5), mi.Point2f(0.5, 0.5))
    assert any("bounding sphere" in str(w.message) for w in caught)
    nm.attach(raw)
    n = 200000
    rng = np.random.default_rng(8)
    s2, s3 = rng.random((n, 2), dtype=np.float32), rng.random((n, 2), dtype=np.float32)
    ray, w = em.sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(*s2.T), mi.Point2f(*s3.T))
    r = float(dr.ravel(em.bsphere_radius)[0])
    c = np.array(dr.ravel(em.bsphere_center))
    o = vec(ray.o)
    assert np.allclose(np.linalg.norm(o - c, axis=1) >= r * 0.999, True)
    # Towards the sphere: the ray passes within r of its centre.
    dd = vec(ray.d)
    closest = np.linalg.norm(np.cross(c - o, dd), axis=1)
    assert np.all(closest <= r * 1.0001)
    px = np.array(nenv.EnvMap.load(maps["studio"]).pixels(), dtype=np.float64)
    rows = (np.arange(H) + 0.5) / H * np.pi
    omega = (2 * np.pi / W) * (np.cos(np.arange(H) / H * np.pi) - np.cos(np.arange(1, H + 1)
                                                                          / H * np.pi))
    integral = (px * omega[:, None, None]).sum(axis=(0, 1))
    assert rows.shape == (H,)
    got = vec(w).mean(0) / (math.pi * r * r)
    np.testing.assert_allclose(got, integral, rtol=0.03)


@pytest.mark.parametrize("params,message", [
    ({}, "`filename` is required"),
    ({"filename": "MAP", "sampler": "hier"}, "sampler must be one of pc, alias"),
    ({"filename": "MAP", "filter": "cubic"}, "filter must be one of"),
    ({"filename": "MAP", "compensation": "sometimes"}, "compensation must be"),
    ({"filename": "MAP", "compensation": -1.0}, "compensation level"),
    ({"filename": "MAP", "sampler": "product", "product_floor": 0.0}, "product_floor must"),
    ({"filename": "MAP", "product_floor": "high"}, "product_floor must"),
])
def test_bad_parameters_raise(maps, params, message):
    use()
    d = {"type": "nenv_envmap", **params}
    if d.get("filename") == "MAP":
        d["filename"] = maps["sun"]
    with pytest.raises(Exception, match=message):
        mi.load_dict(d)


def test_bad_map_raises_with_nenvs_message(tmp_path):
    use()
    bad = tmp_path / "broken.hdr"
    bad.write_bytes(b"#?RADIANCE\nthis is not a picture\n")
    with pytest.raises(Exception, match="broken.hdr"):
        mi.load_dict({"type": "nenv_envmap", "filename": str(bad)})
    with pytest.raises(Exception, match="missing.exr"):
        mi.load_dict({"type": "nenv_envmap", "filename": str(tmp_path / "missing.exr")})


def test_register_needs_an_rgb_variant():
    mi.set_variant("scalar_spectral")
    with pytest.raises(RuntimeError, match="RGB variants"):
        nm.register()
    use()


def test_scene_file(tmp_path):
    """python/scenes/parity.xml: the map is found relative to the scene file, its parameters
    reach the emitter, load_file attaches it, and it renders what the dictionary scene does."""
    use()
    path = os.path.join(REPO, "python", "scenes", "parity.xml")
    scene = nm.load_file(path, sampler="alias", compensation="false", spp=16, res=32)
    em = scene.environment()
    assert isinstance(em, nm.emitter_class()) and em.attached
    assert (em.kind, em.compensation) == ("alias", "off")
    assert em.filename.endswith(os.path.join("assets", "envmaps", "potsdamer_platz_1k.hdr"))
    ref = ms.parity(ms.emitter("nenv_envmap", em.filename, sampler="alias", compensation=False),
                    spp=16, width=32, height=32)
    a = _mean(scene, 32, 5)
    b = _mean(nm.load_dict(ref), 32, 6)
    assert np.all(np.isfinite(a)) and np.all(np.abs(a / b - 1) < 0.015), (a, b)


def test_light_tracing_renders_what_path_tracing_does():
    """The ptracer integrator (sample_ray: rays from the map's disk towards the scene, the
    full distribution) and the path integrator agree on the parity scene's mean (the
    emitter hidden; 48 x 48; Mitsuba's envmap differs between the two by about 0.7% too)."""
    use()
    path = os.path.join(ENVMAPS, "potsdamer_platz_1k.hdr")
    d = ms.parity(ms.emitter("nenv_envmap", path), spp=64, width=48, height=48)
    d["integrator"] = {"type": "ptracer", "max_depth": 8, "hide_emitters": True}
    light = _mean(nm.load_dict(d), 256, 1)
    d["integrator"] = {"type": "path", "max_depth": 8, "hide_emitters": True}
    camera = _mean(nm.load_dict(d), 256, 2)
    assert np.all(np.abs(light / camera - 1) < 0.02), (light, camera)
