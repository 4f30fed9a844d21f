"""What the integer lowering runs: for each ONNX op it lowers, the attributes and shapes it needs.

One check, applied wherever a model is loaded: ``ir.load_graph`` (the input of ``quantize``)
runs it on every node of the float graph after the passes, and ``quant.lower.lower_qdq`` (the
input of ``emit``, ``budget`` and ``verify``) on every float op of a QDQ model before lowering
anything. So a model that passes ``quantize`` is one the lowering can run, and a refusal names
the node, the op, what is wrong and what is supported, before any work is done.

Only what the float or QDQ graph shows is checked here (ops, attributes, shapes, constant
operands); what depends on the scales (an Add whose scale ratio does not fit a multiplier, a
LayerNorm gamma too large for int32) can only be known by lowering, and the lowering says it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ddnd_deploy.errors import DDNDError


@dataclass(frozen=True)
class OpView:
    """A node as the checks see it: attributes decoded (strings as ``str``), its input names ("" for
    an omitted optional one), the shapes of its inputs and outputs (None where unknown) and the
    values of its constant inputs (else None)."""

    name: str
    op: str
    attrs: dict
    inputs: tuple
    in_shapes: tuple
    out_shapes: tuple
    consts: tuple

    def attr(self, key, default=None):
        value = self.attrs.get(key, default)
        return value.decode() if isinstance(value, bytes) else value


def _resize(v: OpView) -> str | None:
    mode = v.attr("mode", "nearest")
    ctm = v.attr("coordinate_transformation_mode", "half_pixel")
    if mode != "linear":
        return f"mode {mode!r} is not supported"
    if ctm not in ("half_pixel", "pytorch_half_pixel"):
        return f"coordinate_transformation_mode {ctm!r} is not supported (align_corners=False gives half_pixel)"
    x, y = v.in_shapes[0], v.out_shapes[0]
    if x is not None and y is not None and (len(x) != 4 or tuple(y) != (*x[:2], 2 * x[2], 2 * x[3])):
        return f"resizes {tuple(x)} to {tuple(y)}, not x2 in H and W"
    return None


def _pad(v: OpView) -> str | None:
    mode = v.attr("mode", "constant")
    if mode != "reflect":
        return f"mode {mode!r} is left as its own op (a zero pad folds into the Conv after it only)"
    pads = v.consts[1] if len(v.consts) > 1 else None
    if pads is None:
        return "the pads must be a constant"
    if len(v.inputs) > 3 and v.inputs[3]:
        return "the axes input of Pad is not supported"
    pads = [int(p) for p in np.asarray(pads).reshape(-1)]
    r = len(pads) // 2
    if r != 4 or any(pads[i] or pads[r + i] for i in (0, 1)) or min(pads) < 0:
        return f"pads {pads} are not a padding of H and W of an N x C x H x W tensor"
    return None


def _avgpool(v: OpView) -> str | None:
    if len(v.attr("kernel_shape", ())) != 2:
        return "only 2-D average pooling is supported"
    if v.attr("auto_pad", "NOTSET") != "NOTSET" or v.attr("ceil_mode", 0):
        return "auto_pad and ceil_mode=1 are not supported"
    if any(v.attr("pads", ())) and not v.attr("count_include_pad", 0):
        return "a padded pool must count the padding (count_include_pad=1)"
    return None


def _last_axis(key: str, default):
    def check(v: OpView) -> str | None:
        x = v.in_shapes[0]
        axes = v.attr(key, default)
        if axes is None and len(v.consts) > 1:           # ReduceL2's axes as an input (opset 18)
            axes = None if v.consts[1] is None else [int(a) for a in np.asarray(v.consts[1]).reshape(-1)]
        axes = [axes] if isinstance(axes, (int, np.integer)) else axes
        if x is None or axes is None or [int(a) % len(x) for a in axes] != [len(x) - 1]:
            return f"{key}={axes} is not the last axis"
        return None
    return check


def _conv(v: OpView) -> str | None:
    if v.attr("auto_pad", "NOTSET") != "NOTSET":
        return "auto_pad is not supported; export with explicit pads"
    return None


def _gemm(v: OpView) -> str | None:
    if v.attr("transA", 0) or v.attr("alpha", 1.0) != 1.0 or v.attr("beta", 1.0) != 1.0:
        return "only transA=0, alpha=1, beta=1 is supported"
    return None


def _gather(v: OpView) -> str | None:
    return "the indices must be a constant" if len(v.consts) < 2 or v.consts[1] is None else None


# op -> (check returning what is wrong or None, what the lowering supports of that op)
RULES: dict[str, tuple[Callable[[OpView], str | None], str]] = {
    "Resize": (_resize, "Resize runs as bilinear x2 (mode linear, half_pixel coordinates) of N x C x H x W"),
    "Pad": (_pad, "Pad runs as reflect padding of H and W"),
    "AveragePool": (_avgpool, "AveragePool runs 2-D, ceil_mode=0, counting the padding"),
    "LayerNormalization": (_last_axis("axis", -1), "LayerNormalization runs over the last axis"),
    "Softmax": (_last_axis("axis", -1), "Softmax runs over the last axis"),
    "L2Norm": (_last_axis("axis", -1), "L2 normalisation runs over the last axis"),
    "ReduceL2": (_last_axis("axes", None), "L2 normalisation (ReduceL2) runs over the last axis"),
    "Conv": (_conv, "Conv runs with explicit pads"),
    "Gemm": (_gemm, "Gemm runs as a matmul with bias"),
    "Gather": (_gather, "Gather runs with constant indices"),
}


def check_op(v: OpView) -> None:
    """Raise the one-line DDNDError when the lowering cannot run ``v`` as it stands."""
    rule = RULES.get(v.op)
    if rule is None:
        return
    problem = rule[0](v)
    if problem:
        raise DDNDError(f"node {v.name!r} ({v.op}): {problem}; the integer lowering supports: {rule[1]}")
