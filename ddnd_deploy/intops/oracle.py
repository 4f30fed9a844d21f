"""The oracle: executes an IntGraph with the numpy integer kernels, node by node.

``run_oracle`` returns every tensor (graph input, intermediates, outputs) as an integer
array of its TensorInfo dtype; the C code must reproduce each of them bit for bit.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.intgraph import DTYPES, IntGraph, IntNode, dtype_range


def _call(node: IntNode, graph: IntGraph, env: dict[str, np.ndarray]) -> np.ndarray:
    """One node's output: its kernel (after its reflection padding, if it pads by reflection),
    then the fused output table if it has one."""
    if node.attrs.get("pad_mode") == "reflect":
        src = node.inputs[0]
        padded = K.pad_reflect(env[src], node.attrs["pads"])
        node = replace(node, inputs=["_reflected", *node.inputs[1:]],
                       attrs={**node.attrs, "pads": (0, 0, 0, 0), "pad_mode": "zeros"})
        graph = replace(graph, tensors={**graph.tensors, "_reflected": replace(
            graph.tensors[src], name="_reflected", shape=padded.shape)})
        env = {**env, "_reflected": padded}
    if "out_lut" not in node.params:
        return _kernel_call(node, graph, env)
    out = node.outputs[0]
    mid = replace(graph.tensors[out], zero_point=node.attrs["mid_zero_point"],
                  dtype=node.attrs["mid_dtype"])
    y = _kernel_call(node, replace(graph, tensors={**graph.tensors, out: mid}), env)
    return np.asarray(node.params["out_lut"]).reshape(-1)[np.asarray(y, np.int64) + 128]


def _kernel_call(node: IntNode, graph: IntGraph, env: dict[str, np.ndarray]) -> np.ndarray:
    """Dispatch one node to its kernel with the C argument order."""
    t = graph.tensors
    x = env[node.inputs[0]]
    xi = t[node.inputs[0]]
    yi = t[node.outputs[0]]
    qmin, qmax = dtype_range(yi.dtype)
    a, p, op = node.attrs, node.params, node.op
    zx, zy = xi.zero_point, yi.zero_point
    rnd = graph.rounding
    gap8 = rnd == "gap8"
    if op == "conv2d":
        return K.conv2d(x, zx, p["weight"], p["bias"], p["multiplier"], p["shift"], zy,
                        a["stride"], a["dilation"], a["pads"], a["groups"], qmin, qmax, rnd)
    if op == "dwconv2d":
        return K.dwconv2d(x, zx, p["weight"], p["bias"], p["multiplier"], p["shift"], zy,
                          a["stride"], a["dilation"], a["pads"], qmin, qmax, rnd)
    if op == "pointwise":
        return K.pointwise(x, zx, p["weight"], p["bias"], p["multiplier"], p["shift"], zy,
                           qmin, qmax, rnd)
    if op == "matmul":
        if "weight" in p:
            return K.matmul(x, zx, p["weight"], p["bias"], p["multiplier"], p["shift"], zy,
                            qmin, qmax, rnd)
        b, bi = env[node.inputs[1]], t[node.inputs[1]]
        return K.matmul_act(x, zx, b, bi.zero_point, p["multiplier"][0], p["shift"][0], zy,
                            qmin, qmax, rnd)
    if op in ("add", "mul"):
        if "const" in p:
            b, zb = p["const"], a["const_zp"]
        else:
            b, zb = env[node.inputs[1]], t[node.inputs[1]].zero_point
        if op == "add" and gap8 and "table" in p:
            return K.add_table_gap8(x, b, p["multiplier"][0], p["table"], a["b_min"],
                                    p["shift"][0], qmin, qmax)
        if op == "add" and gap8:
            return K.add_gap8(x, zx, b, zb, p["multiplier"][0], p["multiplier"][1],
                              p["shift"][0], zy, qmin, qmax)
        if op == "add":
            return K.add(x, b, p["multiplier"][0], p["multiplier"][1], p["shift"][0],
                         p["shift"][1], int(p["fixed"][0]), p["shift"][2], qmin, qmax,
                         bool(a.get("b_scalar", 0)))
        return K.mul(x, zx, b, zb, p["multiplier"][0], p["shift"][0], zy, qmin, qmax, rnd)
    if op == "lut":
        return K.lut(x, p["lut"], a["in_min"])
    if op == "lut_steps":
        return K.lut_steps(x, p["thresholds"], a["y0"])
    if op == "requant":
        return K.requant(x, zx, p["multiplier"][0], p["shift"][0], zy, qmin, qmax, rnd)
    if op == "concat":
        xs = [env[n] for n in node.inputs]
        zps = [t[n].zero_point for n in node.inputs]
        return K.concat(xs, zps, p["multiplier"], p["shift"], zy, a["axis"], qmin, qmax, rnd)
    if op == "upsample2x" and gap8:
        return K.upsample2x_gap8(x, zx, p["multiplier"][0], p["shift"][0], zy, qmin, qmax,
                                 p.get("in_table"), a.get("in_min", 0))
    if op == "upsample2x":
        return K.upsample2x(x, zx, p["in_mant"][0], p["out_mant"][0], p["exp"][0], zy, qmin,
                            qmax, p.get("in_table"), a.get("in_min", 0))
    if op == "pad_reflect":
        return K.pad_reflect(x, a["pads"])
    if op == "avgpool":
        return K.avgpool(x, zx, a["kernel_shape"], a["stride"], a["pads"], p["multiplier"][0],
                         p["shift"][0], zy, qmin, qmax, rnd)
    if op == "layernorm" and gap8:
        return K.layernorm_gap8(x, zx, p["gamma"], p["beta"], a["eps_q"], a["q"], p["shift"][0],
                                zy, qmin, qmax)
    if op == "layernorm":
        return K.layernorm(x, zx, p["gamma"], p["beta"], a["eps_q"], p["shift"][0], zy, qmin,
                           qmax)
    if op == "softmax":
        fn = K.softmax_gap8 if gap8 else K.softmax
        return fn(x, p["exp_lut"], p["multiplier"][0], p["shift"][0], zy, qmin, qmax)
    if op == "l2norm":
        fn = K.l2norm_gap8 if gap8 else K.l2norm
        return fn(x, zx, a["eps_q"], p["multiplier"][0], p["shift"][0], zy, qmin, qmax)
    if op == "transpose":
        return K.transpose(x, a["perm"])
    if op == "reshape":
        return K.reshape(x, a["shape"])
    if op == "gather":
        return K.gather(x, a["axis"], a["indices"], a["keep_axis"])
    raise DDNDError(f"oracle: node {node.name!r} has unknown op {op!r}")


def run_oracle(graph: IntGraph, image_u8: np.ndarray) -> dict[str, np.ndarray]:
    """Run ``graph`` on one H x W uint8 frame; every tensor name -> integer array."""
    image = np.asarray(image_u8)
    inp = graph.tensors[graph.inputs[0]]
    if image.ndim == 2:
        image = image[None, None]
    if image.dtype != np.uint8 or tuple(image.shape) != tuple(inp.shape):
        raise DDNDError(f"oracle input must be a uint8 frame of shape {inp.shape[2:]}, got "
                        f"{image.dtype} {tuple(image.shape)}")
    env: dict[str, np.ndarray] = {graph.inputs[0]: image}
    for node in graph.nodes:
        y = _call(node, graph, env)
        info = graph.tensors[node.outputs[0]]
        if tuple(y.shape) != tuple(info.shape):
            raise DDNDError(f"oracle: node {node.name!r} ({node.op}) produced shape "
                            f"{tuple(y.shape)}, graph says {info.shape}")
        env[node.outputs[0]] = y.astype(DTYPES[info.dtype])
    return env


def dequantize(graph: IntGraph, name: str, array: np.ndarray) -> np.ndarray:
    """Real values (float32) of the integer tensor ``name``: scale * (q - zero_point)."""
    info = graph.tensors[name]
    return (np.asarray(array, dtype=np.int64) - info.zero_point).astype(np.float32) * \
        np.float32(info.scale)
