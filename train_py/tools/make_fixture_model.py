"""Writes a model folder with the NEnv ONNX interface and a density known in closed form.

The folder is a test fixture for the Rust side (nenv-core::neural): loading, validation, golden
vectors, normalization, sample/pdf consistency and chi-square, without a trained network.

The "flow" is an exact separable-conditional warp of the unit square:
    u = G_a(z0),  v = G_b(u)(z1),   b(u) = b0 + b1 (2u - 1)
where G_c is the inverse CDF of the linear density p_c(x) = 1 + c (2x - 1) on [0, 1] (|c| < 1):
    G_c(z) = 2 z / ((1 - c) + sqrt((1 - c)^2 + 4 c z))       (cancellation-free form)
so  pdf_uv(u, v) = p_a(u) * p_b(u)(v), bounded in [(1-|a|)(1-|b|max), (1+|a|)(1+|b|max)].
The "radiance" is rgb = (0.5 + u, 0.25 + v, 0.1 + u v), all in the model's rotated frame.

Also writes a few deliberately broken ONNX files for validation-error tests.

    PYTHONPATH=train_py .venv/bin/python train_py/tools/make_fixture_model.py tests/fixtures/neural
"""

import argparse
import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper

from nenv_train.manifest import build_manifest

OPSET = 17
IR_VERSION = 8
A, B0, B1 = 0.6, -0.3, 0.5
U_OFFSET = 0.25


def const(name, value):
    arr = np.asarray(value, dtype=np.float32)
    return helper.make_node("Constant", [], [name],
                            value=helper.make_tensor(name + "_t", TensorProto.FLOAT, arr.shape, arr.ravel()))


def const_i64(name, value):
    arr = np.asarray(value, dtype=np.int64)
    return helper.make_node("Constant", [], [name],
                            value=helper.make_tensor(name + "_t", TensorProto.INT64, arr.shape, arr.ravel()))


def split_columns(inp, prefix):
    """Slices columns 0 and 1 of an [N, 2] tensor into two [N, 1] tensors."""
    return [
        const_i64(prefix + "s0", [0]), const_i64(prefix + "s1", [1]), const_i64(prefix + "s2", [2]),
        const_i64(prefix + "ax", [1]),
        helper.make_node("Slice", [inp, prefix + "s0", prefix + "s1", prefix + "ax"], [prefix + "c0"]),
        helper.make_node("Slice", [inp, prefix + "s1", prefix + "s2", prefix + "ax"], [prefix + "c1"]),
    ]


def inverse_cdf(z, c, out, p):
    """out = 2 z / ((1 - c) + sqrt((1 - c)^2 + 4 c z)); c is a tensor name."""
    return [
        const(p + "one", 1.0), const(p + "two", 2.0), const(p + "four", 4.0),
        helper.make_node("Sub", [p + "one", c], [p + "omc"]),
        helper.make_node("Mul", [p + "omc", p + "omc"], [p + "omc2"]),
        helper.make_node("Mul", [p + "four", c], [p + "4c"]),
        helper.make_node("Mul", [p + "4c", z], [p + "4cz"]),
        helper.make_node("Add", [p + "omc2", p + "4cz"], [p + "disc"]),
        helper.make_node("Sqrt", [p + "disc"], [p + "sq"]),
        helper.make_node("Add", [p + "omc", p + "sq"], [p + "den"]),
        helper.make_node("Mul", [p + "two", z], [p + "2z"]),
        helper.make_node("Div", [p + "2z", p + "den"], [out]),
    ]


def log_linear_pdf(x, c, out, p):
    """out = log(1 + c (2x - 1))."""
    return [
        const(p + "one", 1.0), const(p + "two", 2.0),
        helper.make_node("Mul", [p + "two", x], [p + "2x"]),
        helper.make_node("Sub", [p + "2x", p + "one"], [p + "2xm1"]),
        helper.make_node("Mul", [c, p + "2xm1"], [p + "cx"]),
        helper.make_node("Add", [p + "one", p + "cx"], [p + "pdf"]),
        helper.make_node("Log", [p + "pdf"], [out]),
    ]


def conditional_slope(u, out, p):
    """out = b0 + b1 (2u - 1)."""
    return [
        const(p + "b0", B0), const(p + "b1", B1), const(p + "one", 1.0), const(p + "two", 2.0),
        helper.make_node("Mul", [p + "two", u], [p + "2u"]),
        helper.make_node("Sub", [p + "2u", p + "one"], [p + "2um1"]),
        helper.make_node("Mul", [p + "b1", p + "2um1"], [p + "t"]),
        helper.make_node("Add", [p + "b0", p + "t"], [out]),
    ]


def joint_log_pdf(u, v, out):
    """out [N] = log p_a(u) + log p_b(u)(v)."""
    return (
        [const("a", A)]
        + conditional_slope(u, "b", "cs_")
        + log_linear_pdf(u, "a", "lu", "lpu_")
        + log_linear_pdf(v, "b", "lv", "lpv_")
        + [helper.make_node("Add", ["lu", "lv"], ["lp2"]),
           const_i64("sq_axes", [1]),
           helper.make_node("Squeeze", ["lp2", "sq_axes"], [out])]
    )


def tensor(name, dims):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, dims)


def model(nodes, inputs, outputs, name):
    graph = helper.make_graph(nodes, name, inputs, outputs)
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="nenv-fixture")
    m.ir_version = IR_VERSION
    onnx.checker.check_model(m)
    return m


def flow_sample():
    nodes = (
        split_columns("z", "z_")
        + [const("a", A)]
        + inverse_cdf("z_c0", "a", "u", "icu_")
        + conditional_slope("u", "b", "cs_")
        + inverse_cdf("z_c1", "b", "v", "icv_")
        + [helper.make_node("Concat", ["u", "v"], ["uv"], axis=1)]
    )
    # joint_log_pdf re-declares "a" and "b": build it on fresh names instead.
    nodes += [n for n in joint_log_pdf("u", "v", "log_pdf_uv") if n.output[0] not in ("a", "b")
              and not n.output[0].startswith("cs_")]
    return model(nodes, [tensor("z", ["N", 2])], [tensor("uv", ["N", 2]), tensor("log_pdf_uv", ["N"])],
                 "flow_sample")


def cdf(x, c, out, p):
    """out = x (1 + c (x - 1)), the CDF of the linear density p_c."""
    return [
        const(p + "one", 1.0),
        helper.make_node("Sub", [x, p + "one"], [p + "xm1"]),
        helper.make_node("Mul", [c, p + "xm1"], [p + "cxm1"]),
        helper.make_node("Add", [p + "one", p + "cxm1"], [p + "f"]),
        helper.make_node("Mul", [x, p + "f"], [out]),
    ]


def flow_pdf(in_width=2):
    nodes = split_columns("uv", "uv_") + [
        helper.make_node("Identity", ["uv_c0"], ["u"]),
        helper.make_node("Identity", ["uv_c1"], ["v"]),
    ] + joint_log_pdf("u", "v", "log_pdf_uv")
    # z = (F_a(u), F_b(u)(v)): the inverse of flow_sample.
    nodes += cdf("u", "a", "z0", "cdu_") + cdf("v", "b", "z1", "cdv_")
    nodes += [helper.make_node("Concat", ["z0", "z1"], ["z"], axis=1)]
    return model(nodes, [tensor("uv", ["N", in_width])], [tensor("log_pdf_uv", ["N"]), tensor("z", ["N", 2])],
                 "flow_pdf")


def radiance():
    nodes = split_columns("uv", "uv_") + [
        const("r0", 0.5), const("g0", 0.25), const("b0", 0.1),
        helper.make_node("Add", ["uv_c0", "r0"], ["r"]),
        helper.make_node("Add", ["uv_c1", "g0"], ["g"]),
        helper.make_node("Mul", ["uv_c0", "uv_c1"], ["uvp"]),
        helper.make_node("Add", ["uvp", "b0"], ["b"]),
        helper.make_node("Concat", ["r", "g", "b"], ["rgb"], axis=1),
    ]
    return model(nodes, [tensor("uv", ["N", 2])], [tensor("rgb", ["N", 3])], "radiance")


# Closed forms in float64, to check the graphs.
def np_inverse_cdf(z, c):
    return 2 * z / ((1 - c) + np.sqrt((1 - c) ** 2 + 4 * c * z))


def np_log_pdf(uv):
    u, v = uv[:, 0], uv[:, 1]
    b = B0 + B1 * (2 * u - 1)
    return np.log1p(A * (2 * u - 1)) + np.log1p(b * (2 * v - 1))


def np_cdf(x, c):
    return x * (1 + c * (x - 1))


def np_invert(uv):
    u, v = uv[:, 0], uv[:, 1]
    return np.stack([np_cdf(u, A), np_cdf(v, B0 + B1 * (2 * u - 1))], axis=1)


def np_sample(z):
    u = np_inverse_cdf(z[:, 0], A)
    v = np_inverse_cdf(z[:, 1], B0 + B1 * (2 * u - 1))
    uv = np.stack([u, v], axis=1)
    return uv, np_log_pdf(uv)


def np_radiance(uv):
    u, v = uv[:, 0], uv[:, 1]
    return np.stack([0.5 + u, 0.25 + v, 0.1 + u * v], axis=1)


def run(path, feeds):
    import onnxruntime as ort
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    return sess.run(None, feeds)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", help="folder that receives analytic/ (the model) and broken/ (bad files)")
    args = ap.parse_args()
    mdir = os.path.join(args.out, "analytic")
    bdir = os.path.join(args.out, "broken")
    os.makedirs(mdir, exist_ok=True)
    os.makedirs(bdir, exist_ok=True)

    files = {"flow_sample": "flow_sample.onnx", "flow_pdf": "flow_pdf.onnx", "radiance": "radiance.onnx"}
    for key, build in (("flow_sample", flow_sample), ("flow_pdf", flow_pdf), ("radiance", radiance)):
        onnx.save(build(), os.path.join(mdir, files[key]))
    onnx.save(flow_pdf(in_width=3), os.path.join(bdir, "flow_pdf_wrong_shape.onnx"))

    one_m = np.float32(1.0) - np.float32(2.0 ** -24)
    z = np.array([[0.5, 0.5], [0, 0], [1, 1], [0, 1], [1, 0], [one_m, one_m], [0.125, 0.75], [0.9, 0.01]],
                 dtype=np.float32)
    uv = np.array([[0.5, 0.5], [0, 0], [1, 1], [0, 1], [one_m, 0.5], [0.25, one_m], [0.3, 0.7], [0.999, 0.001]],
                  dtype=np.float32)
    s_uv, s_lp = run(os.path.join(mdir, files["flow_sample"]), {"z": z})
    p_lp, p_z = run(os.path.join(mdir, files["flow_pdf"]), {"uv": uv})
    (rgb,) = run(os.path.join(mdir, files["radiance"]), {"uv": uv})

    # The graphs compute what the docstring says.
    ref_uv, ref_lp = np_sample(z.astype(np.float64))
    assert np.allclose(s_uv, ref_uv, atol=2e-6), (s_uv, ref_uv)
    assert np.allclose(s_lp, ref_lp, atol=2e-6), (s_lp, ref_lp)
    assert np.allclose(p_lp, np_log_pdf(uv.astype(np.float64)), atol=2e-6)
    assert np.allclose(p_z, np_invert(uv.astype(np.float64)), atol=2e-6)
    assert np.allclose(np_invert(ref_uv), z, atol=1e-9)  # flow_pdf's z inverts flow_sample
    assert np.allclose(rgb, np_radiance(uv.astype(np.float64)), atol=2e-6)

    export = {
        "opset": OPSET,
        "files": files,
        "golden": {
            "flow_sample": {"z": z.tolist(), "uv": s_uv.tolist(), "log_pdf_uv": s_lp.tolist()},
            "flow_pdf": {"uv": uv.tolist(), "log_pdf_uv": p_lp.tolist(), "z": p_z.tolist()},
            "radiance": {"uv": uv.tolist(), "rgb": rgb.tolist()},
        },
        "golden_tolerance": {k: {"abs": 1e-5, "rel": 1e-5} for k in ("log_pdf_uv", "uv", "z", "rgb")},
    }
    manifest = build_manifest(
        source={"path": "analytic", "sha256": "0" * 64, "width": 64, "height": 32},
        training_resolution=[64, 32],
        u_offset=U_OFFSET,
        parts=["flow", "radiance"],
        export=export,
        flow={"kind": "analytic-linear-warp", "a": A, "b0": B0, "b1": B1},
        radiance={"kind": "analytic", "rgb": "(0.5 + u, 0.25 + v, 0.1 + u v)"},
        training={"flow": {"iterations": 0, "wall_s": 0.0, "final_nll": 0.0},
                  "radiance": {"iterations": 0, "wall_s": 0.0, "final_l1": 0.0}},
        metrics={"kl": 0.0, "chi2": 0.0, "psnr_db": 0.0},
    )
    with open(os.path.join(mdir, "nenv.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    print(f"wrote {mdir} and {bdir}", file=sys.stderr)


if __name__ == "__main__":
    main()
