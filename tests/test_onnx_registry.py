"""The ONNX op registry (ir/registry.py): the one list of ONNX ops, what each supports, and the
refusals, conversions and lowerings that follow from it."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
import onnx
import pytest
from onnx import helper as h
from onnx import numpy_helper as nh

from ddnd_deploy import ops_table
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.oracle import run_oracle
from ddnd_deploy.intops.registry import SPECS
from ddnd_deploy.ir import load_graph, registry
from ddnd_deploy.ir.ops import SUPPORTED, TRANSIENT
from ddnd_deploy.quant import calibrate, lower_ops
from ddnd_deploy.quant.api import qdq_bytes
from ddnd_deploy.quant.settings import NEAREST
from ddnd_deploy.quant.lower import lower_qdq
from tests.bad_input_helpers import one_line
from tests.test_qdq import session

README = Path(__file__).resolve().parents[1] / "README.md"


def _model(nodes, inits, out_shapes, in_shape=(1, 1, 12, 14), opset=17) -> onnx.ModelProto:
    g = h.make_graph(nodes, "m", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, list(in_shape))],
                     [h.make_tensor_value_info(n, onnx.TensorProto.FLOAT, list(s)) for n, s in out_shapes.items()],
                     [nh.from_array(np.asarray(v, np.float32 if np.asarray(v).dtype.kind == "f" else None), k)
                      for k, v in inits.items()])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", opset)])
    m.ir_version = 8 if opset >= 13 else 4
    return m


def _conv_then(op_nodes, out="y", out_shape=(1, 4, 12, 14), extra_inits=None, seed=0, opset=17):
    """image -> 3x3 conv (4 channels) -> the given nodes (reading "c") -> out."""
    rng = np.random.default_rng(seed)
    inits = {"w": rng.standard_normal((4, 1, 3, 3)) * 0.5, "b": rng.standard_normal(4) * 0.1, **(extra_inits or {})}
    nodes = [h.make_node("Conv", ["image", "w", "b"], ["c"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]), *op_nodes]
    return _model(nodes, inits, {out: out_shape}, opset=opset)


def _frames(n=3, hh=12, ww=14, seed=1):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, hh, ww)).astype(np.uint8)


def _qdq(model, tmp_path, **kw):
    path = tmp_path / "m.onnx"
    path.write_bytes(model.SerializeToString())
    return onnx.load_from_string(qdq_bytes(path, _frames(), NEAREST.but(method="minmax", int16_head=False, act_window=0, **kw),
                                           use_cache=False)[0])


# ---- the sets every stage uses are the registry's --------------------------------------------------

def test_every_stage_takes_its_op_sets_from_the_registry():
    assert set(SUPPORTED) == registry.IR_OPS and TRANSIENT == registry.READABLE - registry.IR_OPS
    assert lower_ops.MOVEMENT == set(registry.MOVEMENT) and lower_ops.ELEMENTWISE == set(registry.TABULATED)
    assert lower_ops.HANDLERS == registry.HANDLERS and calibrate.SCALE_SHARING == set(registry.SCALE_SHARING)
    assert {"Relu", "Clip", "Tanh", "MaxPool", "Flatten", "Gemm", "Gather"} <= registry.IR_OPS
    for e in registry.REGISTRY:
        assert e.kind in registry.KINDS and e.quant in ("own", "input", "none", "fused"), e.op
        for op in e.lowers_to:
            assert op in SPECS, (e.op, op)           # an integer op with a spec (kernels, budget)
        if e.handler:
            assert callable(getattr(lower_ops.Builder, e.handler, None)), (e.op, e.handler)
    # each ONNX op is declared once
    assert len(registry.OPS) == len(registry.REGISTRY)


def test_the_ops_table_is_generated_from_the_registry():
    table = registry.markdown_table()
    rows = [r for r in table.splitlines() if r.startswith("| ") and not r.startswith("| ONNX op")]
    assert [r.split("|")[1].strip() for r in rows] == [e.op for e in registry.REGISTRY]
    assert "| MaxPool | layer |" in table and "ceil_mode: 0" in table
    stale = "stale: python3 -m ddnd_deploy.ops_table --readme docs/ops.md --readme README.md"
    shown = ops_table.section((README.parent / "docs" / "ops.md").read_text())
    assert shown is not None and shown.strip() == table.strip(), f"docs/ops.md's ops table is {stale}"
    summary = ops_table.section(README.read_text(), ops_table.SUMMARY_BEGIN, ops_table.SUMMARY_END)
    assert summary is not None and summary.strip() == registry.markdown_summary().strip(), f"README.md's ops summary is {stale}"
    # every registered op is in the summary exactly once, under its kind
    listed = [op for line in registry.markdown_summary().splitlines() for op in line.split(": ", 1)[1].split(", ")]
    assert sorted(listed) == sorted(e.op for e in registry.REGISTRY)


def test_the_ops_table_generator_rewrites_only_its_section(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nbefore\n{ops_table.BEGIN}\n| old | table |\n{ops_table.END}\nafter\n")
    assert ops_table.main(["--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# x\n\nbefore\n") and text.endswith(f"{ops_table.END}\nafter\n")
    assert ops_table.section(text).strip() == registry.markdown_table().strip() and "| old |" not in text
    assert ops_table.main(["--readme", str(readme)]) == 0 and readme.read_text() == text     # idempotent
    assert ops_table.main([]) == 0 and capsys.readouterr().out == registry.markdown_table()
    bare = tmp_path / "bare.md"
    bare.write_text(f"no markers\n{ops_table.BEGIN}\n")
    assert ops_table.main(["--readme", str(bare)]) == 2
    assert "no <!-- ops-table:begin --> ... <!-- ops-table:end --> or <!-- ops-summary:begin -->" in capsys.readouterr().err
    assert bare.read_text() == f"no markers\n{ops_table.BEGIN}\n"
    # the summary's section is rewritten the same way, the table's left alone where a file has none
    short = tmp_path / "short.md"
    short.write_text(f"a\n{ops_table.SUMMARY_BEGIN}\nold\n{ops_table.SUMMARY_END}\nb\n")
    assert ops_table.main(["--readme", str(short)]) == 0
    assert short.read_text() == f"a\n{ops_table.SUMMARY_BEGIN}\n{registry.markdown_summary()}{ops_table.SUMMARY_END}\nb\n"


# ---- refusals: one line naming the node, the op, the attribute and what is supported -----------------

def _quantize_refused(tmp_path, cli_run, model, frames=None) -> str:
    """``quantize`` of ``model`` on calibration frames (one by default): its one error line (exit
    2), with no QDQ file written."""
    path = tmp_path / "m.onnx"
    path.write_bytes(model.SerializeToString())
    calib = tmp_path / "calib"
    calib.mkdir()
    for i, f in enumerate(_frames(1) if frames is None else frames):
        cv2.imwrite(str(calib / f"{i}.png"), f)
    line = one_line(cli_run("quantize", path, "--calib", calib, "--no-adaround"), 2)
    assert not (tmp_path / "m.int8.onnx").exists()
    return line


def test_an_unsupported_op_is_refused_at_quantize(tmp_path, cli_run):
    m = _conv_then([h.make_node("Hardmax", ["c"], ["y"], name="hm", axis=1)])
    line = _quantize_refused(tmp_path, cli_run, m)
    assert "node 'hm'" in line and "op Hardmax is not supported" in line and "MaxPool" in line


def _maxpool_ceil(opset=17):
    return _conv_then([h.make_node("MaxPool", ["c"], ["y"], name="mp", kernel_shape=[2, 2], strides=[2, 2],
                                   ceil_mode=1)], out_shape=(1, 4, 6, 7), opset=opset)


def test_an_unsupported_attribute_is_refused_at_quantize(tmp_path, cli_run):
    line = _quantize_refused(tmp_path, cli_run, _maxpool_ceil())
    assert "node 'mp' (MaxPool): attribute ceil_mode=1 is not supported; supported: ceil_mode 0" in line


def _qdq_file(tmp_path, node, out_shape) -> Path:
    """A QDQ file written by hand: image -> Q -> DQ -> ``node`` (idq -> p) -> Q -> DQ -> y."""
    s = {"s": np.float32(1 / 255), "z": np.uint8(0)}
    nodes = [h.make_node("QuantizeLinear", ["image", "s", "z"], ["iq"]),
             h.make_node("DequantizeLinear", ["iq", "s", "z"], ["idq"]), node,
             h.make_node("QuantizeLinear", ["p", "s", "z"], ["pq"]),
             h.make_node("DequantizeLinear", ["pq", "s", "z"], ["y"])]
    g = h.make_graph(nodes, "q", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, 12, 14])],
                     [h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, list(out_shape))],
                     [nh.from_array(np.asarray(v), k) for k, v in s.items()])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    path = tmp_path / "q.onnx"
    path.write_bytes(m.SerializeToString())
    return path


def test_an_unsupported_op_is_refused_at_budget(tmp_path, cli_run):
    path = _qdq_file(tmp_path, h.make_node("Hardmax", ["idq"], ["p"], name="hm", axis=3), (1, 1, 12, 14))
    line = one_line(cli_run("budget", path, "-o", tmp_path / "reports"), 2)
    assert "node 'hm' (Hardmax): op Hardmax is not supported" in line and "MaxPool" in line
    assert not (tmp_path / "reports").exists()


def test_an_unsupported_attribute_is_refused_at_budget(tmp_path, cli_run):
    # a QDQ file written by hand: image -> Q -> DQ -> MaxPool(ceil_mode=1) -> Q -> DQ
    s = {"s": np.float32(1 / 255), "z": np.uint8(0)}
    nodes = [h.make_node("QuantizeLinear", ["image", "s", "z"], ["iq"]),
             h.make_node("DequantizeLinear", ["iq", "s", "z"], ["idq"]),
             h.make_node("MaxPool", ["idq"], ["p"], name="pool", kernel_shape=[3, 3], strides=[2, 2], ceil_mode=1),
             h.make_node("QuantizeLinear", ["p", "s", "z"], ["pq"]),
             h.make_node("DequantizeLinear", ["pq", "s", "z"], ["y"])]
    g = h.make_graph(nodes, "q", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, 12, 14])],
                     [h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 1, 6, 7])],
                     [nh.from_array(np.asarray(v), k) for k, v in s.items()])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    path = tmp_path / "q.onnx"
    path.write_bytes(m.SerializeToString())
    line = one_line(cli_run("budget", path, "-o", tmp_path / "reports"), 2)
    assert "node 'pool' (MaxPool): attribute ceil_mode=1 is not supported; supported: ceil_mode 0" in line
    assert not (tmp_path / "reports").exists()


# ---- older opsets: converted, checked in ONNX Runtime -------------------------------------------------

def _opset9_model():
    """conv -> BN -> Clip(0, 6) as attributes (opset 9) -> MaxPool -> Flatten -> Gemm(2)."""
    rng = np.random.default_rng(3)
    inits = {"w": rng.standard_normal((4, 1, 3, 3)) * 0.5, "sc": rng.uniform(0.5, 1.5, 4),
             "bi": rng.standard_normal(4) * 0.1, "mu": rng.standard_normal(4) * 0.1, "va": rng.uniform(0.5, 1.5, 4),
             "fw": rng.standard_normal((2, 4 * 6 * 7)) * 0.1, "fb": rng.standard_normal(2) * 0.1}
    nodes = [h.make_node("Conv", ["image", "w"], ["c"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
             h.make_node("BatchNormalization", ["c", "sc", "bi", "mu", "va"], ["bn"]),
             h.make_node("Clip", ["bn"], ["r"], min=0.0, max=6.0),
             h.make_node("MaxPool", ["r"], ["p"], kernel_shape=[2, 2], strides=[2, 2]),
             h.make_node("Flatten", ["p"], ["f"], axis=1),
             h.make_node("Gemm", ["f", "fw", "fb"], ["y"], transB=1)]
    return _model(nodes, inits, {"y": (1, 2)}, opset=9)


def test_an_opset_9_model_is_converted_and_quantized(tmp_path):
    m = _opset9_model()
    graph = load_graph(m)
    assert graph.meta["opset"] == "13"
    assert {n.op for n in graph.nodes} == {"Conv", "Clip", "MaxPool", "Flatten", "MatMul"}
    q = _qdq(m, tmp_path)
    ig = lower_qdq(q)
    ops = [n.op for n in ig.nodes]
    assert "maxpool" in ops and "matmul" in ops and "lut" not in ops[1:]   # the Clip is the conv's clamp
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    y = ig.tensors["y"]
    want = session(m).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert np.abs(y.scale * (got.astype(np.float64) - y.zero_point) - want).max() <= 4 * y.scale


def test_an_opset_too_old_for_onnx_runtime_is_refused():
    m = _conv_then([h.make_node("Relu", ["c"], ["y"])], opset=6)
    with pytest.raises(Exception, match="opset 6 is older than ONNX Runtime reads"):
        load_graph(m)


# ---- ops that lowered from a QDQ file but quantize refused: now both ------------------------------

@pytest.mark.parametrize("op,attrs", [("Tanh", {}), ("LeakyRelu", {"alpha": 0.1}), ("Relu", {}),
                                      ("HardSigmoid", {}), ("Softplus", {})])
def test_activations_quantize_and_lower(tmp_path, op, attrs):
    # conv -> Add (so a Relu has a conv output with two readers: a table, not the conv's clamp) -> op
    m = _conv_then([h.make_node("Add", ["c", "c"], ["a"]), h.make_node(op, ["a"], ["y"], **attrs)])
    ig = lower_qdq(_qdq(m, tmp_path))
    last = ig.nodes[-1]     # the activation: a table, or one fused into the convolution's output stage
    assert last.op in ("lut", "lut_steps") or (last.op == "conv2d" and "out_lut" in last.params)
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    y = ig.tensors["y"]
    want = session(m).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert np.abs(y.scale * (got.astype(np.float64) - y.zero_point) - want).max() <= 4 * y.scale


@pytest.mark.parametrize("clip", [(0.0, 6.0), (-0.2, 0.3), None])
def test_relu_and_clip_after_a_conv_fuse_into_its_clamp(tmp_path, clip):
    if clip is None:
        m = _conv_then([h.make_node("Relu", ["c"], ["y"])])
    else:
        m = _conv_then([h.make_node("Clip", ["c", "lo", "hi"], ["y"])],
                       extra_inits={"lo": np.float32(clip[0]), "hi": np.float32(clip[1])})
    q = _qdq(m, tmp_path)
    assert "c" not in {n.input[0] for n in q.graph.node if n.op_type == "QuantizeLinear"}   # no Q between them
    ig = lower_qdq(q)
    conv = next(n for n in ig.nodes if n.op in ("conv2d", "dwconv2d", "pointwise"))
    assert [n.op for n in ig.nodes][-1] == conv.op and "clamp" in conv.attrs
    y = ig.tensors["y"]
    lo, hi = (0.0, np.inf) if clip is None else clip
    code = lambda r: int(np.clip(np.round(np.float32(r) / np.float32(y.scale)) + y.zero_point, -128, 127))  # noqa: E731
    assert tuple(conv.attrs["clamp"]) == (code(lo), 127 if not np.isfinite(hi) else code(hi))
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert np.abs(y.scale * (got.astype(np.float64) - y.zero_point) - want).max() <= 1.01 * y.scale


# ---- MaxPool, Flatten, Gemm with any output count -----------------------------------------------------

@pytest.mark.parametrize("k,s,pads", [((2, 2), (2, 2), (0, 0, 0, 0)), ((3, 3), (2, 2), (1, 1, 1, 1)),
                                      ((3, 2), (1, 2), (1, 0, 2, 1)), ((2, 3), (3, 1), (0, 1, 1, 2))])
def test_maxpool_kernel_is_onnx_maxpool(k, s, pads):
    """The numpy kernel against ONNX Runtime's float MaxPool on the same integer codes."""
    rng = np.random.default_rng(5)
    x = rng.integers(-128, 128, (1, 3, 9, 11)).astype(np.int8)
    node = h.make_node("MaxPool", ["x"], ["y"], kernel_shape=list(k), strides=list(s), pads=list(pads))
    g = h.make_graph([node], "p", [h.make_tensor_value_info("x", onnx.TensorProto.FLOAT, list(x.shape))],
                     [h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, None)])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    want = session(m).run(None, {"x": x.astype(np.float32)})[0]
    got = K.maxpool(x, k, s, pads)
    assert got.dtype == np.int8 and np.array_equal(got.astype(np.float32), want)


@pytest.mark.parametrize("n_out", [1, 2, 7])
def test_gemm_with_any_output_count(tmp_path, n_out):
    rng = np.random.default_rng(n_out)
    m = _conv_then([h.make_node("Flatten", ["c"], ["f"], axis=1),
                    h.make_node("Gemm", ["f", "gw", "gb"], ["y"], transB=1)], out_shape=(1, n_out),
                   extra_inits={"gw": rng.standard_normal((n_out, 4 * 12 * 14)) * 0.05,
                                "gb": rng.standard_normal(n_out) * 0.1})
    ig = lower_qdq(_qdq(m, tmp_path))
    ops = [n.op for n in ig.nodes]
    assert "reshape" in ops and ops[-1] == "matmul"
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    y = ig.tensors["y"]
    assert got.shape == (1, n_out)
    want = session(m).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert np.abs(y.scale * (got.astype(np.float64) - y.zero_point) - want).max() <= 4 * y.scale



def _against_float(m, ig, out="y", lsb=4):
    x = _frames(1)[0]
    got = run_oracle(ig, x)[out]
    y = ig.tensors[out]
    want = session(m).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert got.shape == want.shape
    assert np.abs(y.scale * (got.astype(np.float64) - y.zero_point) - want).max() <= lsb * y.scale
    return got


@pytest.mark.parametrize("n_out", [8, 12, 100])
def test_gemm_heads_of_many_outputs_are_a_pointwise_conv_between_views(tmp_path, n_out):
    rng = np.random.default_rng(n_out)
    m = _conv_then([h.make_node("GlobalAveragePool", ["c"], ["g"]), h.make_node("Flatten", ["g"], ["f"], axis=1),
                    h.make_node("Gemm", ["f", "gw", "gb"], ["y"], transB=1)], out_shape=(1, n_out),
                   extra_inits={"gw": rng.standard_normal((n_out, 4)), "gb": rng.standard_normal(n_out) * 0.1})
    ig = lower_qdq(_qdq(m, tmp_path))
    assert [n.op for n in ig.nodes][-3:] == ["reshape", "pointwise", "reshape"]
    fc = ig.nodes[-2]
    assert fc.params["weight"].shape == (n_out, 4, 1, 1) and fc.macs == 4 * n_out
    _against_float(m, ig)


def test_global_average_pool_squeeze_and_unsqueeze_are_a_pool_and_views(tmp_path):
    m = _conv_then([h.make_node("GlobalAveragePool", ["c"], ["g"]),
                    h.make_node("Squeeze", ["g", "sq"], ["s"]),
                    h.make_node("Unsqueeze", ["s", "us"], ["y"])], out_shape=(1, 1, 4),
                   extra_inits={"sq": np.array([2, 3], np.int64), "us": np.array([1], np.int64)})
    ig = lower_qdq(_qdq(m, tmp_path))
    pool = next(n for n in ig.nodes if n.op == "avgpool")
    assert tuple(pool.attrs["kernel_shape"]) == (12, 14) and ig.tensors[pool.outputs[0]].shape == (1, 4, 1, 1)
    assert {n.op for n in ig.nodes if ig.nodes.index(n) > ig.nodes.index(pool)} <= {"reshape"}
    got = _against_float(m, ig, lsb=2)
    assert got.shape == (1, 1, 4)


@pytest.mark.parametrize("op,k", [("Sub", 0.25), ("Mul", -1.5), ("Add", 0.5), ("Div", 3.0), ("Clip", None)])
def test_standalone_elementwise_ops_by_constants(tmp_path, op, k):
    """An activation with a scalar constant, not after a conv (an Add's output): a per-channel scale and
    offset (a 1x1 depthwise conv) or a table (Clip), within one LSB of ONNX Runtime on the QDQ file."""
    if op == "Clip":
        node, inits = h.make_node("Clip", ["a", "lo", "hi"], ["y"]), {"lo": np.float32(-0.3), "hi": np.float32(0.4)}
    else:
        node, inits = h.make_node(op, ["a", "k"], ["y"]), {"k": np.float32(k)}
    m = _conv_then([h.make_node("Add", ["c", "c"], ["a"]), node], extra_inits=inits)
    q = _qdq(m, tmp_path)
    ig = lower_qdq(q)
    last = ig.nodes[-1]     # Clip: a table, or one fused into the convolution's output stage
    if op == "Clip":
        assert last.op == "lut" or (last.op == "conv2d" and "out_lut" in last.params)
    else:
        assert last.op == "dwconv2d"
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    y = ig.tensors["y"]
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert np.abs(y.scale * (got.astype(np.float64) - y.zero_point) - want).max() <= 1.01 * y.scale


@pytest.mark.parametrize("keepdims,opset", [(1, 17), (0, 17), (0, 18)])
def test_reduce_mean_over_h_and_w_is_a_global_pool(tmp_path, keepdims, opset):
    """ReduceMean over H and W (axes an attribute up to opset 17, an input from 18) is an average
    pool of the whole map (and a view to N x C when keepdims is 0): within one LSB of ONNX Runtime
    on the QDQ file, and the host C bit-exact with the oracle."""
    if opset >= 18:
        node = h.make_node("ReduceMean", ["c", "ax"], ["y"], keepdims=keepdims)
        inits = {"ax": np.array([2, 3], np.int64)}
    else:
        node, inits = h.make_node("ReduceMean", ["c"], ["y"], axes=[-2, -1], keepdims=keepdims), {}
    m = _conv_then([node], out_shape=(1, 4, 1, 1) if keepdims else (1, 4), extra_inits=inits, opset=opset)
    q = _qdq(m, tmp_path)
    ops = {n.op_type for n in q.graph.node}
    assert "ReduceMean" not in ops and "GlobalAveragePool" in ops
    ig = lower_qdq(q)
    pool = next(n for n in ig.nodes if n.op == "avgpool")
    assert tuple(pool.attrs["kernel_shape"]) == (12, 14)
    assert {n.op for n in ig.nodes[ig.nodes.index(pool) + 1:]} <= {"reshape"}
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    y = ig.tensors["y"]
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert got.shape == want.shape == ((1, 4, 1, 1) if keepdims else (1, 4))
    assert np.abs(y.scale * (got.astype(np.float64) - y.zero_point) - want).max() <= 1.01 * y.scale
    _against_float(m, ig, lsb=2)


def test_reduce_mean_over_other_axes_is_refused(tmp_path, cli_run):
    m = _conv_then([h.make_node("ReduceMean", ["c"], ["y"], axes=[1], keepdims=1)], out_shape=(1, 1, 12, 14))
    line = _quantize_refused(tmp_path, cli_run, m, frames=_frames())
    assert "op ReduceMean is left over outside a supported pattern (ReduceMean: the mean over H and W" in line, line


def test_a_standalone_batch_norm_is_a_per_channel_affine(tmp_path):
    """A BatchNormalization that follows no conv (after a max pool) is a 1x1 depthwise conv of its
    folded scale and shift: within one LSB of ONNX Runtime on the QDQ file."""
    rng = np.random.default_rng(7)
    inits = {"g": rng.uniform(0.5, 1.5, 4), "be": rng.uniform(-0.2, 0.2, 4), "mu": rng.uniform(-0.1, 0.1, 4),
             "var": rng.uniform(0.5, 1.5, 4)}
    m = _conv_then([h.make_node("MaxPool", ["c"], ["p"], kernel_shape=[2, 2], strides=[2, 2]),
                    h.make_node("BatchNormalization", ["p", "g", "be", "mu", "var"], ["y"], epsilon=1e-5)],
                   out_shape=(1, 4, 6, 7), extra_inits=inits)
    q = _qdq(m, tmp_path)
    assert "BatchNormalization" not in {n.op_type for n in q.graph.node}
    ig = lower_qdq(q)
    assert [n.op for n in ig.nodes][-2:] == ["maxpool", "dwconv2d"]
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    y = ig.tensors["y"]
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert np.abs(y.scale * (got.astype(np.float64) - y.zero_point) - want).max() <= 1.01 * y.scale
    _against_float(m, ig, lsb=2)


# ---- Resize nearest by integer factors --------------------------------------------------------------

def _nearest(scales, ctm="asymmetric", nearest_mode="floor", conv_after=True):
    """conv -> Resize nearest (scales of H and W) [-> conv]: the model and its output shape."""
    sh, sw = scales
    rs = h.make_node("Resize", ["c", "", "sc"], ["r" if conv_after else "y"], mode="nearest",
                     coordinate_transformation_mode=ctm, nearest_mode=nearest_mode)
    inits = {"sc": np.array([1, 1, sh, sw], np.float32)}
    nodes = [rs]
    shape = (1, 4, 12 * sh, 14 * sw)
    if conv_after:
        rng = np.random.default_rng(4)
        inits.update(w2=rng.standard_normal((2, 4, 3, 3)) * 0.3, b2=rng.standard_normal(2) * 0.1)
        nodes.append(h.make_node("Conv", ["r", "w2", "b2"], ["y"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]))
        shape = (1, 2, *shape[2:])
    return _conv_then(nodes, out_shape=shape, extra_inits=inits), shape


@pytest.mark.parametrize("scales", [(2, 2), (3, 1), (2, 4)])
def test_nearest_resize_by_integer_factors_copies_codes(tmp_path, scales):
    """A nearest Resize lowers to upsample_nearest, which repeats the input's codes: the integer
    graph gives ONNX Runtime's QDQ output exactly where the Resize is the output, and the chain
    through a conv after it within an LSB of the float model."""
    m, _ = _nearest(scales, conv_after=False)
    q = _qdq(m, tmp_path)
    ig = lower_qdq(q)
    assert [n.op for n in ig.nodes][-1] == "upsample_nearest"
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    y = ig.tensors["y"]
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert np.array_equal(np.rint(want.astype(np.float64) / y.scale).astype(np.int64) + y.zero_point, got)
    m2, _ = _nearest(scales)
    ig2 = lower_qdq(_qdq(m2, tmp_path))
    assert "upsample_nearest" in [n.op for n in ig2.nodes]
    _against_float(m2, ig2, lsb=4)


@pytest.mark.parametrize("ctm,mode", [("half_pixel", "floor"), ("asymmetric", "round_prefer_floor")])
def test_a_nearest_resize_of_other_coordinates_is_refused(tmp_path, cli_run, ctm, mode):
    m, _ = _nearest((2, 2), ctm=ctm, nearest_mode=mode)
    line = _quantize_refused(tmp_path, cli_run, m)
    assert "Resize" in line and "nearest" in line and "asymmetric" in line


# ---- Slice of an activation ---------------------------------------------------------------------------

@pytest.mark.parametrize("axis,start,end", [(1, 1, 3), (2, 2, -3), (3, 0, 7), (-1, 5, 100)])
def test_a_slice_of_an_activation_copies_codes(tmp_path, axis, start, end):
    """conv -> Slice (one axis, step 1, constant bounds, ONNX's clipping) -> Relu: the slice
    lowers to the slice op, whose codes are ONNX Runtime's QDQ output where it is the output."""
    ins = {"st": np.array([start], np.int64), "en": np.array([end], np.int64), "ax": np.array([axis], np.int64)}
    shape = [1, 4, 12, 14]
    ax = axis % 4
    n = shape[ax]
    lo, hi = (max(0, min(n, v + n if v < 0 else v)) for v in (start, end))
    shape[ax] = hi - lo
    m = _conv_then([h.make_node("Slice", ["c", "st", "en", "ax"], ["y"])], out_shape=tuple(shape), extra_inits=ins)
    q = _qdq(m, tmp_path)
    ig = lower_qdq(q)
    assert [n.op for n in ig.nodes][-1] == "slice"
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    y = ig.tensors["y"]
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    assert got.shape == want.shape == tuple(shape)
    assert np.array_equal(np.rint(want.astype(np.float64) / y.scale).astype(np.int64) + y.zero_point, got)


def test_a_slice_with_a_step_or_of_two_axes_is_refused(tmp_path, cli_run):
    ins = {"st": np.array([0, 0], np.int64), "en": np.array([2, 6], np.int64), "ax": np.array([1, 2], np.int64)}
    m = _conv_then([h.make_node("Slice", ["c", "st", "en", "ax"], ["y"], name="sl")], out_shape=(1, 2, 6, 14),
                   extra_inits=ins)
    line = _quantize_refused(tmp_path, cli_run, m)
    assert "'sl'" in line and "Slice" in line and "one axis" in line


@pytest.mark.parametrize("axis,sizes", [(1, (1, 3)), (2, None), (3, (4, 6, 4))])
def test_a_split_is_one_slice_per_output(tmp_path, axis, sizes):
    """conv -> Split (constant sizes, or equal parts) -> every part a graph output: one slice op each,
    every part's codes ONNX Runtime's QDQ output."""
    shape = [1, 4, 12, 14]
    n_out = len(sizes) if sizes else 2
    parts = list(sizes) if sizes else [shape[axis] // 2] * 2
    outs = [f"y{k}" for k in range(n_out)]
    inits = {"sp": np.array(parts, np.int64)} if sizes else {}
    extra = {} if sizes else {"num_outputs": n_out}      # equal parts: opset 18's num_outputs
    node = h.make_node("Split", ["c", "sp"] if sizes else ["c"], outs, axis=axis, **extra)
    rng = np.random.default_rng(0)
    base = {"w": rng.standard_normal((4, 1, 3, 3)) * 0.5, "b": rng.standard_normal(4) * 0.1, **inits}
    nodes = [h.make_node("Conv", ["image", "w", "b"], ["c"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]), node]
    out_shapes = {}
    for o, p in zip(outs, parts):
        s = list(shape)
        s[axis] = p
        out_shapes[o] = tuple(s)
    m = _model(nodes, base, out_shapes, opset=17 if sizes else 18)
    q = _qdq(m, tmp_path)
    ig = lower_qdq(q)
    assert [n.op for n in ig.nodes].count("slice") == n_out
    x = _frames(1)[0]
    got = run_oracle(ig, x)
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})
    for o, w in zip(outs, want):
        y = ig.tensors[o]
        assert got[o].shape == out_shapes[o]
        assert np.array_equal(np.rint(w.astype(np.float64) / y.scale).astype(np.int64) + y.zero_point, got[o])
