"""The QDQ writer: op counts, dtypes, scales, int16, determinism, and ORT close to float."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto as TP
from onnx import helper as h
from onnx import numpy_helper as nh

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir import load_graph
from ddnd_deploy.quant.calibrate import calibrate
from ddnd_deploy.quant.qdq import (activation_qparams, choose_qparams, quantize_bias, quantize_weight, snap_scale,
                                   write_qdq)


def tiny_depth_model(height=16, width=20, in_chans=1, seed=0) -> onnx.ModelProto:
    """normalise -> conv s2 + GELU -> (avgpool pyramid) concat -> conv + residual -> resize x2 -> conv -> sigmoid."""
    rng = np.random.default_rng(seed)

    def p(name, shape, scale=0.3):
        return nh.from_array((rng.standard_normal(shape) * scale).astype(np.float32), name)

    c = 8
    consts = [nh.from_array(np.array(v, np.float32), n) for n, v in
              [("mean", 0.45), ("std", 0.225), ("s2", 2 ** 0.5), ("one", 1.0), ("half", 0.5)]]
    nodes = [
        h.make_node("Sub", ["image", "mean"], ["xs"]), h.make_node("Div", ["xs", "std"], ["xn"]),
        h.make_node("Conv", ["xn", "w0", "b0"], ["c0"], kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1]),
        h.make_node("Div", ["c0", "s2"], ["gd"]), h.make_node("Erf", ["gd"], ["ge"]), h.make_node("Add", ["ge", "one"], ["ga"]),
        h.make_node("Mul", ["c0", "ga"], ["gm"]), h.make_node("Mul", ["gm", "half"], ["g0"]),
        h.make_node("AveragePool", ["xn"], ["pool"], kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1],
                    count_include_pad=1),  # the only padded pooling the lowering runs
        h.make_node("Concat", ["g0", "pool"], ["cat"], axis=1),
        h.make_node("Conv", ["cat", "w1", "b1"], ["c1"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
        h.make_node("Add", ["c1", "g0"], ["res"]),
        h.make_node("Resize", ["res", "", "scales"], ["up"], mode="linear", coordinate_transformation_mode="half_pixel"),
        h.make_node("Pad", ["up", "pads"], ["padded"], mode="reflect"),
        h.make_node("Conv", ["padded", "w2", "b2"], ["c2"], kernel_shape=[3, 3]),
        h.make_node("Sigmoid", ["c2"], ["disp_0"]),
    ]
    inits = consts + [p("w0", (c, in_chans, 3, 3)), p("b0", (c,), 0.1), p("w1", (c, c + in_chans, 3, 3), 0.15),
                      p("b1", (c,), 0.1), p("w2", (1, c, 3, 3), 0.2), p("b2", (1,), 0.1),
                      nh.from_array(np.array([1, 1, 2, 2], np.float32), "scales"),
                      nh.from_array(np.array([0, 0, 1, 1, 0, 0, 1, 1], np.int64), "pads")]
    g = h.make_graph(nodes, "tiny", [h.make_tensor_value_info("image", TP.FLOAT, [1, in_chans, height, width])],
                     [h.make_tensor_value_info("disp_0", TP.FLOAT, None)], inits)
    return h.make_model(g, opset_imports=[h.make_opsetid("", 17)])


def frames(n=4, height=16, width=20, seed=1):
    rng = np.random.default_rng(seed)
    base = np.linspace(0, 255, height * width).reshape(height, width)
    return np.stack([np.clip(base * rng.uniform(0.5, 1) + rng.normal(0, 20, base.shape), 0, 255) for _ in range(n)]).astype(np.uint8)


def session(model):
    """ORT on the float or QDQ model with graph optimizations off: the QDQ formula op by op in
    float32, not the fused int8 kernels, whose arithmetic depends on the CPU."""
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    return ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    graph = load_graph(tiny_depth_model())
    ranges, _ = calibrate(graph, frames(), "minmax", use_cache=False, progress=False)
    return graph, ranges


def _inits(model):
    return {i.name: nh.to_array(i) for i in model.graph.initializer}


def test_op_counts_and_dtypes(built):
    graph, ranges = built
    model = write_qdq(graph, choose_qparams(graph, ranges))
    onnx.checker.check_model(model, full_check=True)
    ops = [n.op_type for n in model.graph.node]
    acts = len([t for t in graph.activations()])
    assert ops.count("QuantizeLinear") == acts
    assert ops.count("DequantizeLinear") == acts + 4 + 4  # 4 conv weights, 4 biases (normalisation dwconv included)
    inits = _inits(model)
    weights = [v for k, v in inits.items() if k.endswith("/weight_q")]
    biases = [v for k, v in inits.items() if k.endswith("/bias_q")]
    assert len(weights) == 4 and all(w.dtype == np.int8 and np.abs(w).max() == 127 and w.min() >= -127 for w in weights)
    assert len(biases) == 4 and all(b.dtype == np.int32 for b in biases)
    assert inits["image_zero_point"].dtype == np.uint8 and np.isclose(inits["image_scale"], 1 / 255)
    for k, v in inits.items():
        if k.endswith("/weight_q_zero_point"):
            assert v.dtype == np.int8 and not v.any() and v.size == inits[k.replace("_zero_point", "_scale")].size


def test_bias_scale_is_input_scale_times_weight_scale(built):
    graph, ranges = built
    qp = choose_qparams(graph, ranges)
    model = write_qdq(graph, qp)
    inits = _inits(model)
    conv = next(n for n in graph.nodes if n.op == "Conv" and n.inputs[0] == "cat")
    w_scale = inits[f"{conv.name}/weight_q_scale"]
    assert np.array_equal(inits[f"{conv.name}/bias_q_scale"], np.float32(qp[conv.inputs[0]].scale) * w_scale)


def test_keep_scale_ops_share_their_input_params(built):
    graph, ranges = built
    qp = choose_qparams(graph, ranges)
    assert qp["up"] == qp["res"] and qp["padded"] == qp["res"]
    assert qp["cat"] != qp["pool"]  # concat has its own scale


def test_ort_runs_it_close_to_float_and_int16_helps(built):
    graph, ranges = built
    x = frames(1, seed=9)[0].astype(np.float32)[None, None] / 255
    ref = session(tiny_depth_model()).run(None, {"image": x})[0]
    errs = {}
    for int16 in ((), ("disp_0", "c2")):
        model = write_qdq(graph, choose_qparams(graph, ranges, int16=int16))
        got = session(model).run(None, {"image": x})[0]
        errs[int16] = 10 * np.log10(np.sum(ref ** 2) / np.sum((ref - got) ** 2))
    assert errs[()] > 20, errs
    assert errs[("disp_0", "c2")] > errs[()], errs
    model = write_qdq(graph, choose_qparams(graph, ranges, int16=("disp_0",)))
    assert _inits(model)["disp_0_zero_point"].dtype == np.int16


def test_symmetric_zero_points_and_determinism(built):
    graph, ranges = built
    sym = write_qdq(graph, choose_qparams(graph, ranges, symmetric=True))
    zps = {k: v for k, v in _inits(sym).items() if k.endswith("_zero_point") and k != "image_zero_point"}
    assert zps and not any(v.any() for v in zps.values())
    a = write_qdq(graph, choose_qparams(graph, ranges)).SerializeToString(deterministic=True)
    b = write_qdq(graph, choose_qparams(graph, ranges)).SerializeToString(deterministic=True)
    assert a == b


def test_unknown_int16_name(built):
    graph, ranges = built
    with pytest.raises(DDNDError, match="--int16 'nope': no such activation tensor"):
        choose_qparams(graph, ranges, int16=("nope",))


def test_number_helpers():
    p = activation_qparams(-1.0, 3.0)
    assert p.dtype == "int8" and np.isclose(p.scale, 4 / 255) and p.zero_point == -128 + 64
    assert activation_qparams(0.5, 2.0, symmetric=True).zero_point == 0
    assert activation_qparams(-2.0, 1.0, "int16").scale == np.float32(2 / 32767)
    q, s = quantize_weight(np.array([[0.5, -1.0], [0.0, 0.0]], np.float32), 0)
    assert q.tolist() == [[64, -127], [0, 0]] and s[1] == 1.0
    qb, sb = quantize_bias(np.array([1.0, -1.0]), 0.5, np.array([0.01, 0.02], np.float32))
    assert qb.tolist() == [200, -100] and sb.dtype == np.float32


def test_snap_makes_integers_exact_and_widens_little():
    for s in (0.0744846910238266, 1 / 13, 0.002, 0.3):
        snapped = snap_scale(s)
        n = round(1 / snapped)
        assert np.isclose(snapped * n, 1.0, rtol=1e-6) and s <= snapped <= s * (1 + 1 / n) + 1e-9
    assert snap_scale(float(np.float32(1 / 13))) == snap_scale(1 / 13)  # idempotent on 1/n
    assert snap_scale(2.5) == 2.5
    # ELU-like range: -1 lands exactly on q = -128 instead of 0.031 off
    plain, snapped = activation_qparams(-1.0, 17.994), activation_qparams(-1.0, 17.994, snap=True)
    assert abs((-128 - plain.zero_point) * plain.scale + 1.0) > 0.03
    assert abs((-128 - snapped.zero_point) * np.float32(snapped.scale) + 1.0) < 1e-6
    assert (127 - snapped.zero_point) * snapped.scale >= 17.994 - snapped.scale / 2
    assert activation_qparams(-2.0, 1.0, "int16", snap=True) == activation_qparams(-2.0, 1.0, "int16")


def test_snapped_qdq_scales_are_reciprocal_integers(built):
    graph, ranges = built
    qp = choose_qparams(graph, ranges, snap=True)
    int8 = [p for p in qp.values() if p.dtype == "int8" and p.scale < 1]
    assert int8 and all(np.isclose(1 / p.scale, round(1 / p.scale), atol=1e-3) for p in int8)
    model = write_qdq(graph, qp)
    out = session(model).run(["disp_0"], {"image": frames(1)[:1, None].astype(np.float32) / 255})[0]
    assert np.all(np.isfinite(out)) and out.shape[-2:] == (16, 20)
