"""The float IR: each supported op from a tiny onnx.helper graph, the passes, and bad inputs."""

import re

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto as TP
from onnx import helper as h
from onnx import numpy_helper as nh

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir import load_graph, to_onnx

RNG = np.random.default_rng(0)


def P(name, shape=None, value=None, dtype=np.float32):
    arr = np.asarray(value, dtype) if value is not None else RNG.standard_normal(shape).astype(dtype) * 0.5
    return nh.from_array(arr, name)


def model(nodes, inits, shape=(1, 4, 8, 8), opset=17, out="y"):
    g = h.make_graph(nodes, "t", [h.make_tensor_value_info("x", TP.FLOAT, list(shape))],
                     [h.make_tensor_value_info(out, TP.FLOAT, None)], inits)
    return h.make_model(g, opset_imports=[h.make_opsetid("", opset)])


def run(m, x):
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    return ort.InferenceSession(m.SerializeToString(), opts, providers=["CPUExecutionProvider"]).run(None, {"x": x})[0]


def roundtrip(m, shape=(1, 4, 8, 8)):
    """load_graph(m), then check that the rewritten float graph computes what m computes."""
    g = load_graph(m)
    x = RNG.standard_normal(shape).astype(np.float32)
    np.testing.assert_allclose(run(to_onnx(g), x), run(m, x), rtol=1e-4, atol=1e-5)
    return g


def conv(inp, out, w, b=None, **kw):
    return h.make_node("Conv", [inp, w] + ([b] if b else []), [out], **kw)


@pytest.mark.parametrize("kw,wshape", [
    ({"pads": [1, 1, 1, 1]}, (6, 4, 3, 3)),
    ({"group": 4, "pads": [1, 1, 1, 1]}, (4, 1, 3, 3)),
    ({"dilations": [2, 2], "pads": [2, 2, 2, 2], "group": 4}, (4, 1, 3, 3)),
    ({"strides": [2, 2], "pads": [1, 1, 1, 1]}, (6, 4, 3, 3)),
])
def test_conv_variants_with_batchnorm_folded(kw, wshape):
    c = wshape[0]
    bn = [P("g", (c,)), P("b", (c,)), P("m", (c,)), P("v", value=RNG.uniform(0.5, 2, c))]
    m = model([conv("x", "c", "w", **kw), h.make_node("BatchNormalization", ["c", "g", "b", "m", "v"], ["y"])],
              [P("w", wshape)] + bn)
    g = roundtrip(m)
    assert g.op_counts() == {"Conv": 1}
    assert len(g.nodes[0].inputs) == 3  # BN became the bias


def _gelu_erf(x, out, order):
    c = [P(f"{out}_s2", value=1.4142135), P(f"{out}_one", value=1.0), P(f"{out}_half", value=0.5)]
    n = [h.make_node("Div", [x, f"{out}_s2"], [f"{out}_d"]), h.make_node("Erf", [f"{out}_d"], [f"{out}_e"]),
         h.make_node("Add", [f"{out}_e", f"{out}_one"], [f"{out}_a"])]
    if order == "torch":
        n += [h.make_node("Mul", [x, f"{out}_a"], [f"{out}_m"]), h.make_node("Mul", [f"{out}_m", f"{out}_half"], [out])]
    else:
        n += [h.make_node("Mul", [x, f"{out}_half"], [f"{out}_h"]), h.make_node("Mul", [f"{out}_h", f"{out}_a"], [out])]
    return n, c


@pytest.mark.parametrize("order", ["torch", "half_first"])
def test_gelu_erf_form_is_one_op(order):
    nodes, consts = _gelu_erf("x", "y", order)
    g = roundtrip(model(nodes, consts))
    assert g.op_counts() == {"Gelu": 1}


def test_opset20_gelu_elu_sigmoid_softmax():
    m = model([h.make_node("Gelu", ["x"], ["a"]), h.make_node("Elu", ["a"], ["b"], alpha=0.7),
               h.make_node("Sigmoid", ["b"], ["c"]), h.make_node("Softmax", ["c"], ["y"], axis=-1)], [], opset=20)
    assert roundtrip(m).op_counts() == {"Elu": 1, "Gelu": 1, "Sigmoid": 1, "Softmax": 1}


def test_f_normalize_is_l2norm():
    shape = (1, 2, 4, 16)
    m = model([h.make_node("ReduceL2", ["x"], ["n"], axes=[-1], keepdims=1),
               h.make_node("Clip", ["n", "eps"], ["c"]),
               h.make_node("Expand", ["c", "shape"], ["e"]),
               h.make_node("Div", ["x", "e"], ["y"])],
              [P("eps", value=1e-12), P("shape", value=shape, dtype=np.int64)], shape=shape)
    g = roundtrip(m, shape)
    assert g.op_counts() == {"L2Norm": 1} and g.nodes[0].attrs["axis"] == -1


def test_linear_layers_gemm_and_matmul_add_get_a_bias():
    shape = (1, 10, 8)
    m = model([h.make_node("MatMul", ["x", "w"], ["m"]), h.make_node("Add", ["bias", "m"], ["y"])],
              [P("w", (8, 5)), P("bias", (5,))], shape=shape)
    g = roundtrip(m, shape)
    mm = [n for n in g.nodes if n.op == "MatMul"]
    assert len(mm) == 1 and len(mm[0].inputs) == 3
    assert g.tensors[mm[0].inputs[0]].shape == (10, 8)  # written on 2-D (tokens, channels)
    gemm = model([h.make_node("Gemm", ["x", "w", "c"], ["y"], transB=1, alpha=0.5)], [P("w", (5, 8)), P("c", (5,))],
                 shape=(3, 8))
    assert roundtrip(gemm, (3, 8)).op_counts() == {"MatMul": 1}


def test_nhwc_pointwise_mlp_becomes_1x1_convs_and_layer_scale_folds():
    m = model([h.make_node("Transpose", ["x"], ["t"], perm=[0, 2, 3, 1]), h.make_node("MatMul", ["t", "w1"], ["m1"]),
               h.make_node("Add", ["m1", "b1"], ["a1"]), h.make_node("Gelu", ["a1"], ["g"]),
               h.make_node("MatMul", ["g", "w2"], ["m2"]), h.make_node("Mul", ["gamma", "m2"], ["s"]),
               h.make_node("Transpose", ["s"], ["y"], perm=[0, 3, 1, 2])],
              [P("w1", (4, 12)), P("b1", (12,)), P("w2", (12, 4)), P("gamma", (4,))], opset=20)
    assert roundtrip(m).op_counts() == {"Conv": 2, "Gelu": 1}


def test_input_normalisation_becomes_a_depthwise_conv():
    m = model([h.make_node("Sub", ["x", "mean"], ["s"]), h.make_node("Div", ["s", "std"], ["n"]),
               h.make_node("AveragePool", ["n"], ["y"], kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1],
                           count_include_pad=1)],
              [P("mean", value=0.45), P("std", value=0.225)])
    g = roundtrip(m)
    assert g.op_counts() == {"AveragePool": 1, "Conv": 1}
    assert g.nodes[0].attrs["group"] == 4


def test_pads_zero_fused_reflect_kept_and_resize_concat_reshape_transpose():
    pads = P("pads", value=[0, 0, 1, 1, 0, 0, 1, 1], dtype=np.int64)
    m = model([h.make_node("Pad", ["x", "pads"], ["p0"], mode="constant"), conv("p0", "c0", "w"),
               h.make_node("Pad", ["c0", "pads"], ["p1"], mode="reflect"), conv("p1", "c1", "w"),
               h.make_node("Resize", ["c1", "", "sc"], ["r"], mode="linear"),
               h.make_node("Resize", ["c1", "", "sc"], ["rn"], mode="linear", coordinate_transformation_mode="pytorch_half_pixel"),
               h.make_node("Concat", ["r", "rn"], ["cat"], axis=1),
               h.make_node("Reshape", ["cat", "shape"], ["rs"]),
               h.make_node("Transpose", ["rs"], ["y"], perm=[0, 2, 1])],
              [pads, P("w", (4, 4, 3, 3)), P("sc", value=[1, 1, 2, 2]), P("shape", value=[1, 8, 256], dtype=np.int64)])
    g = roundtrip(m)
    assert g.op_counts() == {"Concat": 1, "Conv": 2, "Pad": 1, "Reshape": 1, "Resize": 2, "Transpose": 1}
    assert g.nodes[0].op == "Conv" and g.nodes[0].attrs["pads"] == (1, 1, 1, 1)
    assert g.tensors["y"].shape == (1, 256, 8)


def test_layernorm_add_mul_and_constant_subgraphs_fold():
    shape = (1, 6, 8)
    m = model([h.make_node("Shape", ["x"], ["sh"]), h.make_node("ConstantOfShape", ["sh"], ["ones"],
                                                                 value=nh.from_array(np.ones(1, np.float32))),
               h.make_node("LayerNormalization", ["x", "g", "b"], ["ln"], axis=-1, epsilon=1e-6),
               h.make_node("Add", ["ln", "ones"], ["a"]), h.make_node("Mul", ["a", "x"], ["y"])],
              [P("g", (8,)), P("b", (8,))], shape=shape)
    assert roundtrip(m, shape).op_counts() == {"Add": 1, "LayerNormalization": 1, "Mul": 1}


def test_unsupported_op_names_node_op_and_supported_list():
    m = model([h.make_node("LSTM", ["x", "w", "r"], ["y"], name="rnn0", hidden_size=2)], [P("w", (1, 8, 8)), P("r", (1, 8, 2))])
    with pytest.raises(DDNDError, match=r"node 'rnn0': op LSTM is not supported; supported ops: Conv, .*MaxPool, .*Reshape"):
        load_graph(m)
    left = model([h.make_node("Erf", ["x"], ["y"], name="lonely")], [])
    with pytest.raises(DDNDError, match="'lonely': op Erf is left over outside a supported pattern"):
        load_graph(left)


def test_what_the_lowering_refuses_is_refused_on_reading():
    """ir.load_graph applies the lowering's check: nothing it accepts fails to lower later."""
    sc = P("sc", value=[1, 1, 2, 2])
    cases = [
        (h.make_node("Resize", ["x", "", "sc"], ["y"], mode="nearest", name="up"), [sc], "(Resize): nearest with coordinate_transformation_mode 'half_pixel'"),
        (h.make_node("Resize", ["x", "", "sc"], ["y"], mode="linear", coordinate_transformation_mode="align_corners",
                     name="up"), [sc], "coordinate_transformation_mode 'align_corners'"),
        (h.make_node("Resize", ["x", "", "s3"], ["y"], mode="linear", name="up"), [P("s3", value=[1, 1, 1.5, 1.5])],
         "not by integer factors of H and W"),
        (h.make_node("AveragePool", ["x"], ["y"], kernel_shape=[3, 3], pads=[1, 1, 1, 1], name="pool"), [],
         "count_include_pad=1"),
        (h.make_node("Softmax", ["x"], ["y"], axis=1, name="sm"), [], "not the last axis"),
        (h.make_node("Pad", ["x", "p"], ["y"], mode="edge", name="pad"),
         [P("p", value=[0, 0, 1, 1, 0, 0, 1, 1], dtype=np.int64)], "mode 'edge'"),
    ]
    for node, inits, words in cases:
        with pytest.raises(DDNDError, match=re.escape(words)) as err:
            load_graph(model([node], inits))
        assert f"node '{node.name}' ({node.op_type})" in str(err.value) and "the integer lowering supports" in str(err.value)


def test_bad_files_are_one_clear_line(tmp_path):
    bad = tmp_path / "corrupt.onnx"
    bad.write_bytes(b"\x08\x07garbage" * 10)
    with pytest.raises(DDNDError, match="corrupt.onnx: not a readable ONNX file"):
        load_graph(bad)
    nan = model([conv("x", "y", "w")], [P("w", value=np.full((2, 4, 1, 1), np.nan))])
    with pytest.raises(DDNDError, match="weight 'w' has 8 NaN/Inf values"):
        load_graph(nan)
    with pytest.raises(DDNDError, match="no such ONNX file"):
        load_graph(tmp_path / "missing.onnx")


def test_external_data_outside_the_model_folder_is_refused(tmp_path):
    m = model([conv("x", "y", "w")], [P("w", (2, 4, 1, 1))])
    init = m.graph.initializer[0]
    init.ClearField("float_data")
    init.ClearField("raw_data")
    init.data_location = TP.EXTERNAL
    init.external_data.add(key="location", value="../../etc/weights.bin")
    path = tmp_path / "m.onnx"
    path.write_bytes(m.SerializeToString())
    with pytest.raises(DDNDError, match="points outside the model's folder"):
        load_graph(path)


def test_written_float_model_is_deterministic_and_valid():
    m = model([conv("x", "c", "w", pads=[1, 1, 1, 1]), h.make_node("Sigmoid", ["c"], ["y"])], [P("w", (2, 4, 3, 3))])
    a = to_onnx(load_graph(m)).SerializeToString(deterministic=True)
    b = to_onnx(load_graph(m)).SerializeToString(deterministic=True)
    assert a == b
    onnx.checker.check_model(onnx.load_from_string(a), full_check=True)
