"""The input normalisation ``quantize --input-scale/--input-mean/--input-std`` gives a model
exported without its own: the model's float input is ``(pixel * scale - mean[c]) / std[c]``.

The QDQ file keeps the convention of every ddnd-deploy model, a float input of ``pixel / 255``,
and starts with the normalisation as nodes of its own (``normalised_model``: Mul by
``255 * scale``, Sub ``mean``, Div ``std``, per channel, float32) before the float model's first
layer. The QDQ file therefore runs in ONNX Runtime as it is; the lowering folds the nodes into
the input's first integer node (a 256-entry table for one channel, a per-channel 1x1 layer for
more), computed from the QDQ file's own nodes, so the camera-code path includes the
normalisation exactly; and the values are recorded as metadata (``META``), from which
``verify`` (and a re-quantization at another input size, ``quant.api.qdq_like``) rebuilds the
same float reference: the float model behind the same nodes.

This module is light (no onnx at import), so that the CLI can check the values first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

from ddnd_deploy.errors import DDNDError

# QDQ metadata_props keys (quantize writes them only when an option is given)
META = {"scale": "ddnd.quant.input_scale", "mean": "ddnd.quant.input_mean", "std": "ddnd.quant.input_std"}
DEFAULT_SCALE = 1.0 / 255.0


@dataclass(frozen=True)
class InputNorm:
    """(pixel * scale - mean[c]) / std[c]; mean and std hold one value (every channel) or one a channel."""

    scale: float = DEFAULT_SCALE
    mean: tuple[float, ...] = (0.0,)
    std: tuple[float, ...] = (1.0,)

    def for_channels(self, channels: int) -> "InputNorm":
        """These values for a model of ``channels`` inputs (one value spread to every channel);
        one line unless each list has 1 or ``channels`` values."""
        out = {}
        for name in ("mean", "std"):
            v = getattr(self, name)
            if len(v) not in (1, channels):
                raise DDNDError(f"--input-{name} has {len(v)} values but the model has {channels} input "
                                f"channel{'s' if channels > 1 else ''}: give 1 or {channels}")
            out[name] = v * channels if len(v) == 1 else v
        return InputNorm(self.scale, out["mean"], out["std"])

    def meta(self) -> dict[str, str]:
        """The metadata_props entries (repr of each float: read back exactly)."""
        return {META["scale"]: repr(float(self.scale)), META["mean"]: ",".join(repr(float(m)) for m in self.mean),
                META["std"]: ",".join(repr(float(s)) for s in self.std)}

    def describe(self) -> str:
        def vals(v):
            return ", ".join(f"{x:g}" for x in v)
        return f"(pixel * {self.scale:g} - [{vals(self.mean)}]) / [{vals(self.std)}]"


def _number(text, option: str) -> float:
    s = str(text).strip()
    try:
        x = float(Fraction(s)) if "/" in s else float(s)
    except (ValueError, ZeroDivisionError):
        raise DDNDError(f"{option} {text!r} is not a number (e.g. 0.45, or 1/255)") from None
    if not math.isfinite(x):
        raise DDNDError(f"{option} {text!r} is not a finite number")
    return x


def parse_values(text, option: str) -> tuple[float, ...]:
    """``"0.485,0.456,0.406"`` (or a tuple of numbers) -> floats; one line on a bad value."""
    parts = [p for p in (str(text).split(",") if isinstance(text, str) else list(text))]
    if not parts or any(str(p).strip() == "" for p in parts):
        raise DDNDError(f"{option} {text!r}: give one number, or one per channel separated by commas")
    return tuple(_number(p, option) for p in parts)


def parse_norm(scale=None, mean=None, std=None) -> InputNorm | None:
    """The normalisation the options give (None when none is given); one line, exit 2, on a bad
    value: a scale that is not a positive finite number, a std that is not positive."""
    if scale is None and mean is None and std is None:
        return None
    s = DEFAULT_SCALE if scale is None else _number(scale, "--input-scale")
    if not s > 0:
        raise DDNDError(f"--input-scale {s:g} must be > 0 (the pixel's multiplier, e.g. 1/255)")
    m = (0.0,) if mean is None else parse_values(mean, "--input-mean")
    d = (1.0,) if std is None else parse_values(std, "--input-std")
    bad = [x for x in d if not x > 0]
    if bad:
        raise DDNDError(f"--input-std {bad[0]:g} must be > 0 (a standard deviation divides the input)")
    return InputNorm(s, m, d)


def norm_from_meta(meta: dict[str, str], source: str = "the QDQ model") -> InputNorm | None:
    """The normalisation a QDQ file records (None when it records none); one line when the
    entries are damaged."""
    if not any(k in meta for k in META.values()):
        return None
    try:
        norm = parse_norm(meta[META["scale"]], meta[META["mean"]], meta[META["std"]])
    except (KeyError, DDNDError) as exc:
        raise DDNDError(f"{source}: its input normalisation metadata ({', '.join(META.values())}) is damaged "
                        f"({exc}); quantize the float model again") from None
    return norm


def normalised_model(model, norm: InputNorm):
    """A copy of the float ``model`` (ModelProto) whose input (still pixel / 255) passes through
    Mul(255 * scale), Sub(mean), Div(std) before the model's own first layer; the input keeps its
    name, shape and type."""
    import numpy as np
    import onnx
    from onnx import helper, numpy_helper

    m = onnx.ModelProto()
    m.CopyFrom(model)
    g = m.graph
    inits = {i.name for i in g.initializer}
    inputs = [i for i in g.input if i.name not in inits]
    if len(inputs) != 1:
        raise DDNDError(f"--input-scale/--input-mean/--input-std need a model with one image input; it has "
                        f"{len(inputs)}")
    x = inputs[0]
    dims = [d.dim_value if d.HasField("dim_value") else 0 for d in x.type.tensor_type.shape.dim]
    if len(dims) != 4 or dims[1] < 1:
        raise DDNDError(f"image input {x.name!r} must have static shape 1xCxHxW for --input-mean/--input-std, "
                        f"got {dims}")
    norm = norm.for_channels(dims[1])
    used = {n for node in g.node for n in (*node.input, *node.output)} | inits | {i.name for i in g.input}

    def fresh(base: str) -> str:
        name, k = base, 1
        while name in used:
            name, k = f"{base}_{k}", k + 1
        used.add(name)
        return name

    names = {k: fresh(f"{x.name}_norm_{k}") for k in ("scale", "mean", "std", "scaled", "centred", "out")}
    for node in g.node:
        for i, name in enumerate(node.input):
            if name == x.name:
                node.input[i] = names["out"]
    for o in g.output:
        if o.name == x.name:
            raise DDNDError(f"image input {x.name!r} is also a graph output; the normalisation cannot go in front")
    c = dims[1]
    g.initializer.extend([
        numpy_helper.from_array(np.array(255.0 * norm.scale, np.float32), names["scale"]),
        numpy_helper.from_array(np.array(norm.mean, np.float32).reshape(1, c, 1, 1), names["mean"]),
        numpy_helper.from_array(np.array(norm.std, np.float32).reshape(1, c, 1, 1), names["std"])])
    nodes = [helper.make_node("Mul", [x.name, names["scale"]], [names["scaled"]], name=names["scaled"]),
             helper.make_node("Sub", [names["scaled"], names["mean"]], [names["centred"]], name=names["centred"]),
             helper.make_node("Div", [names["centred"], names["std"]], [names["out"]], name=names["out"])]
    old = list(g.node)
    del g.node[:]
    g.node.extend(nodes + old)
    return m
