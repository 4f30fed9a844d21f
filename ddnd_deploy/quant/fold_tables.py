"""Fold per-element chains of 8-bit integer nodes into one table lookup.

A node whose every output element is a function of the same-position element of one 8-bit
input (a 1x1 convolution with one input and one output channel, a requantization, an add or
multiply with a scalar constant, a table) is a map of at most 256 input values. This pass
tabulates such a node by running its own oracle kernel on every input value, so the table is
the node's exact result by construction (in the graph's rounding, whatever it is), and then
composes consecutive tables (t2[t1[q] - in_min2]) when the first one's output feeds nothing
else. On the shipped model it turns the camera-pixel quantization and the encoder's input
normalisation (a 1x1 convolution, ``(x - 0.45) / 0.225``) into one pass over the frame.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.intgraph import DTYPES, IntGraph, IntNode, dtype_range
from ddnd_deploy.intops.layouts import FUSABLE, int8_fast_kernel
from ddnd_deploy.intops.oracle import node_output
from ddnd_deploy.intops.registry import SPECS

BYTE_TYPES = ("int8", "uint8")


def _is_elementwise(node: IntNode, graph: IntGraph) -> bool:
    """True where each output element depends on the same-position element of input 0 only."""
    t = graph.tensors
    if len(node.inputs) != 1 or len(node.outputs) != 1:
        return False
    x, y = t[node.inputs[0]], t[node.outputs[0]]
    if tuple(x.shape) != tuple(y.shape):
        return False
    spec = SPECS.get(node.op)
    return spec is not None and spec.per_element(node)


def _table(node: IntNode, graph: IntGraph) -> tuple[np.ndarray, int]:
    """(table over every input value in order, the smallest input value) from the oracle."""
    x = graph.tensors[node.inputs[0]]
    lo, hi = dtype_range(x.dtype)
    values = np.arange(lo, hi + 1, dtype=DTYPES[x.dtype])
    shape = (1, 1, 1, values.size) if len(x.shape) == 4 else (values.size,)
    view = IntGraph(nodes=[node], tensors={
        node.inputs[0]: replace(x, shape=shape),
        node.outputs[0]: replace(graph.tensors[node.outputs[0]], shape=shape)},
        inputs=[node.inputs[0]], outputs=[node.outputs[0]], meta=graph.meta)
    out = node_output(node, view, {node.inputs[0]: values.reshape(shape)})
    return np.asarray(out).reshape(-1), lo


def _rebuilt(graph: IntGraph, fused: dict, dropped: set) -> IntGraph:
    """graph with the nodes fused[id(node)] in place of theirs, the dropped ones gone, and the
    tensors nothing reads or writes any more removed."""
    if not fused:
        return graph
    nodes = [fused.get(id(n), n) for n in graph.nodes if id(n) not in dropped]
    live = {x for n in nodes for x in (*n.inputs, *n.outputs)} | set(graph.inputs) | set(graph.outputs)
    return replace(graph, nodes=nodes, tensors={k: v for k, v in graph.tensors.items() if k in live})


def _consumers(graph: IntGraph, tensor: str) -> list[IntNode]:
    return [n for n in graph.nodes if tensor in n.inputs]


def fold_tables(graph: IntGraph) -> IntGraph:
    """The graph with per-element 8-bit nodes as tables and chains of tables composed."""
    nodes = []
    for node in graph.nodes:
        x = graph.tensors[node.inputs[0]] if node.inputs else None
        if (node.op != "lut" and x is not None and x.dtype in BYTE_TYPES
                and _is_elementwise(node, graph)):
            table, lo = _table(node, graph)
            y = graph.tensors[node.outputs[0]]
            node = IntNode(node.name, "lut", list(node.inputs), list(node.outputs),
                           {"in_min": lo}, {"lut": table.astype(DTYPES[y.dtype])})
        nodes.append(node)
    graph = replace(graph, nodes=nodes)
    changed = True
    while changed:
        changed = False
        for i, first in enumerate(graph.nodes):
            if first.op != "lut" or first.outputs[0] in graph.outputs:
                continue
            users = _consumers(graph, first.outputs[0])
            if len(users) != 1 or users[0].op != "lut" or len(users[0].inputs) != 1:
                continue
            second = users[0]
            t1 = np.asarray(first.params["lut"]).astype(np.int64)
            t2 = np.asarray(second.params["lut"])
            composed = IntNode(second.name, "lut", list(first.inputs), list(second.outputs),
                               {"in_min": first.attrs["in_min"]},
                               {"lut": t2[t1 - second.attrs["in_min"]]})
            nodes = [n for n in graph.nodes if n is not first]
            nodes[nodes.index(second)] = composed
            tensors = {k: v for k, v in graph.tensors.items() if k != first.outputs[0]}
            graph = replace(graph, nodes=nodes, tensors=tensors)
            changed = True
            break
    return graph


# ---- activation tables fused into the producing layer's output stage ---------------------

# the longest table a fused int16 pre-activation may keep (int8 entries, in the layer's L1 tile)
MAX_WINDOW = 4096


def table_window(table: np.ndarray, in_min: int) -> tuple[int, int]:
    """[lo, hi]: the input codes outside which ``table`` (indexed by code - in_min) is constant,
    widened to the symmetric [-(h + 1), h] that the fast kernels clip to in one instruction."""
    t = np.asarray(table).reshape(-1)
    changes = np.nonzero(t[1:] != t[:-1])[0]
    if not len(changes):
        return -1, 0
    lo, hi = int(changes[0]) + in_min, int(changes[-1]) + 1 + in_min
    h = max(hi, -lo - 1, 0)
    return -h - 1, h


def _output_table(table_node: IntNode, mid) -> tuple[np.ndarray, int, int] | None:
    """(table indexed by v - qmin, qmin, qmax) that the producer of ``mid`` stores through, or None.

    An int8 mid takes its 256-entry table as it is; an int16 mid (a pre-activation kept at 16
    bits) takes the window of its 65536-entry table (or of the steps it was kept as) outside
    which the table is constant: clipping v to that window first changes no output, so the
    layer requantizes into [qmin, qmax] and looks up a table of qmax - qmin + 1 entries."""
    if table_node.op == "lut_steps":
        codes = np.arange(-32768, 32768)
        full = K.lut_steps(codes, table_node.params["thresholds"], table_node.attrs["y0"])
        in_min = -32768
    else:
        full, in_min = np.asarray(table_node.params["lut"]).reshape(-1), int(table_node.attrs["in_min"])
    if mid.dtype == "int8":
        return full[np.arange(-128, 128) - in_min].astype(np.int8), -128, 127
    if mid.dtype != "int16" or len(full) != 65536 or in_min != -32768:
        return None
    lo, hi = table_window(full, in_min)
    if hi - lo + 1 > MAX_WINDOW:
        return None
    return full[np.arange(lo, hi + 1) - in_min].astype(np.int8), lo, hi


def fuse_output_tables(graph: IntGraph) -> IntGraph:
    """Each int8-output table (an activation, or a requantization into a concat's scale) that is
    the only reader of a fast-kernel layer's int8 or int16 output moves into that layer: the
    layer keeps its own output quantization as ``mid_zero_point`` / ``mid_dtype``, requantizes
    into ``[mid_qmin, mid_qmax]`` (the dtype's range for int8; for int16 the window outside which
    the table is constant, ``_output_table``) and stores ``out_lut[v - mid_qmin]`` of each
    requantized v (the oracle and ddnd_put do the same), and the table's output becomes the
    layer's. One pass over memory and one activation buffer fewer; an int16 pre-activation is
    never stored at all."""
    t = graph.tensors
    dropped, fused = set(), {}
    for node in graph.nodes:
        if node.op not in FUSABLE or "out_lut" in node.params or "clamp" in node.attrs:
            continue
        mid = t[node.outputs[0]]
        users = _consumers(graph, mid.name)
        if (mid.dtype not in ("int8", "int16") or mid.name in graph.outputs or len(users) != 1
                or users[0].op not in ("lut", "lut_steps") or t[users[0].outputs[0]].dtype != "int8"
                or not int8_fast_kernel(node, graph)):
            continue
        table_node = users[0]
        got = _output_table(table_node, mid)
        if got is None:
            continue
        table, qmin, qmax = got
        new = IntNode(node.name, node.op, list(node.inputs), list(table_node.outputs),
                      {**node.attrs, "mid_zero_point": mid.zero_point, "mid_dtype": mid.dtype,
                       "mid_qmin": qmin, "mid_qmax": qmax},
                      {**node.params, "out_lut": table}, node.macs)
        fused[id(node)] = new
        dropped.add(id(table_node))
    return _rebuilt(graph, fused, dropped)


def fuse_reflect_pads(graph: IntGraph) -> IntGraph:
    """A reflection pad read only by an unpadded convolution on the int8 fast kernel becomes
    that convolution's own padding (``pad_mode`` reflect): its im2col reads the mirrored rows
    and columns instead of a padded copy (the oracle pads, then convolves, as before)."""
    t = graph.tensors
    fused, dropped = {}, set()
    for pad in graph.nodes:
        if pad.op != "pad_reflect" or pad.outputs[0] in graph.outputs:
            continue
        users = _consumers(graph, pad.outputs[0])
        if len(users) != 1 or users[0].op != "conv2d" or any(users[0].attrs["pads"]):
            continue
        conv = users[0]
        x = t[pad.inputs[0]]
        pt, pl, pb, pr = pad.attrs["pads"]
        if max(pt, pb) >= x.shape[-2] or max(pl, pr) >= x.shape[-1]:
            continue
        new = IntNode(conv.name, conv.op, [pad.inputs[0], *conv.inputs[1:]], list(conv.outputs),
                      {**conv.attrs, "pads": (pt, pl, pb, pr), "pad_mode": "reflect"},
                      dict(conv.params), conv.macs)
        view = replace(graph, tensors={**t, pad.outputs[0]: replace(t[pad.outputs[0]], zero_point=x.zero_point)})
        if not int8_fast_kernel(new, view) or x.dtype != t[pad.outputs[0]].dtype:
            continue
        fused[id(conv)] = new
        dropped.add(id(pad))
    return _rebuilt(graph, fused, dropped)


# ---- uint8 inputs of the fast kernels made int8 ------------------------------------------

def _signed_fast(node: IntNode, graph: IntGraph, tensor: str, signed) -> bool:
    """Whether ``node`` takes the int8 fast kernel once its input ``tensor`` is ``signed``."""
    if node.op not in FUSABLE or node.inputs[0] != tensor:
        return False
    return int8_fast_kernel(node, replace(graph, tensors={**graph.tensors, tensor: signed}))


def signed_inputs(graph: IntGraph) -> IntGraph:
    """The uint8 tensors a convolution or weight matmul reads, as int8: q - 128 with zero point
    zp - 128 is the same real value, so every sum w (x - zp) the layer makes is the same integer
    and so are its outputs, but the layer takes the int8 fast kernel (ddnd_kernels_fast.h) instead
    of the generic one. A table that writes the tensor and has no other reader is shifted in place
    (its entries - 128); any other uint8 tensor (the image itself) gets a table q -> q - 128 before
    the layers that read it, one pass over it."""
    t = graph.tensors
    producer = {o: n for n in graph.nodes for o in n.outputs}
    nodes, tensors = list(graph.nodes), dict(t)
    for name, x in t.items():
        if x.dtype != "uint8" or name in graph.outputs:
            continue
        signed = replace(x, dtype="int8", zero_point=int(x.zero_point) - 128)
        users = [n for n in nodes if name in n.inputs]
        fast = [n for n in users if _signed_fast(n, graph, name, signed)]
        if not fast:
            continue
        table_node = producer.get(name)
        if (len(fast) == len(users) and table_node is not None and table_node.op == "lut"
                and name not in graph.inputs):
            table = (np.asarray(table_node.params["lut"]).astype(np.int16) - 128).astype(np.int8)
            nodes[nodes.index(table_node)] = IntNode(table_node.name, "lut", list(table_node.inputs),
                                                     [name], dict(table_node.attrs), {"lut": table},
                                                     table_node.macs)
            tensors[name] = signed
            continue
        s_name = name + "_s8"
        if s_name in tensors:
            continue
        tensors[s_name] = replace(signed, name=s_name)
        shift = IntNode(s_name, "lut", [name], [s_name], {"in_min": 0},
                        {"lut": (np.arange(256, dtype=np.int16) - 128).astype(np.int8)})
        first = min(nodes.index(n) for n in fast)
        for n in fast:
            nodes[nodes.index(n)] = IntNode(n.name, n.op, [s_name, *n.inputs[1:]], list(n.outputs),
                                            dict(n.attrs), dict(n.params), n.macs)
        nodes.insert(first, shift)
    return replace(graph, nodes=nodes, tensors=tensors)
