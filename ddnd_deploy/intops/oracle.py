"""The oracle: executes an IntGraph with the numpy integer kernels, node by node.

``run_oracle`` returns every tensor (graph input, intermediates, outputs) as an integer
array of its TensorInfo dtype; the C code must reproduce each of them bit for bit. Each node
runs through its op's spec in the graph's rounding (``registry.spec_of(op, rounding=...).run``),
which calls the numpy kernel.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.intgraph import DTYPES, IntGraph, IntNode, dtype_range
from ddnd_deploy.intops.registry import spec_of


def node_output(node: IntNode, graph: IntGraph, env: dict[str, np.ndarray]) -> np.ndarray:
    """One node's output: its spec's kernel (after its reflection padding, if it pads by
    reflection), then the fused output table if it has one."""
    if node.attrs.get("pad_mode") == "reflect":
        src = node.inputs[0]
        padded = K.pad_reflect(env[src], node.attrs["pads"])
        node = replace(node, inputs=["_reflected", *node.inputs[1:]],
                       attrs={**node.attrs, "pads": (0, 0, 0, 0), "pad_mode": "zeros"})
        graph = replace(graph, tensors={**graph.tensors, "_reflected": replace(
            graph.tensors[src], name="_reflected", shape=padded.shape)})
        env = {**env, "_reflected": padded}
    spec = spec_of(node.op, f"oracle: node {node.name!r}: ", graph.rounding)
    if "out_lut" not in node.params:
        return spec.run(node, graph, env)
    out = node.outputs[0]
    mid = replace(graph.tensors[out], zero_point=node.attrs["mid_zero_point"],
                  dtype=node.attrs["mid_dtype"])
    y = spec.run(node, replace(graph, tensors={**graph.tensors, out: mid}), env)
    # the layer requantizes into the table's window [mid_qmin, mid_qmax] (the int8 range, or an
    # int16 pre-activation's window outside which the table is constant) and stores its entry
    lo, hi = dtype_range(node.attrs["mid_dtype"])
    lo, hi = int(node.attrs.get("mid_qmin", lo)), int(node.attrs.get("mid_qmax", hi))
    return np.asarray(node.params["out_lut"]).reshape(-1)[np.clip(np.asarray(y, np.int64), lo, hi) - lo]


def run_oracle(graph: IntGraph, image_u8: np.ndarray) -> dict[str, np.ndarray]:
    """Run ``graph`` on one uint8 frame (H x W grey, H x W x C as ``load_frames`` gives colour
    frames, or the input tensor's 1 x C x H x W); every tensor name -> integer array."""
    image = np.asarray(image_u8)
    inp = graph.tensors[graph.inputs[0]]
    if image.ndim == 2:
        image = image[None, None]
    elif image.ndim == 3:       # H x W x C -> 1 x C x H x W
        image = np.ascontiguousarray(image.transpose(2, 0, 1))[None]
    if image.dtype != np.uint8 or tuple(image.shape) != tuple(inp.shape):
        want = (*inp.shape[2:], inp.shape[1]) if inp.shape[1] > 1 else inp.shape[2:]
        raise DDNDError(f"oracle input must be a uint8 frame of shape {tuple(want)}, got "
                        f"{image.dtype} {tuple(np.asarray(image_u8).shape)}")
    env: dict[str, np.ndarray] = {graph.inputs[0]: image}
    for node in graph.nodes:
        y = node_output(node, graph, env)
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
