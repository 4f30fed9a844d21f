"""Per-layer parameters, MACs and activation sizes of a DepthNet, measured with forward hooks."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from ddnd_deploy.config import ModelConfig
from ddnd_deploy.nn.blocks import XCA, LayerNorm


@dataclass
class LayerProfile:
    name: str
    type: str
    output_shape: list[int]
    params: int
    macs: int
    activation_elems: int

    def to_dict(self):
        return asdict(self)


def _macs(module: nn.Module, inp: torch.Tensor, out: torch.Tensor) -> int:
    if isinstance(module, nn.Conv2d):
        k = module.kernel_size[0] * module.kernel_size[1] * module.in_channels // module.groups
        return int(out.numel() * k)
    if isinstance(module, nn.Linear):
        return int(out.numel() * module.in_features)
    if isinstance(module, XCA):
        b, n, c = inp.shape
        # q @ k^T and attn @ v: heads * (c/heads)^2 * n each; the projections are Linear children.
        return int(2 * b * n * c * c // module.num_heads)
    return 0


LEAVES = (nn.Conv2d, nn.Linear, nn.BatchNorm2d, nn.AvgPool2d, nn.GELU, nn.ELU, nn.Sigmoid, nn.LayerNorm)


def profile_model(model: nn.Module, cfg: ModelConfig) -> list[LayerProfile]:
    """Run one zero frame through ``model`` at ``cfg``'s size and record each compute layer."""
    rows: list[LayerProfile] = []
    hooks = []

    def hook(name):
        def fn(module, args, out):
            x = args[0] if args else None
            own = sum(p.numel() for p in module.parameters(recurse=False))
            if isinstance(module, XCA):
                own = int(module.temperature.numel())
            rows.append(
                LayerProfile(
                    name=name,
                    type=type(module).__name__,
                    output_shape=list(out.shape),
                    params=int(own),
                    macs=_macs(module, x, out),
                    activation_elems=int(out.numel()),
                )
            )

        return fn

    for name, module in model.named_modules():
        if isinstance(module, LEAVES + (XCA, LayerNorm)):
            hooks.append(module.register_forward_hook(hook(name)))
    try:
        with torch.no_grad():
            model.eval()(torch.zeros(1, cfg.in_chans, cfg.height, cfg.width))
    finally:
        for h in hooks:
            h.remove()
    return rows


def model_summary(model: nn.Module, cfg: ModelConfig) -> dict:
    """The dict behind ``ddnd-deploy info --json``."""
    layers = profile_model(model, cfg)
    enc = sum(p.numel() for p in model.encoder.parameters())
    dec = sum(p.numel() for p in model.decoder.parameters())
    unused = sum(
        p.numel() for n, p in model.named_parameters() if n.endswith((".norm.weight", ".norm.bias")) and "stages" in n
    )
    return {
        "preset": cfg.preset,
        "input": [1, cfg.in_chans, cfg.height, cfg.width],
        "config": cfg.to_dict(),
        "params": {"encoder": int(enc), "decoder": int(dec), "total": int(enc + dec)},
        "float32_bytes": int(4 * (enc + dec)),
        "macs": int(sum(r.macs for r in layers)),
        "peak_activation_elems": int(max(r.activation_elems for r in layers)),
        "notes": _notes(model, unused),
        "layers": [r.to_dict() for r in layers],
    }


def _notes(model, unused: int) -> list[str]:
    notes = []
    cdc_norms = [n for n, _ in model.named_modules() if n.endswith(".norm") and "stages" in n]
    if unused and cdc_norms:
        notes.append(
            "CDC blocks carry a LayerNorm that the official forward pass never uses; "
            "its parameters count (as in the official figures) but export drops them"
        )
    return notes
