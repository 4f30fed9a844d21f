"""What the integer lowering runs: for each ONNX op it lowers, the attributes and shapes it needs.

One check, applied wherever a model is loaded: ``ir.load_graph`` (the input of ``quantize``)
runs it on every node of the float graph after the passes, and ``quant.lower.lower_qdq`` (the
input of ``emit``, ``budget`` and ``verify``) on every float op of a QDQ model before lowering
anything. So a model that passes ``quantize`` is one the lowering can run, and a refusal names
the node, the op, what is wrong and what is supported, before any work is done.

The checks themselves belong to the integer ops' specs (``intops/ops/``, ``onnx_rules``: a Resize is
checked by upsample2x's spec, a Pad by pad_reflect's, ...); the lowering's handlers do not repeat
them. Only what the float or QDQ graph shows is checked here (ops, attributes, shapes, constant
operands); what depends on the scales (an Add whose scale ratio does not fit a multiplier, a
LayerNorm gamma too large for int32) can only be known by lowering, and the lowering says it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.registry import FORMS, SPECS
from ddnd_deploy.ir.registry import check_attrs


@dataclass(frozen=True)
class OpView:
    """A node as the checks see it: attributes decoded (strings as ``str``), its input names ("" for
    an omitted optional one), the shapes of its inputs and outputs (None where unknown) and the
    values of its constant inputs (else None); the rounding it is lowered with where that is known
    (what only one rounding refuses: a bilinear Resize's scale in the ort rounding)."""

    name: str
    op: str
    attrs: dict
    inputs: tuple
    in_shapes: tuple
    out_shapes: tuple
    consts: tuple
    rounding: str | None = None   # the graph's rounding where known ("gap8", "ort"; None: not yet chosen)

    def attr(self, key, default=None):
        value = self.attrs.get(key, default)
        return value.decode() if isinstance(value, bytes) else value


# ONNX op -> (check returning what is wrong or None, what the lowering supports of that op), from
# the integer op specs that own them (intops/ops/, ``OpSpec.onnx_rules``)
RULES: dict[str, tuple[Callable[[OpView], str | None], str]] = {
    onnx: rule for spec in SPECS.values() for onnx, rule in spec.onnx_rules.items()}
# rounding -> ONNX op -> the checks of one rounding's kernels (``OpSpec.rounding_rules``: what
# the ort form of bilinear Resize refuses), applied where the view's rounding is known
ROUNDING_RULES: dict[str, dict[str, Callable[[OpView], str | None]]] = {
    rounding: {onnx: rule for spec in specs.values() for onnx, rule in spec.rounding_rules.items()}
    for rounding, specs in FORMS.items()}


def check_op(v: OpView) -> None:
    """Raise the one-line DDNDError when the lowering cannot run ``v`` as it stands: an attribute
    value outside the registry's rules (``ir.registry``), or what the integer op's spec refuses."""
    problem = check_attrs(v.name, v.op, v.attrs)
    if problem:
        raise DDNDError(problem)
    rule = RULES.get(v.op)
    if rule is None:
        return
    problem = rule[0](v)
    if not problem and v.rounding is not None and v.op in ROUNDING_RULES[v.rounding]:
        problem = ROUNDING_RULES[v.rounding][v.op](v)
    if problem:
        raise DDNDError(f"node {v.name!r} ({v.op}): {problem}; the integer lowering supports: {rule[1]}")
