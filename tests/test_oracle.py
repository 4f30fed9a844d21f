"""The oracle: input checks, every tensor returned with its dtype, determinism, int16 tensors."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.intgraph import DTYPES
from ddnd_deploy.ortsession import ort_session
from ddnd_deploy.quant.lower import lower_qdq
from ddnd_deploy.intops.oracle import dequantize, run_oracle

H, W = 6, 8


class _Frames(CalibrationDataReader):
    def __init__(self):
        self.it = iter([{"image": np.random.default_rng(i).random((1, 1, H, W), dtype=np.float32)}
                        for i in range(3)])

    def get_next(self):
        return next(self.it, None)


def _model(tmp_path, activation=QuantType.QInt8):
    rng = np.random.default_rng(0)
    inits = [numpy_helper.from_array(rng.normal(0, 0.5, (4, 1, 3, 3)).astype(np.float32), "w"),
             numpy_helper.from_array(rng.normal(0, 0.1, 4).astype(np.float32), "b"),
             numpy_helper.from_array(rng.normal(0, 0.5, (4, 4, 1, 1)).astype(np.float32), "w2")]
    nodes = [helper.make_node("Conv", ["image", "w", "b"], ["a"], kernel_shape=[3, 3], pads=[1] * 4),
             helper.make_node("Sigmoid", ["a"], ["s"]),
             helper.make_node("Conv", ["s", "w2"], ["y"], kernel_shape=[1, 1])]
    graph = helper.make_graph(nodes, "o", [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, H, W])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4, H, W])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, tmp_path / "m.onnx")
    quantize_static(str(tmp_path / "m.onnx"), str(tmp_path / "q.onnx"), _Frames(),
                    quant_format=QuantFormat.QDQ, per_channel=True, activation_type=activation,
                    weight_type=QuantType.QInt8)
    return tmp_path / "q.onnx"


def test_returns_every_tensor_with_its_dtype_deterministically(tmp_path):
    g = lower_qdq(_model(tmp_path))
    img = np.random.default_rng(1).integers(0, 256, (H, W)).astype(np.uint8)
    env = run_oracle(g, img)
    assert set(env) == set(g.tensors)
    for name, arr in env.items():
        assert arr.dtype == DTYPES[g.tensors[name].dtype] and arr.shape == g.tensors[name].shape
    again = run_oracle(g, img.copy())
    assert all(np.array_equal(env[k], again[k]) for k in env)
    # ORT running the QDQ formula op by op in float32: its default and int8 kernels differ by CPU
    # (this test failed on AVX-512F without VNNI against the default kernels)
    sess = ort_session(tmp_path / "q.onnx", optimize=False)
    ref = sess.run(None, {"image": (img.astype(np.float32) / 255)[None, None]})[0]
    assert np.max(np.abs(dequantize(g, "y", env["y"]) - ref)) <= 1.01 * g.tensors["y"].scale


@pytest.mark.parametrize("bad", [np.zeros((H, W + 1), np.uint8), np.zeros((H, W), np.float32)])
def test_wrong_frame_is_refused(tmp_path, bad):
    g = lower_qdq(_model(tmp_path))
    with pytest.raises(DDNDError, match="uint8 frame of shape"):
        run_oracle(g, bad)


@pytest.mark.parametrize("rounding", ["gap8", "ort"])
def test_int16_activations_lower_and_agree(tmp_path, rounding):
    q = _model(tmp_path, QuantType.QInt16)
    g = lower_qdq(q, rounding=rounding)
    assert g.tensors["y"].dtype == "int16"
    sig = next(n for n in g.nodes if n.op in ("lut", "lut_interp") and g.tensors[n.inputs[0]].dtype == "int16")
    if rounding == "gap8":   # the 65,536-entry int16 -> int16 table as knots within 1 LSB of it
        assert sig.op == "lut_interp" and len(sig.params["knots"]) <= 1026
    else:                    # ort keeps it exact: this one needs more knots than a plain table saves
        assert sig.op == "lut" and sig.params["lut"].shape == (65536,)
    img = np.random.default_rng(2).integers(0, 256, (H, W)).astype(np.uint8)
    env = run_oracle(g, img)
    sess = ort_session(q, optimize=False)
    ref = sess.run(None, {"image": (img.astype(np.float32) / 255)[None, None]})[0]
    got = dequantize(g, "y", env["y"])
    assert np.mean(np.abs(got - ref) <= 1.01 * g.tensors["y"].scale) >= 0.99
