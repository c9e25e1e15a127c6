import numpy as np
import torch
from conftest import perturbed_flow

from nenv_train.configs import FlowConfig
from nenv_train.flow import Flow

CFG = FlowConfig(couplings=2, hidden=16, blocks=1, bins=8)


def test_untrained_flow_is_uniform():
    flow = Flow(CFG).eval()
    uv = torch.rand(1000, 2)
    assert torch.max(torch.abs(flow.log_prob(uv))) < 1e-5
    s, lp = flow.sample(uv)
    assert torch.allclose(s, uv, atol=1e-5)


def test_density_integrates_to_one():
    for couplings, enc, circular in ((2, "linear", True), (2, "linear", False), (3, "fourier", True)):
        cfg = FlowConfig(couplings=couplings, hidden=16, blocks=1, bins=8, circular_u=circular,
                         encoding=enc, fourier_features=3)
        # peaks of 16-40 times the mean: steep, and still resolved by 512 x 512 midpoints
        flow = perturbed_flow(cfg, scale=0.2 if couplings == 2 else 0.1, seed=couplings)
        n = 512
        c = (torch.arange(n, dtype=torch.float64) + 0.5) / n
        vv, uu = torch.meshgrid(c, c, indexing="ij")
        uv = torch.stack([uu.ravel(), vv.ravel()], 1).float()
        with torch.no_grad():
            p = torch.exp(flow.log_prob(uv).double())
        integral = float(p.mean())
        assert abs(integral - 1.0) <= 1e-3, integral
        assert float(p.max()) > 4.0  # really not uniform


def test_circular_flow_is_continuous_across_the_seam():
    """u = 0 and u = 1 are one azimuth: with circular_u the density and the sampler agree there."""
    v = torch.linspace(0.0, 1.0, 257)
    for circular, enc in ((True, "linear"), (True, "fourier"), (False, "linear")):
        cfg = FlowConfig(couplings=3, hidden=16, blocks=1, bins=8, circular_u=circular, encoding=enc,
                         fourier_features=4)
        flow = perturbed_flow(cfg, 0.3)
        with torch.no_grad():
            at0 = flow.log_prob(torch.stack([torch.zeros_like(v), v], 1))
            at1 = flow.log_prob(torch.stack([torch.ones_like(v), v], 1))
            near5 = flow.log_prob(torch.stack([torch.full_like(v, 1.0 - 1e-5), v], 1))
            near6 = flow.log_prob(torch.stack([torch.full_like(v, 1.0 - 1e-6), v], 1))
        jump = float(torch.max(torch.abs(at0 - at1)))
        if circular:
            assert jump < 1e-4, jump
            # and continuous, not just equal: the difference to u = 0 shrinks with the distance
            # (a seam would leave a step that does not)
            d5 = float(torch.max(torch.abs(near5 - at0)))
            d6 = float(torch.max(torch.abs(near6 - at0)))
            assert d6 < 0.2 * d5 + 1e-3, (d5, d6)
        else:
            assert jump > 1e-2, jump  # the bounded spline has a seam


def test_sample_and_pdf_agree_and_invert():
    flow = perturbed_flow(CFG, scale=0.3)
    z = torch.rand(5000, 2, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        uv, lp = flow.sample(z)
        x, lq = flow.transform(uv)
    assert torch.max(torch.abs(lp - lq)) < 1e-3
    assert torch.max(torch.abs(x - z)) < 1e-4


def test_float32_spline_precision_is_scoped():
    flow = perturbed_flow(CFG, scale=0.3)
    uv = torch.rand(2000, 2, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        ref = flow.log_prob(uv)
        with flow.spline_precision(torch.float32):
            assert all(c.spline_dtype == torch.float32 for c in flow.couplings)
            lo = flow.log_prob(uv)
    assert all(c.spline_dtype == torch.float64 for c in flow.couplings)
    assert torch.max(torch.abs(lo - ref)) < 1e-3


def test_log_det_matches_autograd_jacobian():
    flow = perturbed_flow(CFG, scale=0.3).double()
    uv = torch.rand(200, 2, dtype=torch.float64)
    lp = flow.log_prob(uv)

    def t(x):
        for c in flow.couplings:
            x, _ = c(x)
        return x

    for i in range(0, 200, 20):
        jac = torch.autograd.functional.jacobian(lambda a: t(a.unsqueeze(0)).squeeze(0), uv[i])
        assert abs(float(torch.log(torch.abs(torch.det(jac)))) - float(lp[i].detach())) < 1e-8


def test_boundary_inputs_are_finite():
    flow = perturbed_flow(CFG, scale=1.0)
    e = 2.0**-24
    pts = torch.tensor([[0, 0], [1, 1], [0, 1], [1, 0], [1 - e, 1 - e], [e, e], [0.5, 0], [0, 0.5], [-1, 2]],
                       dtype=torch.float32)
    with torch.no_grad():
        uv, lp = flow.sample(pts)
        lq = flow.log_prob(pts)
    for t in (uv, lp, lq):
        assert torch.all(torch.isfinite(t))
    assert torch.all((uv >= 0) & (uv <= 1))
    assert np.isfinite(lq.numpy()).all()
