"""The IR's checks of the ops it accepts (the ops themselves are declared in ``ir.registry``).

``SUPPORTED`` maps each IR op of the registry to a check ``f(node, graph)`` of what the IR itself
needs (weights and shapes as constants); ``check_supported`` adds the registry's attribute rules
and the integer lowering's own check of the op (``ir.lowerable``), so the IR accepts nothing that
the lowering refuses. ``TRANSIENT`` are the ops a file may contain only as part of a pattern that a
pass folds or fuses away (the registry's ``pattern`` kind: BN, the Erf form of GELU, F.normalize's
ReduceL2/Max/Expand/Div, constant subgraphs).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir.graph import Graph, Node
from ddnd_deploy.ir.lowerable import OpView, check_op
from ddnd_deploy.ir.registry import IR_OPS, OPS, READABLE, check_attrs, supported_names


def _fail(node: Node, what: str) -> None:
    raise DDNDError(f"node {node.name!r} ({node.op}): {what}")


def _need_param(node: Node, graph: Graph, index: int, what: str) -> np.ndarray:
    if index >= len(node.inputs) or not graph.is_param(node.inputs[index]):
        _fail(node, f"{what} must be a constant initializer")
    return graph.params[node.inputs[index]]


def _check_conv(node: Node, graph: Graph) -> None:
    w = _need_param(node, graph, 1, "the weight")
    if w.ndim != 4:
        _fail(node, f"only 2-D convolutions are supported (weight has rank {w.ndim})")
    if len(node.inputs) > 2 and node.inputs[2]:
        _need_param(node, graph, 2, "the bias")


def _check_matmul(node: Node, graph: Graph) -> None:
    if graph.is_param(node.inputs[1]) and graph.params[node.inputs[1]].ndim != 2:
        _fail(node, "a constant right operand must be a 2-D weight matrix")
    if len(node.inputs) > 2 and node.inputs[2]:
        _need_param(node, graph, 2, "the bias")


def _check_gelu(node: Node, graph: Graph) -> None:
    if node.attrs.get("approximate", "none") not in ("none", "tanh"):
        _fail(node, f"approximate={node.attrs['approximate']!r} is not a GELU form")


def _check_pad(node: Node, graph: Graph) -> None:
    _need_param(node, graph, 1, "the pads")


def _check_layernorm(node: Node, graph: Graph) -> None:
    _need_param(node, graph, 1, "the scale (gamma)")
    if len(node.inputs) > 2 and node.inputs[2]:
        _need_param(node, graph, 2, "the bias (beta)")


def _check_binary(node: Node, graph: Graph) -> None:
    if len(node.inputs) != 2:
        _fail(node, "needs exactly two inputs")
    if all(graph.is_param(i) for i in node.inputs):
        _fail(node, "both inputs are constants (constant folding should have removed it)")


def _check_reshape(node: Node, graph: Graph) -> None:
    _need_param(node, graph, 1, "the target shape")


def _no_check(node: Node, graph: Graph) -> None:
    return None


def _check_clip(node: Node, graph: Graph) -> None:
    for i, what in ((1, "min"), (2, "max")):
        if len(node.inputs) > i and node.inputs[i]:
            _need_param(node, graph, i, f"the {what}")


def _check_axes(node: Node, graph: Graph) -> None:
    if len(node.inputs) > 1 and node.inputs[1]:
        _need_param(node, graph, 1, "the axes")


def _check_gather(node: Node, graph: Graph) -> None:
    _need_param(node, graph, 1, "the indices")


# the IR's own checks of an op (weights, shapes and operands as constants); the ops themselves, their
# attribute rules and what they lower to are declared once in ``ir.registry``
_CHECKS: dict[str, Callable[[Node, Graph], None]] = {
    "Conv": _check_conv, "ConvTranspose": _check_conv, "MatMul": _check_matmul, "Gelu": _check_gelu, "Add": _check_binary,
    "Mul": _check_binary, "Pad": _check_pad, "LayerNormalization": _check_layernorm,
    "Reshape": _check_reshape, "Clip": _check_clip, "Squeeze": _check_axes, "Unsqueeze": _check_axes,
    "Gather": _check_gather,
}
SUPPORTED: dict[str, Callable[[Node, Graph], None]] = {
    op: _CHECKS.get(op, _no_check) for op in sorted(IR_OPS)}

# Accepted on reading only inside patterns that the passes fold or fuse away.
TRANSIENT = frozenset(READABLE - IR_OPS)

# The supported ops as a user reads them in a refusal.
SUPPORTED_NAMES = supported_names()


def check_readable(node: Node) -> None:
    """Refuse an op that no pass and no kernel knows, before any pass runs."""
    if node.op not in READABLE:
        raise DDNDError(
            f"node {node.name!r}: op {node.op} is not supported; supported ops: {SUPPORTED_NAMES}"
        )


def check_supported(node: Node, graph: Graph) -> None:
    """After the passes: every node must be a supported op that the IR and the integer lowering
    (``ir.lowerable``) both accept as it stands."""
    if node.op not in SUPPORTED:
        entry = OPS.get(node.op)
        where = f"{node.op}: {entry.summary}" if entry else "GELU, L2 normalisation, BN, constants"
        raise DDNDError(
            f"node {node.name!r}: op {node.op} is left over outside a supported pattern "
            f"({where}), so it cannot be quantized; supported ops: {SUPPORTED_NAMES}"
        )
    problem = check_attrs(node.name, node.op, node.attrs)
    if problem:
        raise DDNDError(problem)
    SUPPORTED[node.op](node, graph)
    check_op(_view(node, graph))


def check_rounding_support(graph: Graph, rounding: str) -> None:
    """The lowering's checks of every node again with the rounding known: what one rounding's
    kernels refuse (``ir.lowerable``; a bilinear Resize by 3 in the ort rounding) is refused by
    ``quantize`` before any work is done, as ``lower_qdq`` would refuse it."""
    for node in graph.nodes:
        check_op(replace(_view(node, graph), rounding=rounding))


def _shape(graph: Graph, name: str):
    if name in graph.tensors:
        return graph.tensors[name].shape
    return graph.params[name].shape if name in graph.params else None


def _view(node: Node, graph: Graph) -> OpView:
    return OpView(node.name, node.op, dict(node.attrs), tuple(node.inputs),
                  tuple(_shape(graph, i) if i else None for i in node.inputs),
                  tuple(_shape(graph, o) for o in node.outputs),
                  tuple(graph.params.get(i) if i else None for i in node.inputs))
