"""Quantization-aware fine-tuning: fake quantization of the ``sq8`` scheme on a PyTorch DepthNet.

``prepare_qat(model, targets)`` puts on ``model`` (``targets`` from quant/qat_targets.py):

- weights: every Conv2d and Linear weight is replaced, in the forward, by its per-output-channel
  symmetric int8 grid, ``round(w / s) * s`` with ``s = absmax / 127`` and q in [-127, 127], the
  scale recomputed from the current weights each step (it is what ``quantize`` will compute),
  with a straight-through gradient. Export folds BatchNorm and layer scale into the convs; both
  scale whole output channels, so the folded weights have exactly the same int8 codes as the
  unfolded ones: the fake-quantized weights are the oracle's dequantized weights. BatchNorm is
  frozen (running statistics, as export folds them).
- activations: the model is exported and quantized with the default calibration (``qdq_bytes``:
  mixed ranges, snapped scales, the int16 head) on ``calib_frames``; each quantized tensor of
  that QDQ file that is the output of a module call in PyTorch (found by value on a calibration
  frame: convs, BN, GELU, ELU, Linear, CDC blocks, LayerNorm, pooling, Sigmoid) is fake-quantized
  there at the file's scale and zero point (clipped straight-through gradient), and the input at
  1/255. Tensors made by functional code inside a forward (the decoder's concat and upsampling,
  XCA's normalisation, softmax and matmuls) are not; ``report`` counts both.

``plain_state_dict(model)`` is the checkpoint state: the float weights under their usual keys;
export + ``quantize`` round them exactly as the fake quantization did.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn.utils import parametrize


class _FakeQuantWeight(nn.Module):
    def __init__(self, axis: int = 0):
        super().__init__()
        self.axis = axis

    def forward(self, w):
        return fake_quant_weight(w)


def fake_quant_weight(w: torch.Tensor) -> torch.Tensor:
    """Per-output-channel (dim 0) symmetric int8 on [-127, 127], straight-through."""
    flat = w.detach().reshape(w.shape[0], -1)
    absmax = flat.abs().amax(dim=1)
    s = torch.where(absmax > 0, absmax / 127.0, torch.ones_like(absmax)).to(torch.float32)
    s = s.reshape([-1] + [1] * (w.dim() - 1))
    q = torch.clamp(torch.round(w.detach() / s), -127, 127) * s
    return w + (q - w).detach()


def fake_quant_act(x: torch.Tensor, scale: float, zero_point: int, qmin: int, qmax: int) -> torch.Tensor:
    """``scale * (clamp(round(x / scale) + zp, qmin, qmax) - zp)``; gradient 1 inside the range, 0 outside."""
    lo, hi = (qmin - zero_point) * scale, (qmax - zero_point) * scale
    xc = torch.clamp(x, lo, hi)
    q = (torch.clamp(torch.round(x.detach() / scale) + zero_point, qmin, qmax) - zero_point) * scale
    return xc + (q - xc).detach()


def prepare_qat(model: nn.Module, targets: tuple[dict, dict]) -> dict:
    """Fake-quantize ``model`` in place (see the module docstring); returns a report.

    ``targets`` = (params, match): {tensor: (scale, zero point, qmin, qmax)} of the default
    calibration's QDQ file and {(module name, call index): tensor}, which
    ``quant.qat_targets.activation_targets`` finds (the ONNX side: train knows no ONNX)."""
    params, match = targets
    was_training = model.training
    model.eval()
    graph_input = "image"
    by_module: dict[str, dict[int, tuple]] = {}
    for (mname, i), t in match.items():
        by_module.setdefault(mname, {})[i] = params[t]
    modules = dict(model.named_modules())
    counter = {"n": {}}

    def reset(m, args):
        counter["n"] = {}
        if graph_input in params:
            return (fake_quant_act(args[0], *params[graph_input]),) + tuple(args[1:])
        return None

    model.register_forward_pre_hook(reset)
    for mname, per_call in by_module.items():
        def hook(m, args, out, mname=mname, per_call=per_call):
            i = counter["n"].get(mname, 0)
            counter["n"][mname] = i + 1
            return fake_quant_act(out, *per_call[i]) if i in per_call else None
        modules[mname].register_forward_hook(hook)
    n_weights = 0
    for mod in modules.values():
        if isinstance(mod, (nn.Conv2d, nn.Linear)):
            parametrize.register_parametrization(mod, "weight", _FakeQuantWeight())
            n_weights += 1
        if isinstance(mod, nn.modules.batchnorm._BatchNorm):
            mod.train = lambda mode=True, mod=mod: nn.Module.train(mod, False)  # frozen, as export folds it
    model.train(was_training)
    return {"weights_fake_quantized": n_weights, "activations_fake_quantized": len(match) + (graph_input in params),
            "activations_in_qdq": len(params), "not_fake_quantized": sorted(set(params) - set(match.values()) - {graph_input})}


def plain_state_dict(model: nn.Module) -> dict:
    """The state dict without parametrization keys: ``X.parametrizations.weight.original`` -> ``X.weight``."""
    out = {}
    for k, v in model.state_dict().items():
        out[k.replace(".parametrizations.weight.original", ".weight")] = v
    return out
