"""Checkpoints: one file with the model config, state_dict and training metadata.

Files are read with ``torch.load(..., weights_only=True)`` only, so a checkpoint
can carry tensors and plain containers but never code: a pickle that tries to
build any other object is refused before anything runs.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ddnd_deploy.config import ModelConfig
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.fileio import atomic_path
from ddnd_deploy.nn.depthnet import build_model
from ddnd_deploy.nn.official import load_official_folder
from ddnd_deploy.nn.presets import get_preset
from ddnd_deploy.nn.state import check_finite, load_state_strict, safe_torch_load

FORMAT = "ddnd-deploy/checkpoint-1"


def save_checkpoint(path, cfg: ModelConfig, state_dict: dict, meta: dict | None = None) -> None:
    """Write config + state_dict (+ metadata) atomically."""
    blob = {
        "format": FORMAT,
        "config": cfg.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in state_dict.items()},
        "meta": dict(meta or {}),
    }
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)


def load_checkpoint(path) -> tuple[ModelConfig, dict, dict]:
    """Read a ddnd-deploy checkpoint: (config, state_dict, meta)."""
    blob = safe_torch_load(path)
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise DDNDError(
            f"{path} is not a ddnd-deploy checkpoint (no '{FORMAT}' header); "
            "for official Lite-Mono weights pass the folder holding encoder.pth and depth.pth with --preset"
        )
    for key, kind in (("config", dict), ("state_dict", dict), ("meta", dict)):
        if key not in blob and key != "meta":
            raise DDNDError(f"{path} is a damaged ddnd-deploy checkpoint: it has no '{key}' entry")
        if key in blob and not isinstance(blob[key], kind):
            raise DDNDError(f"{path} is a damaged ddnd-deploy checkpoint: '{key}' is a "
                            f"{type(blob[key]).__name__}, not a table")
    cfg = ModelConfig.from_dict(blob["config"])
    state = blob["state_dict"]
    check_finite(state, path)
    return cfg, state, blob.get("meta", {})


def load_model(source, preset: str | None = None, height: int | None = None, width: int | None = None):
    """A model in eval mode from a checkpoint file, an official weights folder, or a preset alone.

    Returns (model, config). ``height``/``width`` override the input size (the weights
    do not depend on it).
    """
    if source is None:
        if preset is None:
            raise DDNDError("give a CHECKPOINT, an official weights folder, or --preset NAME")
        cfg = get_preset(preset, height=height, width=width)
        model = build_model(cfg)
    elif Path(source).is_dir():
        if preset is None:
            raise DDNDError(f"{source} is a folder: name the Lite-Mono variant of its weights with --preset")
        cfg = get_preset(preset, height=height, width=width)
        model = build_model(cfg)
        load_official_folder(model, source)
    else:
        cfg, state, _ = load_checkpoint(source)
        if preset is not None and preset != cfg.preset:
            raise DDNDError(f"{source} holds a '{cfg.preset}' model, not '{preset}'")
        cfg = cfg.with_size(height, width)
        model = build_model(cfg)
        load_state_strict(model, state, source)
    model.eval()
    return model, cfg
