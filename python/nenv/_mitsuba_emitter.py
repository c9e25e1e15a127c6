"""The `nenv_envmap` emitter: nenv's exact samplers as Dr.Jit array code inside Mitsuba 3.

Everything here is written against the variant that is active when the class is built
(``mi.Float`` etc. are looked up then), so the same code runs in ``scalar_rgb`` (Python floats,
one call per sample) and in the JIT variants (``llvm_ad_rgb``, ``cuda_ad_rgb``), where the
methods run once while Mitsuba traces its kernel and their array operations (gathers from the
uploaded tables, binary searches, the texture lookup) become part of that kernel.

Conventions are nenv's (``docs/DESIGN.md``), which are Mitsuba's for directions: +Y up,
``u = phi / 2pi``, ``v = theta / pi``, ``d = (sin phi sin theta, cos theta, -cos phi sin theta)``
in the emitter's frame, ``to_world`` rotating it into the scene. Texels differ from Mitsuba's
``envmap`` in one respect: pixel ``(i, j)`` of a ``W x H`` map is centred at
``((j + 0.5) / W, (i + 0.5) / H)`` (Mitsuba puts rows at ``v = i / (H - 1)``).
"""

import math
import os
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np

#: Radius of the bounding sphere used until the scene's is known (see ``set_scene``): a
#: shadow ray towards the map then ends ``2e12`` units away, past the geometry of any scene
#: smaller than that, and float32 keeps the direction of such a ray to about 1e-7 rad.
FALLBACK_RADIUS = 1e12

#: The samplers with tables that the plugin evaluates in Dr.Jit (``product``: the map times
#: the cosine at the reference point, see :func:`product_tables`).
SAMPLERS = ("pc", "alias", "product")
#: Patches of the product sampler (columns, rows): nenv's ``product::DEFAULT_GRID``.
PRODUCT_GRID = (16, 8)
#: The least bound of a patch of positive energy (``product_floor``'s default): a patch below
#: the surface keeps this fraction of its weight.
PRODUCT_FLOOR = 1e-3
#: Added to each patch's bounding-cone half-angle (radians) against rounding.
CONE_MARGIN = 1e-4
#: Where (past the cone's half-angle) the tangents of the cone bound are taken: see
#: :func:`_tangents`.
TANGENT_ANGLES = (math.pi / 4, math.pi / 2)
#: Radiance reconstruction between pixels.
FILTERS = ("bilinear", "nearest")

SIN_THETA_MIN = 1e-6
#: Mitsuba's ``math::RayEpsilon<float>`` (1500 ulp of 1), its margin around the scene's sphere.
RAY_EPSILON = float(np.finfo(np.float32).epsneg) * 1500.0
INV_TWO_PI = 1.0 / (2.0 * math.pi)
INV_PI = 1.0 / math.pi
#: How far inside its pixel a sample that rounding moved out is put back (see ``sample``).
EDGE_PULL = 1e-3
#: The largest float32 below 1: sample coordinates are clamped to it (nenv accepts u = 1 too;
#: Mitsuba's samplers never produce it).
ONE_MINUS_EPS = float(np.nextafter(np.float32(1.0), np.float32(0.0)))


class PluginError(ValueError):
    """A parameter of ``nenv_envmap`` is wrong, or the map could not be used."""


def parse_compensation(value):
    """The plugin's ``compensation`` parameter as the bindings' argument.

    ``True`` / ``"on"`` / ``"mean"`` -> ``"mean"`` (the map's mean luminance over the sphere),
    ``False`` / ``"off"`` -> ``"off"``, a number -> that luminance level.
    """
    if isinstance(value, bool):
        return "mean" if value else "off"
    if isinstance(value, (int, float)):
        level = float(value)
        if not (math.isfinite(level) and level >= 0.0):
            raise PluginError(
                f"nenv_envmap: compensation level must be a finite number >= 0, not {value!r}"
            )
        return level
    text = str(value).strip().lower()
    if text in ("on", "true", "mean"):
        return "mean"
    if text in ("off", "false", "none"):
        return "off"
    try:
        return parse_compensation(float(text))
    except ValueError:
        raise PluginError(
            "nenv_envmap: compensation must be true/false, \"mean\", \"off\" or a luminance "
            f"level, not {value!r}"
        ) from None


def _resolve(filename):
    """``filename`` through Mitsuba's file resolver (a scene file's folder is on its path)."""
    path = mi.file_resolver().resolve(str(filename))
    return str(path)


def _load_map(path):
    """The map through nenv's loader (its validation and messages)."""
    import nenv

    try:
        return nenv.EnvMap.load(path)
    except Exception as e:  # the bindings' exceptions carry the CLI's one-line message
        raise PluginError(f"nenv_envmap: {e}") from e


def _pixels(envmap, path):
    """float32 [H, W, 3] linear RGB pixels, row 0 at the zenith."""
    get = getattr(envmap, "pixels", None)
    if get is not None:
        px = np.asarray(get(), dtype=np.float32)
    else:
        # Bindings without pixel access: Mitsuba's own reader of the same file (rows in the
        # same order; non-finite and negative values are not light and read as 0).
        bmp = mi.Bitmap(path).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.Float32, False)
        px = np.array(bmp, dtype=np.float32)
        px = np.where(np.isfinite(px) & (px > 0), px, 0).astype(np.float32)
    if px.ndim != 3 or px.shape[2] != 3:
        raise PluginError(f"nenv_envmap: {path}: expected RGB pixels, got shape {px.shape}")
    return np.ascontiguousarray(px)


def box_filtered(px):
    """Each pixel's mean of nenv's bilinear reconstruction over the pixel (float64): 9/16 of
    the pixel, 3/32 of each edge neighbour, 1/64 of each corner neighbour (the hat function's
    integrals), wrapping in u and repeating the first and last rows (the lookup is constant
    in v beyond their centres)."""
    a = np.asarray(px, dtype=np.float64)
    up = np.concatenate([a[:1], a[:-1]], axis=0)
    down = np.concatenate([a[1:], a[-1:]], axis=0)
    rows = 0.75 * a + 0.125 * (up + down)
    return 0.75 * rows + 0.125 * (np.roll(rows, 1, axis=1) + np.roll(rows, -1, axis=1))


def _edges(n, parts):
    """``parts + 1`` pixel edges cutting ``n`` pixels into ``parts`` runs (nenv's rule)."""
    return [(k * n) // parts for k in range(parts + 1)]


def _cone(phi0, phi1, th0, th1):
    """A cone (unit axis, cos and sin of the half-angle) holding the latitude-longitude
    rectangle ``[phi0, phi1] x [th0, th1]`` (float64).

    The axis is the direction at ``(phi_c, theta_c)``, the rectangle's centre. For a fixed
    ``theta`` the angle to the axis grows with ``|phi - phi_c|`` (up to pi), so the farthest
    points lie on the two meridian edges, which are the same by symmetry; along the edge
    ``phi0`` the cosine of the angle is ``R cos(theta - beta)``, whose least value over
    ``[th0, th1]`` is at an end or at ``beta + pi`` (in closed form). That angle, plus
    ``CONE_MARGIN``, is the half-angle."""
    pc, tc = 0.5 * (phi0 + phi1), 0.5 * (th0 + th1)
    axis = np.array([math.sin(pc) * math.sin(tc), math.cos(tc), -math.cos(pc) * math.sin(tc)])
    dphi = phi0 - pc
    a, b = math.sin(tc) * math.cos(dphi), math.cos(tc)
    r, beta = math.hypot(a, b), math.atan2(a, b)
    cands = [th0, th1] + [t for t in (beta + math.pi, beta - math.pi) if th0 < t < th1]
    lowest = min(r * math.cos(t - beta) for t in cands)
    half = min(math.pi, math.acos(max(-1.0, min(1.0, lowest))) + CONE_MARGIN)
    return axis, math.cos(half), math.sin(half)


def _tangents(cos_half, sin_half):
    """Lines ``(slope, intercept)`` in ``c = cos(angle(n, axis))`` whose minimum with 1 bounds
    the largest ``max(0, n . d)`` over a cone of that half-angle ``h`` from above, without a
    square root: that largest value is ``1`` for ``c >= cos h`` and ``max(0, g(c))`` below, with
    ``g(c) = c cos h + sqrt(1 - c^2) sin h = cos(alpha - h)``, concave in ``c``, so each of its
    tangents lies above it everywhere; the tangents have positive slope and pass ``g = 1`` at
    ``c = cos h``, so they lie above 1 beyond. Tangents at ``alpha = h + TANGENT_ANGLES``: the
    last (``pi/2``) is 0 where ``g`` is. On the cones of the 16 x 8 grid (half-angles 0.20 to
    0.28 rad) the bound exceeds the exact one by at most 0.04; a half-angle whose tangent point
    passes pi (patches of tiny maps) gets the line 1 instead."""
    h = math.atan2(sin_half, cos_half)
    out = []
    for delta in TANGENT_ANGLES:
        a = h + delta
        if a >= math.pi - 1e-6:
            out.append((0.0, 1.0))
            continue
        slope = math.sin(delta) / math.sin(a)
        out.append((slope, math.cos(delta) - slope * math.cos(a)))
    return out


def product_tables(density, grid=PRODUCT_GRID):
    """The product sampler's tables from a sampler's density table (``density[i, j]`` =
    ``pdf_omega * sin(theta)`` of pixel ``(i, j)``, nenv's ``tables()["density"]``), after
    ``nenv_core::product``: the map cut into ``cols x rows`` patches with edges on pixel edges,
    each with its share ``pi_p`` of the density, a bounding cone, and the ``pc`` table of its
    own pixels (a marginal CDF over its rows, a conditional CDF per row, padded with 1 to the
    largest patch so that one binary search of fixed length serves every patch)."""
    dens = np.asarray(density, dtype=np.float64)
    h, w = dens.shape
    cols, rows = min(grid[0], w), min(grid[1], h)
    ce, re_ = _edges(w, cols), _edges(h, rows)
    nc = max(ce[k + 1] - ce[k] for k in range(cols))
    nr = max(re_[k + 1] - re_[k] for k in range(rows))
    total = dens.sum()
    n = cols * rows
    marginal = np.ones((n, nr + 1))
    conditional = np.ones((n, nr, nc + 1))
    share = np.zeros(n)
    cones = []
    for pr in range(rows):
        for pc in range(cols):
            p = pr * cols + pc
            r0, r1, c0, c1 = re_[pr], re_[pr + 1], ce[pc], ce[pc + 1]
            block = dens[r0:r1, c0:c1]
            mass = block.sum(axis=1)
            share[p] = mass.sum() / total if total > 0 else 0.0
            m = np.cumsum(mass)
            marginal[p, 0] = 0.0
            marginal[p, 1:r1 - r0 + 1] = (m / m[-1] if m[-1] > 0
                                         else np.arange(1, r1 - r0 + 1) / (r1 - r0))
            marginal[p, r1 - r0] = 1.0
            for k in range(r1 - r0):
                c = np.cumsum(block[k])
                conditional[p, k, 0] = 0.0
                conditional[p, k, 1:c1 - c0 + 1] = (c / c[-1] if c[-1] > 0
                                                    else np.arange(1, c1 - c0 + 1) / (c1 - c0))
                conditional[p, k, c1 - c0] = 1.0
            cones.append(_cone(2 * math.pi * c0 / w, 2 * math.pi * c1 / w,
                               math.pi * r0 / h, math.pi * r1 / h))
    row_patch = np.repeat(np.arange(rows), np.diff(re_))
    col_patch = np.repeat(np.arange(cols), np.diff(ce))
    return {
        "cols": cols, "rows": rows, "col_edges": np.array(ce), "row_edges": np.array(re_),
        "patch_cols": nc, "patch_rows": nr, "share": share, "marginal": marginal,
        "conditional": conditional, "row_patch": row_patch, "col_patch": col_patch,
        "axis": np.array([c[0] for c in cones]), "cos_half": np.array([c[1] for c in cones]),
        "sin_half": np.array([c[2] for c in cones]),
        "tangents": np.array([_tangents(c[1], c[2]) for c in cones]),
        # The axes' angles: the centre (theta) of each patch row, (phi) of each patch column.
        "row_theta": np.array([math.pi * (re_[k] + re_[k + 1]) / (2 * h) for k in range(rows)]),
        "col_phi": np.array([math.pi * (ce[k] + ce[k + 1]) / w for k in range(cols)]),
    }


def _sampling_map(envmap, px, filt):
    """The map whose pixels the samplers' tables are built from: the pixels themselves for
    ``nearest`` (the radiance is constant per pixel), and each pixel's mean of the bilinear
    reconstruction for ``bilinear``, so that the density follows the radiance that ``eval``
    returns: with the raw pixels, the dim neighbours of a sun pixel would carry up to half of
    the sun's radiance (interpolated) at their own small density."""
    if filt == "nearest":
        return envmap, None
    import nenv

    filtered = np.ascontiguousarray(box_filtered(px), dtype=np.float32)
    from_pixels = getattr(nenv.EnvMap, "from_pixels", None)
    if from_pixels is not None:
        return from_pixels(filtered), None
    # Through a file (lossless float32 EXR) while the bindings build maps from files only.
    import tempfile

    with tempfile.TemporaryDirectory(prefix="nenv_envmap_") as d:
        path = os.path.join(d, "filtered.exr")
        mi.Bitmap(filtered).write(path)
        return _load_map(path), path


def _tables(envmap, kind, compensation, filename, temp=None):
    """nenv's sampler and its tables; warnings and errors about the temporary sampling map
    ``temp`` name the user's ``filename`` instead."""
    import nenv

    def rename(text):
        return text.replace(temp, filename) if temp else text

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            sampler = nenv.Sampler(envmap, kind, compensation=compensation)
            tables = sampler.tables()
        except Exception as e:
            raise PluginError(f"nenv_envmap: {rename(str(e))}") from e
    for w in caught:
        warnings.warn(rename(str(w.message)), w.category, stacklevel=3)
    return sampler, tables


def uv_of(d):
    """``(u, v)`` of a direction (need not be unit length): ``u`` in ``[0, 1)``, ``v`` in
    ``[0, 1]``; ``atan2`` for ``v`` too (accurate at the poles, where ``acos`` is not)."""
    u = dr.atan2(d.x, -d.z) * INV_TWO_PI
    u = u - dr.floor(u)
    u = dr.select(u >= 1.0, 0.0, u)
    r = dr.sqrt(dr.fma(d.x, d.x, d.z * d.z))
    return u, dr.atan2(r, d.y) * INV_PI


def make_class():
    """The emitter class for the active variant (``mi.Emitter`` is that variant's)."""
    variant = mi.variant()
    if variant is None:
        raise RuntimeError("nenv.mitsuba: set a Mitsuba variant first (mi.set_variant(...))")
    if not mi.is_rgb or mi.is_polarized:
        raise RuntimeError(
            f"nenv.mitsuba: the nenv_envmap emitter supports the RGB variants (scalar_rgb, "
            f"llvm_ad_rgb, cuda_ad_rgb), not {variant}"
        )
    jit = dr.is_jit_v(mi.Float)
    Float, Float64, UInt32 = mi.Float, mi.Float64, mi.UInt32
    if jit:
        def upload_f32(a):
            return Float(np.ascontiguousarray(a, dtype=np.float32).ravel())

        def upload_f64(a):
            return Float64(np.ascontiguousarray(a, dtype=np.float64).ravel())

        def upload_u32(a):
            return UInt32(np.ascontiguousarray(a, dtype=np.uint32).ravel())

        def gather(dtype, table, index, active=True):
            return dr.gather(dtype, table, index, active)
    else:
        def upload_f32(a):
            return dr.scalar.ArrayXf(np.ascontiguousarray(a, dtype=np.float32).ravel())

        def upload_f64(a):
            return dr.scalar.ArrayXf64(np.ascontiguousarray(a, dtype=np.float64).ravel())

        def upload_u32(a):
            return dr.scalar.ArrayXu(np.ascontiguousarray(a, dtype=np.uint32).ravel())

        def gather(dtype, table, index, active=True):
            return dtype(table[int(index)]) if active else dtype(0)

    ScalarBBox = getattr(mi, "ScalarBoundingBox3f", mi.BoundingBox3f)

    class Distribution:
        """One sampling distribution (nenv's tables), uploaded once."""

        def __init__(self, tables):
            self.kind = tables["kind"]
            self.width = int(tables["width"])
            self.height = int(tables["height"])
            self.fallback = bool(tables.get("fallback", False))
            if self.fallback:
                return
            w, h = self.width, self.height
            density = np.asarray(tables["density"], dtype=np.float32)
            if density.shape != (h, w):
                raise PluginError(f"nenv_envmap: density table of shape {density.shape}")
            self.sin_theta_min = float(tables.get("sin_theta_min", SIN_THETA_MIN))
            # At least 4e-6 in uv (16 times the rounding) on large maps.
            self.pull = tuple(min(0.25, max(EDGE_PULL, 4e-6 * n)) for n in (w, h))
            self.density = upload_f32(density)
            if self.kind == "pc":
                self.marginal = upload_f64(tables["marginal_cdf"])
                self.conditional = upload_f64(tables["conditional_cdf"])
            elif self.kind == "alias":
                self.row_q = upload_f32(tables["row_q"])
                self.row_alias = upload_u32(tables["row_alias"])
                self.col_q = upload_f32(tables["col_q"])
                self.col_alias = upload_u32(tables["col_alias"])
            else:
                raise PluginError(f"nenv_envmap: no Dr.Jit code for sampler `{self.kind}`")
            if jit:
                dr.eval(*[v for v in vars(self).values() if dr.is_array_v(v)])

        # -- the warps: a point of the unit square -> (row, col, offsets inside the pixel) --
        def _search(self, cdf, offset, n, x):
            """The largest ``k < n`` with ``cdf[offset + k] <= x`` (``x`` in ``[0, 1)``)."""
            k = dr.binary_search(1, n, lambda i: gather(Float64, cdf, offset + UInt32(i)) <= x)
            k = UInt32(k) - 1
            a = gather(Float64, cdf, offset + k)
            b = gather(Float64, cdf, offset + k + 1)
            t = dr.clip((x - a) / (b - a), 0.0, 1.0)
            return k, t

        def _slot(self, q_tab, a_tab, offset, n, x):
            """One alias table of ``n`` slots at ``offset`` sampled at ``x``."""
            s = x * n
            i = UInt32(dr.clip(dr.floor(s), 0, n - 1))
            f = s - Float64(i)
            q = Float64(gather(Float, q_tab, offset + i))
            own = (f < q) | (q >= 1.0)
            # (max: no division by zero in the lane that select drops; scalar floats raise)
            t = dr.select(own, f / dr.maximum(q, 1e-30), (f - q) / dr.maximum(1.0 - q, 1e-30))
            cell = dr.select(own, i, gather(UInt32, a_tab, offset + i))
            return cell, dr.clip(t, 0.0, 1.0)

        def sample(self, sample):
            """Local direction and solid-angle density of the point ``sample``."""
            if self.fallback:
                return mi.warp.square_to_uniform_sphere(sample), Float(1.0 / (4.0 * math.pi))
            w, h = self.width, self.height
            x = Float64(dr.clip(sample.x, 0.0, ONE_MINUS_EPS))
            y = Float64(dr.clip(sample.y, 0.0, ONE_MINUS_EPS))
            if self.kind == "pc":
                row, ty = self._search(self.marginal, UInt32(0), h, y)
                col, tx = self._search(self.conditional, row * (w + 1), w, x)
            else:
                row, ty = self._slot(self.row_q, self.row_alias, UInt32(0), h, y)
                col, tx = self._slot(self.col_q, self.col_alias, row * w, w, x)
            return self.place(row, col, tx, ty)

        def place(self, row, col, tx, ty):
            """Local direction and solid-angle density of the point ``(tx, ty)`` of pixel
            ``(row, col)``."""
            w = self.width
            d = self._direction(row, col, tx, ty)
            # Where float32 rounding put the direction into a neighbouring pixel (within about
            # 2.5e-7 in uv of an edge), pull the point 1e-3 of a pixel (at least 4e-6 in uv)
            # inside its own: then
            # `pdf_direction(ds.d) == ds.pdf` holds for every sample, and no sample lands in a
            # pixel of zero density.
            r2, c2 = self._locate(d)
            moved = (r2 != row) | (c2 != col)
            px, py = self.pull
            d2 = self._direction(row, col, dr.clip(tx, px, 1.0 - px), dr.clip(ty, py, 1.0 - py))
            d = dr.select(moved, d2, d)
            dens = gather(Float, self.density, row * w + col)
            r = dr.sqrt(dr.fma(d.x, d.x, d.z * d.z))
            return d, dens / dr.maximum(r / dr.norm(d), self.sin_theta_min)

        def _direction(self, row, col, tx, ty):
            u = Float((Float64(col) + tx) * (1.0 / self.width))
            v = Float((Float64(row) + ty) * (1.0 / self.height))
            sin_t, cos_t = dr.sincos(v * dr.pi)
            sin_p, cos_p = dr.sincos(u * (2.0 * dr.pi))
            return mi.Vector3f(sin_p * sin_t, cos_t, -cos_p * sin_t)

        def _locate(self, d):
            """The pixel (row, col) of local direction ``d``, the rule of ``pdf``."""
            u, v = uv_of(d)
            col = UInt32(dr.clip(u * self.width, 0, self.width - 1))
            row = UInt32(dr.clip(v * self.height, 0, self.height - 1))
            return row, col

        def pdf(self, d):
            """Solid-angle density at local direction ``d`` (need not be unit length)."""
            length = dr.norm(d)
            ok = (length > 0) & dr.isfinite(length)
            if self.fallback:
                return dr.select(ok, 1.0 / (4.0 * math.pi), 0.0)
            row, col = self._locate(d)
            r = dr.sqrt(dr.fma(d.x, d.x, d.z * d.z))
            sin_t = r / dr.select(ok, length, 1.0)
            dens = gather(Float, self.density, row * self.width + col, ok)
            return dr.select(ok, dens / dr.maximum(sin_t, self.sin_theta_min), 0.0)

    class Product:
        """The map times the cosine at the reference point (``sampler = "product"``), over the
        tables of :func:`product_tables` and the per-pixel density of ``dist``.

        Per reference point with unit normal ``n`` (local frame), patch ``p`` gets the bound
        ``B_p = max(floor, min(1, tangent lines in n . axis_p))`` (:func:`_tangents`: at least
        the largest ``n . d`` over the patch's cone, so over the patch; two fused multiply-adds,
        no square root); a point without a normal (not on a surface) gets
        ``B_p = 1``, the map alone. A patch is drawn with probability ``pi_p B_p / S``,
        ``S = sum_q pi_q B_q``, then a pixel from the patch's own ``pc`` table, placed as ``pc``
        places it. Density: ``pdf(d) = pdf_map(d) * B_p(d) / S``, the same expression (and the
        same bits) in ``sample`` and ``pdf``. The patch loop is unrolled at trace time over
        the patches of positive energy (their cones and shares are constants of the kernel).
        """

        def __init__(self, dist, tables, floor):
            self.dist = dist
            self.floor = float(floor)
            self.cols, self.rows = tables["cols"], tables["rows"]
            self.nc, self.nr = tables["patch_cols"], tables["patch_rows"]
            share = tables["share"].astype(np.float32)
            lines = tables["tangents"].astype(np.float32)
            f32 = np.float32
            self.row_axis = [(float(f32(math.sin(t))), float(f32(math.cos(t))))
                             for t in tables["row_theta"]]
            self.col_axis = [(float(f32(math.sin(p))), float(f32(math.cos(p))))
                             for p in tables["col_phi"]]
            self.patches = [
                (p, float(share[p]), [(float(a), float(b)) for a, b in lines[p]])
                for p in range(len(share)) if share[p] > 0
            ]
            self.marginal = upload_f64(tables["marginal"])
            self.conditional = upload_f64(tables["conditional"])
            self.row_edges = upload_u32(tables["row_edges"])
            self.col_edges = upload_u32(tables["col_edges"])
            self.row_patch = upload_u32(tables["row_patch"])
            self.col_patch = upload_u32(tables["col_patch"])
            if jit:
                dr.eval(self.marginal, self.conditional, self.row_edges, self.col_edges,
                        self.row_patch, self.col_patch)

        def normal(self, n):
            """Unit normal and whether there is one (a zero ``n``: no surface)."""
            length = dr.norm(n)
            has = (length > 0.5) & dr.isfinite(length)
            return dr.select(has, n / dr.select(has, length, 1.0), 0.0), has

        def bounds(self, n, has):
            """``[(p, B_p, pi_p B_p)]`` over the patches of positive energy, and ``S``
            (float32: ``pdf`` and ``sample`` evaluate the same expressions)."""
            # n . axis = sin(theta_r) (n_x sin(phi_c) - n_z cos(phi_c)) + n_y cos(theta_r)
            across = [dr.fma(n.x, sp, -(n.z * cp)) for sp, cp in self.col_axis]
            up = [n.y * ct for _, ct in self.row_axis]
            # Without a normal every bound is 1 (the map alone): max(1, ...) = 1.
            least = dr.select(has, self.floor, 1.0)
            out = []
            total = Float(0.0)
            for p, share, lines in self.patches:
                pr, pc = divmod(p, self.cols)
                c = dr.fma(self.row_axis[pr][0], across[pc], up[pr])
                b = 1.0
                for slope, intercept in lines:
                    b = dr.minimum(b, dr.fma(c, slope, intercept))
                b = dr.maximum(b, least)
                wgt = b * share
                total = total + wgt
                out.append((p, b, wgt))
            return out, total

        @staticmethod
        def scale(pdf_map, b, total):
            return Float(Float64(pdf_map) * (Float64(b) / Float64(total)))

        def sample(self, n_local, sample):
            n, has = self.normal(n_local)
            patches, total = self.bounds(n, has)
            x = Float64(dr.clip(sample.x, 0.0, ONE_MINUS_EPS))
            y = dr.clip(sample.y, 0.0, ONE_MINUS_EPS)
            target = y * total
            # The last patch whose start is at most the target (every listed patch has a
            # positive weight, so it is the one whose interval holds the target; one that
            # rounding put at or past the end goes to the last).
            cum = Float(0.0)
            chosen, before = UInt32(self.patches[0][0]), Float(0.0)
            weight, bound = Float(1.0), Float(1.0)
            for p, b, wgt in patches:
                hit = cum <= target
                chosen = dr.select(hit, p, chosen)
                before = dr.select(hit, cum, before)
                weight = dr.select(hit, wgt, weight)
                bound = dr.select(hit, b, bound)
                cum = cum + wgt
            # The point inside the patch, from the exact product y * S (float64).
            ty = (Float64(y) * Float64(total) - Float64(before)) / Float64(weight)
            ty = dr.clip(ty, 0.0, float(np.nextafter(1.0, 0.0)))
            pr = chosen // self.cols
            pc = chosen - pr * self.cols
            d = self.dist
            k, ty = d._search(self.marginal, chosen * (self.nr + 1), self.nr, ty)
            j, tx = d._search(self.conditional, (chosen * self.nr + k) * (self.nc + 1),
                              self.nc, x)
            row = gather(UInt32, self.row_edges, pr) + k
            col = gather(UInt32, self.col_edges, pc) + j
            dl, pdf_map = d.place(row, col, tx, ty)
            return dl, self.scale(pdf_map, bound, total)

        def pdf(self, n_local, dl):
            n, has = self.normal(n_local)
            patches, total = self.bounds(n, has)
            row, col = self.dist._locate(dl)
            p = (gather(UInt32, self.row_patch, row) * self.cols
                 + gather(UInt32, self.col_patch, col))
            bound = Float(0.0)
            for q, b, _ in patches:
                bound = dr.select(p == q, b, bound)
            return self.scale(self.dist.pdf(dl), bound, total)

    class NenvEnvmap(mi.Emitter):
        """Environment map emitter sampled with nenv's exact tables (see ``nenv.mitsuba``)."""

        def __init__(self, props):
            mi.Emitter.__init__(self, props)
            if "filename" not in props:
                raise PluginError("nenv_envmap: the parameter `filename` is required")
            self.filename = _resolve(props.get("filename"))
            self.kind = str(props.get("sampler", "alias"))
            if self.kind not in SAMPLERS:
                raise PluginError(
                    f"nenv_envmap: sampler must be one of {', '.join(SAMPLERS)}, "
                    f"not `{self.kind}`"
                )
            self.filter = str(props.get("filter", "bilinear"))
            if self.filter not in FILTERS:
                raise PluginError(
                    f"nenv_envmap: filter must be one of {', '.join(FILTERS)}, "
                    f"not `{self.filter}`"
                )
            self.compensation = parse_compensation(props.get("compensation", True))
            floor = props.get("product_floor", PRODUCT_FLOOR)
            try:
                floor = float(floor)
            except (TypeError, ValueError):
                floor = math.nan
            if not (0.0 < floor <= 1.0):
                raise PluginError(
                    "nenv_envmap: product_floor must be a number in (0, 1], not "
                    f"{props.get('product_floor')!r}"
                )
            self.product_floor = floor
            scale = float(props.get("scale", 1.0))
            if not math.isfinite(scale):
                raise PluginError(f"nenv_envmap: scale must be finite, not {scale}")

            self.envmap = _load_map(self.filename)
            px = _pixels(self.envmap, self.filename)
            self.sampling_map, self._temp = _sampling_map(self.envmap, px, self.filter)
            # The product sampler works on pc's per-pixel density (and its tables for the
            # full distribution of sample_ray).
            self.table_kind = "pc" if self.kind == "product" else self.kind
            self.sampler, tables = _tables(self.sampling_map, self.table_kind,
                                           self.compensation, self.filename, self._temp)
            self.compensation_level = getattr(self.sampler, "compensation_level", None)
            self.dist = Distribution(tables)
            self.product = None
            if self.kind == "product" and not self.dist.fallback:
                self.product = Product(self.dist, product_tables(tables["density"]), floor)
            # The full distribution, for the strategies that MIS does not combine with BSDF
            # sampling (sample_ray): built when first needed.
            self._full = self.dist if self.compensation == "off" else None

            h, w, _ = px.shape
            self.res = (w, h)
            # One halo column on each side (copies of the opposite edge) makes the texture's
            # clamped lookup periodic in u, as nenv's bilinear lookup is.
            halo = np.concatenate([px[:, -1:], px, px[:, :1]], axis=1)
            mode = dr.FilterMode.Linear if self.filter == "bilinear" else dr.FilterMode.Nearest
            self.texture = mi.Texture2f(
                mi.TensorXf(halo), use_accel=True, migrate=jit,
                filter_mode=mode, wrap_mode=dr.WrapMode.Clamp,
            )

            self.scale = Float(scale)
            self.to_world = self.world_transform()
            self.to_local = self.to_world.inverse()
            self.attached = False
            self.bsphere_center = mi.Point3f(0.0)
            self.bsphere_radius = Float(FALLBACK_RADIUS)
            self._make_opaque()
            self.m_flags = mi.EmitterFlags.Infinite | mi.EmitterFlags.SpatiallyVarying

        def _make_opaque(self):
            if jit:
                dr.make_opaque(self.scale, self.bsphere_center, self.bsphere_radius)

        # -- the scene's bounding sphere --
        def set_scene(self, scene):
            """Takes the scene's bounding sphere, by the rule of Mitsuba's ``envmap``.

            Mitsuba calls ``set_scene`` of C++ emitters when it builds a scene, but not of
            Python ones; ``nenv.mitsuba.attach(scene)`` (and ``nenv.mitsuba.load_file`` /
            ``load_dict`` / ``load_string``) call this method.
            """
            bbox = scene.bbox()
            eps = RAY_EPSILON
            if bbox.valid():
                s = bbox.bounding_sphere()
                center = [float(c) for c in s.center]
                radius = max(eps, float(s.radius) * (1.0 + eps))
            else:
                center, radius = [0.0, 0.0, 0.0], eps
            self.bsphere_center = mi.Point3f(*center)
            self.bsphere_radius = Float(radius)
            self.attached = True
            self._make_opaque()

        # -- radiance --
        def _radiance(self, d, active=True):
            """Radiance (with ``scale``) towards local direction ``d``."""
            w = self.res[0]
            length = dr.norm(d)
            ok = (length > 0) & dr.isfinite(length) & active
            u, v = uv_of(d)
            # Texel j of the map is column j + 1 of the halo texture.
            uh = (u * w + 1.0) * (1.0 / (w + 2))
            rgb = self.texture.eval(mi.Point2f(uh, v), active=ok)
            return dr.select(ok, mi.Color3f(rgb[0], rgb[1], rgb[2]) * self.scale, 0.0)

        def _radiance_uv(self, uv, active=True):
            w = self.res[0]
            u = uv.x - dr.floor(uv.x)
            uh = (u * w + 1.0) * (1.0 / (w + 2))
            rgb = self.texture.eval(mi.Point2f(uh, dr.clip(uv.y, 0.0, 1.0)), active=active)
            return dr.select(active, mi.Color3f(rgb[0], rgb[1], rgb[2]) * self.scale, 0.0)

        def eval(self, si, active=True):
            return self._radiance(self.to_local @ (-si.wi), active)

        def eval_direction(self, it, ds, active=True):
            return self._radiance(self.to_local @ ds.d, active)

        # -- sampling --
        def sample_direction(self, it, sample, active=True):
            if self.product is not None:
                d_local, pdf = self.product.sample(self.to_local @ mi.Vector3f(it.n), sample)
            else:
                d_local, pdf = self.dist.sample(sample)
            d = self.to_world @ d_local
            # Past the scene's bounding sphere, also from points outside it (a sensor).
            radius = dr.maximum(self.bsphere_radius, dr.norm(it.p - self.bsphere_center))
            dist = 2.0 * radius
            ok = active & (pdf > 0)
            ds = mi.DirectionSample3f()
            ds.p = it.p + d * dist
            ds.n = -d
            ds.uv = mi.Point2f(*uv_of(d_local))
            ds.time = it.time
            ds.pdf = dr.select(ok, pdf, 0.0)
            ds.delta = mi.Bool(False)
            ds.d = d
            ds.dist = dist
            if jit:
                ds.emitter = mi.EmitterPtr(self)
            else:
                ds.emitter = self
            weight = self._radiance(d_local, ok) / dr.select(ok, pdf, 1.0)
            return ds, dr.select(ok, weight, 0.0)

        def pdf_direction(self, it, ds, active=True):
            if self.product is not None:
                pdf = self.product.pdf(self.to_local @ mi.Vector3f(it.n), self.to_local @ ds.d)
            else:
                pdf = self.dist.pdf(self.to_local @ ds.d)
            return dr.select(active, pdf, 0.0)

        def _full_distribution(self):
            if self._full is None:
                _, tables = _tables(self.sampling_map, self.table_kind, "off", self.filename,
                                   self._temp)
                self._full = Distribution(tables)
            return self._full

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            # Light tracing has no BSDF strategy to combine with: the full distribution.
            if not self.attached:
                warnings.warn(
                    "nenv_envmap: sample_ray before the scene's bounding sphere is known: "
                    "load the scene with nenv.mitsuba.load_file/load_dict/load_string or call "
                    "nenv.mitsuba.attach(scene)",
                    RuntimeWarning,
                    stacklevel=2,
                )
            d_local, pdf = self._full_distribution().sample(sample3)
            d = self.to_world @ d_local  # towards the map
            ok = active & (pdf > 0)
            offset = mi.warp.square_to_uniform_disk_concentric(sample2)
            perp = mi.Frame3f(d).to_world(mi.Vector3f(offset.x, offset.y, 0.0))
            r = self.bsphere_radius
            origin = self.bsphere_center + (perp + d) * r
            ray = mi.Ray3f(origin, -d, time, mi.Color0f())
            weight = self._radiance(d_local, ok) * (dr.pi * r * r / dr.select(ok, pdf, 1.0))
            return ray, dr.select(ok, weight, 0.0)

        def sample_wavelengths(self, si, sample, active=True):
            return mi.Color0f(), self._radiance_uv(si.uv, active)

        def pdf_wavelengths(self, wavelengths, active=True):
            if jit:
                return dr.zeros(mi.Spectrum)
            raise NotImplementedError("nenv_envmap: pdf_wavelengths (RGB variants)")

        def sample_position(self, time, sample, active=True):
            if jit:
                # May be traced by Mitsuba's virtual-call recording without being used (as
                # in Mitsuba's envmap).
                return dr.zeros(mi.PositionSample3f), dr.nan
            raise NotImplementedError("nenv_envmap: sample_position")

        def pdf_position(self, ps, active=True):
            if jit:
                return Float(0.0)
            raise NotImplementedError("nenv_envmap: pdf_position")

        def bbox(self):
            # Infinitely far: no region of space.
            return ScalarBBox()

        def traverse(self, callback):
            callback.put("scale", self.scale, mi.ParamFlags.NonDifferentiable)

        def parameters_changed(self, keys):
            self._make_opaque()

        def to_string(self):
            return (
                f"NenvEnvmap[filename=\"{self.filename}\", res={self.res[0]}x{self.res[1]}, "
                f"sampler={self.kind}, compensation={self.compensation}, "
                f"product_floor={self.product_floor}, "
                f"filter={self.filter}, attached={self.attached}]"
            )

    NenvEnvmap.Distribution = Distribution
    return NenvEnvmap
