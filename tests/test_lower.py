"""Per-op tiny float graphs, quantized by ORT's quantize_static (QDQ), lowered and run by the
oracle; every int tensor is compared with ORT's QDQ execution."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper
from onnxruntime.quantization import (CalibrationDataReader, QuantFormat, QuantType,
                                      quantize_static)

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ortsession import ort_session
from ddnd_deploy.quant.lower import lower_qdq
from ddnd_deploy.intops.oracle import dequantize, run_oracle

H, W = 8, 10
RNG = np.random.default_rng(0)


def _w(*shape, scale=0.3):
    return RNG.normal(0, scale, shape).astype(np.float32)


def _init(name, arr):
    return numpy_helper.from_array(np.asarray(arr), name)


def _conv(name, x, y, cin, cout, k=3, stride=1, pad=1, dil=1, group=1):
    inits = [_init(name + "_w", _w(cout, cin // group, k, k)), _init(name + "_b", _w(cout, scale=0.1))]
    node = helper.make_node("Conv", [x, name + "_w", name + "_b"], [y], name=name,
                            kernel_shape=[k, k], strides=[stride] * 2, pads=[pad] * 4,
                            dilations=[dil] * 2, group=group)
    return [node], inits


class _Frames(CalibrationDataReader):
    def __init__(self):
        self.it = iter([{"image": np.random.default_rng(i).random((1, 1, H, W), dtype=np.float32)}
                        for i in range(4)])

    def get_next(self):
        return next(self.it, None)


def _quantized(tmp_path, nodes, inits, out_shape, opset=17):
    graph = helper.make_graph(nodes, "t", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, H, W])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 8 if opset < 20 else 9
    f32, q8 = tmp_path / "m.onnx", tmp_path / "m.int8.onnx"
    onnx.save(model, f32)
    quantize_static(str(f32), str(q8), _Frames(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QInt8, weight_type=QuantType.QInt8)
    return q8


def _compare(q8, exact_ops=("lut",), end_to_end=0.99):
    """Oracle vs ORT on every int tensor, each node fed ORT's own inputs (>= 99% within 1 LSB,
    LUTs exact); the whole chain run by the oracle alone must agree on ``end_to_end`` of y
    (one-LSB differences propagate through a chain of several requantizing ops)."""
    g = lower_qdq(q8, fuse=False)
    model = onnx.load(str(q8))
    q_of = {n.input[0]: n.output[0] for n in model.graph.node if n.op_type == "QuantizeLinear"}
    q_of["y"] = next(n.input[0] for n in model.graph.node if n.output[0] == "y")
    names = [t for t in g.tensors if t in q_of]
    for t in names:
        model.graph.output.append(helper.make_empty_tensor_value_info(q_of[t]))
    # the QDQ formula op by op in float32 (no fused int8 kernels, whose arithmetic depends on
    # the CPU: the suite must pass on any x86-64); the per-node tolerance absorbs float ties
    sess = ort_session(model.SerializeToString(), optimize=False)
    img = np.random.default_rng(9).integers(0, 256, (H, W)).astype(np.uint8)
    res = sess.run([q_of[t] for t in names], {"image": (img.astype(np.float32) / 255)[None, None]})
    ref = dict(zip(names, res))
    env = run_oracle(g, img)
    from ddnd_deploy.intops.oracle import node_output
    ref[g.inputs[0]] = env[g.inputs[0]]
    for n in g.nodes:
        if n.outputs[0] not in ref or not all(i in ref for i in n.inputs):
            continue
        d = np.abs(node_output(n, g, ref).astype(np.int64) - ref[n.outputs[0]].astype(np.int64))
        frac = np.mean(d <= 1)
        assert frac >= 0.99, f"{n.op} {n.name}: within 1 LSB on {frac:.4f}"
        if n.op in exact_ops:
            assert d.max() == 0, f"{n.op} {n.name}: LUT not exact (max {d.max()})"
    d = np.abs(env["y"].astype(np.int64) - ref["y"].astype(np.int64))
    assert np.mean(d <= 1) >= end_to_end and d.max() <= 3
    assert np.allclose(dequantize(g, "y", env["y"]),
                       (env["y"].astype(np.float32) - g.tensors["y"].zero_point) * g.tensors["y"].scale)
    # the fused lowering (tables folded and moved into their producers) gives the same bits
    fused = lower_qdq(q8)
    assert len(fused.nodes) <= len(g.nodes)
    assert all(np.array_equal(run_oracle(fused, img)[o], env[o]) for o in g.outputs)
    return g


@pytest.mark.parametrize("kind", ["regular", "strided", "dilated", "depthwise", "pointwise"])
def test_conv_variants(tmp_path, kind):
    nodes, inits = _conv("c0", "image", "a", 1, 4)
    args = {"regular": {}, "strided": {"stride": 2}, "dilated": {"dil": 2, "pad": 2},
            "depthwise": {"group": 4}, "pointwise": {"k": 1, "pad": 0}}[kind]
    n2, i2 = _conv("c1", "a", "y", 4, 4, **args)
    h, w = (H // 2, W // 2) if kind == "strided" else (H, W)
    g = _compare(_quantized(tmp_path, nodes + n2, inits + i2, [1, 4, h, w]))
    op = {"depthwise": "dwconv2d", "pointwise": "pointwise"}.get(kind, "conv2d")
    assert g.op_counts().get(op, 0) + (op == "conv2d") >= 1 + (op == "conv2d")
    assert g.nodes[0].op == "lut" and g.tensors["image"].dtype == "uint8"


def _unary(tmp_path, tail_nodes, inits=(), opset=17):
    nodes, i0 = _conv("c0", "image", "a", 1, 4)
    return _compare(_quantized(tmp_path, nodes + tail_nodes, i0 + list(inits), [1, 4, H, W], opset))


def test_gelu_erf_decomposition_is_one_exact_lut(tmp_path):
    c = [_init("sqrt2", np.float32(1.4142135)), _init("one", np.float32(1.0)), _init("half", np.float32(0.5))]
    nodes = [helper.make_node("Div", ["a", "sqrt2"], ["d"]), helper.make_node("Erf", ["d"], ["e"]),
             helper.make_node("Add", ["e", "one"], ["p"]), helper.make_node("Mul", ["a", "p"], ["m"]),
             helper.make_node("Mul", ["m", "half"], ["y"])]
    g = _unary(tmp_path, nodes, c)
    assert g.op_counts() == {"lut": 2, "conv2d": 1}


@pytest.mark.parametrize("op", ["Sigmoid", "Elu", "Gelu"])
def test_elementwise_luts_are_exact(tmp_path, op):
    """ORT leaves Elu / Gelu outputs float unless a quantized op reads them: a 1x1 conv does."""
    n1, i1 = _conv("c1", "u", "y", 4, 4, k=1, pad=0)
    g = _unary(tmp_path, [helper.make_node(op, ["a"], ["u"])] + n1, i1,
               opset=20 if op == "Gelu" else 17)
    assert g.op_counts() == {"lut": 2, "conv2d": 1, "pointwise": 1}


def test_input_normalisation_folds_into_the_input_lut(tmp_path):
    c = [_init("mean", np.float32(0.45)), _init("std", np.float32(0.225))]
    nodes = [helper.make_node("Sub", ["image", "mean"], ["s"]), helper.make_node("Div", ["s", "std"], ["n"])]
    n2, i2 = _conv("c0", "n", "y", 1, 4)
    g = _compare(_quantized(tmp_path, nodes + n2, c + i2, [1, 4, H, W]))
    assert g.op_counts() == {"lut": 1, "conv2d": 1}


@pytest.mark.parametrize("op", ["Add", "Mul", "Concat"])
def test_binary_and_concat(tmp_path, op):
    n0, i0 = _conv("c0", "image", "a", 1, 4)
    n1, i1 = _conv("c1", "image", "b", 1, 4)
    kw = {"axis": 1} if op == "Concat" else {}
    node = helper.make_node(op, ["a", "b"], ["y"], **kw)
    g = _compare(_quantized(tmp_path, n0 + n1 + [node], i0 + i1, [1, 8 if op == "Concat" else 4, H, W]))
    assert g.op_counts()[op.lower()] == 1


def test_resize_pad_avgpool(tmp_path):
    n0, i0 = _conv("c0", "image", "a", 1, 4)
    nodes = [helper.make_node("AveragePool", ["a"], ["p"], kernel_shape=[3, 3], strides=[2, 2],
                              pads=[1, 1, 1, 1], count_include_pad=1),
             helper.make_node("Resize", ["p", "", "sc"], ["r"], mode="linear",
                              coordinate_transformation_mode="half_pixel"),
             helper.make_node("Pad", ["r", "pads"], ["q"], mode="reflect")]
    n2, i2 = _conv("c1", "q", "y", 4, 4, pad=0)
    inits = i0 + i2 + [_init("sc", np.array([1, 1, 2, 2], np.float32)),
                       _init("pads", np.array([0, 0, 1, 1, 0, 0, 1, 1], np.int64))]
    g = _compare(_quantized(tmp_path, n0 + nodes + n2, inits, [1, 4, H, W]), end_to_end=0.9)
    counts = g.op_counts()
    assert counts["avgpool"] == counts["upsample2x"] == counts["pad_reflect"] == 1


def test_attention_block(tmp_path):
    """Conv -> tokens -> LayerNorm -> Linear -> L2 normalise -> q k^T -> Softmax -> @ v."""
    n0, i0 = _conv("c0", "image", "a", 1, 8)
    c = 8
    nodes = [helper.make_node("Reshape", ["a", "s1"], ["t0"]),
             helper.make_node("Transpose", ["t0"], ["t"], perm=[0, 2, 1]),            # 1 x N x C
             helper.make_node("LayerNormalization", ["t", "g", "bt"], ["ln"], axis=-1, epsilon=1e-6),
             helper.make_node("MatMul", ["ln", "wq"], ["mq"]), helper.make_node("Add", ["bq", "mq"], ["q"]),
             helper.make_node("Transpose", ["q"], ["qt"], perm=[0, 2, 1]),            # 1 x C x N
             helper.make_node("ReduceL2", ["qt"], ["nrm"], axes=[-1], keepdims=1),
             helper.make_node("Clip", ["nrm", "eps", ""], ["nc"]),
             helper.make_node("Shape", ["qt"], ["shp"]), helper.make_node("Expand", ["nc", "shp"], ["ne"]),
             helper.make_node("Div", ["qt", "ne"], ["qn"]),
             helper.make_node("Transpose", ["qn"], ["qnt"], perm=[0, 2, 1]),
             helper.make_node("MatMul", ["qn", "qnt"], ["att"]),                      # 1 x C x C
             helper.make_node("Softmax", ["att"], ["sm"], axis=-1),
             helper.make_node("MatMul", ["sm", "qn"], ["y"])]                         # 1 x C x N
    inits = i0 + [_init("s1", np.array([1, c, H * W], np.int64)),
                  _init("g", 1 + _w(c, scale=0.1)), _init("bt", _w(c, scale=0.1)),
                  _init("wq", _w(c, c)), _init("bq", _w(c, scale=0.1)),
                  _init("eps", np.float32(1e-12))]
    g = _compare(_quantized(tmp_path, n0 + nodes, inits, [1, c, H * W]), end_to_end=0.9)
    counts = g.op_counts()
    assert counts["layernorm"] == counts["l2norm"] == counts["softmax"] == 1
    assert counts["matmul"] == 3 and counts["add"] == 1


def test_unsupported_op_names_node_and_supported_list(tmp_path):
    n0, i0 = _conv("c0", "image", "a", 1, 4)
    nodes = [helper.make_node("Sin", ["a"], ["s"], name="the_sine")]
    n2, i2 = _conv("c1", "s", "y", 4, 4)
    q8 = _quantized(tmp_path, n0 + nodes + n2, i0 + i2, [1, 4, H, W])
    with pytest.raises(DDNDError, match="the_sine.*Sin.*supported ops: .*Conv"):
        lower_qdq(q8)


def test_a_nearest_resize_in_a_qdq_model_is_refused_when_it_is_loaded(tmp_path):
    """ORT's quantizer writes a QDQ model with a nearest Resize of half-pixel coordinates; the
    lowering refuses it before lowering anything, with the same line as ir.load_graph (node, op,
    mode, what is supported)."""
    n0, i0 = _conv("c0", "image", "a", 1, 4)
    nodes = [helper.make_node("Resize", ["a", "", "sc"], ["r"], mode="nearest", name="near")]
    n2, i2 = _conv("c1", "r", "y", 4, 4)
    sc = numpy_helper.from_array(np.array([1, 1, 2, 2], np.float32), "sc")
    q8 = _quantized(tmp_path, n0 + nodes + n2, i0 + i2 + [sc], [1, 4, 2 * H, 2 * W])
    with pytest.raises(DDNDError, match=r"node 'near' \(Resize\): nearest with coordinate_transformation_mode "
                                        r"'half_pixel' .* is not supported .*; the integer lowering supports: "
                                        r"Resize runs as bilinear \(mode linear"):
        lower_qdq(q8)


def test_unreadable_model_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not onnx")
    with pytest.raises(DDNDError, match="cannot read ONNX model"):
        lower_qdq(bad)
