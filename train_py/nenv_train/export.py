"""ONNX export of the trained networks (flow_sample.onnx, flow_pdf.onnx, radiance.onnx) and their
golden vectors.

Graphs are exported in eval mode (batch norm uses its running statistics) with opset 17, a dynamic
batch axis named ``N``, float32 inputs and outputs and default-domain ops only; each is checked with
``onnx.checker`` and then run in onnxruntime on the golden inputs, and the export fails if
onnxruntime and PyTorch disagree by more than the golden tolerance.

The golden tolerance of value i is ``abs + rel * |golden_i| + slack_i``. ``abs`` and ``rel``
(``GOLDEN_TOLERANCE``) cover float32 round-off of a well-conditioned output. ``slack_i`` covers
outputs that float32 does not determine more closely than that: where the density is steep, two
correct float32 evaluations of the same graph (PyTorch and onnxruntime sum their matrix products in
different orders) differ by far more than a few ulps, because a round-off of one ulp in a
conditioner's output moves a knot of a narrow bin, or an intermediate coordinate, by an amount that
the slope of the log-density turns into 1e-4 or more. ``slack_i`` measures exactly that sensitivity
at the golden input: ``SLACK_FACTOR`` times the largest change of the output when every weight and
batch-norm statistic is multiplied by an independent random factor in ``1 +- SLACK_REL``
(``SLACK_COPIES`` such copies). It is about 0 where the function is well conditioned, so the check
stays as strict as before there; it grows with the local slope, and only there. tests/test_export.py
checks both sides: onnxruntime stays within it on thousands of inputs of steep flows that the fixed
tolerance rejects, and a graph of slightly different weights is still caught.

The spline runs in float64 inside the graphs (see spline.py); the conditioners and the SIREN in
float32.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch

from .flow import Flow, FlowPdf, FlowSample

OPSET = 17
# |onnxruntime - PyTorch| <= abs + rel * |PyTorch| + slack, per value (module notes).
GOLDEN_TOLERANCE = {
    "log_pdf_uv": {"abs": 1e-4, "rel": 1e-5},
    "uv": {"abs": 1e-5, "rel": 0.0},
    "z": {"abs": 1e-5, "rel": 0.0},
    "rgb": {"abs": 1e-5, "rel": 1e-4},
}
SLACK_REL = 2.0**-22
SLACK_COPIES = 4
SLACK_FACTOR = 4.0
FILES = {"flow_sample": "flow_sample.onnx", "flow_pdf": "flow_pdf.onnx", "radiance": "radiance.onnx"}
# Inputs and outputs of each graph, in order.
INTERFACE = {
    "flow_sample": ("z", ["uv", "log_pdf_uv"]),
    "flow_pdf": ("uv", ["log_pdf_uv", "z"]),
    "radiance": ("uv", ["rgb"]),
}


class ExportError(RuntimeError):
    pass


def export_graph(module, example: torch.Tensor, path: Path, input_name: str, output_names: list[str]):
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


def _boundary_points() -> list[list[float]]:
    one_m = float(np.float32(1.0 - 2.0**-24))
    tiny = float(np.float32(2.0**-24))
    return [
        [0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0], [0.5, 0.5],
        [one_m, one_m], [tiny, tiny], [one_m, 0.5], [0.5, tiny], [0.25, 0.75],
    ]


def golden_inputs(flow: Flow | None, radiance=None, n_random: int = 8, seed: int = 1234) -> np.ndarray:
    """Inputs for the golden vectors: corners, edges, 1 - 2^-24, 2^-24, points exactly on knots of
    the first coupling, centres of stored bright texels, random points."""
    from .spline import spline_params

    pts = _boundary_points()
    if flow is not None:
        # Knots of the first coupling (it transforms v given u) at u = 0.5 and u = 0.25.
        with torch.no_grad():
            c = flow.couplings[0]
            for u in (0.5, 0.25):
                rw, rh, rd = c.cond(torch.tensor([u], dtype=torch.float32))
                _, xk, _, yk, _ = spline_params(rw, rh, rd, *c._mins())
                k = xk.shape[-1] - 1
                for j in sorted({1, k // 2, k - 1}):
                    pts.append([u, float(xk[0, j])])
    if radiance is not None and radiance.n_texels:
        w, h = radiance.grid
        for i in radiance.texel_index[:4].tolist():
            pts.append([((i % w) + 0.5) / w, ((i // w) + 0.5) / h])
    rng = np.random.default_rng(seed)
    pts += rng.random((n_random, 2)).tolist()
    return np.asarray(pts, dtype=np.float32)


def _perturbed_copies(module, k: int, rel: float, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(k):
        m = copy.deepcopy(module)
        with torch.no_grad():
            for t in list(m.parameters()) + [b for b in m.buffers() if b.is_floating_point()]:
                t.mul_(1.0 + rel * (2.0 * torch.rand(t.shape, generator=gen, dtype=t.dtype) - 1.0))
        out.append(m.eval())
    return out


@torch.no_grad()
def golden_values(module, x: torch.Tensor, outputs: list[str]) -> dict:
    """``{name: values, name + "_slack": per-value slack}`` of one graph's module on inputs ``x``
    (module notes: the slack is the output's sensitivity to float32 round-off of the weights)."""
    module.eval()

    def run(m):
        r = m(x)
        return r if isinstance(r, tuple) else (r,)

    ref = run(module)
    spread = [torch.zeros_like(r, dtype=torch.float64) for r in ref]
    for m in _perturbed_copies(module, SLACK_COPIES, SLACK_REL):
        for s, a, b in zip(spread, run(m), ref, strict=False):
            torch.maximum(s, (a.double() - b.double()).abs(), out=s)
    out = {}
    for name, r, s in zip(outputs, ref, spread, strict=False):
        if not torch.all(torch.isfinite(r)):
            raise ExportError(f"PyTorch output {name} is not finite on the golden inputs")
        out[name] = r.numpy().tolist()
        out[name + "_slack"] = (SLACK_FACTOR * s).float().numpy().tolist()
    return out


def _ort_session(path: Path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), sess_options=so, providers=["CPUExecutionProvider"])


def within_tolerance(got, want, slack, kind: str) -> np.ndarray:
    """Elementwise: |got - want| <= abs + rel * |want| + slack (and got finite)."""
    tol = GOLDEN_TOLERANCE[kind]
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    slack = np.zeros_like(want) if slack is None else np.asarray(slack, np.float64)
    return np.isfinite(got) & (np.abs(got - want) <= tol["abs"] + tol["rel"] * np.abs(want) + slack)


class _Graph(torch.nn.Module):
    def __init__(self, inner):
        super().__init__()
        self.inner = inner

    def forward(self, x):
        return self.inner(x)


def graphs_of(flow: Flow | None, radiance) -> dict:
    """The modules behind each graph that the given networks make."""
    g = {}
    if flow is not None:
        g["flow_sample"] = FlowSample(flow)
        g["flow_pdf"] = FlowPdf(flow)
    if radiance is not None:
        g["radiance"] = _Graph(radiance)
    return g


@torch.no_grad()
def export_graphs(folder: Path, flow: Flow | None, radiance) -> dict:
    """Writes the graphs of the given networks (a flow, a radiance, or both) into ``folder`` and
    checks them. Returns the manifest entries of the export: ``files``, ``opset``, ``golden``,
    ``golden_tolerance``, ``golden_parity``. Raises ExportError if onnxruntime disagrees."""
    folder = Path(folder)
    graphs = graphs_of(flow, radiance)
    if not graphs:
        raise ExportError("nothing to export")
    for m in (flow, radiance):
        if m is not None:
            m.eval()
    example = torch.rand(16, 2)
    x = golden_inputs(flow, radiance)
    xt = torch.from_numpy(x)
    golden, files = {}, {}
    for key, module in graphs.items():
        inp, outs = INTERFACE[key]
        export_graph(module, example, folder / FILES[key], inp, outs)
        files[key] = FILES[key]
        golden[key] = {inp: x.tolist(), **golden_values(module, xt, outs)}
    parity = check_parity(folder, golden, files)
    return {
        "opset": OPSET,
        "files": files,
        "golden": golden,
        "golden_tolerance": {k: v for k, v in GOLDEN_TOLERANCE.items()
                             if any(k in INTERFACE[g][1] for g in files)},
        "golden_parity": parity,
    }


def check_parity(folder: Path, golden: dict, files: dict | None = None) -> dict:
    """Runs each graph in onnxruntime on its golden inputs; raises ExportError on a value outside
    the golden tolerance. Returns the largest absolute difference per output."""
    folder = Path(folder)
    files = files or {k: FILES[k] for k in golden}
    report = {}
    for key, name in files.items():
        inp, outs = INTERFACE[key]
        g = golden[key]
        path = folder / name
        got = _ort_session(path).run(outs, {inp: np.asarray(g[inp], np.float32)})
        for out, arr in zip(outs, got, strict=False):
            want = np.asarray(g[out], np.float64)
            if arr.shape != want.shape:
                raise ExportError(f"{path}: {out} has shape {arr.shape}, expected {want.shape}")
            ok = within_tolerance(arr, want, g.get(out + "_slack"), out)
            diff = np.abs(np.asarray(arr, np.float64) - want)
            if not np.all(ok):
                i = int(np.argmax(~ok.ravel()))
                raise ExportError(
                    f"{path}: {out} differs from PyTorch by {diff.ravel()[i]:.3g} at golden input "
                    f"{i // (diff.size // len(want)) if want.ndim > 1 else i}, beyond its tolerance "
                    f"({int((~ok).sum())} of {ok.size} values)")
            report[f"{key}.{out}"] = float(diff.max()) if diff.size else 0.0
        if key == "radiance" and np.any(got[0] < 0):
            raise ExportError(f"{path}: negative rgb")
    return report
