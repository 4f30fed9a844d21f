"""Layers straight from a float or QDQ ONNX's shapes: the budget's path when there is no
integer graph (or to re-plan at another input size).

It mirrors the lowering's kernel choice: Q/DQ pairs vanish; elementwise chains of one tensor
with scalar constants (GELU's Div-Erf-Add-Mul-Mul, Sigmoid, ELU) become one ``lut``, or
vanish into the quantization scales when they are only scalar affine ((x - 0.45) / 0.225);
ReduceL2-Clip-Expand-Div becomes ``l2norm``; a MatMul's bias Add stays an ``add`` (the QDQ
model quantizes the MatMul output before it). Integer
parameter bytes are those the lowering would write (int8 weights, int32 bias, multiplier and
shift per output channel, 256-entry LUTs); every activation is int8 (the input uint8).
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import numpy_helper, shape_inference

from ddnd_deploy.budget.layers import Layer, LayerGraph, Tensor, conv_geometry, float32_bytes_of, kind_of, matmul_geometry
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.quant.lower_ops import ELEMENTWISE, L2NORM, SUPPORTED

QUANTIZABLE = set(SUPPORTED) | ELEMENTWISE | L2NORM   # ops lower_qdq has a handler for

UNARY = {"Erf", "Sigmoid", "Tanh", "Elu", "Relu", "Exp", "Sqrt", "Neg", "Abs", "Clip", "LeakyRelu",
         "HardSigmoid", "Softplus", "Pow", "Gelu"}
SCALAR_AFFINE = {"Add", "Sub", "Mul", "Div"}
SIMPLE = {"Transpose": "transpose", "Reshape": "reshape", "Flatten": "reshape", "Squeeze": "reshape",
          "Unsqueeze": "reshape", "Resize": "upsample2x", "Pad": "pad_reflect", "AveragePool": "avgpool",
          "Concat": "concat", "LayerNormalization": "layernorm", "Softmax": "softmax"}
REQUANT = {"multiplier": 4, "shift": 4}          # one per-tensor int32 pair


def _attrs(node) -> dict:
    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _through_qdq(t: str, consumers: dict) -> list:
    """The nodes reading ``t``, looking through Quantize/DequantizeLinear pairs."""
    out = []
    for c in consumers.get(t, []):
        if c.op_type in ("QuantizeLinear", "DequantizeLinear"):
            out += _through_qdq(c.output[0], consumers)
        else:
            out.append(c)
    return out


def layers_from_onnx(model_or_path) -> LayerGraph:
    """LayerGraph of a float or QDQ ONNX (static shapes), in the integer graph's kernel terms."""
    model = onnx.load(str(model_or_path)) if not isinstance(model_or_path, onnx.ModelProto) else model_or_path
    try:
        model = shape_inference.infer_shapes(model)
    except Exception as exc:  # noqa: BLE001 - onnx raises several types
        raise DDNDError(f"shape inference failed on the model: {exc}; export it with static shapes") from None
    g = model.graph
    consts = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    for n in g.node:
        if n.op_type == "Constant":
            consts[n.output[0]] = numpy_helper.to_array(_attrs(n)["value"])
    shapes = {}
    for vi in (*g.input, *g.value_info, *g.output):
        dims = vi.type.tensor_type.shape.dim
        shapes[vi.name] = tuple(int(d.dim_value) for d in dims)
    rename: dict[str, str] = {}          # tensor -> the tensor it is equal to (QDQ, affine, ...)

    def real(t):
        while t in rename:
            t = rename[t]
        return t

    def const(t):
        return consts.get(t) if t in consts else None

    for n in g.node:                      # DQ of a constant is that constant; Q->DQ is identity
        if n.op_type == "DequantizeLinear" and n.input[0] in consts:
            consts[n.output[0]] = consts[n.input[0]]
    consumers: dict[str, list] = {}
    for n in g.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    graph_inputs = [i.name for i in g.input if i.name not in consts]
    graph_outputs = [o.name for o in g.output]

    region: dict[str, tuple[str, bool]] = {}   # tensor -> (source tensor, nonlinear so far)
    norm_src: dict[str, str] = {}              # ReduceL2 chain tensor -> normalised tensor
    layers: list[Layer] = []
    used_names: set[str] = set()

    def add_layer(node, op, inputs, output, macs=0, params=None, conv=None, mm=None, reduce_len=1):
        params = params or {}
        name = node.name or output
        while name in used_names:
            name += "_"
        used_names.add(name)
        kind = kind_of(op, conv.kh if conv else 0, conv.kw if conv else 0, conv.groups if conv else 1)
        if op == "dwconv2d":
            kind = "depthwise"
        layers.append(Layer(name=name, op=op, kind=kind, inputs=tuple(inputs), outputs=(output,), macs=int(macs),
                            param_bytes={k: int(v) for k, v in sorted(params.items())},
                            float32_bytes=float32_bytes_of({k: v // (4 if k in ("bias", "gamma", "beta") else 1)
                                                            for k, v in params.items()}),
                            conv=conv, matmul=mm, reduce_len=reduce_len))

    def is_scalar(t):
        c = const(t)
        return c is not None and c.size == 1

    for n in g.node:
        op, ins, out = n.op_type, list(n.input), n.output[0] if n.output else ""
        if op in ("Constant", "Identity") or (op == "DequantizeLinear" and n.input[0] in consts):
            if op == "Identity":
                rename[out] = real(ins[0])
            continue
        if op in ("QuantizeLinear", "DequantizeLinear"):
            rename[out] = real(ins[0])
            continue
        acts = [real(i) for i in ins if i and const(i) is None]
        if op == "ReduceL2":
            norm_src[out] = acts[0]
            continue
        if op in ("Clip", "Expand") and acts and acts[0] in norm_src:
            norm_src[out] = norm_src[acts[0]]
            continue
        if op == "Div" and len(acts) == 2 and norm_src.get(acts[1]) == acts[0]:
            add_layer(n, "l2norm", [acts[0]], out, params=dict(REQUANT), reduce_len=shapes[out][-1])
            continue
        if op in UNARY or (op in SCALAR_AFFINE and all(const(i) is None or is_scalar(i) for i in ins)):
            srcs = {region.get(a, (a, False))[0] for a in acts}
            if len(srcs) == 1:
                src = srcs.pop()
                nonlinear = (op in UNARY or any(region.get(a, (a, False))[1] for a in acts) or len(acts) > 1
                             or src in graph_inputs)    # the lowering folds the input's normalisation into a LUT
                region[out] = (src, nonlinear)
                if not nonlinear:
                    rename[out] = src
                readers = _through_qdq(out, consumers)
                ends = (out in graph_outputs or not readers or
                        any(c.op_type not in UNARY | SCALAR_AFFINE or c.op_type == "Div" and real(c.input[1]) in norm_src
                            for c in readers))
                if nonlinear and ends:
                    add_layer(n, "lut", [src], out, params={"lut": 256})
                continue
        acts = [region[a][0] if a in region and not region[a][1] else a for a in acts]
        if op == "Conv":
            w = const(ins[1])
            geo = conv_geometry("conv2d", {"stride": _attrs(n).get("strides"), "dilation": _attrs(n).get("dilations"),
                                           "groups": _attrs(n).get("group", 1)}, shapes[acts[0]], shapes[out], w.shape)
            dw = geo.groups > 1 and geo.groups == geo.cin == geo.cout
            cout = geo.cout
            params = {"weight": w.size, "bias": 4 * cout, "multiplier": 4 * cout, "shift": 4 * cout}
            add_layer(n, "dwconv2d" if dw else "conv2d", acts, out, w.size * geo.out_h * geo.out_w, params, conv=geo)
        elif op in ("MatMul", "Gemm"):
            b = const(ins[1])
            mm = matmul_geometry(shapes[acts[0]], shapes[out], b_const=b is not None)
            params = ({"weight": b.size, "multiplier": 4 * mm.n, "shift": 4 * mm.n} if b is not None else dict(REQUANT))
            if op == "Gemm" and len(ins) > 2 and const(ins[2]) is not None:
                params["bias"] = 4 * mm.n
            add_layer(n, "matmul", acts, out, mm.batch * mm.m * mm.k * mm.n, params, mm=mm)
        elif op in SIMPLE:
            kop = SIMPLE[op]
            params, geo, rl = {}, None, 1
            if kop == "avgpool":
                a = _attrs(n)
                geo = conv_geometry("avgpool", {"kernel": a["kernel_shape"], "stride": a.get("strides")},
                                    shapes[acts[0]], shapes[out])
                params = dict(REQUANT)
            elif kop == "layernorm":
                c = shapes[out][-1]
                params, rl = {"gamma": 4 * c, "beta": 4 * c, **REQUANT}, c
            elif kop == "softmax":
                params, rl = {"exp_lut": 1024}, shapes[out][-1]
            elif kop in ("concat", "upsample2x"):
                params = {"multiplier": 4 * len(acts), "shift": 4 * len(acts)}
            add_layer(n, kop, acts[:1] if kop in ("reshape", "pad_reflect", "upsample2x") else acts, out,
                      params=params, conv=geo, reduce_len=rl)
        elif op in ("Add", "Sub", "Mul", "Div"):
            cs = [const(i) for i in ins if const(i) is not None]
            params = {"multiplier": 8, "shift": 8}
            if cs:
                params["const"] = int(sum(c.size for c in cs))
            add_layer(n, "add" if op in ("Add", "Sub") else "mul", acts, out, params=params)
        else:
            if acts and op not in QUANTIZABLE:
                raise DDNDError(f"node {n.name or out!r} (op {op}) cannot be quantized by ddnd-deploy: "
                                f"the lowering supports {', '.join(sorted(QUANTIZABLE))}; "
                                "replace it in the model before budgeting")
            add_layer(n, "requant" if not acts else op.lower(), acts, out, params=dict(REQUANT))
    # a tensor renamed after a layer read it (QDQ chains) -> its final name
    layers = [Layer(l.name, l.op, l.kind, tuple(real(t) for t in l.inputs), l.outputs, l.macs, l.param_bytes,
                    l.float32_bytes, l.conv, l.matmul, l.reduce_len) for l in layers]
    names = {t for l in layers for t in (*l.inputs, *l.outputs)} | set(graph_inputs)
    missing = [t for t in names if t not in shapes]
    if missing:
        raise DDNDError(f"no static shape for tensor '{missing[0]}': export the model with fixed input size")
    dynamic = sorted(t for t in names if not shapes[t] or min(shapes[t]) < 1)
    if dynamic:
        raise DDNDError(f"tensor '{dynamic[0]}' has a dynamic or zero dimension {shapes[dynamic[0]]}: "
                        "export the model with a fixed input size (ddnd-deploy export --height/--width)")
    tensors = {t: Tensor(t, shapes[t], 1) for t in sorted(names)}
    outs = [real(o) for o in graph_outputs]
    meta = {p.key: p.value for p in model.metadata_props}
    in_shape = shapes[graph_inputs[0]] if graph_inputs else ()
    return LayerGraph(layers=layers, tensors=tensors, inputs=graph_inputs, outputs=outs,
                      meta={"source": "onnx-shapes", "input_hw": [int(in_shape[-2]), int(in_shape[-1])] if in_shape else [],
                            "preset": meta.get("ddnd.preset", ""), "model": meta.get("ddnd.preset", "")})
