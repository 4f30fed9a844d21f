"""The op registry: which ops the IR accepts, and the checks each one's attributes must pass.

``SUPPORTED`` maps an op type to a check ``f(node, graph)`` of what the IR itself needs (weights
and shapes as constants); ``check_supported`` adds the integer lowering's own check of the op
(``ir.lowerable``), so the IR accepts nothing that the lowering refuses. ``TRANSIENT`` are the ops a
file may contain only as part of a pattern that a pass folds or fuses away (BN, the Erf form of
GELU, F.normalize's ReduceL2/Clip/Expand/Div, constant subgraphs, Gemm).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.ir.graph import Graph, Node
from ddnd_deploy.ir.lowerable import OpView, check_op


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


SUPPORTED: dict[str, Callable[[Node, Graph], None]] = {
    "Conv": _check_conv,
    "MatMul": _check_matmul,
    "Gelu": _check_gelu,
    "Elu": _no_check,
    "Sigmoid": _no_check,
    "Add": _check_binary,
    "Mul": _check_binary,
    "Concat": _no_check,
    "Resize": _no_check,
    "Pad": _check_pad,
    "AveragePool": _no_check,
    "LayerNormalization": _check_layernorm,
    "L2Norm": _no_check,
    "Softmax": _no_check,
    "Transpose": _no_check,
    "Reshape": _check_reshape,
}

# Accepted on reading only inside patterns that the passes fold or fuse away.
TRANSIENT = {
    "BatchNormalization", "Gemm", "Erf", "Div", "Sub", "Sqrt", "Pow", "ReduceL2", "Clip", "Max",
    "Expand", "Constant", "ConstantOfShape", "Identity", "Dropout", "Shape", "Gather", "Cast",
    "Slice", "Unsqueeze", "Squeeze", "Range", "Equal", "Where", "Neg", "Sin", "Cos",
}

# Ops that the IR reports under their supported name (what a user reads in the error message).
SUPPORTED_NAMES = (
    "Conv (regular, depthwise, dilated, strided), MatMul/Gemm (+Add), BatchNormalization (folded), "
    "GELU (Gelu or its Erf form), Elu, Sigmoid, Add, Mul, Concat, Resize (bilinear x2, half_pixel), "
    "Pad (reflect; zero pads fold into the next Conv), AveragePool, LayerNormalization, "
    "L2 normalisation (ReduceL2 + Div), Softmax, Transpose, Reshape"
)


def check_readable(node: Node) -> None:
    """Refuse an op that no pass and no kernel knows, before any pass runs."""
    if node.op not in SUPPORTED and node.op not in TRANSIENT:
        raise DDNDError(
            f"node {node.name!r}: op {node.op} is not supported; supported ops: {SUPPORTED_NAMES}"
        )


def check_supported(node: Node, graph: Graph) -> None:
    """After the passes: every node must be a supported op that the IR and the integer lowering
    (``ir.lowerable``) both accept as it stands."""
    if node.op not in SUPPORTED:
        raise DDNDError(
            f"node {node.name!r}: op {node.op} is left over outside a supported pattern "
            f"(GELU, L2 normalisation, BN, constants), so it cannot be quantized; supported ops: {SUPPORTED_NAMES}"
        )
    SUPPORTED[node.op](node, graph)
    check_op(_view(node, graph))


def _shape(graph: Graph, name: str):
    if name in graph.tensors:
        return graph.tensors[name].shape
    return graph.params[name].shape if name in graph.params else None


def _view(node: Node, graph: Graph) -> OpView:
    return OpView(node.name, node.op, dict(node.attrs), tuple(node.inputs),
                  tuple(_shape(graph, i) if i else None for i in node.inputs),
                  tuple(_shape(graph, o) for o in node.outputs),
                  tuple(graph.params.get(i) if i else None for i in node.inputs))
