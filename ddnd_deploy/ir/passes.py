"""Graph passes, each a small match/transform run in order from ``PASSES``.

A pass takes a :class:`Graph`, rewrites it in place and returns how many rewrites it made.
Order matters: constants first (so patterns see plain params), then BN, then the fusions
that recognise multi-node forms (GELU, L2 normalisation, qkv projections), then the affine
and padding folds that need those fusions done.
"""

from __future__ import annotations

import numpy as np
from onnx import helper, numpy_helper

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir.graph import Graph, Node
from ddnd_deploy.onnx_static import evaluate_node, shape_slice


def _const(graph: Graph, name: str) -> np.ndarray | None:
    return graph.params.get(name)


def _scalar(graph: Graph, name: str) -> float | None:
    value = _const(graph, name)
    if value is None or value.size != 1:
        return None
    return float(value.reshape(()))


def _other(node: Node, name: str) -> str:
    """The other input of a two-input node."""
    return node.inputs[1] if node.inputs[0] == name else node.inputs[0]


def _sole_consumer(graph: Graph, name: str) -> Node | None:
    users = graph.consumers(name)
    if len(users) != 1 or name in graph.outputs:
        return None
    return users[0]


# -- constants ------------------------------------------------------------------------------
def _evaluate(node: Node, graph: Graph, opset: int) -> list[np.ndarray]:
    proto = helper.make_node(node.op, node.inputs, node.outputs, name=node.name,
                             **{k: (numpy_helper.from_array(v) if isinstance(v, np.ndarray) else
                                    list(v) if isinstance(v, tuple) else v) for k, v in node.attrs.items()})
    return evaluate_node(proto, graph.params, [helper.make_opsetid("", opset)])


def fold_constants(graph: Graph) -> int:
    """Constant nodes, Shape of static tensors, Identity/Dropout and all-constant subgraphs -> params."""
    opset = int(graph.meta.get("opset", 17))
    count = 0
    for node in list(graph.nodes):
        if node.op == "Constant":
            value = next(iter(node.attrs.values()))
            graph.params[node.outputs[0]] = np.asarray(value)
        elif node.op == "Shape" and node.inputs[0] in graph.tensors and not graph.is_param(node.inputs[0]):
            graph.params[node.outputs[0]] = shape_slice(graph.tensors[node.inputs[0]].shape,
                                                        node.attrs.get("start", 0), node.attrs.get("end", None))
        elif node.op in ("Identity", "Dropout") and not graph.is_param(node.inputs[0]):
            graph.bypass(node, node.inputs[0])
            count += 1
            continue
        elif all(i == "" or graph.is_param(i) for i in node.inputs) and node.op not in ("Constant",):
            for out, value in zip(node.outputs, _evaluate(node, graph, opset)):
                graph.params[out] = np.asarray(value)
        else:
            continue
        graph.nodes.remove(node)
        for out in node.outputs:
            graph.tensors.pop(out, None)
        count += 1
    return count


# -- batch norm -----------------------------------------------------------------------------
def fold_batchnorm(graph: Graph) -> int:
    """Conv -> BatchNormalization becomes one Conv; a lone BN becomes a 1x1 depthwise Conv."""
    count = 0
    for bn in [n for n in graph.nodes if n.op == "BatchNormalization"]:
        gamma, beta, mean, var = (_const(graph, i) for i in bn.inputs[1:5])
        if any(v is None for v in (gamma, beta, mean, var)):
            raise DDNDError(f"node {bn.name!r} (BatchNormalization): its statistics must be constants")
        scale = gamma / np.sqrt(var + bn.attrs.get("epsilon", 1e-5))
        shift = beta - mean * scale
        conv = graph.producer(bn.inputs[0])
        if conv is not None and conv.op == "Conv" and _sole_consumer(graph, bn.inputs[0]) is bn:
            w = graph.params[conv.inputs[1]]
            b = graph.params[conv.inputs[2]] if len(conv.inputs) > 2 and conv.inputs[2] else np.zeros(w.shape[0], w.dtype)
            conv.inputs[1] = graph.add_param(f"{conv.name}/weight_bn", (w * scale[:, None, None, None]).astype(np.float32))
            bias = graph.add_param(f"{conv.name}/bias_bn", (b * scale + shift).astype(np.float32))
            conv.inputs = conv.inputs[:2] + [bias]
            graph.bypass(bn, conv.outputs[0])
        else:
            _replace_with_dwconv(graph, bn, bn.inputs[0], scale, shift)
        count += 1
    return count


def _replace_with_dwconv(graph: Graph, old: Node, source: str, scale: np.ndarray, shift: np.ndarray) -> None:
    channels = scale.size
    w = graph.add_param(f"{old.name}/dw_weight", scale.reshape(channels, 1, 1, 1).astype(np.float32))
    b = graph.add_param(f"{old.name}/dw_bias", shift.reshape(channels).astype(np.float32))
    conv = Node(old.name, "Conv", [source, w, b], list(old.outputs),
                {"kernel_shape": (1, 1), "group": channels, "pads": (0, 0, 0, 0), "strides": (1, 1), "dilations": (1, 1)})
    graph.nodes[graph.nodes.index(old)] = conv


# -- GELU -----------------------------------------------------------------------------------
def _near(value: float | None, target: float, tol: float = 1e-3) -> bool:
    return value is not None and abs(value - target) <= tol * abs(target)


def fuse_gelu(graph: Graph) -> int:
    """x * 0.5 * (1 + erf(x / sqrt 2)) in any of torch's orderings -> one Gelu node."""
    count = 0
    for erf in [n for n in graph.nodes if n.op == "Erf"]:
        pre = graph.producer(erf.inputs[0])
        if pre is None or pre.op not in ("Div", "Mul"):
            continue
        x = pre.inputs[0] if graph.is_param(pre.inputs[1]) else None
        c = _scalar(graph, pre.inputs[1])
        if x is None or not (_near(c, 2 ** 0.5) if pre.op == "Div" else _near(c, 2 ** -0.5)):
            continue
        add = _sole_consumer(graph, erf.outputs[0])
        if add is None or add.op != "Add" or not _near(_scalar(graph, _other(add, erf.outputs[0])), 1.0):
            continue
        chain = _gelu_tail(graph, x, add.outputs[0])
        if chain is None:
            continue
        tail, dead = chain
        for n in [pre, erf, add] + dead:
            graph.nodes.remove(n)
        graph.nodes.insert(graph.nodes.index(tail), Node(tail.name, "Gelu", [x], list(tail.outputs), {"approximate": "none"}))
        graph.nodes.remove(tail)
        count += 1
    return count


def _gelu_tail(graph: Graph, x: str, one_plus: str):
    """Find the Mul nodes that combine x, (1 + erf) and 0.5; return (last node, the others)."""
    m1 = _sole_consumer(graph, one_plus)
    if m1 is None or m1.op != "Mul":
        return None
    other = _other(m1, one_plus)
    if other == x:  # (x * (1+erf)) * 0.5
        m2 = _sole_consumer(graph, m1.outputs[0])
        if m2 is not None and m2.op == "Mul" and _near(_scalar(graph, _other(m2, m1.outputs[0])), 0.5):
            return m2, [m1]
        return None
    if _near(_scalar(graph, other), 0.5):  # x * ((1+erf) * 0.5)
        m2 = _sole_consumer(graph, m1.outputs[0])
        if m2 is not None and m2.op == "Mul" and _other(m2, m1.outputs[0]) == x:
            return m2, [m1]
        return None
    half = graph.producer(other)  # (x * 0.5) * (1+erf)
    if half is not None and half.op == "Mul" and x in half.inputs and _near(_scalar(graph, _other(half, x)), 0.5):
        if _sole_consumer(graph, half.outputs[0]) is m1:
            return m1, [half]
    return None
