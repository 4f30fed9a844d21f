"""ConvTranspose through the chain: its lowering (zero_insert, then a stride-1 conv of the flipped
kernel) against ONNX Runtime's QDQ ConvTranspose code for code, its refusals at ``quantize`` and
``budget``, and a tiny encoder-decoder through quantize, budget, emit and verify (host and rv32 C,
and the GAP8 application on GVSoC where the kit is set up), bit-exact with the numpy oracle."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
from onnx import helper as h
from onnx import numpy_helper as nh

from bench.conv_transpose import encoder_decoder, random_frames
from ddnd_deploy.emit.link import sdk_missing
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.oracle import run_oracle
from ddnd_deploy.quant.lower import lower_qdq
from tests.bad_input_helpers import one_line
from tests.test_networks import tiny_chain
from tests.test_onnx_registry import _conv_then, _frames, _qdq, _quantize_refused
from tests.test_qdq import session


def _deconv(k=(4, 4), s=(2, 2), p=(1, 1, 1, 1), op=(0, 0), group=1, bias=True, relu=False, seed=0, **attrs):
    """image -> 3x3 conv (4 channels) -> ConvTranspose [-> Relu] -> y: the model and y's shape."""
    rng = np.random.default_rng(seed)
    cout = 4 if group > 1 else 3
    w = rng.standard_normal((4, 1 if group > 1 else cout, *k)) * 0.3
    ho = (12 - 1) * s[0] + op[0] + k[0] - p[0] - p[2]
    wo = (14 - 1) * s[1] + op[1] + k[1] - p[1] - p[3]
    inits = {"tw": w}
    ins = ["c", "tw"]
    if bias:
        inits["tb"] = rng.standard_normal(cout) * 0.1
        ins.append("tb")
    nodes = [h.make_node("ConvTranspose", ins, ["t" if relu else "y"], name="ct", kernel_shape=list(k),
                         strides=list(s), pads=list(p), output_padding=list(op), group=group, **attrs)]
    if relu:
        nodes.append(h.make_node("Relu", ["t"], ["y"]))
    shape = (1, cout, ho, wo)
    return _conv_then(nodes, out_shape=shape, extra_inits=inits, seed=seed), shape


def _codes_of_ort(q, ig, x):
    y = ig.tensors["y"]
    want = session(q).run(None, {"image": (x / 255.0).astype(np.float32)[None, None]})[0]
    return np.rint(want.astype(np.float64) / y.scale).astype(np.int64) + y.zero_point


GRID = [  # kernel, strides, pads, output_padding, group, the form it lowers to
    ((4, 4), (2, 2), (1, 1, 1, 1), (0, 0), 1, "phases"),
    ((3, 3), (2, 2), (1, 1, 1, 1), (1, 1), 1, "phases"),
    ((2, 3), (3, 2), (0, 2, 1, 0), (2, 1), 1, "phases"),      # phases with no tap (k < s): the bias alone
    ((3, 3), (3, 3), (1, 1, 1, 1), (2, 0), 1, "phases"),
    ((3, 3), (2, 2), (1, 1, 1, 1), (1, 1), 4, "zero_insert"),  # depthwise: the dwconv2d's 3x3 kernel
    ((5, 5), (2, 2), (2, 2, 2, 2), (1, 0), 4, "zero_insert"),
    ((2, 2), (2, 2), (0, 0, 0, 0), (0, 0), 4, "zero_insert"),
    ((3, 4), (2, 2), (2, 0, 1, 3), (1, 0), 1, "zero_insert"),  # an output height not a multiple of the stride
    ((3, 3), (2, 2), (1, 1, 1, 1), (0, 0), 4, "zero_insert"),
    ((3, 1), (1, 2), (0, 0, 2, 0), (0, 1), 1, "zero_insert"),  # as many MACs either way (kernel 1 of stride 2)
    ((2, 2), (2, 4), (0, 0, 0, 0), (1, 3), 1, "zero_insert"),  # a phase past the input's end
    ((2, 2), (3, 3), (1, 1, 1, 1), (0, 0), 1, "zero_insert_planes"),  # fewer bottom rows than the gaps
    ((3, 3), (1, 1), (0, 1, 2, 0), (0, 0), 1, "conv"),         # stride 1: the conv's own padding
    ((1, 1), (1, 1), (0, 0, 0, 0), (0, 0), 1, "conv"),
]


@pytest.mark.parametrize("rounding", ["gap8", "ort"])
@pytest.mark.parametrize("k,s,p,op,group,form", GRID)
def test_conv_transpose_codes_are_onnx_runtimes(tmp_path, k, s, p, op, group, form, rounding):
    """The lowered ConvTranspose (group 1: one stride-1 conv2d of its sub-pixel phases, then
    depth_to_space; depthwise, or where the phases do not apply: a zero insertion, in groups of sh
    rows where its borders allow, then a stride-1 conv of the flipped kernel; stride 1: the conv
    alone) gives ONNX Runtime's QDQ codes, every one."""
    m, shape = _deconv(k, s, p, op, group, seed=sum(k) + s[0])
    q = _qdq(m, tmp_path)
    weight_dq = next(n for n in q.graph.node if n.op_type == "DequantizeLinear" and n.output[0] == "ct/weight_dq")
    axis = next(a.i for a in weight_dq.attribute if a.name == "axis")
    assert axis == (1 if group == 1 else 0)           # the output channels' axis of an [I, O/g, kh, kw] weight
    ig = lower_qdq(q, rounding=rounding)
    made = ig.nodes[2:]                               # (after the input's table and the first conv)
    ops = [n.op for n in made]
    conv = "dwconv2d" if group > 1 else "pointwise" if k == (1, 1) else "conv2d"
    zero_insert_macs = int(np.prod(shape)) * (1 if group > 1 else 4) * k[0] * k[1]
    if form == "phases":
        phases = s[0] * s[1]
        assert ops == ["conv2d", "depth_to_space"]
        assert made[0].macs < zero_insert_macs and made[0].params["weight"].shape[0] == 3 * phases
    else:
        assert ops == (["zero_insert"] if form.startswith("zero_insert") else []) + [conv]
        assert made[-1].macs == zero_insert_macs
    if ops[0] == "zero_insert":     # sh output rows per input row (tiled by input rows), or whole planes
        grouped = made[0].attrs["pads"][0] == 0 and made[0].attrs["pads"][2] == s[0] - 1
        assert grouped == (form == "zero_insert")
    assert tuple(made[0].attrs.get("stride", (1, 1))) == (1, 1) or ops[0] == "zero_insert"
    for x in _frames(2, seed=3):
        got = run_oracle(ig, x)["y"]
        assert got.shape == shape
        assert np.array_equal(got, _codes_of_ort(q, ig, x))


def test_a_relu_after_a_conv_transpose_is_its_clamp_and_a_bias_is_optional(tmp_path):
    m, _ = _deconv((3, 3), (2, 2), (1, 1, 1, 1), (1, 1), bias=False, relu=True, seed=5)
    q = _qdq(m, tmp_path)
    assert "t" not in {n.input[0] for n in q.graph.node if n.op_type == "QuantizeLinear"}   # no Q between them
    ig = lower_qdq(q)
    conv = ig.nodes[-2]
    assert [n.op for n in ig.nodes][-2:] == ["conv2d", "depth_to_space"] and "clamp" in conv.attrs
    assert not np.any(conv.params["bias"])
    x = _frames(1)[0]
    got = run_oracle(ig, x)["y"]
    assert got.min() >= ig.tensors["y"].zero_point
    assert np.array_equal(got, _codes_of_ort(q, ig, x))


def test_depth_to_space_is_onnx_depth_to_space_dcr_cropped():
    x = np.random.default_rng(2).integers(-128, 128, (1, 12, 3, 4)).astype(np.int8)
    node = h.make_node("DepthToSpace", ["x"], ["y"], blocksize=2, mode="DCR")
    g = h.make_graph([node], "d", [h.make_tensor_value_info("x", onnx.TensorProto.FLOAT, list(x.shape))],
                     [h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, None)])
    want = session(h.make_model(g, opset_imports=[h.make_opsetid("", 17)])).run(None, {"x": x.astype(np.float32)})[0]
    assert np.array_equal(K.depth_to_space(x, (2, 2), (6, 8)), want.astype(np.int8))
    assert np.array_equal(K.depth_to_space(x, (2, 2), (5, 7)), want[..., :5, :7].astype(np.int8))
    y = K.depth_to_space(x, (2, 3), (5, 11))     # blocks of 2 x 3: channel (ry * 3 + rx) * 2 + c
    assert y.shape == (1, 2, 5, 11) and y[0, 1, 3, 7] == x[0, (1 * 3 + 1) * 2 + 1, 1, 2]


def test_zero_insert_spreads_codes_between_borders_of_the_zero_point():
    x = np.arange(6, dtype=np.int8).reshape(1, 1, 2, 3) + 1
    y = K.zero_insert(x, (2, 3), (1, 0, 2, 1), -5)
    assert y.shape == (1, 1, 1 + 3 + 2, 0 + 7 + 1) and y.dtype == np.int8
    assert np.array_equal(y[0, 0, 1::2][:2, 0:7:3], x[0, 0])
    mask = np.ones(y.shape, bool)
    mask[0, 0, 1:4:2, 0:7:3] = False
    assert np.all(y[mask] == -5)


# ---- refusals: one line naming the node, the op, the attribute and what is supported ----------------

@pytest.mark.parametrize("change,words", [
    ({"dilations": [2, 2]}, ("attribute dilations=(2, 2) is not supported", "1 (no dilation)")),
    ({"auto_pad": "SAME_UPPER", "p": None}, ("attribute auto_pad='SAME_UPPER' is not supported", "NOTSET")),
    ({"group": 2}, ("group 2", "neither 1 nor depthwise")),
    ({"p": (4, 1, 1, 1)}, ("pads (4, 1, 1, 1) are not each 0 .. kernel - 1",)),
    ({"op": (2, 0)}, ("output_padding (2, 0) is not each below its stride",)),
])
def test_unsupported_conv_transposes_are_refused_at_quantize(tmp_path, cli_run, change, words):
    change = dict(change)
    p = change.pop("p", (1, 1, 1, 1))
    op = change.pop("op", (0, 0))
    group = change.pop("group", 1)
    rng = np.random.default_rng(0)
    attrs = {"kernel_shape": [4, 4], "strides": [2, 2], "output_padding": list(op), "group": group, **change}
    if p is not None:
        attrs["pads"] = list(p)
    node = h.make_node("ConvTranspose", ["c", "tw"], ["y"], name="ct", **attrs)
    d = attrs.get("dilations", [1, 1])[0]
    pt, pl, pb, pr = (0, 0, 0, 0) if p is None else p
    shape = (1, 4, 24, 28) if p is None else (1, 4, 11 * 2 + d * 3 + 1 + op[0] - pt - pb, 13 * 2 + d * 3 + 1 + op[1] - pl - pr)
    m = _conv_then([node], out_shape=shape, extra_inits={"tw": rng.standard_normal((4, 4 // group, 4, 4))})
    line = _quantize_refused(tmp_path, cli_run, m)
    assert "node 'ct' (ConvTranspose)" in line, line
    for w in words:
        assert w in line, line


def _qdq_conv_transpose(tmp_path, **attrs):
    """A QDQ file written by hand: image -> Q -> DQ -> ConvTranspose(DQ(int8 weight)) -> Q -> DQ -> y."""
    s = {"s": np.float32(1 / 255), "z": np.uint8(0), "ws": np.float32(0.01), "wz": np.int8(0),
         "wq": np.ones((1, 2, 3, 3), np.int8)}
    nodes = [h.make_node("QuantizeLinear", ["image", "s", "z"], ["iq"]),
             h.make_node("DequantizeLinear", ["iq", "s", "z"], ["idq"]),
             h.make_node("DequantizeLinear", ["wq", "ws", "wz"], ["wdq"]),
             h.make_node("ConvTranspose", ["idq", "wdq"], ["p"], name="deconv", kernel_shape=[3, 3], **attrs),
             h.make_node("QuantizeLinear", ["p", "s", "z"], ["pq"]),
             h.make_node("DequantizeLinear", ["pq", "s", "z"], ["y"])]
    g = h.make_graph(nodes, "q", [h.make_tensor_value_info("image", onnx.TensorProto.FLOAT, [1, 1, 12, 14])],
                     [h.make_tensor_value_info("y", onnx.TensorProto.FLOAT, None)],
                     [nh.from_array(np.asarray(v), k) for k, v in s.items()])
    m = h.make_model(g, opset_imports=[h.make_opsetid("", 17)])
    path = tmp_path / "q.onnx"
    path.write_bytes(m.SerializeToString())
    return path


@pytest.mark.parametrize("attrs,words", [
    ({"strides": [2, 2], "dilations": [2, 2]}, "attribute dilations=(2, 2) is not supported; supported: dilations 1"),
    ({"strides": [2, 2], "pads": [3, 0, 0, 0]}, "pads (3, 0, 0, 0) are not each 0 .. kernel - 1 of kernel (3, 3)"),
    ({"strides": [2, 2], "output_shape": [24, 28]}, "attribute output_shape"),
])
def test_unsupported_conv_transposes_are_refused_at_budget(tmp_path, cli_run, attrs, words):
    path = _qdq_conv_transpose(tmp_path, **attrs)
    line = one_line(cli_run("budget", path, "-o", tmp_path / "reports"), 2)
    assert "node 'deconv' (ConvTranspose)" in line and words in line, line
    assert not (tmp_path / "reports").exists()


def test_a_supported_hand_written_conv_transpose_budgets(tmp_path, cli_run):
    path = _qdq_conv_transpose(tmp_path, strides=[2, 2], pads=[1, 1, 1, 1], output_padding=[1, 1])
    res = cli_run("budget", path, "-o", tmp_path / "reports", "--json")
    assert res.exit_code == 0, res.output
    layers = json.loads(res.stdout)["layers"]
    assert [r["op"] for r in layers][-2:] == ["conv2d", "depth_to_space"]


# ---- a tiny encoder-decoder through the chain (bench/conv_transpose.py) --------------------------------

def _chain(tmp_path, cli_run, monkeypatch, gvsoc_frames=0) -> dict:
    summary = tiny_chain(tmp_path, cli_run, monkeypatch, encoder_decoder(), random_frames(4, 16, 20), gvsoc_frames)
    ops = [layer["op"] for layer in summary["_budget"]["layers"]]
    assert ops.count("depth_to_space") == 1 and ops.count("zero_insert") == 1 and "dwconv2d" in ops
    return summary


@pytest.mark.slow
@pytest.mark.rv32
def test_an_encoder_decoder_with_conv_transposes_through_the_chain(tmp_path, cli_run, monkeypatch):
    summary = _chain(tmp_path, cli_run, monkeypatch)
    assert summary["outputs"]["depth"]["shape"] == [1, 1, 32, 40]


@pytest.mark.slow
@pytest.mark.gvsoc
@pytest.mark.skipif(sdk_missing() is not None, reason=f"the GAP8 application needs GVSoC: {sdk_missing()}")
def test_an_encoder_decoder_with_conv_transposes_on_gvsoc(tmp_path, cli_run, monkeypatch):
    summary = _chain(tmp_path, cli_run, monkeypatch, gvsoc_frames=1)
    gv = summary["executors"]["c_gvsoc"]
    assert gv["cycles_per_frame"] > 0 and gv["macs_per_frame"] == summary["_budget"]["macs"]
    inserts = [r for r in gv["layers"] if r["name"].endswith(("/zero_insert", "/depth_to_space"))]
    assert len(inserts) == 2 and all(r["cycles"] > 0 and r["estimated_cycles"] for r in inserts)
    print(f"encoder-decoder 16x20 on GVSoC: {gv['cycles_per_frame']:,} cycles, budget estimate "
          f"{gv['estimated_cycles_per_frame']:,}; zero_insert and depth_to_space (cycles, estimate): "
          f"{[(r['name'], r['cycles'], r['estimated_cycles']) for r in inserts]}")
