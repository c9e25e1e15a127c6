import numpy as np
import torch
from conftest import perturbed_flow

from nenv_train.flow import Flow, FlowConfig

CFG = FlowConfig(couplings=2, hidden=16, blocks=1, bins=8)


def test_untrained_flow_is_uniform():
    flow = Flow(CFG).eval()
    uv = torch.rand(1000, 2)
    assert torch.max(torch.abs(flow.log_prob(uv))) < 1e-5
    s, lp = flow.sample(uv)
    assert torch.allclose(s, uv, atol=1e-5)


def test_density_integrates_to_one():
    for couplings, fourier in ((2, 0), (3, 3)):
        cfg = FlowConfig(couplings=couplings, hidden=16, blocks=1, bins=8,
                         encoding="fourier" if fourier else "linear", fourier_features=fourier)
        flow = perturbed_flow(cfg, scale=0.3 if couplings == 2 else 0.1, seed=couplings)
        n = 1024
        c = (torch.arange(n, dtype=torch.float64) + 0.5) / n
        vv, uu = torch.meshgrid(c, c, indexing="ij")
        uv = torch.stack([uu.ravel(), vv.ravel()], 1).float()
        with torch.no_grad():
            p = torch.exp(flow.log_prob(uv).double())
        integral = float(p.mean())
        assert abs(integral - 1.0) <= 1e-3, integral
        assert float(p.max()) > 1.5  # really not uniform


def test_sample_and_pdf_agree_and_invert():
    flow = perturbed_flow(CFG, scale=0.3)
    z = torch.rand(5000, 2, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        uv, lp = flow.sample(z)
        lq = flow.log_prob(uv)
        x = uv
        for c in flow.couplings:
            x, _ = c(x)
    assert torch.max(torch.abs(lp - lq)) < 1e-3
    assert torch.max(torch.abs(x - z)) < 1e-4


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
