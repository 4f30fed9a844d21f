"""Where the budget's layers come from: the integer graph of a QDQ ONNX, or a float ONNX's
shapes, or a re-export of the same model family at another input size."""

from __future__ import annotations

from pathlib import Path

import onnx

from ddnd_deploy.budget.from_onnx import layers_from_onnx
from ddnd_deploy.budget.layers import LayerGraph, layers_from_intgraph
from ddnd_deploy.errors import DDNDError


def is_qdq(model: onnx.ModelProto) -> bool:
    return any(n.op_type in ("QuantizeLinear", "DequantizeLinear") for n in model.graph.node)


def input_hw(model: onnx.ModelProto) -> tuple[int, int]:
    """(H, W) of the model's first input; a dynamic (named) or zero H or W is refused."""
    if not model.graph.input:
        raise DDNDError("the model has no input")
    vi = model.graph.input[0]
    dims = vi.type.tensor_type.shape.dim
    if len(dims) < 2 or any(not d.HasField("dim_value") or d.dim_value < 1 for d in dims):
        shown = "x".join(d.dim_param or str(d.dim_value) for d in dims) or "no shape"
        raise DDNDError(f"input {vi.name!r} has a dynamic or zero shape ({shown}): budget plans "
                        "static shapes; export with a fixed size (ddnd-deploy export --height/--width)")
    return int(dims[-2].dim_value), int(dims[-1].dim_value)


def reexport(cfg, height: int, width: int) -> onnx.ModelProto:
    """Float ONNX of ``cfg``'s family at another size (fresh weights: shapes and counts only)."""
    import torch

    from ddnd_deploy.export.onnx_export import onnx_bytes
    from ddnd_deploy.nn.depthnet import build_model

    cfg = cfg.with_size(height, width)
    cfg.check_input_size(height, width)
    torch.manual_seed(0)
    return onnx.load_from_string(onnx_bytes(build_model(cfg).eval(), cfg))


def load_layers(model_path: str | Path | None, height: int | None = None, width: int | None = None,
                preset: str | None = None, rounding: str | None = None) -> LayerGraph:
    """LayerGraph for the budget, with ``meta['source']`` saying how it was obtained.

    A QDQ ONNX at its own size -> ``lower_qdq`` (the integer graph the C will run). A float
    ONNX -> its shapes. ``--height/--width`` other than the model's -> the model's config (ONNX
    metadata ``ddnd.config``) re-exported at that size and planned from shapes: parameter
    bytes do not depend on the input size, activations and MACs are exact for the lowered
    kernel list. No model -> the preset (default ``ddnd``) exported at the size. ``rounding``
    (gap8 / ort; None: the model's ddnd.rounding metadata, else gap8) is the lowering's.
    """
    from ddnd_deploy.config import ModelConfig

    if model_path is None:
        from ddnd_deploy.nn.presets import get_preset

        cfg = get_preset(preset or "ddnd")
        h, w = height or cfg.height, width or cfg.width
        g = layers_from_onnx(reexport(cfg, h, w))
        g.meta.update(source=f"preset {cfg.preset} exported at {h}x{w}, planned from shapes", model=cfg.preset)
        return g
    path = Path(model_path)
    if not path.is_file():
        raise DDNDError(f"model {path} not found: give a .onnx (QDQ from 'ddnd-deploy quantize' or float from 'export')")
    try:
        model = onnx.load(str(path))
    except Exception as exc:  # noqa: BLE001
        raise DDNDError(f"cannot read {path} as ONNX: {exc}") from None
    h0, w0 = input_hw(model)
    h, w = height or h0, width or w0
    if (h, w) != (h0, w0):
        meta = {p.key: p.value for p in model.metadata_props}
        if "ddnd.config" in meta:
            import json

            cfg = ModelConfig.from_dict(json.loads(meta["ddnd.config"]))
        elif preset:
            from ddnd_deploy.nn.presets import get_preset

            cfg = get_preset(preset)
        else:
            raise DDNDError(f"{path} has no ddnd.config metadata to re-plan at {h}x{w}: pass --preset NAME")
        g = layers_from_onnx(reexport(cfg, h, w))
        g.meta.update(source=f"{path.name}'s config re-exported at {h}x{w}, planned from shapes", model=path.name)
        return g
    if is_qdq(model):
        from ddnd_deploy.quant.lower import lower_qdq

        # a lowering failure (an op or pattern the integer graph cannot express) is the answer:
        # the C could not be emitted, so no budget says the model fits
        ig = lower_qdq(model, rounding=rounding)
        ig.meta["model"] = path.name
        g = layers_from_intgraph(ig)
        g.meta.update(source="integer graph (lower_qdq)", model=path.name, input_hw=[h, w], intgraph=ig)
        return g
    g = layers_from_onnx(model)
    g.meta.update(source=f"{'QDQ' if is_qdq(model) else 'float'} ONNX shapes", model=path.name)
    return g
