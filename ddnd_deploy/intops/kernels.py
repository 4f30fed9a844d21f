"""The numpy integer kernels of the sq8 scheme: one pure function per IntGraph op.

The C kernels mirror these one to one (same name with a ``ddnd_`` prefix, same argument
order, same arithmetic and rounding). Tensors are integer numpy arrays (NCHW, batch 1;
``(..., N, C)`` inside attention); all arithmetic is int64 and every result is saturated to
``[qmin, qmax]`` of the output dtype. Zero points are ints; ``multiplier``/``shift`` are the
int32 pairs of ``fixedpoint.quantize_multiplier`` (one per output channel or one per tensor)
applied by ``fixedpoint.requantize`` with a single rounding.

Rounding modes (``IntGraph.rounding``): kernels that end in one requantization take
``rounding`` ("gap8": 32-bit, round half up, the default; "ort": ONNX Runtime's float32
rounding); in C the network's DDND_ROUNDING_ORT macro makes that choice (ddnd_arith.h). Ops whose
ORT form emulates float32 arithmetic (add, upsample2x, and the per-element steps of softmax, L2
norm and LayerNorm) have a separate ``*_gap8`` kernel with its own parameters: exact integer
sums and one 32-bit requantization per element, no 64-bit work per element. The one kernel
with floats is ``layernorm_f32``, the ort form of DQ -> LayerNormalization -> Q: ORT's float32
arithmetic in its order (f32ops.py), bit-exact with ORT; its C runs in soft float on the GAP8.

The numpy bodies vectorise, but each docstring states the C loop nest it stands for.
Overflow arguments assume int8/uint8 activations (|x - zp| <= 255 < 2^8) and int8 weights
(|w| <= 127 < 2^7); with int16 activations the bounds grow by 2^8 and are noted.
"""

from __future__ import annotations

import numpy as np

from ddnd_deploy.intops.f32ops import bits_f32, dequantize_f32, fma32, quantize_f32
from ddnd_deploy.intops.fixedpoint import (DEFAULT_ROUNDING, compose_multiplier, f32_div_rint,
                                          isqrt, multiply_gap8, reciprocal, requantize,
                                          requantize_gap8, round_shift, round_shift_even,
                                          round_sig24)

I64 = np.int64
F32 = np.float32


def _windows(d, kh, kw, stride, dilation, ho, wo):
    """Yield (ky, kx, patch) with patch[c, oy, ox] = d[c, oy*sh + ky*dh, ox*sw + kx*dw]."""
    sh, sw = stride
    dh, dw = dilation
    for ky in range(kh):
        for kx in range(kw):
            y0, x0 = ky * dh, kx * dw
            yield ky, kx, d[:, y0:y0 + sh * (ho - 1) + 1:sh, x0:x0 + sw * (wo - 1) + 1:sw]


EXACT_F64 = 2 ** 53      # integers up to this are exact in float64, and so is every sum of them below it


def exact_matmul(a, b):
    """a @ b of int64 arrays, exactly: in float64 (BLAS) where K max|a| max|b| < 2^53 bounds every
    partial sum (each an integer, held exactly, in any order of addition), else in int64."""
    bound = a.shape[-1] * int(np.max(np.abs(a), initial=0)) * int(np.max(np.abs(b), initial=0))
    if bound < EXACT_F64:
        return (a.astype(np.float64) @ b.astype(np.float64)).astype(I64)
    return a @ b


def _conv_sums(d, wg, kh, kw, stride, dilation, ho, wo):
    """sum over ci, ky, kx of wg[g, co, ci, ky, kx] d[g, ci, iy, ix] for every (g, co, oy, ox), exactly.

    d (groups, cin_g, H, W) and wg (groups, cout_g, cin_g, kh, kw) are int64. Where every partial
    sum is bounded below 2^53 (K max|d| max|w|, K = cin_g kh kw), one float64 matrix product per
    group computes it (BLAS): each product and each partial sum is an integer below 2^53, so
    float64 holds it exactly and the order of the additions cannot matter. A depthwise layer
    (one input and one output channel a group) sums its taps over all channels at once.
    Otherwise int64 tap by tap.
    """
    groups, cout_g, cin_g = wg.shape[:3]
    if groups > 1 and cin_g == 1 and cout_g == 1:
        acc = np.zeros((groups, ho, wo), dtype=I64)
        for ky, kx, patch in _windows(d[:, 0], kh, kw, stride, dilation, ho, wo):
            acc += wg[:, 0, 0, ky, kx][:, None, None] * patch
        return acc[:, None]
    k = cin_g * kh * kw
    bound = k * int(np.max(np.abs(d), initial=0)) * int(np.max(np.abs(wg), initial=0))
    acc = np.zeros((groups, cout_g, ho, wo), dtype=I64)
    for g in range(groups):
        if bound < EXACT_F64:
            cols = np.empty((cin_g, kh, kw, ho, wo), dtype=np.float64)
            for ky, kx, patch in _windows(d[g], kh, kw, stride, dilation, ho, wo):
                cols[:, ky, kx] = patch
            prod = wg[g].reshape(cout_g, k).astype(np.float64) @ cols.reshape(k, ho * wo)
            acc[g] = prod.astype(I64).reshape(cout_g, ho, wo)
        else:
            for ky, kx, patch in _windows(d[g], kh, kw, stride, dilation, ho, wo):
                acc[g] += np.tensordot(wg[g, :, :, ky, kx], patch, axes=([1], [0]))
    return acc


def conv2d(x, x_zp, weight, bias, multiplier, shift, y_zp, stride, dilation, pads, groups,
           qmin, qmax, rounding=DEFAULT_ROUNDING):
    """Grouped 2-D convolution, int8 weights (Cout, Cin/g, kh, kw), int32 bias, per-Cout requant.

    pads = (top, left, bottom, right); padded taps hold the input zero point, i.e. they add 0.
    C loop nest: for co; for oy; for ox: acc = bias[co]; for ci in co's group; for ky; for kx:
    iy = oy*sh - pt + ky*dh, ix = ox*sw - pl + kx*dw; if inside: acc += (x - x_zp) * w;
    y = requantize(acc, multiplier[co], shift[co]) + y_zp, saturated.
    Overflow: each product |(x - x_zp) * w| <= 255 * 127 < 2^15; with K = Cin/g*kh*kw terms
    |acc| <= K * 2^15 + |bias| < 2^31 for K <= 2^15 and |bias| < 2^30 (our largest K is 720).
    """
    _, cin, h, w = x.shape
    cout, cin_g, kh, kw = weight.shape
    pt, pl, pb, pr = pads
    ho = (h + pt + pb - dilation[0] * (kh - 1) - 1) // stride[0] + 1
    wo = (w + pl + pr - dilation[1] * (kw - 1) - 1) // stride[1] + 1
    d = np.pad(x[0].astype(I64) - x_zp, ((0, 0), (pt, pb), (pl, pr)))  # pad value 0 == x_zp
    cout_g = cout // groups
    d = d.reshape(groups, cin_g, d.shape[1], d.shape[2])
    wg = weight.astype(I64).reshape(groups, cout_g, cin_g, kh, kw)
    acc = _conv_sums(d, wg, kh, kw, stride, dilation, ho, wo).reshape(cout, ho, wo) + bias.astype(I64)[:, None, None]
    m = np.asarray(multiplier, dtype=I64).reshape(-1, 1, 1)
    s = np.asarray(shift, dtype=I64).reshape(-1, 1, 1)
    return requantize(acc, m, s, y_zp, qmin, qmax, rounding)[None]


def dwconv2d(x, x_zp, weight, bias, multiplier, shift, y_zp, stride, dilation, pads, qmin, qmax,
             rounding=DEFAULT_ROUNDING):
    """Depthwise convolution (weight (C, 1, kh, kw)): conv2d with groups = C.

    C loop nest: for c; for oy; for ox: acc = bias[c]; for ky; for kx: acc += (x - zp) * w.
    Overflow: |acc| <= kh*kw * 2^15 + |bias| (2^18.2 for 3x3).
    """
    return conv2d(x, x_zp, weight, bias, multiplier, shift, y_zp, stride, dilation, pads,
                  weight.shape[0], qmin, qmax, rounding)


def pointwise(x, x_zp, weight, bias, multiplier, shift, y_zp, qmin, qmax, rounding=DEFAULT_ROUNDING):
    """1x1 convolution, stride 1, no padding (weight (Cout, Cin, 1, 1)).

    C loop nest: for co; for p in H*W: acc = bias[co]; for ci: acc += (x[ci,p] - zp) * w[co,ci].
    Overflow: |acc| <= Cin * 2^15 + |bias|.
    """
    _, cin, h, w = x.shape
    d = x[0].reshape(cin, h * w).astype(I64) - x_zp
    acc = exact_matmul(weight[:, :, 0, 0].astype(I64), d) + bias.astype(I64)[:, None]
    m = np.asarray(multiplier, dtype=I64).reshape(-1, 1)
    s = np.asarray(shift, dtype=I64).reshape(-1, 1)
    return requantize(acc, m, s, y_zp, qmin, qmax, rounding).reshape(1, -1, h, w)


def matmul(a, a_zp, weight, bias, multiplier, shift, y_zp, qmin, qmax, rounding=DEFAULT_ROUNDING):
    """Activation (..., K) times int8 weight (K, N) plus int32 bias (N), per-N requant.

    C loop nest: for row; for n: acc = bias[n]; for k: acc += (a[row,k] - a_zp) * w[k,n].
    Overflow: |acc| <= K * 2^15 + |bias| < 2^31 for K <= 2^15.
    """
    acc = exact_matmul(a.astype(I64) - a_zp, weight.astype(I64)) + bias.astype(I64)
    return requantize(acc, np.asarray(multiplier, I64), np.asarray(shift, I64), y_zp, qmin, qmax,
                      rounding)


def matmul_act(a, a_zp, b, b_zp, multiplier, shift, y_zp, qmin, qmax, rounding=DEFAULT_ROUNDING):
    """Activation x activation (attention): (..., M, K) @ (..., K, N), one multiplier.

    C loop nest: for batch; for i; for j: acc = 0; for k: acc += (a - a_zp) * (b - b_zp).
    Overflow: each product <= 255 * 255 < 2^16, |acc| <= K * 2^16 < 2^31 for K <= 2^15.
    """
    acc = exact_matmul(a.astype(I64) - a_zp, b.astype(I64) - b_zp)
    return requantize(acc, multiplier, shift, y_zp, qmin, qmax, rounding)


def lut(x, table, in_min):
    """Table lookup y = table[x - in_min] (256 entries for 8-bit input, 65536 for int16)."""
    return np.asarray(table)[x.astype(I64) - in_min].astype(I64)


def lut_steps(x, thresholds, y0):
    """A non-decreasing 16-bit-input table as its steps: y = y0 + #{k : thresholds[k] <= x}.

    Equal to the 65536-entry ``lut`` it replaces when every output step is a threshold (repeated
    where the table jumps by more than one): at most 255 int16 values instead of 64 KiB.
    C loop: for i: binary search of x[i] in the sorted thresholds (8 comparisons).
    """
    return I64(y0) + np.searchsorted(np.asarray(thresholds, dtype=I64), np.asarray(x, dtype=I64),
                                     side="right").astype(I64)


def table_steps(table, in_min: int):
    """(thresholds, y0) of ``lut_steps`` for a non-decreasing table, or None if it is not."""
    t = np.asarray(table, dtype=I64)
    if t.size < 2 or np.any(np.diff(t) < 0):
        return None
    y0 = int(t[0])
    jumps = np.nonzero(np.diff(t))[0] + 1          # indices where the value rises
    thresholds = np.repeat(jumps + in_min, np.diff(t)[jumps - 1])
    return thresholds.astype(I64), y0


def lut_interp(x, knots, in_min, span, shift, qmin, qmax):
    """A table of 16-bit inputs as linear interpolation between knots 2^shift codes apart.

    u = clip(x - in_min, 0, span); i = u >> shift, f = u & (2^shift - 1);
    y = clip(knots[i] + (((knots[i + 1] - knots[i]) f + 2^(shift - 1)) >> shift), qmin, qmax)
    with an arithmetic (floor) shift; knots has ceil(span / 2^shift) + 2 entries (int32; the
    last repeats the one before, so the top code reads no further). shift 0 is a plain table.
    ``table_interp`` makes them and bounds the error against the table they replace.
    C loop: for i: one clip, two loads, one multiply-add, one shift and one clip (no branch).
    Overflow: |knots[i + 1] - knots[i]| < 2^16 (table_interp checks) and f < 2^15.
    """
    k = np.asarray(knots, dtype=I64)
    u = np.clip(np.asarray(x, dtype=I64) - int(in_min), 0, int(span))
    i = u >> int(shift)
    f = u & ((1 << int(shift)) - 1)
    half = (1 << int(shift)) >> 1
    return np.clip(k[i] + (((k[i + 1] - k[i]) * f + half) >> int(shift)), int(qmin), int(qmax))


def _line(t, p, q, at):
    """The value at code ``at`` of the line through table[p] and table[q] (rounded)."""
    return int(t[p] + np.round((t[q] - t[p]) * (at - p) / (q - p))) if q != p else int(t[p])


def table_interp(table, in_min: int, qmin: int, qmax: int, max_knots: int = 1026, tol: int = 1):
    """(knots, attrs) of ``lut_interp`` for a table of 16-bit inputs, or None.

    The table is constant below its first change (code lo) and from its last (code hi) on, so
    only [lo, hi] needs knots, at lo + j 2^shift. A knot inside takes the table's value there; a
    knot at an end that the table reaches with a jump (where it saturates at qmin or qmax) is
    put on the line of the knots next to it instead, and the output clip makes the saturation;
    the last knot, past hi, continues the line of the last segment. The largest shift whose
    interpolation stays within ``tol`` of the table on every one of its codes, with at most
    ``max_knots`` knots, is chosen; None when even shift 0 (the table itself) needs more.
    """
    t = np.asarray(table, dtype=I64)
    change = np.nonzero(np.diff(t))[0]
    lo, hi = (int(change[0]), int(change[-1]) + 1) if change.size else (0, 0)
    span = hi - lo
    codes = np.arange(t.size, dtype=I64) + int(in_min)
    for shift in range(15, -1, -1):
        step = 1 << shift
        n = -(-span // step)                               # segments: ceil(span / 2^shift)
        if n + 2 > max_knots:
            continue
        pos = lo + np.arange(n + 1, dtype=I64) * step
        for ends in ("table", "line"):
            knots = t[np.minimum(pos, hi)]
            a, b = (lo, hi) if ends == "table" else (min(lo + 1, hi), max(hi - 1, lo))
            if n and ends == "line":
                knots[0] = _line(t, a, min(a + step, b), lo)
            if n and (ends == "line" or pos[-1] > hi):
                knots[-1] = _line(t, max(int(pos[-2]), a), b, int(pos[-1]))
            knots = np.append(knots, knots[-1])
            if int(np.max(np.abs(np.diff(knots)))) >= 1 << 16:
                continue
            attrs = {"in_min": lo + int(in_min), "span": span, "shift": shift, "qmin": int(qmin),
                     "qmax": int(qmax)}
            y = lut_interp(codes, knots, **attrs)
            if int(np.max(np.abs(y - t))) <= tol:
                return knots, attrs
    return None


def add(a, b, a_mant, b_mant, a_shift, b_shift, fixed, right, qmin, qmax, b_scalar=False):
    """y = rint(fma(a, r_a, fma(b, r_b, F))), saturated: ONNX Runtime's x86 (AVX2) QLinearAdd.

    ORT computes the ratios r_a = s_a / s_y, r_b = s_b / s_y and the fixed part
    F = z_y - (r_a z_a + r_b z_b) in float32, then per element two fused multiply-adds on the
    raw operands and a round-half-even conversion; when b is one value per innermost span
    (``b_scalar``, b broadcast along the last axis) it adds float32(b r_b) to F first instead.
    With r_a = a_mant 2^(a_shift - right), r_b = b_mant 2^(b_shift - right) and
    F = fixed 2^-right every value is an integer multiple of 2^-right and each float32 rounding
    is ``round_sig24``: u = round_sig24((b b_mant << b_shift) + fixed), v = round_sig24((a a_mant
    << a_shift) + u), y = round_shift_even(v, right). b broadcasts. C loop: for i: u, v, y[i].
    Overflow: |a|, |b| <= 2^16 (int16), mantissas < 2^24, shifts <= 22: terms < 2^62;
    |fixed| < 2^62 by construction in the lowering.
    """
    tb = (np.asarray(b).astype(I64) * I64(b_mant)) << I64(b_shift)
    u = round_sig24(I64(fixed) + round_sig24(tb)) if b_scalar else round_sig24(tb + I64(fixed))
    ta = (np.asarray(a).astype(I64) * I64(a_mant)) << I64(a_shift)
    y = round_shift_even(round_sig24(ta + u), right)
    return np.clip(y, qmin, qmax)



def add_gap8(a, a_zp, b, b_zp, a_mult, b_mult, shift, y_zp, qmin, qmax):
    """y = s_a (a - a_zp) / s_y + s_b (b - b_zp) / s_y + y_zp, saturated: the gap8 add.

    Two multipliers on one shift n (``fixedpoint.quantize_multiplier_shared``): a_mult =
    round(2^n s_a / s_y), b_mult = round(2^n s_b / s_y); acc = a_mult (a - a_zp) + b_mult (b - b_zp)
    is exact, and y = (acc + 2^(n-1)) >> n + y_zp = floor(acc / 2^n + 1/2) + y_zp: one rounding
    of the stored rationals, half up. b broadcasts. C loop: for i: acc, y[i] (32-bit products).
    Overflow: the lowering picks n (<= 30) so that a_mult D_a + b_mult D_b + 2^(n-1) <= 2^31 - 1,
    D = the largest |x - zp| the operand's type (or the constant's values) allows: int32.
    """
    acc = (I64(a_mult) * (np.asarray(a).astype(I64) - a_zp)
           + I64(b_mult) * (np.asarray(b).astype(I64) - b_zp))
    y = ((acc + (I64(1) << I64(shift - 1))) >> I64(shift)) + y_zp
    return np.clip(y, qmin, qmax)


def add_table_gap8(a, b, a_mult, table, b_min, shift, qmin, qmax):
    """y = clamp((a_mult a + table[b - b_min]) >> shift, qmin, qmax): the tabulated gap8 add.

    For two 8-bit operands the lowering (``lower_other.add_table_fit``) tabulates ORT's float32
    QLinearAdd: one int32 per code of b (its share r_b b, the fixed part and both zero points, on
    the grid 2^-shift) and one int32 slope for the raw a, fitted so that the result equals ORT's
    on every pair of codes (the node's ``ort_mismatch`` attribute counts the pairs where no line
    could: 0 for the shipped model). Cheaper than the float emulation and than two multipliers:
    one multiply, one table read, an add and a shift per element. b broadcasts.
    Overflow: the fit keeps |a_mult a| + |table| <= 2^31 - 1 (int32).
    """
    t = np.asarray(table, dtype=I64)[np.asarray(b).astype(I64) - b_min]
    y = (I64(a_mult) * np.asarray(a).astype(I64) + t) >> I64(shift)
    return np.clip(y, qmin, qmax)

def mul(a, a_zp, b, b_zp, multiplier, shift, y_zp, qmin, qmax, rounding=DEFAULT_ROUNDING):
    """y = s_a s_b (a - a_zp)(b - b_zp) / s_y + y_zp; b broadcasts (a per-channel constant too).

    C loop: for i: acc = (a[i] - a_zp) * (b[i] - b_zp); y[i] = requantize(acc).
    Overflow: |acc| <= 255 * 255 < 2^16 (int16 x int8: < 2^24).
    """
    acc = (a.astype(I64) - a_zp) * (b.astype(I64) - b_zp)
    return requantize(acc, multiplier, shift, y_zp, qmin, qmax, rounding)


def requant(x, x_zp, multiplier, shift, y_zp, qmin, qmax, rounding=DEFAULT_ROUNDING):
    """Change scale/zero point/dtype: y = requantize(x - x_zp) + y_zp. |acc| <= 2^16."""
    return requantize(x.astype(I64) - x_zp, multiplier, shift, y_zp, qmin, qmax, rounding)


def concat(xs, x_zps, multipliers, shifts, y_zp, axis, qmin, qmax, rounding=DEFAULT_ROUNDING):
    """Concatenate along ``axis``, requantizing every input i to the output scale first.

    C loop: for each input i: for each element: y = requantize(x - x_zps[i], m[i], s[i]) + y_zp.
    An input already at the output scale has m = 2^30, shift = 1 (exactly 1.0).
    """
    parts = [requant(x, zp, m, s, y_zp, qmin, qmax, rounding)
             for x, zp, m, s in zip(xs, x_zps, multipliers, shifts)]
    return np.concatenate(parts, axis=axis)


def bilinear_taps(n, s):
    """Per output index o of s n: (i1, i2, w1, w2), ORT's half-pixel taps, weights in 1/(2s).

    in = (o + 1/2) / s - 1/2 = (2o + 1 - s) / (2s), clamped to [0, n - 1]: c = 2o + 1 - s
    clamped to [0, 2s (n - 1)]; i1 = floor(c / 2s), i2 = min(i1 + 1, n - 1); w1 = 2s - frac,
    w2 = frac (frac = c - 2s i1), except w1 = w2 = s (1/2 and 1/2) when i1 == i2, as ORT does.
    """
    c = np.minimum(np.maximum(2 * np.arange(s * n) + 1 - s, 0), 2 * s * (n - 1))
    i1 = c // (2 * s)
    i2 = np.minimum(i1 + 1, n - 1)
    frac = c - 2 * s * i1
    same = i1 == i2
    return i1, i2, np.where(same, s, 2 * s - frac), np.where(same, s, frac)


def _bilinear_taps(n):
    """Per output index o of 2n: (i1, i2, w1, w2), ORT's half-pixel taps and weights in 1/4.

    in = (o + 0.5) / 2 - 0.5 = (2o - 1) / 4, clamped to [0, n - 1]; i1 = floor(in),
    i2 = min(i1 + 1, n - 1); w1 = 1 - frac, w2 = frac, except w1 = w2 = 1/2 when i1 == i2.
    """
    return bilinear_taps(n, 2)


def upsample2x(x, x_zp, in_mant, out_mant, exp, y_zp, qmin, qmax, table=None, in_min=0):
    """Bilinear x2 upsampling, half-pixel, as ONNX Runtime's float32 DQ -> Resize -> Q, exactly.

    ORT dequantizes (float32(d s_x), d = x - x_zp), interpolates in float32 as
    w11 X11 + w21 X21 + w12 X12 + w22 X22 (left to right, each product and sum rounded to
    float32) and quantizes rint(float32(v / s_y)). With s_x = in_mant 2^ex, every value is an
    integer multiple of 2^(ex - 4) (weights are k/16): A = round_sig24(d in_mant) is the
    dequantized tap, P = round_sig24(k A) a weighted tap (k = 16 w in {0..16}), the sums are
    rounded by round_sig24 in the same order, and f32_div_rint(v, out_mant, exp) with
    exp = ex - 4 - ey (s_y = out_mant 2^ey) is the quantized value. Integer-only, bit-exact.
    C loop nest: for plane; for oy; for ox: four taps, four round_sig24, one f32_div_rint.
    Overflow: |d in_mant| < 2^16 2^24 = 2^40; |k A| <= 16 2^40 = 2^44; sums < 2^46.

    ``table`` (int64, indexed by x - in_min; C: ddnd_upsample2x_table) gives A directly: the
    float32 values, on the grid 2^ex, of elementwise ops that ORT runs before the Resize with no
    Q between them (ELU in ORT's quantize_static files); the lowering keeps |A| < 2^40.
    """
    return upsample_bilinear(x, x_zp, in_mant, out_mant, exp, (2, 2), y_zp, qmin, qmax, table, in_min)


def upsample2x_gap8(x, x_zp, multiplier, shift, y_zp, qmin, qmax, table=None, in_min=0):
    """Bilinear x2 upsampling, half-pixel, as one exact integer sum and one gap8 requantization.

    The taps and weights are ORT's (``_bilinear_taps``; weights k/16, k = 16 wy wx in 0..16,
    the four summing to 16): acc = sum_k k d_k exactly (9 d11 + 3 d21 + 3 d12 + d22 inside the
    image), d = x - x_zp, and y = requantize_gap8(acc, M) + y_zp with M = s_x / (16 s_y).
    ``table`` (int32, indexed by x - in_min; C: ddnd_upsample2x_table_gap8) gives d directly:
    the values, on a scale s_t with zero point 0, of elementwise ops that ORT runs in float32
    before the Resize (then M = s_t / (16 s_y)); the lowering keeps |table| <= 2^26.
    C loop nest: for plane; for oy; for ox: four loads, a weighted sum, one requantization.
    Overflow: |acc| <= 16 max|d| <= 16 * 2^16 (int16 input) or 16 * 2^26 = 2^30 (table): int32.
    """
    return upsample_bilinear_gap8(x, x_zp, multiplier, shift, (2, 2), y_zp, qmin, qmax, table, in_min)


def upsample_bilinear(x, x_zp, in_mant, out_mant, exp, scale, y_zp, qmin, qmax, table=None, in_min=0):
    """Bilinear upsampling by integer factors scale = (sh, sw), both powers of two, half-pixel, as
    ONNX Runtime's float32 DQ -> Resize -> Q, exactly (``upsample2x`` at any power-of-two scale).

    ORT's coordinates (o + 0.5) / s - 0.5 and weights |in - i| are exact in float32 when s is a
    power of two: per axis k / (2s) (``bilinear_taps``), their product k / (4 sh sw) with
    k = ky kx in 0 .. 4 sh sw. So every value is an integer multiple of 2^ex / (4 sh sw): A =
    round_sig24(d in_mant) (or ``table``) is the dequantized tap, P = round_sig24(k A) a weighted
    tap, the sums are rounded by round_sig24 in ORT's order (w11 X11 + w21 X21 + w12 X12 +
    w22 X22) and f32_div_rint(v, out_mant, exp), exp = ex - log2(4 sh sw) - ey, the quantized
    value. Integer-only, bit-exact. Other scales' weights (1/3, ...) are not dyadic: the lowering
    refuses them in this rounding.
    C loop nest: for plane; for oy; for ox: four taps, four round_sig24, one f32_div_rint.
    Overflow: |d in_mant| < 2^16 2^24 = 2^40 (the table's |A| < 2^40 too); |k A| <= 4 sh sw 2^40,
    sums < 4 sh sw 2^42: int64 while sh sw <= 2^17 (the lowering checks).
    """
    sh, sw = scale
    h, w = x.shape[-2:]
    y1, y2, wy1, wy2 = bilinear_taps(h, sh)
    x1, x2, wx1, wx2 = bilinear_taps(w, sw)
    if table is None:
        a = round_sig24((x.astype(I64) - x_zp) * I64(in_mant))
    else:
        a = np.asarray(table, dtype=I64)[x.astype(I64) - in_min]

    def tap(rows, cols, wy, wx):
        k = (wy[:, None] * wx[None, :]).astype(I64)
        return round_sig24(k * a[..., rows, :][..., :, cols])

    v = round_sig24(tap(y1, x1, wy1, wx1) + tap(y1, x2, wy1, wx2))
    v = round_sig24(v + tap(y2, x1, wy2, wx1))
    v = round_sig24(v + tap(y2, x2, wy2, wx2))
    return np.clip(f32_div_rint(v, out_mant, exp) + y_zp, qmin, qmax)


def upsample_bilinear_gap8(x, x_zp, multiplier, shift, scale, y_zp, qmin, qmax, table=None, in_min=0):
    """Bilinear upsampling by integer factors scale = (sh, sw), half-pixel, as one exact integer
    sum and one gap8 requantization (``upsample2x_gap8`` at any integer scale).

    The taps are ORT's, with the exact half-pixel coordinate (2o + 1 - s) / (2s) per axis
    (``bilinear_taps``: weights ky / (2 sh), kx / (2 sw), the clamped borders' 1/2 and 1/2):
    acc = sum ky kx d over the four taps, exactly (the weights sum to K = 4 sh sw), d = x - x_zp,
    and y = requantize_gap8(acc, M) + y_zp with M = s_x / (K s_y). ORT's float32 coordinates of
    a scale that is not a power of two (1/3, ...) are rounded; these are not, so y is within an
    LSB of ORT's. ``table`` (int32, indexed by x - in_min; C: ddnd_upsample_bilinear_table_gap8)
    gives d directly, on a scale s_t with zero point 0 (then M = s_t / (K s_y)); the lowering keeps
    |table| <= 2^(30 - ceil(log2 K)) (2^26 at x2, 2^24 at x3 or x4, 2^25 at (1, 2) or (2, 1)...).
    C loop nest: for plane; for oy; for ox: four loads, a weighted sum, one requantization.
    Overflow: |acc| <= K max|d|: K 2^8 (int8), K 2^16 (int16: the lowering needs K <= 2^14, sh sw
    <= 4096) or 2^30 (table): int32.
    """
    sh, sw = scale
    h, w = x.shape[-2:]
    y1, y2, wy1, wy2 = bilinear_taps(h, sh)
    x1, x2, wx1, wx2 = bilinear_taps(w, sw)
    if table is None:
        d = x.astype(I64) - x_zp
    else:
        d = np.asarray(table, dtype=I64)[x.astype(I64) - in_min]

    def tap(rows, cols, wy, wx):
        return (wy[:, None] * wx[None, :]).astype(I64) * d[..., rows, :][..., :, cols]

    acc = tap(y1, x1, wy1, wx1) + tap(y1, x2, wy1, wx2) + tap(y2, x1, wy2, wx1) + tap(y2, x2, wy2, wx2)
    return requantize_gap8(acc, multiplier, shift, y_zp, qmin, qmax)


def slice_axis(x, axis, start, end):
    """x[start:end] along one axis (step 1): a copy of codes (ONNX Slice)."""
    x = np.asarray(x)
    return x[(slice(None),) * axis + (slice(start, end),)].copy()


def upsample_nearest(x, sh, sw):
    """Nearest-neighbour upsampling of the last two axes by integer factors: y[.., oy, ox] =
    x[.., oy // sh, ox // sw] (ONNX Resize nearest, asymmetric coordinates, floor)."""
    return np.repeat(np.repeat(np.asarray(x), sh, axis=-2), sw, axis=-1)


def zero_insert(x, stride, pads, value):
    """The input of a transposed convolution as a stride-1 convolution reads it: s - 1 rows and
    columns of ``value`` (the input's zero-point code) between the pixels of the last two axes, and
    borders of ``value`` (pads = top, left, bottom, right).

    C loop: y = value everywhere; y[.., pt + iy * sh, pl + ix * sw] = x[.., iy, ix].
    """
    x = np.asarray(x)
    (sh, sw), (pt, pl, pb, pr) = stride, pads
    h, w = x.shape[-2:]
    y = np.full((*x.shape[:-2], pt + (h - 1) * sh + 1 + pb, pl + (w - 1) * sw + 1 + pr), value, dtype=x.dtype)
    y[..., pt:pt + (h - 1) * sh + 1:sh, pl:pl + (w - 1) * sw + 1:sw] = x
    return y


def depth_to_space(x, block, out_hw):
    """Channel (ry * sw + rx) * C + c of x to pixel (ry, rx) of each sh x sw block of output
    channel c (ONNX DepthToSpace, mode DCR), cropped to out_hw: y[.., c, oy, ox] =
    x[.., ((oy % sh) * sw + ox % sw) * C + c, oy // sh, ox // sw]."""
    x = np.asarray(x)
    (sh, sw), (ho, wo) = block, out_hw
    *lead, ch, h, w = x.shape
    n = len(lead)
    y = x.reshape(*lead, sh, sw, ch // (sh * sw), h, w).transpose(*range(n), n + 2, n + 3, n, n + 4, n + 1)
    return np.ascontiguousarray(y.reshape(*lead, ch // (sh * sw), h * sh, w * sw)[..., :ho, :wo])


def pad_reflect(x, pads):
    """Reflection padding of the last two axes by index mapping; pads = (top, left, bottom, right).

    C loop: for oy: iy = oy - pt; iy = iy < 0 ? -iy : (iy >= H ? 2H - 2 - iy : iy); same for x.
    """
    pt, pl, pb, pr = pads
    h, w = x.shape[-2:]
    iy = np.abs(np.arange(-pt, h + pb))
    iy = np.where(iy >= h, 2 * h - 2 - iy, iy)
    ix = np.abs(np.arange(-pl, w + pr))
    ix = np.where(ix >= w, 2 * w - 2 - ix, ix)
    return x[..., iy[:, None], ix[None, :]].astype(I64)


def avgpool(x, x_zp, kernel, stride, pads, multiplier, shift, y_zp, qmin, qmax,
            rounding=DEFAULT_ROUNDING):
    """Average pool with count_include_pad: sum of (x - zp) over the window (pad adds 0) / k*k.

    multiplier/shift encode s_x / (kh*kw*s_y). C loop nest: for c; for oy; for ox: acc = 0;
    for ky; for kx: if inside: acc += x - zp; y = requantize(acc). Overflow: |acc| <= 9 * 255.
    """
    kh, kw = kernel
    pt, pl, pb, pr = pads
    _, c, h, w = x.shape
    ho = (h + pt + pb - kh) // stride[0] + 1
    wo = (w + pl + pr - kw) // stride[1] + 1
    d = np.pad(x[0].astype(I64) - x_zp, ((0, 0), (pt, pb), (pl, pr)))
    acc = np.zeros((c, ho, wo), dtype=I64)
    for _, _, patch in _windows(d, kh, kw, stride, (1, 1), ho, wo):
        acc += patch
    return requantize(acc, multiplier, shift, y_zp, qmin, qmax, rounding)[None]


def maxpool(x, kernel, stride, pads):
    """Max pool (NCHW, batch 1): the largest input code in each window, padded taps ignored
    (ONNX pads with -inf); the output keeps the input's scale and zero point, so no arithmetic.

    C loop nest: for c; for oy; for ox: m = the first tap inside; for ky; for kx: if inside:
    m = max(m, x). Every window holds at least one tap inside (ONNX pads < kernel).
    """
    kh, kw = kernel
    pt, pl, pb, pr = pads
    _, c, h, w = x.shape
    ho = (h + pt + pb - kh) // stride[0] + 1
    wo = (w + pl + pr - kw) // stride[1] + 1
    low = np.iinfo(x.dtype).min
    d = np.pad(x[0], ((0, 0), (pt, pb), (pl, pr)), constant_values=low)
    out = np.full((c, ho, wo), low, dtype=x.dtype)
    for _, _, patch in _windows(d, kh, kw, stride, (1, 1), ho, wo):
        out = np.maximum(out, patch)
    return out[None]


def layernorm(x, x_zp, gamma, beta, eps_q, shift, y_zp, qmin, qmax):
    """LayerNorm over the last axis (C values) in integers only (ort form).

    Per row: d = x - x_zp; S = sum d; c_i = C d_i - S (C times the centred value);
    V = C * sum c_i^2 + eps_q = C^4 (var + eps) / s_x^2; r = isqrt(V) = C^2 std / s_x;
    n_i = round(2^16 c_i C / r) = 2^16 (x_i - mean) / std (via a 2^46 reciprocal of r);
    gamma_i = round(2^k gamma_real_i / s_y) (int32, k = ``shift`` in [0, 30] as large as fits),
    beta_i = round(2^16 beta_real_i / s_y); acc_i = gamma_i n_i + (beta_i << k) holds
    2^(16+k) y_real / s_y, and y = round_shift_even(acc_i, 16 + k) + y_zp: one rounding, and
    gamma keeps ~31 significant bits (ORT applies the float gamma).
    Overflow: |c_i| <= 2 * 255 C; C sum c^2 <= C^4 2^18 < 2^62 for C <= 2^11; |n_i| <= 2^16
    sqrt(C) < 2^22; |c_i C inv| <= sqrt(C) 2^46 < 2^52; |gamma n| < 2^31 2^22 = 2^53,
    |beta << k| < 2^31 2^30 = 2^61, so |acc| < 2^62.
    """
    d = x.astype(I64) - x_zp
    c = d.shape[-1]
    centred = c * d - d.sum(axis=-1, keepdims=True)
    v = c * np.sum(centred * centred, axis=-1, keepdims=True) + I64(eps_q)
    r = np.maximum(isqrt(v), 1)
    inv = reciprocal(r, 46)
    n = round_shift(centred * c * inv, 30)
    k = I64(shift)
    acc = gamma.astype(I64) * n + (beta.astype(I64) << k)
    return np.clip(round_shift_even(acc, 16 + k) + y_zp, qmin, qmax)



def layernorm_f32(x, x_zp, gamma, beta, scales, y_zp, qmin, qmax):
    """DequantizeLinear -> LayerNormalization -> QuantizeLinear exactly as ONNX Runtime 1.32 runs
    it on x86 (MLAS ``MlasLayerNormKernelAvx2``, rows of C >= 8): the ort form of a DQ -> LN -> Q.

    gamma, beta: int32 bit patterns of the float32 scale and bias (C); scales: the bit patterns
    of (s_x, s_y, epsilon). All float32 unless said. Per row (C loop nest, ddnd_layernorm_f32):
    x_i = float(q_i - x_zp) * s_x (DQ);
    mean: four float64 lanes, lane j += x_{4k+j} for 4k + 4 <= C, dsum = (l0 + l2) + (l1 + l3),
    then dsum += x_i for the C % 4 tail; mean = float(dsum / C) (float64 division);
    variance: eight float32 lanes, lane j = fma(d, d, lane j) with d = x_{8k+j} - mean for
    8k + 8 <= C, var = ((l0 + l4) + (l2 + l6)) + ((l1 + l5) + (l3 + l7)); the C % 8 tail adds
    d^2 in order, its first four terms (when the tail has four or more) as var + d*d (two
    roundings) and the rest as fma(d, d, var) (how ORT's compiled tail rounds; measured);
    inv = 1 / sqrt(var / C + epsilon);
    y_i = fma((x_i - mean) * inv, gamma_i, beta_i); q = rint(y_i / s_y) + y_zp, saturated (Q).
    Bit-exact with ORT's float outputs and codes (tests/test_layernorm_f32.py); on a CPU without
    AVX2, or for C < 8, ORT takes another path (the lowering keeps the integer form there).
    """
    s_x, s_y, eps = (F32(v) for v in bits_f32(scales))
    g, b = bits_f32(gamma), bits_f32(beta)
    xf = dequantize_f32(x, s_x, x_zp)
    n = xf.shape[-1]
    n4, n8 = n // 4 * 4, n // 8 * 8
    lanes = np.zeros(xf.shape[:-1] + (4,), np.float64)
    for i in range(0, n4, 4):
        lanes = lanes + xf[..., i:i + 4].astype(np.float64)
    dsum = (lanes[..., 0] + lanes[..., 2]) + (lanes[..., 1] + lanes[..., 3])
    for i in range(n4, n):
        dsum = dsum + xf[..., i].astype(np.float64)
    mean = (dsum / np.float64(n)).astype(F32)
    v = np.zeros(xf.shape[:-1] + (8,), F32)
    for i in range(0, n8, 8):
        d = xf[..., i:i + 8] - mean[..., None]
        v = fma32(d, d, v)
    var = ((v[..., 0] + v[..., 4]) + (v[..., 2] + v[..., 6])) + \
        ((v[..., 1] + v[..., 5]) + (v[..., 3] + v[..., 7]))
    tail = n - n8
    for j in range(tail):
        d = xf[..., n8 + j] - mean
        var = var + d * d if j < tail // 4 * 4 else fma32(d, d, var)
    inv = F32(1) / np.sqrt(var / F32(n) + eps)
    y = fma32((xf - mean[..., None]) * inv[..., None], g, b)
    return quantize_f32(y, s_y, y_zp, qmin, qmax)


def layernorm_gap8(x, x_zp, gamma, beta, eps_q, q_bits, shift, y_zp, qmin, qmax):
    """LayerNorm over the last axis (C values) with 32-bit work per element: the gap8 form.

    Per row (64-bit, once): d = x - x_zp; S = sum d; D2 = sum d^2 (32-bit sums for 8-bit x);
    V = C^2 (C D2 - S^2) + eps_q, which is C sum c_i^2 + eps_q of ``layernorm`` exactly
    (c_i = C d_i - S); r = max(isqrt(V), 1) = C^2 std / s_x; inv = round(2^46 / r);
    (m_r, s_r) = compose_multiplier(C inv, q_bits - 46, M = 1): the row's multiplier C 2^q / r.
    Per element (32-bit): c_i = C d_i - S; n_i = floor(c_i m_r 2^(s_r - 31) + 1/2)
    (multiply_gap8) = 2^q (x_i - mean) / std; hi_i = floor(n_i gamma_i / 2^32) (one mulh);
    y_i = (hi_i + beta_i + 2^(shift-1)) >> shift + y_zp, saturated. The lowering stores
    gamma_i = round(2^(32 + shift - q) gamma_real_i / s_y), beta_i = round(2^shift beta_real_i / s_y)
    so that y_i = round(gamma_real (x - mean) / std / s_y + beta_real / s_y) + y_zp (the floor of
    the high word is exact under the final rounding: ``fixedpoint.multiply_gap8``).
    Overflow: |c_i| <= 255 C < 2^19 for C <= 2^11 (8-bit x). The c_j sum to 0, so sum_j c_j^2 >=
    c_i^2 C / (C - 1), V >= C^2 c_i^2 / (C - 1) and, with u = C |c_i| / sqrt(C - 1) >= 2 (c_i != 0),
    r >= floor(u) >= 2u / 3: |n_i| <= 2^q C |c_i| / r <= 1.5 sqrt(C - 1) 2^q (+ the roundings);
    with q = 25 - ceil(log2(C) / 2) (``lower_other.ln_q_bits``) that is below 1.5 2^25 < 2^26 for
    every C >= 2 (C = 1 gives c_i = 0), inside multiply_gap8's exact range 2^27; |hi| < 2^26 2^31
    / 2^32 = 2^25; |beta| <= 2^30 - 1 and 2^(shift-1) <= 2^29 (shift <= 30): the sum is below
    2^31. Per row: C^2 (C D2 - S^2) <= C^4 2^16 < 2^62 for C <= 2^11.
    """
    d = x.astype(I64) - x_zp
    c = d.shape[-1]
    s1 = d.sum(axis=-1, keepdims=True)
    d2 = (d * d).sum(axis=-1, keepdims=True)
    v = I64(c) * I64(c) * (I64(c) * d2 - s1 * s1) + I64(eps_q)
    r = np.maximum(isqrt(v), 1)
    inv = reciprocal(r, 46)
    m_r, s_r = compose_multiplier(I64(c) * inv, int(q_bits) - 46, 1 << 30, 1)
    n = multiply_gap8(c * d - s1, m_r, s_r)
    hi = (n * gamma.astype(I64)) >> I64(32)
    k = I64(shift)
    y = ((hi + beta.astype(I64) + (I64(1) << (k - 1))) >> k) + y_zp
    return np.clip(y, qmin, qmax)

def softmax(x, exp_lut, multiplier, shift, y_zp, qmin, qmax):
    """Softmax over the last axis: exp by LUT, one fixed-point reciprocal per row (ort form).

    exp_lut[k] = round(2^20 exp(-s_x k)) for k = max - x in [0, 255] (in [0, 65535] for int16).
    Per row: e_j = exp_lut[max - x_j]; S = sum e_j (>= 2^20); inv = round(2^46 / S);
    p_j = round((e_j inv) / 2^16) = 2^30 e_j / S; y = requantize(p_j, 1 / (2^30 s_y)) + y_zp.
    Overflow: S <= N 2^20 < 2^46 for N < 2^26; e_j inv <= 2^46; |p_j| <= 2^30.
    """
    xi = x.astype(I64)
    k = xi.max(axis=-1, keepdims=True) - xi
    e = np.asarray(exp_lut, dtype=I64)[k]
    inv = reciprocal(e.sum(axis=-1, keepdims=True), 46)
    p = round_shift(e * inv, 16)
    return requantize(p, multiplier, shift, y_zp, qmin, qmax, "ort")



def softmax_gap8(x, exp_lut, multiplier, shift, y_zp, qmin, qmax):
    """Softmax over the last axis with one 32-bit requantization per element: the gap8 form.

    As ``softmax`` per row: e_j = exp_lut[max - x_j] (<= 2^20), S = sum e_j, inv = round(2^46 / S);
    then (m_r, s_r) = compose_multiplier(inv, -16, multiplier, shift), the row's multiplier
    2^30 M / S, and y_j = requantize_gap8(e_j, m_r, s_r) + y_zp (one mulh per element).
    Overflow: e_j <= 2^20 (int32); S <= C 2^20 (int32 for C < 2^11, else int64 in C);
    |e_j M_r| <= 2^30 M <= 2^16 (M = 1 / (2^30 s_y)): requantize_gap8 rounds exactly.
    """
    xi = x.astype(I64)
    k = xi.max(axis=-1, keepdims=True) - xi
    e = np.asarray(exp_lut, dtype=I64)[k]
    inv = reciprocal(e.sum(axis=-1, keepdims=True), 46)
    m_r, s_r = compose_multiplier(inv, -16, multiplier, shift)
    return requantize_gap8(e, m_r, s_r, y_zp, qmin, qmax)

def l2norm(x, x_zp, eps_q, multiplier, shift, y_zp, qmin, qmax):
    """x / max(||x||_2, eps) over the last axis in integers only (ort form).

    Per row: d = x - x_zp; r = isqrt(2^16 sum d^2) = 2^8 ||d||; r = max(r, eps_q) with
    eps_q = ceil(2^8 eps / s_x); inv = round(2^46 / r); p_i = round(d_i inv / 2^8) =
    2^30 d_i / ||d||; y = requantize(p_i, 1 / (2^30 s_y)) + y_zp.
    Overflow: 2^16 sum d^2 <= 2^32 N; |d inv| <= 2^8 2^46 = 2^54; |p_i| <= 2^30.
    """
    d = x.astype(I64) - x_zp
    r = isqrt(np.sum(d * d, axis=-1, keepdims=True) << I64(16))
    r = np.maximum(r, max(int(eps_q), 1))
    inv = reciprocal(r, 46)
    p = round_shift(d * inv, 8)
    return requantize(p, multiplier, shift, y_zp, qmin, qmax, "ort")



def l2norm_gap8(x, x_zp, eps_q, multiplier, shift, y_zp, qmin, qmax):
    """x / max(||x||_2, eps) over the last axis with one 32-bit requantization per element.

    As ``l2norm`` per row: r = max(isqrt(2^16 sum d^2), eps_q, 1) = 2^8 ||d||, inv = round(2^46 / r);
    then (m_r, s_r) = compose_multiplier(inv, -8, multiplier, shift), the row's multiplier
    2^30 M / ||d||, and y_i = requantize_gap8(d_i, m_r, s_r) + y_zp (one mulh per element).
    Overflow: sum d^2 <= C 2^16 (int32 for C < 2^15 and 8-bit x, else int64 in C); |d_i| <= 2^16;
    |d_i M_r| <= 2^30 M = 1 / s_y: requantize_gap8 rounds exactly.
    """
    d = x.astype(I64) - x_zp
    r = isqrt(np.sum(d * d, axis=-1, keepdims=True) << I64(16))
    r = np.maximum(r, max(int(eps_q), 1))
    inv = reciprocal(r, 46)
    m_r, s_r = compose_multiplier(inv, -8, multiplier, shift)
    return requantize_gap8(d, m_r, s_r, y_zp, qmin, qmax)

def transpose(x, perm):
    """Permute axes (pure data movement)."""
    return np.transpose(x, perm).astype(I64)


def reshape(x, shape):
    """Reshape (pure data movement; no copy in C)."""
    return np.reshape(x, shape).astype(I64)


def gather(x, axis, indices, keep_axis):
    """Take ``indices`` along ``axis``; drop the axis when keep_axis is 0 (scalar index)."""
    y = np.take(x, list(indices), axis=axis)
    if not keep_axis:
        y = np.squeeze(y, axis=axis)
    return y.astype(I64)
