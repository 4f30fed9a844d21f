"""Integer parameters of the fixed-point control (``ddnd_control.c``) from a ControlConfig.

The C code has no floats: every constant it needs (bearings, gains, the disparity tensor's
quantization mapped to 1/depth) is computed here once, as integers with a stated binary
point (Qn = value * 2^n), and written into ``ddnd_control_params.h`` by the emitter or passed
to the test driver on its command line.
"""

from __future__ import annotations

import math

import numpy as np

from ddnd_deploy.control.arbitration import ControlConfig
from ddnd_deploy.control.law import center_bins
from ddnd_deploy.control.obstacle_map import band_layout, bin_bearings
from ddnd_deploy.errors import DDNDError

MAX_BINS = 64  # DDND_CONTROL_MAX_BINS
DTYPE_CODES = {"int8": 0, "uint8": 1, "int16": 2}  # DDND_DISP_*

# The order of ddnd_control_params' scalar fields (the test driver reads them in this order).
SCALAR_FIELDS = (
    "height", "width", "window", "n_bins", "row0", "col0", "dtype", "zero_point",
    "disp_mult", "disp_shift", "min_disp_q24", "max_disp_q24", "c_avoid_q16", "lambda_q16",
    "phi_q16", "inv_two_sigma2_q16",
    # the options of ddnd_deploy.control.law (DDND_CONTROL_* bits; 0: the paper's law)
    "options", "center_lo", "center_hi", "stop_depth_q16", "slow_depth_q16", "tie_depth_q16",
    "tie_rate_q16", "tie_sharpness_q16", "alpha_q16", "release_depth_q16",
)
OPTION_BITS = {"speed_law": 1, "tie_break": 2, "lowpass": 4, "commit": 8}  # DDND_CONTROL_SPEED, _TIE, _LOWPASS, _COMMIT


def _q(value: float, bits: int) -> int:
    """round(value * 2^bits) as a checked int32."""
    q = int(round(value * (1 << bits)))
    if not -(1 << 31) <= q < (1 << 31):
        raise DDNDError(f"control constant {value} does not fit int32 in Q{bits}; use a smaller value")
    return q


def _mult_shift(real: float) -> tuple[int, int]:
    """real = m * 2^-shift with m in [2^30, 2^31) (real > 0)."""
    frac, exp = math.frexp(real)  # real = frac * 2^exp, frac in [0.5, 1)
    m = int(round(frac * (1 << 31)))
    if m == 1 << 31:
        m //= 2
        exp += 1
    return m, 31 - exp


def control_params(cfg: ControlConfig, height: int, width: int, disp_dtype: str,
                   disp_scale: float, disp_zero_point: int) -> dict:
    """The fields of ``ddnd_control_params`` for a disparity map of this size and quantization.

    Returns a dict with every name of SCALAR_FIELDS plus ``psi_q16`` (a list of n_bins ints).
    """
    if disp_dtype not in DTYPE_CODES:
        raise DDNDError(f"control needs an int8, uint8 or int16 disparity map, got {disp_dtype}")
    if not (disp_scale > 0 and math.isfinite(disp_scale)):
        raise DDNDError(f"disparity scale must be positive and finite, got {disp_scale}")
    row0, col0, n_bins = band_layout(height, width, cfg.window)
    if n_bins > MAX_BINS:
        raise DDNDError(f"obstacle map of {n_bins} bins exceeds the C limit {MAX_BINS}; use a larger window")
    if cfg.max_depth >= 32768.0:
        raise DDNDError(f"max_depth {cfg.max_depth} m does not fit the Q16 depth of the C control")
    min_disp, max_disp = 1.0 / cfg.max_depth, 1.0 / cfg.min_depth
    disp_mult, disp_shift = _mult_shift((max_disp - min_disp) * disp_scale)
    if not 25 <= disp_shift <= 62:
        raise DDNDError(f"disparity scale {disp_scale} is out of the C control's range")
    psi = bin_bearings(n_bins, width, cfg.hfov_rad, cfg.window)
    center_lo, center_hi = center_bins(n_bins, width, cfg)
    options = sum(bit for name, bit in OPTION_BITS.items() if getattr(cfg, name))
    return {
        "height": int(height), "width": int(width), "window": int(cfg.window),
        "n_bins": int(n_bins), "row0": int(row0), "col0": int(col0),
        "dtype": DTYPE_CODES[disp_dtype], "zero_point": int(disp_zero_point),
        "disp_mult": disp_mult, "disp_shift": disp_shift,
        "min_disp_q24": _q(min_disp, 24), "max_disp_q24": _q(max_disp, 24),
        "c_avoid_q16": _q(cfg.c_avoid, 16), "lambda_q16": _q(cfg.lambda_avoid, 16),
        "phi_q16": _q(cfg.phi, 16), "inv_two_sigma2_q16": _q(1.0 / (2.0 * cfg.sigma**2), 16),
        "options": options, "center_lo": center_lo, "center_hi": center_hi,
        "stop_depth_q16": _q(cfg.stop_depth, 16), "slow_depth_q16": _q(cfg.slow_depth, 16),
        "tie_depth_q16": _q(cfg.tie_depth, 16), "tie_rate_q16": _q(cfg.tie_rate, 16),
        "tie_sharpness_q16": _q(cfg.tie_sharpness, 16), "alpha_q16": _q(cfg.alpha, 16),
        "release_depth_q16": _q(cfg.release_depth, 16),
        "cruise_speed_q16": _q(cfg.cruise_speed, 16),   # not in the struct: DDND_CRUISE_SPEED_Q16
        "psi_q16": [_q(float(p), 16) for p in psi],
    }


def params_argv(params: dict) -> list[str]:
    """The scalar fields then the bearings, as command-line words for the C test driver."""
    return [str(params[k]) for k in SCALAR_FIELDS] + [str(v) for v in params["psi_q16"]]


def from_q16(values) -> np.ndarray:
    """Q16 integers to float64."""
    return np.asarray(values, dtype=np.float64) / 65536.0
