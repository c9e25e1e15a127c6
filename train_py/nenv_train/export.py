"""ONNX export of a trained model folder (flow_sample.onnx, flow_pdf.onnx, radiance.onnx, nenv.json).

Graphs are exported in eval mode (batch norm uses its running statistics) with opset 17, a dynamic
batch axis named ``N``, float32 inputs and outputs and default-domain ops only; each is checked with
``onnx.checker`` and then run in onnxruntime on the golden inputs, and the export fails if
onnxruntime and PyTorch disagree by more than ``GOLDEN_TOLERANCE`` (also written to the manifest
for the Rust checks).

The spline runs in float64 inside the graphs (see spline.py), so onnxruntime and PyTorch agree to
a few float32 ulps (about 1e-6 on log-pdf for the shipped tiny model), boundary inputs included.
"""

from __future__ import annotations

import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch

from .flow import Flow, FlowPdf, FlowSample

OPSET = 17
# |onnxruntime - PyTorch| <= abs + rel * |PyTorch|, per output.
GOLDEN_TOLERANCE = {
    "log_pdf_uv": {"abs": 1e-4, "rel": 1e-5},
    "uv": {"abs": 1e-5, "rel": 0.0},
    "rgb": {"abs": 1e-5, "rel": 1e-4},
}
FILES = {"flow_sample": "flow_sample.onnx", "flow_pdf": "flow_pdf.onnx", "radiance": "radiance.onnx"}


class ExportError(RuntimeError):
    pass


class _Radiance(torch.nn.Module):
    def __init__(self, siren):
        super().__init__()
        self.siren = siren

    def forward(self, uv):
        return self.siren(uv)


def export_graph(
    module, example: torch.Tensor, path: Path, input_name: str, output_names: list[str]
) -> onnx.ModelProto:
    module.eval()
    dyn = {input_name: {0: "N"}}
    for o in output_names:
        dyn[o] = {0: "N"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module,
            (example,),
            str(path),
            dynamo=False,
            opset_version=OPSET,
            input_names=[input_name],
            output_names=output_names,
            dynamic_axes=dyn,
            do_constant_folding=True,
        )
    model = onnx.load(str(path))
    onnx.checker.check_model(model, full_check=True)
    check_interface(model, path, input_name, output_names)
    return model


def check_interface(model: onnx.ModelProto, path: Path, input_name: str, output_names: list[str]) -> None:
    """Default domain only, float32 everywhere at the interface, batch axis symbolic."""
    for imp in model.opset_import:
        if imp.domain not in ("", "ai.onnx"):
            raise ExportError(f"{path}: uses opset domain {imp.domain!r}")
    for node in model.graph.node:
        if node.domain not in ("", "ai.onnx"):
            raise ExportError(f"{path}: node {node.op_type} in domain {node.domain!r}")
    ins = [i for i in model.graph.input if i.name not in {x.name for x in model.graph.initializer}]
    if [i.name for i in ins] != [input_name]:
        raise ExportError(f"{path}: inputs {[i.name for i in ins]} != [{input_name!r}]")
    if [o.name for o in model.graph.output] != output_names:
        raise ExportError(f"{path}: outputs {[o.name for o in model.graph.output]} != {output_names}")
    for v in list(ins) + list(model.graph.output):
        tt = v.type.tensor_type
        if tt.elem_type != onnx.TensorProto.FLOAT:
            raise ExportError(f"{path}: {v.name} is not float32")
        if not tt.shape.dim or not tt.shape.dim[0].dim_param:
            raise ExportError(f"{path}: {v.name} has no dynamic batch axis")


def golden_inputs(flow: Flow, n_random: int = 8, seed: int = 1234) -> np.ndarray:
    """Inputs for the golden vectors: corners, edges, 1 - 2^-24, 2^-24, points exactly on knots."""
    one_m = np.float32(1.0 - 2.0**-24)
    tiny = np.float32(2.0**-24)
    pts = [
        [0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0], [0.5, 0.5],
        [one_m, one_m], [tiny, tiny], [one_m, 0.5], [0.5, tiny], [0.25, 0.75],
    ]
    # Knots of the first coupling (it transforms v given u) at u = 0.5 and u = 0.25.
    with torch.no_grad():
        c = flow.couplings[0]
        for u in (0.5, 0.25):
            rw, rh, rd = c.cond(torch.tensor([u], dtype=torch.float32))
            from .spline import spline_params

            _, xk, _, yk, _ = spline_params(rw, rh, rd, *c._mins())
            k = xk.shape[-1] - 1
            for j in sorted({1, k // 2, k - 1}):
                pts.append([u, float(xk[0, j])])
    rng = np.random.default_rng(seed)
    pts += rng.random((n_random, 2)).tolist()
    return np.asarray(pts, dtype=np.float32)


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)


def _ort_session(path: Path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])


def _close(a, b, kind: str) -> bool:
    tol = GOLDEN_TOLERANCE[kind]
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return bool(np.all(np.isfinite(a)) and np.all(np.abs(a - b) <= tol["abs"] + tol["rel"] * np.abs(b)))


@torch.no_grad()
def export_model(out: Path, flow: Flow, siren, manifest: dict) -> dict:
    """Writes the three graphs and nenv.json into ``out``; returns the manifest written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    flow.eval()
    siren.eval()
    example = torch.rand(16, 2)
    with tempfile.TemporaryDirectory(dir=out, prefix=".export-") as tmpd:
        tmp = Path(tmpd)
        export_graph(FlowSample(flow), example, tmp / FILES["flow_sample"], "z", ["uv", "log_pdf_uv"])
        export_graph(FlowPdf(flow), example, tmp / FILES["flow_pdf"], "uv", ["log_pdf_uv"])
        export_graph(_Radiance(siren), example, tmp / FILES["radiance"], "uv", ["rgb"])

        x = golden_inputs(flow)
        xt = torch.from_numpy(x)
        s_uv, s_lp = flow.sample(xt)
        p_lp = flow.log_prob(xt)
        rgb = siren(xt)
        outputs = (("flow_sample uv", s_uv), ("flow_sample log_pdf_uv", s_lp), ("flow_pdf", p_lp), ("radiance", rgb))
        for name, arr in outputs:
            if not torch.all(torch.isfinite(arr)):
                raise ExportError(f"{out}: PyTorch {name} is not finite on the golden inputs")
        golden = {
            "flow_sample": {"z": x.tolist(), "uv": s_uv.numpy().tolist(), "log_pdf_uv": s_lp.numpy().tolist()},
            "flow_pdf": {"uv": x.tolist(), "log_pdf_uv": p_lp.numpy().tolist()},
            "radiance": {"uv": x.tolist(), "rgb": rgb.numpy().tolist()},
        }
        parity = check_parity(tmp, golden)
        manifest = dict(manifest)
        manifest["opset"] = OPSET
        manifest["files"] = dict(FILES)
        manifest["golden"] = golden
        manifest["golden_tolerance"] = GOLDEN_TOLERANCE
        manifest["golden_parity"] = parity
        for f in FILES.values():
            os.replace(tmp / f, out / f)
    _atomic_write_text(out / "nenv.json", json.dumps(manifest, indent=1) + "\n")
    return manifest


def check_parity(folder: Path, golden: dict) -> dict:
    """Runs each graph in onnxruntime on its golden inputs; raises ExportError on a mismatch.

    Returns the largest absolute difference per output (and the largest relative one for rgb)."""
    folder = Path(folder)
    report = {}

    def cmp(file_key, name, got, want, kind):
        want = np.asarray(want, np.float64)
        got = np.asarray(got, np.float64)
        path = folder / FILES[file_key]
        if got.shape != want.shape:
            raise ExportError(f"{path}: {name} has shape {got.shape}, expected {want.shape}")
        if not _close(got, want, kind):
            raise ExportError(f"{path}: {name} differs from PyTorch by {np.max(np.abs(got - want)):.3g}")
        report[f"{file_key}.{name}"] = float(np.max(np.abs(got - want))) if got.size else 0.0

    g = golden["flow_sample"]
    uv, lp = _ort_session(folder / FILES["flow_sample"]).run(None, {"z": np.asarray(g["z"], np.float32)})
    cmp("flow_sample", "uv", uv, g["uv"], "uv")
    cmp("flow_sample", "log_pdf_uv", lp, g["log_pdf_uv"], "log_pdf_uv")
    g = golden["flow_pdf"]
    (lp,) = _ort_session(folder / FILES["flow_pdf"]).run(None, {"uv": np.asarray(g["uv"], np.float32)})
    cmp("flow_pdf", "log_pdf_uv", lp, g["log_pdf_uv"], "log_pdf_uv")
    g = golden["radiance"]
    (rgb,) = _ort_session(folder / FILES["radiance"]).run(None, {"uv": np.asarray(g["uv"], np.float32)})
    if np.any(rgb < 0):
        raise ExportError(f"{folder / FILES['radiance']}: negative rgb")
    cmp("radiance", "rgb", rgb, g["rgb"], "rgb")
    want = np.asarray(g["rgb"], np.float64)
    report["radiance.rgb_rel"] = float(np.max(np.abs(rgb - want) / np.maximum(np.abs(want), 1e-6)))
    return report
