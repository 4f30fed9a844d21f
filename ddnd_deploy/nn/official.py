"""Official Lite-Mono weights: a monodepth2-style ``encoder.pth`` + ``depth.pth`` pair.

``encoder.pth`` is the encoder's state_dict plus the entries ``height``, ``width``
and ``use_stereo``; ``depth.pth`` is the depth decoder's state_dict. Our modules use
the official attribute names, so keys map one to one under the prefixes
``encoder.`` and ``decoder.``.
"""

from __future__ import annotations

from pathlib import Path

import torch

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.nn.state import check_finite, load_state_strict, safe_torch_load

EXTRA_ENCODER_KEYS = ("height", "width", "use_stereo")


def read_official_folder(folder) -> dict:
    """The combined state_dict of an official folder, keyed as DepthNet's state_dict."""
    folder = Path(folder)
    enc_path, dec_path = folder / "encoder.pth", folder / "depth.pth"
    for p in (enc_path, dec_path):
        if not p.is_file():
            raise DDNDError(f"official weights folder {folder} lacks {p.name} (need encoder.pth and depth.pth)")
    enc = safe_torch_load(enc_path)
    dec = safe_torch_load(dec_path)
    for p, d in ((enc_path, enc), (dec_path, dec)):
        if not isinstance(d, dict):
            raise DDNDError(f"{p} is not a state_dict")
    state = {}
    for k, v in enc.items():
        if k in EXTRA_ENCODER_KEYS:
            continue
        if not torch.is_tensor(v):
            raise DDNDError(f"{enc_path}: entry '{k}' is not a tensor")
        state[f"encoder.{k}"] = v
    for k, v in dec.items():
        if not torch.is_tensor(v):
            raise DDNDError(f"{dec_path}: entry '{k}' is not a tensor")
        state[f"decoder.{k}"] = v
    check_finite(state, folder)
    return state


def load_official_folder(model: torch.nn.Module, folder) -> None:
    """Load an official pair into ``model``, every key and shape matched, or raise naming the mismatch."""
    state = read_official_folder(folder)
    # Grayscale models adapted from RGB weights are not silently accepted: shapes must match.
    load_state_strict(model, state, folder)


def split_official(model: torch.nn.Module, height: int, width: int) -> tuple[dict, dict]:
    """DepthNet state -> (encoder.pth dict, depth.pth dict) in the official layout."""
    sd = model.state_dict()
    enc = {k[len("encoder."):]: v for k, v in sd.items() if k.startswith("encoder.")}
    dec = {k[len("decoder."):]: v for k, v in sd.items() if k.startswith("decoder.")}
    enc.update({"height": height, "width": width, "use_stereo": False})
    return enc, dec
