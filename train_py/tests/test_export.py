import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from conftest import perturbed_flow

from nenv_train import export as ex
from nenv_train.configs import FlowConfig, SirenConfig
from nenv_train.export import FILES, ExportError, check_parity, export_graphs, golden_values, within_tolerance
from nenv_train.flow import FlowPdf, FlowSample
from nenv_train.siren import Radiance, Siren


def _radiance(seed=0, grid=(16, 8)):
    torch.manual_seed(seed)
    siren = Siren(SirenConfig(hidden=16, layers=2)).eval()
    index = np.array([3, 40, 41, 127])
    residual = np.array([[100.0, 90.0, 80.0], [5.0, 5.0, 5.0], [0.5, 0.0, 1.0], [7.0, 8.0, 9.0]], np.float32)
    return Radiance(siren, grid, index, residual).eval()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("model")
    # Moderate weights: the density is far from uniform but not steep.
    flow = perturbed_flow(FlowConfig(couplings=2, hidden=16, blocks=2, bins=8), scale=0.1)
    with torch.no_grad():
        assert float(flow.log_prob(torch.rand(4096, 2)).std()) > 0.1  # not near uniform
    radiance = _radiance()
    info = export_graphs(out, flow, radiance)
    return out, flow, radiance, info


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_graphs_are_valid_default_domain_float32(exported):
    out, *_ = exported
    for _key, name in FILES.items():
        m = onnx.load(str(out / name))
        onnx.checker.check_model(m, full_check=True)
        assert {i.domain for i in m.opset_import} <= {"", "ai.onnx"}
        assert all(n.domain in ("", "ai.onnx") for n in m.graph.node)
        assert [i.version for i in m.opset_import if i.domain in ("", "ai.onnx")] == [17]
        for v in list(m.graph.input) + list(m.graph.output):
            assert v.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
            assert v.type.tensor_type.shape.dim[0].dim_param  # dynamic batch
    names = lambda p: ([i.name for i in _session(p).get_inputs()], [o.name for o in _session(p).get_outputs()])
    assert names(out / "flow_sample.onnx") == (["z"], ["uv", "log_pdf_uv"])
    assert names(out / "flow_pdf.onnx") == (["uv"], ["log_pdf_uv", "z"])
    assert names(out / "radiance.onnx") == (["uv"], ["rgb"])


@pytest.mark.parametrize("n", [1, 4097])
def test_onnx_matches_pytorch(exported, n):
    out, flow, radiance, _ = exported
    x = torch.rand(n, 2, generator=torch.Generator().manual_seed(n))
    x[:4] = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0 - 2**-24, 0.5]])[: min(4, n)]
    with torch.no_grad():
        uv, lp = flow.sample(x)
        z, lq = flow.transform(x)
        rgb = radiance(x)
    ouv, olp = _session(out / "flow_sample.onnx").run(None, {"z": x.numpy()})
    olq, oz = _session(out / "flow_pdf.onnx").run(None, {"uv": x.numpy()})
    (orgb,) = _session(out / "radiance.onnx").run(None, {"uv": x.numpy()})
    assert ouv.shape == (n, 2) and olp.shape == (n,) and olq.shape == (n,) and oz.shape == (n, 2)
    assert orgb.shape == (n, 3)
    assert np.all(np.abs(olp - lp.numpy()) <= 1e-5 * np.maximum(1.0, np.abs(lp.numpy())))
    assert np.all(np.abs(olq - lq.numpy()) <= 1e-5 * np.maximum(1.0, np.abs(lq.numpy())))
    assert np.max(np.abs(ouv - uv.numpy())) <= 1e-6
    assert np.max(np.abs(oz - z.numpy())) <= 1e-6
    assert np.all(np.abs(orgb - rgb.numpy()) <= 1e-5 * np.maximum(1.0, np.abs(rgb.numpy())))
    assert np.all(orgb >= 0)


def test_flow_pdf_z_inverts_flow_sample(exported):
    out, *_ = exported
    z = np.random.default_rng(0).random((2000, 2)).astype(np.float32)
    uv, lp = _session(out / "flow_sample.onnx").run(None, {"z": z})
    lq, z2 = _session(out / "flow_pdf.onnx").run(None, {"uv": uv})
    assert np.max(np.abs(z2 - z)) < 1e-4
    assert np.max(np.abs(lq - lp)) < 1e-3


def test_radiance_graph_adds_the_stored_texels(exported):
    out, _, radiance, _ = exported
    w, h = radiance.grid
    centres = np.array([[((i % w) + 0.5) / w, ((i // w) + 0.5) / h] for i in range(w * h)], np.float32)
    (rgb,) = _session(out / "radiance.onnx").run(None, {"uv": centres})
    with torch.no_grad():
        base = radiance.siren(torch.from_numpy(centres)).numpy()
    excess = rgb - base
    want = np.zeros_like(excess)
    want[radiance.texel_index.numpy()] = radiance.texel_rgb.numpy()
    assert np.allclose(excess, want, atol=1e-3 + 1e-5 * np.abs(want))
    # texel edges: u = 1 belongs to the last column, v = 1 to the last row
    (edge,) = _session(out / "radiance.onnx").run(None, {"uv": np.array([[1.0, 1.0], [0.0, 0.0]], np.float32)})
    with torch.no_grad():
        eb = radiance.siren(torch.tensor([[1.0, 1.0], [0.0, 0.0]])).numpy()
    assert np.allclose(edge[0] - eb[0], radiance.texel_rgb[3].numpy(), rtol=1e-4)  # texel 127 = last
    assert np.allclose(edge[1], eb[1], atol=1e-5)


def test_manifest_entries_and_golden_vectors(exported):
    out, _, _, info = exported
    assert info["files"] == dict(FILES) and info["opset"] == 17
    g = info["golden"]
    z = np.asarray(g["flow_sample"]["z"])
    assert z.shape[1] == 2 and len(z) == len(g["flow_sample"]["uv"]) == len(g["flow_sample"]["log_pdf_uv"])
    assert np.asarray(g["flow_pdf"]["z"]).shape == z.shape
    for val in (0.0, 1.0, 1.0 - 2**-24):
        assert np.any(z == np.float32(val))
    for key, (_, outs) in ex.INTERFACE.items():
        for o in outs:
            assert np.asarray(g[key][o + "_slack"]).shape == np.asarray(g[key][o]).shape
    assert np.all(np.isfinite(g["flow_sample"]["log_pdf_uv"])) and np.all(np.isfinite(g["flow_pdf"]["log_pdf_uv"]))
    # the check the Rust side repeats
    assert check_parity(out, g)["flow_pdf.log_pdf_uv"] <= 1e-5
    # a tampered golden vector is caught
    bad = json.loads(json.dumps(g))
    bad["flow_pdf"]["log_pdf_uv"][0] += 0.01
    with pytest.raises(ExportError, match="log_pdf_uv"):
        check_parity(out, bad)


def _steep_flow():
    return perturbed_flow(FlowConfig(couplings=2, hidden=64, blocks=2, bins=64), scale=0.3)


def test_steep_flow_exports_within_the_slack_and_not_the_fixed_tolerance(tmp_path):
    """Where the density is steep, onnxruntime and PyTorch differ by far more than the fixed
    tolerance; every difference stays within the measured slack (export.py notes)."""
    flow = _steep_flow()
    export_graphs(tmp_path, flow, None)
    x = torch.rand(4000, 2, generator=torch.Generator().manual_seed(7))
    for key, module in (("flow_pdf", FlowPdf(flow)), ("flow_sample", FlowSample(flow))):
        inp, outs = ex.INTERFACE[key]
        g = golden_values(module, x, outs)
        got = _session(tmp_path / FILES[key]).run(outs, {inp: x.numpy()})
        for name, arr in zip(outs, got, strict=False):
            assert np.all(within_tolerance(arr, g[name], g[name + "_slack"], name)), (key, name)
        lp = g["log_pdf_uv"]
        arr = got[outs.index("log_pdf_uv")]
        # the fixed tolerance alone would reject this graph
        assert not np.all(within_tolerance(arr, lp, None, "log_pdf_uv"))
        # and the slack is zero-ish where the function is well conditioned
        assert np.median(g["log_pdf_uv_slack"]) < 1e-3


def test_slack_does_not_hide_a_different_graph(tmp_path):
    flow = _steep_flow()
    (tmp_path / "a").mkdir()
    export_graphs(tmp_path / "a", flow, None)
    other = perturbed_flow(FlowConfig(couplings=2, hidden=64, blocks=2, bins=64), scale=0.3)
    with torch.no_grad():
        for p in other.parameters():
            p.mul_(1.0 + 1e-3 * torch.randn_like(p))  # weights 0.1% off
    x = torch.rand(64, 2, generator=torch.Generator().manual_seed(8))
    g = golden_values(FlowPdf(other), x, ["log_pdf_uv", "z"])
    got = _session(tmp_path / "a" / FILES["flow_pdf"]).run(["log_pdf_uv"], {"uv": x.numpy()})[0]
    assert np.mean(within_tolerance(got, g["log_pdf_uv"], g["log_pdf_uv_slack"], "log_pdf_uv")) < 0.5


def test_export_of_one_part(tmp_path):
    info = export_graphs(tmp_path, None, _radiance())
    assert info["files"] == {"radiance": "radiance.onnx"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["radiance.onnx"]
    assert set(info["golden_tolerance"]) == {"rgb"}


def test_radiance_is_nonnegative_in_log_and_linear_space():
    for space in ("log", "linear"):
        torch.manual_seed(1)
        s = Siren(SirenConfig(hidden=16, layers=2, space=space)).eval()
        with torch.no_grad():
            s.head.bias.fill_(-5.0)  # push raw outputs negative
        x = torch.rand(256, 2)
        assert torch.all(s(x) >= 0)
