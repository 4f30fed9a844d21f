"""Lower a standard QDQ ONNX model to the integer graph (IntGraph) of the sq8 scheme.

Each activation QuantizeLinear closes a *region*: the float ops between it and the
DequantizeLinear nodes (or the float graph input) it depends on. A region is matched by
the op handlers of ``lower_ops`` (a dict from pattern to handler) and becomes one or more
integer nodes; trailing data-movement ops (Transpose, Reshape, Gather, ...) are peeled off
first. Elementwise regions of one activation become 256-entry LUTs computed by running the
region's own QDQ subgraph (``Q(f(DQ(x)))``) in ONNX Runtime on every input code, so they
are exact against the QDQ model; a chain of such regions that all derive from one tensor
(GELU exported as Div, Erf, Add, Mul, Mul) is merged into a single LUT.

The network input is the camera's uint8 pixel: the graph's float input is pixel / 255, and
whatever elementwise ops follow it (the (x - 0.45) / 0.225 normalisation) fold into the
first LUT, so the IntGraph input is the uint8 image (scale 1/255, zero point 0).

The rounding mode of the graph (``IntGraph.rounding``, fixedpoint.py) is chosen here: the
``rounding`` argument, else the model's ``ddnd.rounding`` metadata (``ddnd-deploy quantize
--rounding`` writes it), else ``gap8``. ``ort`` reproduces ONNX Runtime's float32 arithmetic
bit for bit; ``gap8`` gives every op 32-bit integer arithmetic (exact sums, one requantization).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir import registry
from ddnd_deploy.ir.lowerable import OpView, check_op
from ddnd_deploy.ir.reader import check_structure, initializer_array
from ddnd_deploy.onnx_static import evaluate_node, infer_shapes, shape_slice, static_shapes
from ddnd_deploy.intops.fixedpoint import DEFAULT_ROUNDING, ROUNDINGS, check_rounding
from ddnd_deploy.intops.intgraph import IntGraph, TensorInfo
from ddnd_deploy.quant import lower_ops
from ddnd_deploy.quant.fold_tables import fold_tables, fuse_output_tables, fuse_reflect_pads, signed_inputs
from ddnd_deploy.quant.lower_tables import SHAPE_OPS

ONNX_DTYPES = {onnx.TensorProto.INT8: "int8", onnx.TensorProto.UINT8: "uint8",
               onnx.TensorProto.INT16: "int16"}
ROUNDING_KEY = "ddnd.rounding"   # QDQ metadata_props key: the rounding the model is lowered with


def model_rounding(model: onnx.ModelProto, source: str = "the model") -> str | None:
    """The rounding a QDQ model asks for in its metadata (None when it says nothing)."""
    value = next((p.value for p in model.metadata_props if p.key == ROUNDING_KEY), None)
    if value is not None and value not in ROUNDINGS:
        raise DDNDError(f"{source}: metadata {ROUNDING_KEY}={value!r} is not a rounding mode; "
                        f"expected one of {', '.join(ROUNDINGS)} (or pass --rounding)")
    return value


def resolve_rounding(rounding: str | None, model: onnx.ModelProto, source: str = "the model") -> str:
    """``rounding`` when given, else the model's ddnd.rounding metadata, else the default."""
    if rounding is not None:
        return check_rounding(rounding)
    return model_rounding(model, source) or DEFAULT_ROUNDING


def check_scales(model: onnx.ModelProto) -> None:
    """One clear line unless every QuantizeLinear/DequantizeLinear scale held as an initializer
    is finite and positive (a zero, negative, NaN or infinite scale has no integer meaning)."""
    inits = {i.name: i for i in model.graph.initializer}
    for n in model.graph.node:
        if n.op_type in ("QuantizeLinear", "DequantizeLinear") and len(n.input) > 1 and n.input[1] in inits:
            scale = initializer_array(inits[n.input[1]], "the QDQ model").astype(np.float64)
            bad = scale[~(np.isfinite(scale) & (scale > 0))]
            if bad.size:
                raise DDNDError(f"node {n.name or n.op_type!r} ({n.op_type}): scale {n.input[1]!r} holds {bad.reshape(-1)[0]:g}; "
                                "a quantization scale must be finite and positive: quantize the float model again")


class QDQModel:
    """Indexes of a QDQ model: producers, folded constants, shapes, quantized tensors."""

    def __init__(self, model: onnx.ModelProto):
        check_structure(model, "the QDQ model")
        check_scales(model)
        self.model = infer_shapes(model, "ONNX shape inference failed on the QDQ model", data_prop=True)
        g = self.model.graph
        self.graph = g
        self.nodes = list(g.node)
        self.producer = {o: n for n in self.nodes for o in n.output}
        self.consumers: dict[str, list] = {}
        for n in self.nodes:
            for i in n.input:
                self.consumers.setdefault(i, []).append(n)
        self.shapes: dict[str, tuple[int, ...]] = {}
        self._read_shapes(g)
        self.const: dict[str, np.ndarray] = {i.name: initializer_array(i, "the QDQ model") for i in g.initializer}
        self.inputs = [i.name for i in g.input if i.name not in self.const]
        self._fold_constants()
        self._infer_shapes_with_constants()
        # activation quantization: Q output name -> (float input name, scale, zp, dtype)
        self.q_info: dict[str, tuple[str, float, int, str]] = {}
        self.dq_source: dict[str, str] = {}  # DQ output (float) -> Q output (int) of an activation
        for n in self.nodes:
            if n.op_type == "QuantizeLinear" and n.input[0] not in self.const:
                scale = self.const[n.input[1]]
                if scale.size != 1:
                    raise DDNDError(f"activation {n.input[0]!r} is quantized per channel; "
                                    "only per-tensor activation quantization is supported")
                zp = self.const[n.input[2]] if len(n.input) > 2 and n.input[2] else np.uint8(0)
                dtype = ONNX_DTYPES.get(onnx.helper.np_dtype_to_tensor_dtype(zp.dtype))
                if dtype is None:
                    raise DDNDError(f"activation {n.input[0]!r} has quantized type {zp.dtype}; "
                                    "supported: int8, uint8, int16")
                self.q_info[n.output[0]] = (n.input[0], float(scale.reshape(())), int(zp), dtype)
        for n in self.nodes:
            if n.op_type == "DequantizeLinear" and n.input[0] in self.q_info:
                self.dq_source[n.output[0]] = n.input[0]

    def _read_shapes(self, graph) -> None:
        self.shapes.update(static_shapes(graph))

    def _infer_shapes_with_constants(self) -> None:
        """Shape inference again with every folded constant as an initializer (torch's
        exported Pad/Reshape shapes are computed by small constant subgraphs)."""
        g = self.graph
        folded = [n for n in g.node if all(o in self.const for o in n.output)]
        live = [n for n in g.node if not all(o in self.const for o in n.output)]
        used = {i for n in live for i in n.input}
        inits = [numpy_helper.from_array(np.asarray(self.const[o]), o)
                 for n in folded for o in n.output if o in used]
        graph = onnx.helper.make_graph(live, g.name, list(g.input), list(g.output),
                                       list(g.initializer) + inits)
        m = onnx.helper.make_model(graph, opset_imports=list(self.model.opset_import))
        m.ir_version = self.model.ir_version
        self._read_shapes(infer_shapes(m, data_prop=True).graph)

    def _fold_constants(self) -> None:
        for n in self.nodes:
            if n.op_type == "Shape" and n.input[0] in self.shapes:
                self.const[n.output[0]] = shape_slice(self.shapes[n.input[0]], self.attr(n, "start", 0),
                                                      self.attr(n, "end", None))
                continue
            ins = [i for i in n.input if i]
            if n.op_type == "QuantizeLinear" and ins[0] not in self.const:
                continue
            if all(i in self.const for i in ins) and n.op_type == "DequantizeLinear":
                q, scale = self.const[ins[0]].astype(np.float32), self.const[ins[1]]
                zp = self.const[ins[2]].astype(np.float32) if len(ins) > 2 else np.float32(0)
                if scale.size > 1:  # per-axis: broadcast scale/zp along ``axis``
                    axis = self.attr(n, "axis", 1) % q.ndim
                    shape = [1] * q.ndim
                    shape[axis] = -1
                    scale, zp = scale.reshape(shape), np.reshape(zp, shape) if np.size(zp) > 1 else zp
                self.const[n.output[0]] = ((q - zp) * scale).astype(np.float32)
            elif all(i in self.const for i in ins):
                for name, val in zip(n.output, evaluate_node(n, self.const, self.model.opset_import)):
                    self.const[name] = val

    def attr(self, node, name, default=None):
        for a in node.attribute:
            if a.name == name:
                return onnx.helper.get_attribute_value(a)
        return default

    def dq_const(self, name: str):
        """(int array, scale array, zero point array, axis) of a DQ'd constant, or None."""
        n = self.producer.get(name)
        if n is None or n.op_type != "DequantizeLinear" or n.input[0] not in self.const:
            return None
        zp = self.const[n.input[2]] if len(n.input) > 2 and n.input[2] else np.zeros(1, np.int8)
        return (self.const[n.input[0]], self.const[n.input[1]].astype(np.float64),
                zp.astype(np.int64), self.attr(n, "axis", 1))


def _region(qm: QDQModel, start: str):
    """Float nodes (in graph order) and activation inputs between ``start`` and DQ/graph inputs."""
    seen, nodes, inputs = set(), [], []
    stack = [start]
    while stack:
        t = stack.pop()
        if t in seen or not t:
            continue
        seen.add(t)
        if t in qm.dq_source:
            inputs.append(qm.dq_source[t])
        elif t in qm.inputs:
            inputs.append(t)
        elif t in qm.const:
            continue
        else:
            n = qm.producer.get(t)
            if n is None:
                raise DDNDError(f"tensor {t!r} has no producer in the QDQ model")
            if n.op_type in ("QuantizeLinear", "DequantizeLinear"):
                raise DDNDError(f"node {n.name!r} ({n.op_type}) is not a standard QDQ pair")
            nodes.append(n)
            stack.extend(reversed(n.input))
    order = {id(n): i for i, n in enumerate(qm.nodes)}
    nodes.sort(key=lambda n: order[id(n)])
    return nodes, inputs


def lower_qdq(model: str | Path | onnx.ModelProto, rounding: str | None = None,
              fuse: bool = True) -> IntGraph:
    """QDQ ONNX (path or ModelProto) -> IntGraph (nodes in execution order, every tensor).

    ``rounding`` ("gap8" or "ort"; None: the model's ddnd.rounding metadata, else gap8) is how
    every requantization of the graph rounds (``IntGraph.rounding``). ``fuse`` (the default)
    folds per-element 8-bit chains into tables, moves activation tables into their producers'
    output stage and reflection pads into their convolutions (fold_tables): the outputs are the
    same bits, fewer intermediate tensors exist. ``fuse=False`` keeps one node per quantized op.
    """
    if rounding is not None:
        check_rounding(rounding)
    if not isinstance(model, onnx.ModelProto):
        path = Path(model)
        try:
            model = onnx.load(str(path))
        except Exception as exc:  # onnx raises several types for unreadable files
            raise DDNDError(f"cannot read ONNX model {path}: {exc}") from None
        source = str(path)
    else:
        source = model.graph.name
    rounding = resolve_rounding(rounding, model, source)
    qm = QDQModel(model)
    check_lowerable(qm, rounding)
    if len(qm.inputs) != 1:
        raise DDNDError(f"the QDQ model must have one image input, it has {qm.inputs}")
    image = qm.inputs[0]
    out_alias = {}  # Q output whose DQ is a graph output -> that output's name
    graph_outputs = [o.name for o in qm.graph.output]
    for o in graph_outputs:
        if o not in qm.dq_source:
            raise DDNDError(f"graph output {o!r} is not produced by a DequantizeLinear; "
                            "quantize the model to QDQ with every output quantized")
        out_alias[qm.dq_source[o]] = o

    b = lower_ops.Builder(qm, rounding)
    shape = qm.shapes.get(image)
    if shape is None or len(shape) != 4 or shape[0] != 1 or not all(isinstance(d, int) and d > 0 for d in shape):
        raise DDNDError(f"image input {image!r} must have static shape 1xCxHxW, got {shape}")
    b.tensors[image] = TensorInfo(image, shape, "uint8", 1.0 / 255.0, 0)
    b.int_name[image] = image

    for n in qm.nodes:
        if n.op_type != "QuantizeLinear" or n.output[0] not in qm.q_info:
            continue
        q_out = n.output[0]
        float_name, scale, zp, dtype = qm.q_info[q_out]
        name = out_alias.get(q_out, float_name + "_q" if float_name == image else float_name)
        out_shape = qm.shapes.get(float_name) or qm.shapes.get(q_out)
        if out_shape is None:
            raise DDNDError(f"tensor {float_name!r} has no static shape; run onnx shape inference")
        b.int_name[q_out] = name
        b.onnx_name[name] = q_out
        b.tensors[name] = TensorInfo(name, out_shape, dtype, scale, zp)
        nodes, inputs = _region(qm, float_name)
        b.lower_region(n, nodes, inputs, name)

    b.eliminate_dead([b.int_name[qm.dq_source[o]] for o in graph_outputs])
    graph = IntGraph(
        nodes=b.nodes, tensors={k: v for k, v in b.tensors.items() if k in b.live_tensors()},
        inputs=[image], outputs=graph_outputs,
        meta={"scheme": "sq8", "source": source, "input_size": list(shape[2:]), "input_channels": int(shape[1]),
              "input_dtype": "uint8", "input_scale": 1.0 / 255.0,
              "producer": model.producer_name},
        rounding=rounding)
    return fuse_output_tables(fuse_reflect_pads(signed_inputs(fold_tables(graph)))) if fuse else graph


def check_lowerable(qm: QDQModel, rounding: str | None = None) -> None:
    """The lowering's supported-op check on every float op of the QDQ model, before any is lowered:
    an op no handler takes, or one whose attributes ``ir.lowerable`` refuses, is one line naming
    the node, the op and what is supported."""
    known = (set(lower_ops.SUPPORTED) | lower_ops.ELEMENTWISE | lower_ops.L2NORM | SHAPE_OPS
             | {"QuantizeLinear", "DequantizeLinear"})
    for n in qm.nodes:
        if n.output and all(o in qm.const for o in n.output):
            continue                                  # folded into a constant
        if n.op_type not in known:
            raise DDNDError(f"node {n.name!r} ({n.op_type}): op {n.op_type} is not supported by the integer "
                            f"lowering; supported ops: {registry.supported_names()}")
        check_op(OpView(n.name, n.op_type, {a.name: onnx.helper.get_attribute_value(a) for a in n.attribute},
                        tuple(n.input), tuple(qm.shapes.get(i) for i in n.input),
                        tuple(qm.shapes.get(o) for o in n.output), tuple(qm.const.get(i) for i in n.input),
                        rounding))
