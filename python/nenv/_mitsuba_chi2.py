"""Mitsuba's chi-square test (``mitsuba.chi2``) for the ``nenv_envmap`` emitter.

``mitsuba.chi2.ChiSquareTest`` bins samples in cells of a parameter domain and gets each cell's
expected count by integrating ``pdf_func`` over it with the trapezoid rule. Mitsuba's own
``envmap`` has a continuous (bilinear) density, for which that works in its ``SphericalDomain``.
nenv's density is constant on each pixel in ``(u, v)`` and jumps at pixel edges (by 10^4 next
to a sun), so cells of ``(phi, cos theta)`` that straddle pixel edges are integrated with an
error larger than the test's resolution, and points of the trapezoid rule that lie on a cell's
edge fall on either side of the pixel edge by float rounding: the test would then reject exact
samplers (or pass by chance).

Here, instead:

- :class:`PixelDomain` parameterizes the sphere by ``(u, v)`` in ``[0, 1]^2`` (through the
  emitter's ``to_world``), and the test's cells are the map's pixels, each split ``k x k``,
  so no cell straddles a pixel edge;
- :class:`PixelChiSquareTest` takes the expected count of a cell as
  ``pdf_uv(centre) * area * N`` with ``pdf_uv = pdf_direction * 2 pi^2 sin(theta)``: exact for
  a density constant on each cell in ``(u, v)``, which the emitter's is (a test checks that
  ``pdf_direction * sin(theta)`` is the same at random points of each pixel), evaluated at the
  cell's centre, far from every pixel edge.

Everything else (sampling through the emitter, the histogram, the pooling of small cells, the
p-value and the Sidak correction) is Mitsuba's ``ChiSquareTest``.
"""

import math
import time

import drjit as dr
import mitsuba as mi
from mitsuba.chi2 import ChiSquareTest

from ._mitsuba_emitter import uv_of

TWO_PI_SQ = 2.0 * math.pi * math.pi


class PixelDomain:
    """The sphere as ``(u, v)`` in ``[0, 1]^2``, in the frame of ``to_world``."""

    def __init__(self, to_world=None):
        self.to_world = to_world
        self.to_local = None if to_world is None else to_world.inverse()

    def bounds(self):
        return mi.ScalarBoundingBox2f([0.0, 0.0], [1.0, 1.0])

    def aspect(self):
        return 2.0

    def map_forward(self, p):
        sin_t, cos_t = dr.sincos(p.y * dr.pi)
        sin_p, cos_p = dr.sincos(p.x * (2.0 * dr.pi))
        d = mi.Vector3f(sin_p * sin_t, cos_t, -cos_p * sin_t)
        return d if self.to_world is None else self.to_world @ d

    def map_backward(self, d):
        if self.to_local is not None:
            d = self.to_local @ d
        u, v = uv_of(d)
        return mi.Vector2f(u, v)

    def jacobian(self, p):
        """``d omega / (du dv)`` at ``p``."""
        return TWO_PI_SQ * dr.sin(p.y * dr.pi)


class PixelChiSquareTest(ChiSquareTest):
    """``ChiSquareTest`` over the pixels of a ``width x height`` map, each split
    ``split x split``, with exact expected counts (see the module documentation)."""

    def __init__(self, domain, sample_func, pdf_func, width, height, split=2, **kwargs):
        super().__init__(domain, sample_func, pdf_func, **kwargs)
        self.res = mi.ScalarVector2u(width * split, height * split)

    def tabulate_pdf(self):
        self.histogram_start = time.time()
        cells = self.res.x * self.res.y
        index = dr.arange(mi.UInt32, cells)
        y = index // self.res.x
        x = index - y * self.res.x
        size = mi.Vector2f(1.0 / self.res.x, 1.0 / self.res.y)
        p = mi.Vector2f((mi.Float(x) + 0.5) * size.x, (mi.Float(y) + 0.5) * size.y)
        dens = self.pdf_func(self.domain.map_forward(p)) * self.domain.jacobian(p)
        self.pdf = dens * (size.x * size.y * self.sample_count)
        dr.eval(self.pdf)
        self.pdf_sum = dr.sum(self.pdf) / self.sample_count
        if not dr.min(self.pdf)[0] >= 0:
            self._log("Failure: Encountered a cell with a negative PDF value")
            self.fail = True
        self.histogram_end = time.time()


def emitter_chi2(emitter, width, height, sample_count=2_000_000, split=2, seed=0, normal=None):
    """A :class:`PixelChiSquareTest` of ``emitter.sample_direction`` against
    ``emitter.pdf_direction`` for a reference point with geometric normal ``normal`` (world
    frame; none: a point off surfaces); call ``.run()`` on it."""
    it = dr.zeros(mi.Interaction3f)
    if normal is not None:
        it.n = mi.Normal3f(*[float(c) for c in normal])

    def sample(s):
        ds, _ = emitter.sample_direction(it, mi.Point2f(s.x, s.y))
        return ds.d

    def pdf(d):
        ds = dr.zeros(mi.DirectionSample3f, dr.width(d))
        ds.d = d
        return emitter.pdf_direction(it, ds)

    return PixelChiSquareTest(
        PixelDomain(emitter.world_transform()), sample, pdf, width, height, split=split,
        sample_count=sample_count, seed=seed,
    )
