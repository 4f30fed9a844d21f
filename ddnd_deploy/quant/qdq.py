"""The QDQ ONNX writer (scheme ``sq8``): the quantized model as a standard ONNX file.

Layout of the file (opset 21, the patterns ONNX Runtime's own quantizer writes):

- every float activation ``T`` gets ``QuantizeLinear -> T_q -> DequantizeLinear``; readers use
  ``T_dq``. A graph output keeps its name on the DequantizeLinear output (its producer writes
  ``T_f``); the graph input stays float ``image`` in [0, 1] and is quantized as uint8 with scale
  1/255, zero point 0 (the camera pixel itself);
- activations: int8 per tensor, asymmetric by default (``symmetric=True``: zero point 0);
  tensors named in ``int16`` are int16, symmetric; scales/zero points are 0-d initializers
  ``T_scale``/``T_zero_point``. With ``snap`` (the default of ``quantize``) an int8 scale below 1
  is widened to the nearest 1/n above it (n integer, at most 1/n relative), so that every integer
  in range, ELU's saturation value -1 above all, is exactly on the grid: a tensor whose values
  pile up at -1 would otherwise carry one rounding error, the same on all of them, into the next
  layer, an offset no later rounding averages out;
- Conv weights [O, I/g, kh, kw]: int8 symmetric per output channel in [-127, 127], zero point 0,
  ``DequantizeLinear(axis=0)``; MatMul weights [K, N]: the same per column, ``axis=1``;
  ConvTranspose weights [I, O/g, kh, kw]: per output channel, ``axis=1`` (depthwise: ``axis=0``);
- biases: int32 with per-channel scale ``s_in * s_w[c]`` (float32 product), zero point 0, axis 0;
  a MatMul's bias is ``MatMul -> Add(DQ(bias))`` before the output's QuantizeLinear;
- constant operands of Add/Mul: int8 symmetric per tensor;
- Transpose, Reshape, Resize and Pad outputs share their input's scale and zero point
  (``KEEP_SCALE``); Concat, AveragePool and all other outputs have their own;
- float between DequantizeLinear and QuantizeLinear only inside one IR op: ``Gelu`` (opset 20),
  ``LayerNormalization`` (float gamma/beta), ``Softmax``, L2 normalisation as
  ``ReduceL2 -> Max(eps) -> Div``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import onnx
from onnx import helper, numpy_helper

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir import Graph, emit_node, to_onnx
from ddnd_deploy.ir.writer import OPSET
from ddnd_deploy.quant.calibrate import SCALE_SHARING, quantized_tensors

KEEP_SCALE = SCALE_SHARING
DTYPES = {"int8": (np.int8, -128, 127), "uint8": (np.uint8, 0, 255), "int16": (np.int16, -32768, 32767)}


@dataclass(frozen=True)
class QParams:
    """Per-tensor quantization: real = scale * (q - zero_point), q of ``dtype``."""

    dtype: str
    scale: float
    zero_point: int


def snap_scale(scale: float) -> float:
    """The scale 1/n (n integer) nearest above ``scale`` when ``scale`` < 1, else ``scale``."""
    if not 0.0 < scale < 1.0:
        return scale
    # the 1e-6 keeps a scale already equal to float32(1/n) at 1/n instead of 1/(n-1)
    n = max(1, int(np.floor((1.0 / scale) * (1.0 + 1e-6))))
    return float(np.float32(1.0 / n))


def activation_qparams(lo: float, hi: float, dtype: str = "int8", symmetric: bool = False,
                       snap: bool = False) -> QParams:
    """Scale and zero point covering [lo, hi] (widened to include 0) on ``dtype``; ``snap``: see above."""
    _, qmin, qmax = DTYPES[dtype]
    lo, hi = min(float(lo), 0.0), max(float(hi), 0.0)
    snap = snap and dtype == "int8"
    if symmetric or dtype == "int16":
        absmax = max(-lo, hi)
        scale = float(np.float32(absmax / qmax if absmax > 0 else 1.0))
        return QParams(dtype, snap_scale(scale) if snap else scale, 0)
    scale = float(np.float32((hi - lo) / (qmax - qmin) if hi > lo else 1.0))
    if snap:
        scale = snap_scale(scale)  # wider, so [lo, hi] still fits within half a step at each end
    zp = int(np.clip(np.round(qmin - lo / scale), qmin, qmax))
    return QParams(dtype, scale, zp)


def choose_qparams(graph: Graph, ranges: dict, symmetric: bool = False, int16=(),
                   snap: bool = False, exact=(), act_window: int = 0) -> dict[str, QParams]:
    """QParams of every quantized tensor: input uint8 1/255, KEEP_SCALE ops inherit, int16 on request.

    ``exact``: tensors whose int8 scale is not snapped even with ``snap`` (the input's exact grid: ``calibrate.input_affine_ranges``).
    ``act_window``: the inputs of GELU/ELU activations made by a Conv or MatMul become int16 on
    the grid that spreads the activation's non-constant span over ``act_window`` codes
    (``window_qparams``); 0 keeps them int8."""
    names = quantized_tensors(graph)
    root = {n: n for n in names}
    for node in graph.nodes:
        if node.op in KEEP_SCALE and node.inputs[0] in root:
            root[node.outputs[0]] = root[node.inputs[0]]
    unknown = [n for n in int16 if n not in root]
    if unknown:
        outs = ", ".join(graph.outputs)
        raise DDNDError(f"--int16 {unknown[0]!r}: no such activation tensor (graph outputs: {outs})")
    wide = {root[n] for n in int16}
    qp: dict[str, QParams] = {}
    for name in names:
        src = root[name]
        if src in qp:
            qp[name] = qp[src]
        elif src in graph.inputs:
            qp[name] = QParams("uint8", float(np.float32(1.0 / 255.0)), 0)
        else:
            if src not in ranges:
                raise DDNDError(f"no calibration range for tensor {src!r}; recalibrate (the cache may be stale)")
            lo, hi = ranges[src]
            qp[name] = activation_qparams(lo, hi, "int16" if src in wide else "int8", symmetric,
                                          snap and src not in exact)
    if act_window:
        for name, q in window_qparams(graph, qp, act_window, skip=wide).items():
            qp.update({n: q for n in names if root[n] == name})
    return qp


# activations whose int16 input the lowering fuses into the producing layer through the window of
# their table: their output is constant below and above a span of inputs (GELU rounds to its zero
# point below about -3, ELU to -1 below about -5, and both saturate at the output's top)
WINDOW_ACTS = ("Gelu", "Elu")
WINDOW_PRODUCERS = ("Conv", "MatMul")


def _activation(node, x: np.ndarray) -> np.ndarray:
    if node.op == "Elu":
        alpha = float(node.attrs.get("alpha", 1.0))
        return np.where(x > 0, x, alpha * np.expm1(np.minimum(x, 0.0)))
    if node.attrs.get("approximate", "none") == "tanh":
        return 0.5 * x * (1.0 + np.tanh(np.sqrt(2.0 / np.pi) * (x + 0.044715 * x ** 3)))
    return 0.5 * x * (1.0 + _erf(x / np.sqrt(2.0)))


def _erf(x: np.ndarray) -> np.ndarray:
    return np.frompyfunc(math.erf, 1, 1)(x).astype(np.float64)


def _span(node, out: QParams) -> tuple[float, float] | None:
    """[x_lo, x_hi]: the inputs outside which the activation's output code is constant."""
    _, qmin, qmax = DTYPES[out.dtype]
    x = np.linspace(-64.0, 64.0, 128 * 1024 + 1)
    q = np.clip(np.round(_activation(node, x) / out.scale) + out.zero_point, qmin, qmax)
    moves = np.nonzero(q[1:] != q[:-1])[0]
    if not len(moves):
        return None
    step = x[1] - x[0]
    return float(x[moves[0]] - step), float(x[moves[-1] + 1] + step)


def window_tensors(graph: Graph, qp: dict[str, QParams], exclude=()) -> list[str]:
    """The tensors ``choose_qparams`` put on activation windows: int16 GELU/ELU inputs not in ``exclude``
    (the tensors asked for at int16)."""
    return sorted(n for n, q in qp.items() if q.dtype == "int16" and n not in set(exclude)
                  and any(c.op in WINDOW_ACTS for c in graph.consumers(n)))


def window_qparams(graph: Graph, qp: dict[str, QParams], window: int, skip=()) -> dict[str, QParams]:
    """int16 QParams of each GELU/ELU input that a Conv or MatMul makes (and nothing else reads):
    scale and zero point put the activation's non-constant span [x_lo, x_hi] (given the int8
    QParams of its output) on about ``window`` codes centred on 0. Outside the span the output
    code does not change, so the lowering keeps only that window of the int16 -> int8 table
    (fold_tables.fuse_output_tables) and the layer stores the activation from its int16
    requantized value: a pre-activation ``window / 256`` times finer than int8 for no activation
    memory (the int16 tensor is never stored) and ``window`` bytes of table."""
    if window < 16 or window > 4096:
        raise DDNDError(f"--act-window {window}: choose 0 (off) or 16 .. 4096 table entries")
    out: dict[str, QParams] = {}
    for name in qp:
        prod, users = graph.producer(name), graph.consumers(name)
        if (name in skip or name in graph.outputs or prod is None or prod.op not in WINDOW_PRODUCERS
                or len(users) != 1 or users[0].op not in WINDOW_ACTS or qp[name].dtype != "int8"):
            continue
        y = qp.get(users[0].outputs[0])
        span = _span(users[0], y) if y is not None and y.dtype == "int8" else None
        if span is None:
            continue
        scale = float(np.float32((span[1] - span[0]) / (window - 4)))
        zp = int(np.round(-(span[0] + span[1]) / (2.0 * scale)))
        out[name] = QParams("int16", scale, zp)
    return out


def quantize_weight(w: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Symmetric int8 per channel along ``axis``: (q in [-127, 127], float32 scales)."""
    moved = np.moveaxis(w.astype(np.float32), axis, 0)
    absmax = np.abs(moved.reshape(moved.shape[0], -1)).max(axis=1)
    scale = np.where(absmax > 0, absmax / 127.0, 1.0).astype(np.float32)
    shape = [1] * w.ndim
    shape[axis] = -1
    q = np.clip(np.round(w / scale.reshape(shape)), -127, 127).astype(np.int8)
    return q, scale


def quantize_bias(b: np.ndarray, s_in: float, s_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """int32 bias with scale s_in * s_w[c] (computed in float32, as the file stores it)."""
    scale = (np.float32(s_in) * s_w.astype(np.float32)).astype(np.float32)
    q = np.clip(np.round(b.astype(np.float64) / scale), -(2 ** 31), 2 ** 31 - 1).astype(np.int32)
    return q, scale


def _rounded(q: np.ndarray, nearest: np.ndarray, name: str) -> np.ndarray:
    """``q`` checked against nearest rounding: same shape, int8 in [-127, 127], at most one step off."""
    q = np.asarray(q)
    if q.shape != nearest.shape or q.dtype != np.int8 or int(np.abs(q.astype(np.int16)).max(initial=0)) > 127 \
            or int(np.abs(q.astype(np.int16) - nearest.astype(np.int16)).max(initial=0)) > 1:
        raise DDNDError(f"rounded weights of {name!r} are off the int8 grid or more than one step from nearest")
    return q


class _Builder:
    def __init__(self):
        self.nodes: list[onnx.NodeProto] = []
        self.inits: dict[str, np.ndarray] = {}

    def init(self, name: str, value: np.ndarray) -> str:
        self.inits[name] = np.asarray(value)
        return name

    def dq(self, q_name: str, q: np.ndarray, scale, zp, out: str, axis: int | None = None) -> str:
        self.init(q_name, q)
        s = self.init(f"{q_name}_scale", np.asarray(scale, np.float32))
        z = self.init(f"{q_name}_zero_point", np.asarray(zp, q.dtype))
        attrs = {"axis": axis} if axis is not None else {}
        self.nodes.append(helper.make_node("DequantizeLinear", [q_name, s, z], [out], name=f"{out}/DequantizeLinear", **attrs))
        return out


def write_qdq(graph: Graph, qparams: dict[str, QParams], meta: dict[str, str] | None = None,
              weights: dict[str, np.ndarray] | None = None) -> onnx.ModelProto:
    """The QDQ ONNX model of ``graph`` under ``qparams`` (see the module docstring for the layout).

    ``weights``: {node name: int8 weights} used instead of nearest rounding (AdaRound); each on
    the same grid (scale absmax/127, [-127, 127]) and within one step of nearest."""
    b = _Builder()
    read_as: dict[str, str] = {}

    def quantize_activation(name: str, source: str, dq_out: str) -> None:
        p = qparams[name]
        np_type = DTYPES[p.dtype][0]
        s = b.init(f"{name}_scale", np.asarray(p.scale, np.float32))
        z = b.init(f"{name}_zero_point", np.asarray(p.zero_point, np_type))
        b.nodes.append(helper.make_node("QuantizeLinear", [source, s, z], [f"{name}_q"], name=f"{name}/QuantizeLinear"))
        b.nodes.append(helper.make_node("DequantizeLinear", [f"{name}_q", s, z], [dq_out], name=f"{name}/DequantizeLinear"))
        read_as[name] = dq_out

    for name in graph.inputs:
        quantize_activation(name, name, f"{name}_dq")
    for node in graph.nodes:
        inputs = [_input(graph, node, i, read_as, qparams, b, weights) for i in range(len(node.inputs))]
        outputs = [f"{o}_f" if o in graph.outputs else o for o in node.outputs]
        emitted, consts = emit_node(node, inputs, outputs)
        b.nodes += emitted
        b.inits.update(consts)
        for o, produced in zip(node.outputs, outputs):
            if o in qparams:
                quantize_activation(o, produced, o if o in graph.outputs else f"{o}_dq")
            else:
                read_as[o] = produced      # a layer's output that its fused clamp reads in float
    float_model = to_onnx(graph, with_shapes=False)
    g = helper.make_graph(
        b.nodes,
        f"{graph.name}_qdq",
        list(float_model.graph.input),
        list(float_model.graph.output),
        [numpy_helper.from_array(v, k) for k, v in b.inits.items()],
    )
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="ddnd-deploy")
    model.ir_version = 10
    for k, v in sorted({**{k: v for k, v in graph.meta.items() if k != "opset"}, **(meta or {})}.items()):
        model.metadata_props.add(key=k, value=str(v))
    return model


def weight_axis(node) -> int:
    """The output-channel axis of a layer's constant weight: a Conv's [O, I/g, kh, kw] axis 0, a
    MatMul's [K, N] axis 1, a ConvTranspose's [I, O/g, kh, kw] axis 1 (its output channels) when
    group is 1, axis 0 when depthwise (group = channels: output channel c is weight c)."""
    if node.op == "ConvTranspose":
        return 1 if int(node.attrs.get("group", 1)) == 1 else 0
    return 0 if node.op == "Conv" else 1


def _input(graph: Graph, node, index: int, read_as: dict, qparams: dict, b: _Builder, weights=None) -> str:
    """The name a node reads for input ``index``: a DQ of an activation, weight, bias or constant."""
    name = node.inputs[index]
    if not name:
        return name
    if name in read_as:
        return read_as[name]
    if not graph.is_param(name):
        raise DDNDError(f"node {node.name!r} reads {name!r} before it is produced")
    value = graph.params[name]
    weighted = node.op in ("Conv", "ConvTranspose") or (node.op == "MatMul" and graph.is_param(node.inputs[1]))
    axis = weight_axis(node) if weighted else 0
    if weighted and index == 1:
        q, scale = quantize_weight(value, axis)
        if weights and node.name in weights:
            q = _rounded(weights[node.name], q, node.name)
        return b.dq(f"{node.name}/weight_q", q, scale, np.zeros(scale.size, np.int8), f"{node.name}/weight_dq", axis)
    if weighted and index == 2:
        s_in = qparams[node.inputs[0]].scale
        _, s_w = quantize_weight(graph.params[node.inputs[1]], axis)
        q, scale = quantize_bias(value, s_in, s_w)
        return b.dq(f"{node.name}/bias_q", q, scale, np.zeros(scale.size, np.int32), f"{node.name}/bias_dq", 0)
    if node.op in ("Add", "Mul") and value.dtype.kind == "f":
        absmax = float(np.abs(value).max())
        scale = np.float32(absmax / 127.0 if absmax > 0 else 1.0)
        q = np.clip(np.round(value / scale), -127, 127).astype(np.int8)
        return b.dq(f"{node.name}/const_q", q, scale, np.int8(0), f"{node.name}/const_dq")
    b.init(name, value)
    return name


def read_qparams(model: onnx.ModelProto) -> dict[str, QParams]:
    """The activation QParams a QDQ file of this writer holds, by float tensor name (the inverse of
    ``write_qdq``'s ``T -> QuantizeLinear -> T_q`` naming); weights and constants are not included."""
    inits = {i.name: i for i in model.graph.initializer}
    names = {np.dtype(v[0]).name: k for k, v in DTYPES.items()}
    out: dict[str, QParams] = {}
    for n in model.graph.node:
        if n.op_type != "QuantizeLinear" or n.input[0] in inits or not n.output[0].endswith("_q"):
            continue
        if len(n.input) < 3 or n.input[1] not in inits or n.input[2] not in inits:
            raise DDNDError(f"node {n.name!r} (QuantizeLinear): its scale and zero point must be initializers")
        scale, zp = numpy_helper.to_array(inits[n.input[1]]), numpy_helper.to_array(inits[n.input[2]])
        if scale.size != 1 or zp.dtype.name not in names:
            raise DDNDError(f"node {n.name!r} (QuantizeLinear): activation quantization must be per tensor, "
                            f"int8, uint8 or int16 (got {scale.size} scales of {zp.dtype})")
        out[n.output[0][:-2]] = QParams(names[zp.dtype.name], float(scale.reshape(())), int(zp.reshape(())))
    return out
