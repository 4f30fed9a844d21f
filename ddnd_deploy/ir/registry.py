"""The ONNX op registry: every ONNX op that ddnd-deploy reads, declared once.

An entry (``OnnxOp``) says what a float or QDQ model may hold of that op and what becomes of it:

- ``kind``: ``layer`` (a node of the float IR after the passes, lowered by its own handler),
  ``activation`` (a one-input elementwise op: a table of its input codes, or a clamp fused into
  the layer before it), ``movement`` (a view or data movement that keeps its input's scale),
  ``pattern`` (only inside a pattern that an IR pass folds or fuses away, or that the lowering
  tabulates: BatchNormalization, the Erf form of GELU, F.normalize's ReduceL2/Div, constants);
- ``attrs``: the attribute rules, each attribute with the values supported (checked on the float
  graph by ``quantize`` and on the QDQ graph by ``budget``, ``emit`` and ``verify``; a refusal names
  the node, the op, the attribute and what is supported);
- ``quant``: how its output is calibrated and quantized (``own``: its own range; ``input``: its
  input's scale and zero point; ``fused``: the range of the clamp that follows the layer, no
  QuantizeLinear between them; ``none``: nothing of its own);
- ``lowers_to``: the integer ops (``intops/ops/`` specs) it becomes, ``handler`` the lowering
  method (quant/lower_ops.py ``Builder``) of a region made of it alone.

The IR (``ir/ops.py``), the calibration (``quant/calibrate.py``) and the lowering
(``quant/lower_ops.py``) take their op sets from here; ``markdown_table`` renders the table that
the README carries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

KINDS = ("layer", "activation", "movement", "pattern")


@dataclass(frozen=True)
class Attr:
    """An attribute rule: ``ok(value)`` says whether the value is supported; ``supported`` says
    which values are, in words; ``default`` is ONNX's value when the attribute is absent."""

    name: str
    ok: Callable[[object], bool]
    supported: str
    default: object = None


@dataclass(frozen=True)
class OnnxOp:
    op: str
    kind: str
    summary: str
    quant: str = "own"
    lowers_to: tuple[str, ...] = ()
    handler: str = ""
    attrs: tuple[Attr, ...] = ()
    tabulated: bool = False     # with scalar constants, part of a table of one activation's codes
    fusable: bool = False       # a clamp (Relu, Clip) the layer before it may apply to its output
    patterns: tuple[str, ...] = field(default_factory=tuple)   # for kind pattern: where it may appear


def _eq(v) -> Callable[[object], bool]:
    return lambda x: x == v or (isinstance(x, bytes) and x.decode() == v)


def _ones(x) -> bool:
    return all(int(d) == 1 for d in x)


def _not_set(x) -> bool:
    return (x.decode() if isinstance(x, bytes) else x) == "NOTSET"


AUTO_PAD = Attr("auto_pad", _not_set, "NOTSET (explicit pads)", "NOTSET")
CEIL0 = Attr("ceil_mode", _eq(0), "0", 0)

REGISTRY: tuple[OnnxOp, ...] = (
    # ---- layers ---------------------------------------------------------------------------------
    OnnxOp("Conv", "layer", "2-D regular, depthwise, dilated, strided; zero pads fold into it",
           lowers_to=("conv2d", "dwconv2d", "pointwise"), handler="conv", attrs=(AUTO_PAD,)),
    OnnxOp("ConvTranspose", "layer", "2-D, any kernel, stride, pads and output_padding; group 1 or depthwise "
           "(group = channels); bias optional; group 1: one stride-1 Conv of its sub-pixel phases, interleaved; "
           "depthwise: a zero insertion, then a stride-1 Conv of the flipped kernel",
           lowers_to=("conv2d", "depth_to_space", "zero_insert", "dwconv2d", "pointwise"), handler="conv_transpose",
           attrs=(AUTO_PAD, Attr("dilations", _ones, "1 (no dilation)", (1, 1)),
                  Attr("output_shape", lambda x: False, "absent (explicit pads and output_padding)"))),
    OnnxOp("MatMul", "layer", "constant 2-D weight (+ bias Add), or two activations",
           lowers_to=("matmul",), handler="matmul"),
    OnnxOp("Gemm", "layer", "constant B, any output count; becomes MatMul with bias",
           lowers_to=("matmul",), handler="gemm",
           attrs=(Attr("transA", _eq(0), "0", 0), Attr("alpha", _eq(1.0), "1.0", 1.0),
                  Attr("beta", _eq(1.0), "1.0", 1.0))),
    OnnxOp("Add", "layer", "two activations (broadcast), or an activation and a constant",
           lowers_to=("add",), handler="binary", tabulated=True),
    OnnxOp("Mul", "layer", "two activations (broadcast), or an activation and a constant",
           lowers_to=("mul",), handler="binary", tabulated=True),
    OnnxOp("Concat", "layer", "any axis, inputs of any scale", lowers_to=("concat",), handler="concat"),
    OnnxOp("Resize", "layer", "bilinear by integer factors of H and W (ort rounding: powers of two), half_pixel; "
                              "nearest by integer factors, asymmetric, floor",
           quant="input", lowers_to=("upsample2x", "upsample_bilinear", "upsample_nearest"), handler="resize"),
    OnnxOp("Pad", "layer", "reflect padding of H and W (zero pads fold into the next Conv)", quant="input",
           lowers_to=("pad_reflect",), handler="pad"),
    OnnxOp("AveragePool", "layer", "2-D, counting the padding", lowers_to=("avgpool",), handler="avgpool",
           attrs=(AUTO_PAD, CEIL0)),
    OnnxOp("MaxPool", "layer", "2-D, any kernel, stride and padding", quant="input",
           lowers_to=("maxpool",), handler="maxpool",
           attrs=(AUTO_PAD, CEIL0, Attr("dilations", _ones, "1 (no dilation)", (1, 1)),
                  Attr("storage_order", _eq(0), "0 (row major)", 0))),
    OnnxOp("GlobalAveragePool", "layer", "the mean over H and W (an average pool of the whole map)",
           lowers_to=("avgpool",), handler="global_avgpool"),
    OnnxOp("LayerNormalization", "layer", "over the last axis, constant gamma and beta",
           lowers_to=("layernorm",), handler="layernorm"),
    OnnxOp("Softmax", "layer", "over the last axis", lowers_to=("softmax",), handler="softmax"),
    OnnxOp("L2Norm", "layer", "ReduceL2 + Clip/Max(eps) + Div over the last axis (F.normalize)",
           lowers_to=("l2norm",), handler="l2norm"),
    # ---- activations: a table of the input's codes, or a clamp fused into the layer before -----
    OnnxOp("Relu", "activation", "fused into the Conv/MatMul before it as a clamp, else a table",
           lowers_to=("lut",), handler="lut", tabulated=True, fusable=True),
    OnnxOp("Clip", "activation", "constant min/max (ReLU6); fused like Relu, else a table",
           lowers_to=("lut",), handler="lut", tabulated=True, fusable=True),
    OnnxOp("Sigmoid", "activation", "a table (steps of an int16 input)", lowers_to=("lut", "lut_steps", "lut_interp"),
           handler="lut", tabulated=True),
    OnnxOp("Gelu", "activation", "exact or tanh form (or its Erf pattern)", lowers_to=("lut",), handler="lut",
           tabulated=True, attrs=(Attr("approximate", lambda x: x in ("none", "tanh", b"none", b"tanh"),
                                       "none or tanh", "none"),)),
    OnnxOp("Elu", "activation", "a table", lowers_to=("lut",), handler="lut", tabulated=True),
    OnnxOp("Tanh", "activation", "a table", lowers_to=("lut",), handler="lut", tabulated=True),
    OnnxOp("LeakyRelu", "activation", "a table", lowers_to=("lut",), handler="lut", tabulated=True),
    OnnxOp("HardSigmoid", "activation", "a table", lowers_to=("lut",), handler="lut", tabulated=True),
    OnnxOp("HardSwish", "activation", "a table", lowers_to=("lut",), handler="lut", tabulated=True),
    OnnxOp("Softplus", "activation", "a table", lowers_to=("lut",), handler="lut", tabulated=True),
    # ---- movement: views and copies that keep the input's scale -------------------------------
    OnnxOp("Transpose", "movement", "any permutation", quant="input", lowers_to=("transpose",), handler="movement"),
    OnnxOp("Reshape", "movement", "constant shape; a view", quant="input", lowers_to=("reshape",), handler="movement"),
    OnnxOp("Flatten", "movement", "any axis; a view", quant="input", lowers_to=("reshape",), handler="movement"),
    OnnxOp("Squeeze", "movement", "constant axes; a view", quant="input", lowers_to=("reshape",), handler="movement"),
    OnnxOp("Unsqueeze", "movement", "constant axes; a view", quant="input", lowers_to=("reshape",),
           handler="movement"),
    OnnxOp("Gather", "movement", "constant indices (x[:, i] picks an output)", quant="input",
           lowers_to=("gather",), handler="movement"),
    OnnxOp("Slice", "movement", "one axis of N x C x H x W other than N, step 1, constant bounds; a copy",
           quant="input", lowers_to=("slice",), handler="movement"),
    OnnxOp("Split", "movement", "one axis of N x C x H x W other than N, constant sizes or equal parts; "
           "one slice per output", quant="input", lowers_to=("slice",), handler="movement"),
    # ---- only inside patterns -----------------------------------------------------------------
    OnnxOp("BatchNormalization", "pattern", "folded into the Conv before it, else a 1x1 depthwise conv", quant="none",
           patterns=("BN",)),
    OnnxOp("Erf", "pattern", "GELU's Erf form, or a table", quant="none", tabulated=True, patterns=("GELU",)),
    OnnxOp("Div", "pattern", "GELU's Erf form, L2 normalisation, or a table (scalar constant)", quant="none",
           tabulated=True, patterns=("GELU", "L2 normalisation")),
    OnnxOp("Sub", "pattern", "a table (scalar constant)", quant="none", tabulated=True, patterns=("table",)),
    OnnxOp("Sqrt", "pattern", "a table", quant="none", tabulated=True, patterns=("table",)),
    OnnxOp("Pow", "pattern", "a table (scalar exponent)", quant="none", tabulated=True, patterns=("table",)),
    OnnxOp("Exp", "pattern", "a table", quant="none", tabulated=True, patterns=("table",)),
    OnnxOp("Neg", "pattern", "a table", quant="none", tabulated=True, patterns=("table",)),
    OnnxOp("Identity", "pattern", "removed", quant="none", tabulated=True, patterns=("constants",)),
    OnnxOp("ReduceL2", "pattern", "L2 normalisation", quant="none", lowers_to=("l2norm",),
           patterns=("L2 normalisation",)),
    OnnxOp("ReduceMean", "pattern", "the mean over H and W (keepdims 0 or 1): a GlobalAveragePool", quant="none",
           lowers_to=("avgpool",), patterns=("global pool",)),
    OnnxOp("Max", "pattern", "L2 normalisation's eps", quant="none", patterns=("L2 normalisation",)),
    OnnxOp("Expand", "pattern", "L2 normalisation", quant="none", patterns=("L2 normalisation",)),
    OnnxOp("Dropout", "pattern", "removed (inference)", quant="none", patterns=("constants",)),
    *(OnnxOp(op, "pattern", "constant subgraphs (folded)", quant="none", patterns=("constants",))
      for op in ("Constant", "ConstantOfShape", "Shape", "Cast", "Range", "Equal", "Where",
                 "Sin", "Cos")),
)

OPS: dict[str, OnnxOp] = {e.op: e for e in REGISTRY}


def ops_of(*kinds: str) -> frozenset[str]:
    """The ONNX ops of the given kinds."""
    return frozenset(e.op for e in REGISTRY if e.kind in kinds)


# the IR's ops after the passes (what ``quantize`` quantizes), and everything a file may hold
IR_OPS = ops_of("layer", "activation", "movement")
READABLE = frozenset(OPS)
# ops whose output shares its input's scale and zero point (the QDQ writer, calibration)
SCALE_SHARING = frozenset(e.op for e in REGISTRY if e.quant == "input")
MOVEMENT = ops_of("movement")
TABULATED = frozenset(e.op for e in REGISTRY if e.tabulated)
FUSABLE = frozenset(e.op for e in REGISTRY if e.fusable)
L2NORM_PATTERN = frozenset(e.op for e in REGISTRY if "L2 normalisation" in e.patterns) | {"Clip"}
def _handlers() -> dict[str, str]:
    """ONNX op -> lowering method for a region of that op alone (layers only; activations are
    tabulated, movement peeled off)."""
    return {e.op: e.handler for e in REGISTRY if e.kind == "layer" and e.handler and e.op != "L2Norm"}


HANDLERS = _handlers()


def check_attrs(node_name: str, op: str, attrs: dict) -> str | None:
    """The one-line refusal of an attribute value that ``op`` does not support (None when all are)."""
    entry = OPS.get(op)
    if entry is None:
        return None
    for rule in entry.attrs:
        value = attrs.get(rule.name, rule.default)
        if isinstance(value, (list, tuple)):
            value = tuple(value)
        if value is not None and not rule.ok(value):
            shown = value.decode() if isinstance(value, bytes) else value
            return (f"node {node_name!r} ({op}): attribute {rule.name}={shown!r} is not supported; "
                    f"supported: {rule.name} {rule.supported}")
    return None


def supported_names() -> str:
    """The supported ops in one line (for refusals): layers, activations and movement."""
    return ", ".join(f"{e.op}" for e in REGISTRY if e.kind != "pattern") + \
        "; inside patterns only: " + ", ".join(sorted({p for e in REGISTRY for p in e.patterns} - {"constants", "table"}))


SUMMARY_KINDS = {"layer": "Layers", "activation": "Activations (fused into the layer before them as a clamp, or a table)",
                 "movement": "Movement and views", "pattern": "Inside patterns (folded or fused)"}


def markdown_summary() -> str:
    """The supported ops in brief (Markdown): one line per kind, in registry order."""
    lines = []
    for kind in KINDS:
        ops = ", ".join(e.op for e in REGISTRY if e.kind == kind)
        lines.append(f"- **{SUMMARY_KINDS[kind]}**: {ops}")
    return "\n".join(lines) + "\n"


def markdown_table() -> str:
    """The supported-ops table (Markdown), one row per ONNX op, in registry order."""
    rows = ["| ONNX op | kind | supported | attributes | quantized | integer op |",
            "|---|---|---|---|---|---|"]
    quant = {"own": "own range", "input": "input's scale", "none": "-", "fused": "the clamp's range"}
    for e in REGISTRY:
        attrs = "; ".join(f"{a.name}: {a.supported}" for a in e.attrs) or "-"
        q = "own range, or the layer's clamp" if e.fusable else quant[e.quant]
        rows.append(f"| {e.op} | {e.kind} | {e.summary} | {attrs} | {q} | {', '.join(e.lowers_to) or '-'} |")
    return "\n".join(rows) + "\n"


