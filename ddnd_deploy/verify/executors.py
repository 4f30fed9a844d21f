"""The executors compared by ``verify``: float ONNX, ORT on our QDQ file, the numpy oracle, ORT's own quantizer.

Each returns, per frame, the disparity ``disp_0`` as real values; the integer executors also
return it in their output's integer grid so that differences can be counted in LSBs.
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import onnx

from ddnd_deploy.data.frames import frame_hw, frame_planes, frame_to_input
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir import load_graph, to_onnx
from ddnd_deploy.onnx_static import infer_shapes
from ddnd_deploy.ortsession import ort_session as session
from ddnd_deploy.intops.oracle import dequantize, run_oracle

OUTPUT = "disp_0"


@dataclass
class ExecutorResult:
    """disp: N x H x W real disparity; q: N x H x W integers on the reference output grid (or None)."""

    name: str
    disp: np.ndarray
    q: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def _input_feed(sess, frame_u8: np.ndarray) -> dict:
    inp = sess.get_inputs()[0]
    x = frame_to_input(frame_u8)
    if inp.type == "tensor(uint8)":
        x = frame_planes(frame_u8)[None].astype(np.uint8)
    if inp.shape[1] == 3 and x.shape[1] == 1:
        x = np.repeat(x, 3, axis=1)
    return {inp.name: x}


def with_all_outputs(model: onnx.ModelProto, names: list[str]) -> bytes:
    """A copy of ``model`` that also outputs the float tensors ``names``."""
    m = onnx.ModelProto()
    m.CopyFrom(model)
    have = {o.name for o in m.graph.output}
    for n in names:
        if n not in have:
            m.graph.output.append(onnx.helper.make_tensor_value_info(n, onnx.TensorProto.FLOAT, None))
    return m.SerializeToString()


def run_ort(name: str, model, frames: np.ndarray, grid: tuple[float, int] | None = None,
            int8_kernels: bool = False) -> ExecutorResult:
    """ORT on ``model`` for every frame; ``grid`` (scale, zero point) maps disp_0 to integers."""
    sess = session(model, int8_kernels=int8_kernels)
    outs = [o.name for o in sess.get_outputs()]
    if OUTPUT not in outs:
        raise DDNDError(f"{model}: the model has no output '{OUTPUT}' (outputs: {', '.join(outs)})")
    disp = np.stack([sess.run([OUTPUT], _input_feed(sess, f))[0].reshape(frame_hw(f)) for f in frames])
    q = None
    if grid is not None:
        scale, zp = grid
        q = np.rint(disp.astype(np.float64) / scale).astype(np.int64) + zp
    return ExecutorResult(name, disp.astype(np.float32), q)


class FloatProbe:
    """The float model with chosen intermediate tensors exposed as outputs.

    ``as_ir``: probe the float IR graph that ddnd-deploy's QDQ writer quantized (BN folded,
    linears as 1x1 convs, biases fused) instead of the file itself, so that the tensor names,
    layouts and meanings are those of our QDQ file's activations; a QDQ file from another
    quantizer (ORT's quantize_static) keeps the original float model's tensor names.
    """

    def __init__(self, float_onnx, names: list[str], as_ir: bool = False):
        if as_ir:
            graph = load_graph(float_onnx)
            known = {n for n in graph.tensors if n not in graph.inputs}
            self.names = [n for n in names if n in known]
            model = to_onnx(graph, extra_outputs=self.names, with_shapes=False).SerializeToString()
        else:
            proto = onnx.load(str(float_onnx))
            known = {vi.name for vi in infer_shapes(proto).graph.value_info}
            known |= {o.name for o in proto.graph.output}
            self.names = [n for n in names if n in known]
            model = with_all_outputs(proto, self.names)
        self.sess = session(model, optimize=False)

    def run(self, frame: np.ndarray) -> dict[str, np.ndarray]:
        return dict(zip(self.names, self.sess.run(self.names, _input_feed(self.sess, frame))))


def run_oracle_all(graph, frames: np.ndarray) -> tuple[ExecutorResult, list[dict]]:
    """The numpy oracle on every frame: the result, and every frame's integer tensors."""
    out = graph.outputs[graph.outputs.index(OUTPUT)] if OUTPUT in graph.outputs else graph.outputs[0]
    envs = [run_oracle(graph, f) for f in frames]
    hw = frames.shape[1:3]
    q = np.stack([e[out].reshape(hw) for e in envs]).astype(np.int64)
    disp = np.stack([dequantize(graph, out, e[out]).reshape(hw) for e in envs])
    return ExecutorResult("oracle", disp, q), envs


# ORT quantize_static variants verify compares (name -> options); ORT's defaults are per tensor, full range
ORT_STATIC_VARIANTS = {
    "ort_qs_default": {"per_channel": False, "reduce_range": False},
    "ort_qs_per_channel": {"per_channel": True, "reduce_range": False},
    "ort_qs_per_channel_reduce_range": {"per_channel": True, "reduce_range": True},
}


def ort_quantize_static(float_onnx, calib_frames: np.ndarray, per_channel: bool = True,
                        reduce_range: bool = False) -> bytes:
    """ONNX Runtime's own static quantizer: QDQ, MinMax, per channel unless told otherwise, its
    other options at their defaults (``reduce_range``: 7-bit weights, as ORT advises for AVX2/AVX512
    CPUs without VNNI)."""
    # ORT's quantizer loads slowly and only the peer executor needs it
    from onnxruntime.quantization import CalibrationDataReader, CalibrationMethod, QuantFormat, quantize_static

    first = session(float_onnx).get_inputs()[0].name

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter([{first: frame_to_input(f)} for f in calib_frames])

        def get_next(self):
            return next(self.it, None)

    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)  # the quantizer's advice goes to the root logger
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "ort.int8.onnx"
        try:
            quantize_static(
                str(float_onnx),
                str(out),
                Reader(),
                quant_format=QuantFormat.QDQ,
                per_channel=per_channel,
                reduce_range=reduce_range,
                calibrate_method=CalibrationMethod.MinMax,
            )
        finally:
            root.setLevel(level)
        return out.read_bytes()
