import json

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from conftest import perturbed_flow

from nenv_train.export import FILES, ExportError, check_parity, export_model
from nenv_train.flow import FlowConfig
from nenv_train.siren import Siren, SirenConfig


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("model")
    # Moderate weights: with large random weights the float32 conditioner is chaotic enough that
    # float32 round-off (PyTorch vs onnxruntime matmul order) moves log-pdf by ~1e-4.
    flow = perturbed_flow(FlowConfig(couplings=2, hidden=16, blocks=2, bins=8), scale=0.1)
    with torch.no_grad():
        assert float(flow.log_prob(torch.rand(4096, 2)).std()) > 0.1  # not near uniform
    torch.manual_seed(0)
    siren = Siren(SirenConfig(hidden=16, layers=2)).eval()
    manifest = export_model(out, flow, siren, {"format": "nenv-model", "format_version": 1})
    return out, flow, siren, manifest


def _session(path):
    return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])


def test_graphs_are_valid_default_domain_float32(exported):
    out, *_ = exported
    for name in FILES.values():
        m = onnx.load(str(out / name))
        onnx.checker.check_model(m, full_check=True)
        assert {i.domain for i in m.opset_import} <= {"", "ai.onnx"}
        assert all(n.domain in ("", "ai.onnx") for n in m.graph.node)
        assert [i.version for i in m.opset_import if i.domain in ("", "ai.onnx")] == [17]
        for v in list(m.graph.input) + list(m.graph.output):
            assert v.type.tensor_type.elem_type == onnx.TensorProto.FLOAT
            assert v.type.tensor_type.shape.dim[0].dim_param  # dynamic batch

    def names(p):
        return [i.name for i in _session(p).get_inputs()], [o.name for o in _session(p).get_outputs()]

    assert names(out / "flow_sample.onnx") == (["z"], ["uv", "log_pdf_uv"])
    assert names(out / "flow_pdf.onnx") == (["uv"], ["log_pdf_uv"])
    assert names(out / "radiance.onnx") == (["uv"], ["rgb"])


@pytest.mark.parametrize("n", [1, 4097])
def test_onnx_matches_pytorch(exported, n):
    out, flow, siren, _ = exported
    x = torch.rand(n, 2, generator=torch.Generator().manual_seed(n))
    x[:4] = torch.tensor([[0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0 - 2**-24, 0.5]])[: min(4, n)]
    with torch.no_grad():
        uv, lp = flow.sample(x)
        lq = flow.log_prob(x)
        rgb = siren(x)
    ouv, olp = _session(out / "flow_sample.onnx").run(None, {"z": x.numpy()})
    (olq,) = _session(out / "flow_pdf.onnx").run(None, {"uv": x.numpy()})
    (orgb,) = _session(out / "radiance.onnx").run(None, {"uv": x.numpy()})
    assert ouv.shape == (n, 2) and olp.shape == (n,) and olq.shape == (n,) and orgb.shape == (n, 3)
    assert np.all(np.abs(olp - lp.numpy()) <= 1e-5 * np.maximum(1.0, np.abs(lp.numpy())))
    assert np.all(np.abs(olq - lq.numpy()) <= 1e-5 * np.maximum(1.0, np.abs(lq.numpy())))
    assert np.max(np.abs(ouv - uv.numpy())) <= 1e-6
    assert np.all(np.abs(orgb - rgb.numpy()) <= 1e-5 * np.maximum(1.0, np.abs(rgb.numpy())))
    assert np.all(orgb >= 0)


def test_manifest_golden_vectors(exported):
    out, _, _, manifest = exported
    m = json.loads((out / "nenv.json").read_text())
    assert m["files"] == {"flow_sample": "flow_sample.onnx", "flow_pdf": "flow_pdf.onnx", "radiance": "radiance.onnx"}
    assert m["opset"] == 17
    g = m["golden"]
    z = np.asarray(g["flow_sample"]["z"])
    assert z.shape[1] == 2 and len(z) == len(g["flow_sample"]["uv"]) == len(g["flow_sample"]["log_pdf_uv"])
    for val in (0.0, 1.0, 1.0 - 2**-24):
        assert np.any(z == np.float32(val))
    assert np.all(np.isfinite(g["flow_sample"]["log_pdf_uv"])) and np.all(np.isfinite(g["flow_pdf"]["log_pdf_uv"]))
    # the check the Rust side repeats
    assert check_parity(out, g)["flow_pdf.log_pdf_uv"] <= 1e-5
    # a tampered golden vector is caught
    bad = json.loads(json.dumps(g))
    bad["flow_pdf"]["log_pdf_uv"][0] += 0.01
    with pytest.raises(ExportError):
        check_parity(out, bad)


def test_radiance_is_nonnegative_in_log_and_linear_space(tmp_path):
    for space in ("log", "linear"):
        torch.manual_seed(1)
        s = Siren(SirenConfig(hidden=16, layers=2, space=space)).eval()
        with torch.no_grad():
            s.head.bias.fill_(-5.0)  # push raw outputs negative
        x = torch.rand(256, 2)
        assert torch.all(s(x) >= 0)
