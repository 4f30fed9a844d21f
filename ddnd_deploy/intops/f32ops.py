"""float32 arithmetic as ONNX Runtime's CPU kernels do it, for the ops the lowering emulates in float.

numpy's float32 add, subtract, multiply, divide and sqrt are IEEE (correctly rounded, half to
even), so they are the C's ``float`` operations; what numpy does not have is a fused multiply-add,
and its reductions sum pairwise. ``fma32`` is a correctly rounded float32 fma (one rounding of
a b + c): the product of two float32 is exact in float64, the float64 sum s and its exact error
e (TwoSum) give s rounded to odd (its last bit forced to 1 when e != 0), and float64 rounded to
odd then rounded to float32 is the correctly rounded result (53 >= 24 + 2 bits). The C does the
same (ddnd_kernels_f32.c ``fma_f32``), so neither depends on an fmaf of the platform's libm.

Parameters that are float32 in ORT travel in the integer graph as their bit patterns (int32):
``f32_bits`` / ``bits_f32``.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32
F64 = np.float64


def f32_bits(values) -> np.ndarray:
    """int32 bit patterns of float32(values)."""
    return np.ascontiguousarray(np.asarray(values, dtype=F32)).view(np.int32).copy()


def bits_f32(bits) -> np.ndarray:
    """float32 values of int32 bit patterns."""
    return np.ascontiguousarray(np.asarray(bits, dtype=np.int64).astype(np.int32)).view(F32)


def fma32(a, b, c) -> np.ndarray:
    """float32(a b + c) with one rounding (half to even), a, b, c float32 arrays (broadcast)."""
    a, b, c = (np.asarray(v, dtype=F32).astype(F64) for v in (a, b, c))
    p = a * b                                  # exact: 24 + 24 bits
    s = p + c
    bb = s - p
    e = (p - (s - bb)) + (c - bb)              # TwoSum: s + e == p + c exactly
    si = s.view(np.int64)
    odd = np.where((e != 0) & ((si & 1) == 0), si + np.where((e > 0) == (s > 0), 1, -1), si)
    return odd.view(F64).astype(F32)


def quantize_f32(y, y_scale, y_zp: int, qmin: int, qmax: int) -> np.ndarray:
    """ORT's float32 QuantizeLinear: rint(y / s) (half to even) + zp, saturated (int64)."""
    q = np.rint(np.asarray(y, F32) / F32(y_scale)).astype(F64)
    return np.clip(q + y_zp, qmin, qmax).astype(np.int64)


def dequantize_f32(q, x_scale, x_zp: int) -> np.ndarray:
    """ORT's float32 DequantizeLinear: float32(q - zp) * s."""
    return (np.asarray(q, np.int64) - x_zp).astype(F32) * F32(x_scale)
