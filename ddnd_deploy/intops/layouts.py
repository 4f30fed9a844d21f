"""The C kernels' data layouts and the fast-kernel predicate, shared by the op specs, the lowering's
table fusion (quant/fold_tables.py) and the emitter.

The fast kernels (ddnd_kernels_fast.h) take int8 inputs, int8/int16 outputs, weight rows
zero-padded to a multiple of KALIGN and interleaved in groups of 4 (ddnd_dot4x2), and the
input zero point folded into the bias (``bias - x_zp * sum(w)``, exact in int64, used only
where it fits int32). A concat input whose requantization maps every value of its type to
itself (checked on the oracle's own concat) is copied.
"""

from __future__ import annotations

import numpy as np

from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.intgraph import DTYPES, IntGraph, IntNode, dtype_range

FUSABLE = ("conv2d", "pointwise", "dwconv2d", "matmul")
MAX_K_PAD = 1 << 16     # the fast kernels' int32 dot products: k_pad 2^14 < 2^31
KALIGN = 16             # their weight rows are padded to a multiple of this (DDND_KALIGN, ddnd_dot.h)


def _fits_int32(v: np.ndarray) -> bool:
    return bool(v.min(initial=0) >= -(1 << 31) and v.max(initial=0) < (1 << 31))


def int8_fast_kernel(node: IntNode, graph: IntGraph) -> bool:
    """Whether the C takes the int8 fast kernel (ddnd_kernels_fast.h) for a conv2d, pointwise,
    dwconv2d or weight matmul: int8 input, int8/int16 output, the input zero point foldable
    into an int32 bias (bias - x_zp sum(w)), padded rows within MAX_K_PAD. emit/calls.py asks
    this, so the layers fuse_output_tables fuses are exactly those whose kernel can apply a table."""
    t, p = graph.tensors, node.params
    if node.op not in FUSABLE or (node.op == "matmul" and "weight" not in p):
        return False
    xi, yi = t[node.inputs[0]], t[node.outputs[0]]
    if xi.dtype != "int8" or node.attrs.get("mid_dtype", yi.dtype) not in ("int8", "int16"):
        return False
    w = np.asarray(p["weight"]).astype(np.int64)
    if node.op == "matmul":
        rows = w.T
    else:
        cout, cin_g = w.shape[:2]
        if node.op == "dwconv2d" and (cin_g != 1 or cout != xi.shape[1]):
            return False
        if node.op == "conv2d" and node.attrs.get("groups", 1) != 1:
            return False
        rows = w.reshape(cout, -1)
    bias = np.broadcast_to(np.asarray(p["bias"]).reshape(-1).astype(np.int64), (rows.shape[0],))
    k_pad = -(-rows.shape[1] // KALIGN) * KALIGN
    return _fits_int32(bias - int(xi.zero_point) * rows.sum(axis=1)) and (
        node.op == "dwconv2d" or k_pad <= MAX_K_PAD)


MAX_K_ACT = 1 << 15    # matmul_act: k * 255^2 < 2^31
FAST_OUT = {"int8": "y8", "int16": "y16"}


def padded_rows(rows: np.ndarray) -> tuple[np.ndarray, int]:
    """(n, k) int8 rows zero-padded to k_pad, a multiple of KALIGN, and k_pad."""
    n, k = rows.shape
    k_pad = -(-k // KALIGN) * KALIGN
    out = np.zeros((n, k_pad), dtype=np.int8)
    out[:, :k] = rows
    return out, k_pad


def interleave4(rows: np.ndarray) -> np.ndarray:
    """The fast kernels' weight layout (ddnd_dot4x2): each whole group of 4 rows of (n, k_pad)
    stored as 4 bytes of each row in turn, the n % 4 last rows plain. The same shape, and the
    first m rows of the result are the layout of the first m rows when m % 4 == 0 (a channel
    chunk of a multiple of 4 moves as a plain run of bytes)."""
    n, k = rows.shape
    g = n // 4 * 4
    out = rows.copy()
    out[:g] = rows[:g].reshape(n // 4, 4, k // 4, 4).transpose(0, 2, 1, 3).reshape(g, k)
    return out


CHANNEL_ALIGN = 4      # channel chunks of the fast kernels' layers: whole groups of 4 rows


def fold_bias(bias, rows: np.ndarray, x_zp: int) -> np.ndarray | None:
    """bias - x_zp * sum(row) per row (int64), or None when it does not fit int32."""
    folded = np.asarray(bias).reshape(-1).astype(np.int64) - int(x_zp) * rows.astype(np.int64).sum(axis=1)
    if folded.min(initial=0) < -(1 << 31) or folded.max(initial=0) >= (1 << 31):
        return None
    return folded.astype(np.int32)


def concat_copies(xs, multipliers, shifts, y) -> list[int]:
    """1 for each concat input that the oracle's concat maps to itself on every value of its
    type (same type, identity requantization), else 0: those inputs are copied."""
    qmin, qmax = dtype_range(y.dtype)
    flags = []
    for x, m, s in zip(xs, multipliers, shifts):
        if x.dtype != y.dtype:
            flags.append(0)
            continue
        lo, hi = dtype_range(x.dtype)
        domain = np.arange(lo, hi + 1, dtype=np.int64).astype(DTYPES[x.dtype])
        got = K.concat([domain], [x.zero_point], np.array([m]), np.array([s]), y.zero_point, 0,
                       qmin, qmax)
        flags.append(int(np.array_equal(np.asarray(got, np.int64), domain.astype(np.int64))))
    return flags


