"""``QuantizeSettings``: every choice ``quantize`` makes, as one frozen, validated value.

The CLI (cli/quantize.py) builds one from its options, the pipeline one from its defaults and
variants; ``quant.api.quantize_model`` and ``qdq_bytes`` take it whole. Its checks (in
``__post_init__``) are the only ones: a bad value is one DDNDError line naming the option.

The defaults are ``quantize``'s, each measured (the numbers are in quant/api.py beside the
constants): mixed ranges (minmax on the outputs and Sigmoid inputs, percentile 99.99
elsewhere), int8 scales snapped to 1/n, the input's normalisation on its exact grid, the head
Sigmoid's input at int16, GELU/ELU inputs on 1024-code windows, AdaRound (300 steps a layer,
seed 0), the gap8 rounding. ``NEAREST`` is the same with nearest weight rounding: the library's
quick building block (seconds instead of minutes), which ``qdq_bytes`` uses unless told.

This module is light (no torch, onnx or onnxruntime), so that the CLI can build and check the
settings before any work starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.fixedpoint import DEFAULT_ROUNDING, ROUNDINGS
from ddnd_deploy.quant.input_norm import InputNorm, parse_norm, parse_values
from ddnd_deploy.quant.observers import METHODS

# what runs each --auto-int16 trial, and the bytes it spends (quant/mixed.py)
MEASURES = {
    "fakequant": "ONNX Runtime running the QDQ file with Q/DQ in float32 (fake quantization)",
    "oracle": "the numpy integer oracle on the lowered graph",
}
PRICINGS = {
    "plan": "parameter bytes + activation arena bytes of the GAP8 plan",
    "tensors": "parameter bytes + the bytes of every activation tensor",
}
# option -> (lowest, highest) of the numeric settings (None: unbounded)
BOUNDS = {
    "percentile": (50.0, 100.0),
    "act_window": (0, 4096),
    "adaround_iters": (1, 100000),
    "seed": (0, 2**31 - 1),
    "auto_int16": (0, None),
    "auto_frames": (1, None),
    "limit": (1, None),
}
CHOICES = {"method": METHODS, "rounding": ROUNDINGS, "auto_measure": tuple(MEASURES), "auto_pricing": tuple(PRICINGS)}


# the settings whose CLI option is not their name with dashes
OPTIONS = {"auto_frames": "--auto-int16-frames", "auto_measure": "--auto-int16-measure",
           "auto_pricing": "--auto-int16-price"}


def option(name: str) -> str:
    """The CLI option of a setting: ``act_window`` -> ``--act-window``."""
    return OPTIONS.get(name, "--" + name.replace("_", "-"))


@dataclass(frozen=True)
class QuantizeSettings:
    """How ``quantize`` calibrates and writes the QDQ file (each field is the CLI option of the
    same name; ``cli/quantize.py``'s help says what each does)."""

    method: str = "mixed"            # how each activation's range is chosen (quant/observers.py)
    percentile: float = 99.99        # for the percentile and mixed methods
    symmetric: bool = False          # symmetric int8 activations (zero point 0)
    snap: bool = True                # int8 scales widened to 1/n (ELU's -1 exact)
    exact_input: bool = True         # the input's normalisation on the input's exact grid
    int16_head: bool = True          # the head Sigmoid's input (disp_0's) at int16
    act_window: int = 1024           # GELU/ELU inputs at int16 on N codes, fused as table windows; 0: int8
    int16: tuple[str, ...] = ()      # further tensors kept at int16
    rounding: str = DEFAULT_ROUNDING  # stored as ddnd.rounding: how the model is lowered
    adaround: bool = True            # learn each weight's rounding (AdaRound); False: nearest
    adaround_iters: int = 300        # AdaRound steps per layer
    seed: int = 0                    # AdaRound's batches
    auto_int16: int | None = None    # a byte budget for more int16 activations (quant/mixed.py); None: off
    auto_frames: int = 8             # calibration frames each --auto-int16 trial runs on
    auto_measure: str = "fakequant"  # what runs each trial (MEASURES)
    auto_pricing: str = "plan"       # what the budget counts (PRICINGS)
    limit: int | None = None         # at most this many calibration frames
    # the model's float input is (pixel * input_scale - input_mean[c]) / input_std[c] (quant/input_norm.py);
    # None, None, None: the model takes pixel / 255 as it is
    input_scale: float | None = None
    input_mean: tuple[float, ...] | None = None
    input_std: tuple[float, ...] | None = None

    def __post_init__(self):
        norm = parse_norm(self.input_scale, self.input_mean, self.input_std)   # one line on a bad value
        if norm is not None:
            object.__setattr__(self, "input_scale", None if self.input_scale is None else norm.scale)
            for name in ("input_mean", "input_std"):
                if getattr(self, name) is not None:
                    object.__setattr__(self, name, parse_values(getattr(self, name), option(name)))
        if isinstance(self.int16, str) or not all(isinstance(t, str) and t for t in self.int16):
            raise DDNDError(f"--int16 takes tensor names, not {self.int16!r}")
        object.__setattr__(self, "int16", tuple(self.int16))
        for name, allowed in CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise DDNDError(f"{option(name)} {value!r} is not one of {', '.join(allowed)}")
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type == "bool" and not isinstance(value, bool):
                raise DDNDError(f"{option(f.name)} must be true or false, not {value!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise DDNDError(f"--seed {self.seed!r} is not an integer")
        for name, (lo, hi) in BOUNDS.items():
            value = getattr(self, name)
            if value is None and name in ("auto_int16", "limit"):
                continue
            kind = float if isinstance(lo, float) else int
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    (kind is int and not float(value).is_integer()) or not math.isfinite(value):
                raise DDNDError(f"{option(name)} {value!r} is not a finite {'number' if kind is float else 'integer'}")
            if hi is None and value < lo:
                raise DDNDError(f"{option(name)} {value:g} must be >= {lo:g}")
            if hi is not None and not lo <= value <= hi:
                raise DDNDError(f"{option(name)} {value:g} is outside {lo:g}..{hi:g}")
            object.__setattr__(self, name, kind(value))

    @property
    def input_norm(self) -> InputNorm | None:
        """The input normalisation these settings put in front of the model (None: none)."""
        return parse_norm(self.input_scale, self.input_mean, self.input_std)

    @property
    def uses_percentile(self) -> bool:
        return self.method in ("percentile", "mixed")

    def but(self, **changes) -> "QuantizeSettings":
        """These settings with ``changes`` (checked again)."""
        return replace(self, **changes)


DEFAULT = QuantizeSettings()
NEAREST = QuantizeSettings(adaround=False)
