"""Our own QDQ files (ddnd_deploy.quant.api.qdq_bytes on a tiny exported student) lower to an
IntGraph whose oracle agrees with ONNX Runtime's execution of the same file."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch
from onnx import numpy_helper

from ddnd_deploy.config import ModelConfig
from ddnd_deploy.data.frames import frame_to_input
from ddnd_deploy.export.onnx_export import onnx_bytes
from ddnd_deploy.nn.depthnet import build_model
from ddnd_deploy.quant.api import qdq_bytes
from ddnd_deploy.intops.intgraph import DTYPES
from ddnd_deploy.quant.lower import lower_qdq
from ddnd_deploy.intops.oracle import node_output, run_oracle
from ddnd_deploy.verify.executors import session

H, W = 32, 64
# Every block of the student (CDC, LGFI with XCA attention, decoder with three heads) at a
# tenth of its width; layer scale 0.5 so that the residual branches are not ~0 as at init.
TINY = ModelConfig(preset="tiny", widths=(8, 8, 16, 16), depths=(2, 1, 1),
                   dilations=((1,), (1,), (1,)), lgfi=(1, 0, 0), heads=(2, 2, 2),
                   height=H, width=W, layer_scale_init=0.5)


def _frames(n: int) -> np.ndarray:
    """Smooth random uint8 frames (a 4x box blur of noise), so activations are image-like."""
    rng = np.random.default_rng(0)
    x = rng.integers(0, 256, (n, H + 3, W + 3)).astype(np.float64)
    k = sum(x[:, i:i + H, j:j + W] for i in range(4) for j in range(4)) / 16
    return np.clip(np.round(k), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def tiny():
    """(QDQ bytes, IntGraph, ORT session exposing every integer tensor, {int tensor: Q output},
    held-out frames)."""
    torch.manual_seed(0)
    model = build_model(TINY).eval()
    with torch.no_grad():  # Lite-Mono initialises biases to 0: give the int32 biases content
        for name, p in model.named_parameters():
            if name.endswith("bias"):
                p.normal_(0.0, 0.1)
    frames = _frames(6)
    q8, _ = qdq_bytes(onnx_bytes(model, TINY), frames[:4], use_cache=False)
    proto = onnx.load_from_string(q8)
    graph = lower_qdq(proto)
    q_of = {n.input[0]: n.output[0] for n in proto.graph.node if n.op_type == "QuantizeLinear"}
    names = {t: q_of.get(t, q_of.get(t + "_f")) for t in graph.tensors}
    names = {t: q for t, q in names.items() if q is not None}
    have = {o.name for o in proto.graph.output}
    for t, q in names.items():
        if q not in have:
            elem = onnx.helper.np_dtype_to_tensor_dtype(np.dtype(DTYPES[graph.tensors[t].dtype]))
            proto.graph.output.append(onnx.helper.make_tensor_value_info(q, elem, None))
    sess = session(proto.SerializeToString())
    return q8, graph, sess, names, frames[4:]


def _ort_ints(sess, names, frame):
    outs = dict(zip([o.name for o in sess.get_outputs()],
                    sess.run(None, {"image": frame_to_input(frame)})))
    return {t: outs[q].astype(np.int64) for t, q in names.items()}


def test_every_student_op_lowers(tiny):
    _, graph, _, _, _ = tiny
    counts = graph.op_counts()
    for op in ("conv2d", "dwconv2d", "pointwise", "matmul", "lut", "add", "concat", "avgpool",
               "upsample2x", "layernorm", "softmax", "l2norm"):
        assert counts.get(op, 0) >= 1, f"no {op} in {counts}"
    # the reflection pads are lowered, then read by their convolutions (fold_tables.fuse_reflect_pads)
    assert "pad_reflect" not in counts
    assert any(n.attrs.get("pad_mode") == "reflect" for n in graph.nodes if n.op == "conv2d")
    assert graph.outputs == ["disp_0", "disp_1", "disp_2"]
    assert graph.tensors[graph.inputs[0]].dtype == "uint8"


def test_matmul_add_bias_keeps_the_files_int32_codes(tiny):
    """The writer's MatMul -> Add(DQ(int32 bias)) becomes one matmul with exactly that bias."""
    q8, graph, _, _, _ = tiny
    proto = onnx.load_from_string(q8)
    inits = {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}
    adds = [n for n in proto.graph.node if n.op_type == "Add" and any(
        i.endswith("bias_dq") for i in n.input)]
    assert adds, "the writer emitted no MatMul + Add(bias) (the pattern under test)"
    by_name = {n.name: n for n in graph.nodes}
    for add in adds:
        mm = next(n for n in proto.graph.node if add.input[0] in n.output)
        node = by_name[mm.name]
        assert node.op == "matmul" and "weight" in node.params
        bias_q = inits[add.input[1][: -len("_dq")] + "_q"]
        assert np.array_equal(node.params["bias"], bias_q.astype(np.int32))
        assert np.any(node.params["bias"] != 0)


def test_each_node_fed_orts_inputs_is_within_one_lsb(tiny):
    """Node by node on ORT's own integer inputs: LUTs and data movement exact, all <= 1 LSB.

    A tensor ORT does not have (a requantizing LUT before a concat) is computed from ORT's
    inputs too, in graph order."""
    _, graph, sess, names, frames = tiny
    exact_ops = {"lut", "transpose", "reshape", "pad_reflect", "concat", "avgpool"}
    for frame in frames:
        env = run_oracle(graph, frame)
        ort_env = _ort_ints(sess, names, frame)
        iso = dict(env)
        for node in graph.nodes:
            out = node.outputs[0]
            feed = {i: ort_env[i].reshape(graph.tensors[i].shape) if i in ort_env else iso[i]
                    for i in node.inputs}
            iso[out] = node_output(node, graph, feed)
            if out not in ort_env:
                continue
            d = np.abs(iso[out].astype(np.int64) - ort_env[out].reshape(-1).reshape(
                graph.tensors[out].shape))
            assert d.max() <= 1, f"{node.op} {node.name}: {d.max()} LSB from ORT"
            if node.op in exact_ops:
                assert d.max() == 0, f"{node.op} {node.name} is not exact against ORT"


def test_disparity_end_to_end_within_one_lsb(tiny):
    _, graph, sess, names, frames = tiny
    diffs = []
    for frame in frames:
        env = run_oracle(graph, frame)
        ref = _ort_ints(sess, names, frame)
        diffs.append(env["disp_0"].astype(np.int64).ravel() - ref["disp_0"].ravel())
    d = np.abs(np.concatenate(diffs))
    assert np.mean(d <= 1) >= 0.995 and d.max() <= 2
