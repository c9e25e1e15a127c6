import numpy as np
import pytest
import torch

from nenv_train import spline

MINS = (1e-3, 1e-3, 1e-3)


def params(n, k, scale, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [scale * torch.randn(n, m, generator=g, dtype=dtype) for m in (k, k, k + 1)]


# In float32 the round trip loses ulp(y) / slope: a spline whose slope reaches the minimum (1e-3)
# cannot round-trip to 1e-5 through a float32 y. Moderate parameters in float32, steep in float64.
@pytest.mark.parametrize(
    "dtype,scale,tol,ld_tol", [(torch.float32, 0.5, 1e-5, 3e-4), (torch.float64, 3.0, 1e-10, 1e-8)]
)
def test_forward_then_inverse_is_identity(dtype, scale, tol, ld_tol):
    n, k = 20000, 16
    rw, rh, rd = params(n, k, scale, dtype)
    x = torch.rand(n, dtype=dtype, generator=torch.Generator().manual_seed(1))
    y, ld = spline.rq_forward(x, rw, rh, rd, *MINS)
    x2, ld2 = spline.rq_inverse(y, rw, rh, rd, *MINS)
    assert torch.max(torch.abs(x2 - x)) <= tol
    assert torch.max(torch.abs(ld + ld2)) <= ld_tol
    # and the other way round
    x3, _ = spline.rq_inverse(x, rw, rh, rd, *MINS)
    y3, _ = spline.rq_forward(x3, rw, rh, rd, *MINS)
    assert torch.max(torch.abs(y3 - x)) <= tol


def test_log_derivative_matches_autograd():
    n, k = 4000, 12
    rw, rh, rd = params(n, k, 1.5, torch.float64)
    x = torch.rand(n, dtype=torch.float64).requires_grad_(True)
    y, ld = spline.rq_forward(x, rw, rh, rd, *MINS)
    (dy,) = torch.autograd.grad(y.sum(), x)
    assert torch.allclose(ld, torch.log(dy), atol=1e-9)
    yq = torch.rand(n, dtype=torch.float64).requires_grad_(True)
    xq, ldq = spline.rq_inverse(yq, rw, rh, rd, *MINS)
    (dx,) = torch.autograd.grad(xq.sum(), yq)
    assert torch.allclose(ldq, torch.log(dx), atol=1e-7)


def test_spline_maps_unit_interval_onto_itself_monotonically():
    rw, rh, rd = params(1, 8, 2.0, torch.float64)
    x = torch.linspace(0, 1, 10001, dtype=torch.float64)
    y, _ = spline.rq_forward(x, *(t.expand(x.shape[0], -1) for t in (rw, rh, rd)), *MINS)
    assert y[0] == 0.0 and y[-1] == 1.0
    assert torch.all(y[1:] >= y[:-1])


def test_identity_initialisation():
    n, k = 100, 8
    zeros = [torch.zeros(n, m) for m in (k, k)] + [torch.full((n, k + 1), spline.identity_derivative_bias(1e-3))]
    x = torch.rand(n)
    y, ld = spline.rq_forward(x, *zeros, *MINS)
    assert torch.allclose(y, x, atol=1e-6) and torch.allclose(ld, torch.zeros(n), atol=1e-5)


@pytest.mark.parametrize("scale", [0.0, 1.0, 5.0, 30.0])
def test_boundary_and_knot_inputs_are_finite(scale):
    k = 16
    rw, rh, rd = params(1, k, scale)
    _, xk, _, yk, _ = spline.spline_params(rw, rh, rd, *MINS)
    special = [0.0, 1.0, 1.0 - 2.0**-24, 2.0**-24, -0.5, 1.5]
    for knots in (xk, yk):
        pts = torch.tensor(special + knots[0].float().tolist(), dtype=torch.float32)
        # also the float32 neighbours of every knot
        pts = torch.cat([pts, torch.nextafter(pts, torch.tensor(2.0)), torch.nextafter(pts, torch.tensor(-1.0))])
        P = [t.expand(pts.shape[0], -1) for t in (rw, rh, rd)]
        for fn in (spline.rq_forward, spline.rq_inverse):
            out, ld = fn(pts, *P, *MINS)
            assert torch.all(torch.isfinite(out)) and torch.all(torch.isfinite(ld))
            assert torch.all((out >= 0) & (out <= 1))
    # exactly on a knot the spline hits the matching knot of the other side
    P = [t.expand(xk.shape[1], -1) for t in (rw, rh, rd)]
    y, _ = spline.rq_forward(xk[0].float(), *P, *MINS)
    assert np.allclose(y.numpy(), yk[0].numpy(), atol=1e-6)


def test_too_large_minimum_bin_size_is_rejected():
    rw, rh, rd = params(1, 8, 1.0)
    with pytest.raises(ValueError):
        spline.rq_forward(torch.rand(1), rw, rh, rd, 0.2, 1e-3, 1e-3)


def test_circular_spline_has_equal_end_derivatives_and_round_trips():
    n, k = 5000, 12
    g = torch.Generator().manual_seed(2)
    rw, rh, rd = (2.0 * torch.randn(n, k, generator=g, dtype=torch.float64) for _ in range(3))
    _, _, _, _, d = spline.spline_params(rw, rh, rd, *MINS)
    assert d.shape == (n, k + 1) and torch.equal(d[:, 0], d[:, -1])
    # the derivative at 0 and at 1 of each spline is d_0 = d_K
    _, l0 = spline.rq_forward(torch.zeros(n, dtype=torch.float64), rw, rh, rd, *MINS)
    _, l1 = spline.rq_forward(torch.ones(n, dtype=torch.float64), rw, rh, rd, *MINS)
    assert torch.allclose(l0, l1, atol=1e-9)
    x = torch.rand(n, dtype=torch.float64, generator=g)
    y, ld = spline.rq_forward(x, rw, rh, rd, *MINS)
    x2, ld2 = spline.rq_inverse(y, rw, rh, rd, *MINS)
    assert torch.max(torch.abs(x2 - x)) <= 1e-10 and torch.max(torch.abs(ld + ld2)) <= 1e-8
    # a bounded spline with the same widths and heights generally has different end derivatives
    rd_b = torch.cat([rd, 2.0 * torch.randn(n, 1, generator=g, dtype=torch.float64)], 1)
    _, b0 = spline.rq_forward(torch.zeros(n, dtype=torch.float64), rw, rh, rd_b, *MINS)
    _, b1 = spline.rq_forward(torch.ones(n, dtype=torch.float64), rw, rh, rd_b, *MINS)
    assert torch.mean((torch.abs(b0 - b1) > 1e-3).double()) > 0.9


def test_float32_arithmetic_when_asked():
    rw, rh, rd = params(100, 8, 1.0)
    x = torch.rand(100)
    y64, _ = spline.rq_forward(x, rw, rh, rd, *MINS)
    y32, _ = spline.rq_forward(x, rw, rh, rd, *MINS, dtype=torch.float32)
    assert y64.dtype == y32.dtype == torch.float32
    assert torch.max(torch.abs(y64 - y32)) < 1e-5
