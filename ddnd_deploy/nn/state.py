"""Reading and checking torch state: a safe ``torch.load``, finite weights, a strict state_dict
load that names every mismatch. Shared by ddnd-deploy checkpoints (``checkpoint``) and the
official Lite-Mono weights (``official``)."""

from __future__ import annotations

import pickle
import re
from pathlib import Path
from typing import Any

import torch

from ddnd_deploy.errors import DDNDError


def safe_torch_load(path) -> Any:
    """``torch.load`` with weights_only=True; any failure becomes one DDNDError line."""
    path = Path(path)
    if not path.is_file():
        raise DDNDError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        text = str(exc)
        blocked = re.search(r"(unsupported GLOBAL [^\n]*|Unsupported global[^\n]*)", text)
        if blocked:
            raise DDNDError(f"refused to load {path}: it holds more than tensors and plain data ({blocked.group(1)[:160]})") from None
        raise DDNDError(f"cannot read checkpoint {path}: not a torch checkpoint (corrupt or truncated)") from None
    except Exception as exc:  # corrupt zip, truncated file, not a torch file
        raise DDNDError(f"cannot read checkpoint {path}: {type(exc).__name__}: {str(exc)[:160]}") from None


def check_finite(state: dict, where) -> None:
    """Refuse NaN or infinite weights, naming the first bad tensor."""
    for name, t in state.items():
        if torch.is_tensor(t) and t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise DDNDError(f"{where}: weight '{name}' contains NaN or Inf values")


def load_state_strict(model: torch.nn.Module, state: dict, where) -> None:
    """Load a state_dict requiring every key and shape to match; report mismatches by name."""
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    wrong = [
        f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
        for k in own
        if k in state and tuple(state[k].shape) != tuple(own[k].shape)
    ]
    if missing or unexpected or wrong:
        parts = []
        if wrong:
            parts.append(f"{len(wrong)} shape mismatches (file vs model), first: {wrong[0]}")
        if missing:
            parts.append(f"{len(missing)} keys missing, first: {missing[0]}")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys, first: {unexpected[0]}")
        raise DDNDError(f"{where} does not match the model config: " + "; ".join(parts))
    model.load_state_dict(state, strict=True)
