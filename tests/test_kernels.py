"""Fixed-point helpers and integer kernels against float references."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.fixedpoint import (isqrt, multiply_by_quantized_multiplier,
                                          quantize_multiplier, quantize_multiplier_pair,
                                          float32_parts, reciprocal, requantize,
                                          round_shift_even)
from ddnd_deploy.quant.lower_other import float32_add_params


@given(st.floats(min_value=2.0**-31, max_value=2.0**29, allow_nan=False))
@settings(max_examples=200, deadline=None)
def test_quantize_multiplier_represents_real(real):
    m, shift = quantize_multiplier(real)
    assert 2**30 <= m < 2**31 and -31 <= shift <= 30
    assert abs(m * 2.0 ** (shift - 31) - real) <= real * 2.0**-31


@given(st.integers(-(2**31), 2**31 - 1), st.floats(min_value=1e-6, max_value=100.0))
@settings(max_examples=300, deadline=None)
def test_requantize_is_orts_float32_requantization(acc, real):
    real = float(np.float32(real))   # the lowering takes ORT's float32 scales
    m, shift = quantize_multiplier(real)
    got = int(multiply_by_quantized_multiplier(acc, m, shift))
    assert got == int(np.rint(np.float32(acc) * np.float32(real)))  # float32, ties to even


@given(st.integers(-(2**31), 2**31 - 1), st.floats(min_value=1e-6, max_value=100.0))
@settings(max_examples=200, deadline=None)
def test_requantize_of_any_multiplier_is_close(acc, real):
    m, shift = quantize_multiplier(real)
    got = int(multiply_by_quantized_multiplier(acc, m, shift))
    exact = Fraction(acc * m, 2 ** (31 - shift))
    assert abs(got - exact) <= Fraction(1, 2) + abs(exact) * Fraction(1, 2**22)


@given(st.integers(-(2**40), 2**40), st.integers(1, 20))
@settings(max_examples=300, deadline=None)
def test_round_shift_even_is_nearest_ties_to_even(x, r):
    assert int(round_shift_even(x, r)) == round(Fraction(x, 2**r))


def test_round_shift_even_ties():
    got = round_shift_even(np.array([-5, -3, -1, 1, 3, 5, 7]), 1)
    assert got.tolist() == [-2, -2, 0, 0, 2, 2, 4]


def test_tiny_and_unit_multipliers():
    assert quantize_multiplier(0.0) == (0, 0)
    assert quantize_multiplier(2.0**-40) == (0, 0)
    m, s = quantize_multiplier(1.0)
    assert int(multiply_by_quantized_multiplier(-12345, m, s)) == -12345
    with pytest.raises(ValueError):
        quantize_multiplier(2.0**31)


def test_requantize_saturates():
    m, s = quantize_multiplier(0.5)
    y = requantize(np.array([1000, -1000, 10]), m, s, 3, -128, 127)
    assert y.tolist() == [127, -128, 8]


@given(st.integers(0, 2**62))
@settings(max_examples=300, deadline=None)
def test_isqrt_matches_math(n):
    assert int(isqrt(n)) == math.isqrt(n)


@given(st.integers(1, 2**40))
def test_reciprocal_rounds(v):
    assert int(reciprocal(v, 46)) == (2**46 + v // 2) // v


def test_multiplier_pair_shares_shift():
    ma, mb, s = quantize_multiplier_pair(0.3, 0.01)
    assert abs(ma * 2.0 ** (s - 31) - 0.3) < 1e-9 and abs(mb * 2.0 ** (s - 31) - 0.01) < 1e-9


def _mq(real):
    m, s = quantize_multiplier(real)
    return np.array([m]), np.array([s])


def test_conv2d_matches_float_reference():
    rng = np.random.default_rng(0)
    x = rng.integers(-128, 128, (1, 3, 7, 9))
    w = rng.integers(-127, 128, (4, 3, 3, 3)).astype(np.int8)
    b = rng.integers(-500, 500, 4).astype(np.int32)
    m, s = _mq(1 / 256)
    y = K.conv2d(x, 5, w, b, np.repeat(m, 4), np.repeat(s, 4), -2, (2, 1), (1, 2), (1, 2, 1, 2),
                 1, -128, 127)
    xp = np.pad(x[0] - 5, ((0, 0), (1, 1), (2, 2)))
    ref = np.zeros(y.shape[1:])
    for co in range(4):
        for oy in range(y.shape[2]):
            for ox in range(y.shape[3]):
                win = xp[:, oy * 2:oy * 2 + 3, ox:ox + 5:2]
                ref[co, oy, ox] = np.sum(win * w[co]) + b[co]
    ref = np.clip(np.round(ref / 256) - 2, -128, 127)  # half to even, like np.round
    assert np.array_equal(y[0], ref)


def test_dwconv_and_pointwise_agree_with_conv2d():
    rng = np.random.default_rng(1)
    x = rng.integers(-128, 128, (1, 4, 5, 5))
    m, s = _mq(0.01)
    w = rng.integers(-127, 128, (4, 1, 3, 3)).astype(np.int8)
    b = np.zeros(4, np.int32)
    ms, ss = np.repeat(m, 4), np.repeat(s, 4)
    dw = K.dwconv2d(x, 1, w, b, ms, ss, 0, (1, 1), (1, 1), (1, 1, 1, 1), -128, 127)
    for c in range(4):
        one = K.conv2d(x[:, c:c + 1], 1, w[c:c + 1], b[:1], m, s, 0, (1, 1), (1, 1),
                       (1, 1, 1, 1), 1, -128, 127)
        assert np.array_equal(dw[:, c], one[:, 0])
    wp = rng.integers(-127, 128, (4, 4, 1, 1)).astype(np.int8)
    assert np.array_equal(K.pointwise(x, 1, wp, b, ms, ss, 0, -128, 127),
                          K.conv2d(x, 1, wp, b, ms, ss, 0, (1, 1), (1, 1), (0, 0, 0, 0), 1,
                                   -128, 127))


def _ort_resize_f32(x, zx, sx, zy, sy):
    """ONNX Runtime's DQ -> float32 Resize (linear, half_pixel, x2) -> Q, in numpy float32."""
    F = np.float32
    X = (x - zx).astype(F) * F(sx)

    def taps(n):
        p = np.minimum(np.maximum((np.arange(2 * n).astype(F) + F(0.5)) / F(2) - F(0.5), F(0)),
                       F(n - 1))
        i1 = np.floor(p).astype(int)
        i2 = np.minimum(i1 + 1, n - 1)
        d1, d2 = np.abs(p - i1).astype(F), np.abs(p - i2).astype(F)
        d1[i1 == i2], d2[i1 == i2] = F(0.5), F(0.5)
        return i1, i2, d1, d2

    y1, y2, dy1, dy2 = taps(x.shape[-2])
    x1, x2, dx1, dx2 = taps(x.shape[-1])
    def w(a, b):
        return (a[:, None] * b[None, :]).astype(F)
    def pick(r, c):
        return X[..., r, :][..., :, c]
    v = w(dy2, dx2) * pick(y1, x1) + w(dy2, dx1) * pick(y1, x2)
    v = v + w(dy1, dx2) * pick(y2, x1)
    v = v + w(dy1, dx1) * pick(y2, x2)
    return np.clip(np.rint(v / F(sy)) + zy, -128, 127)


@pytest.mark.parametrize("sx, sy, zx, zy", [(1 / 31, 1 / 31, -97, -97), (1 / 68, 1 / 69, 124, 120),
                                            (0.03125, 0.03125, -96, -96), (0.0173, 0.011, 3, -5)])
def test_upsample2x_is_orts_float32_resize(sx, sy, zx, zy):
    rng = np.random.default_rng(2)
    x = rng.integers(-128, 128, (1, 3, 4, 5))
    im, ex = float32_parts(sx)
    om, ey = float32_parts(sy)
    y = K.upsample2x(x, zx, im, om, ex - 4 - ey, zy, -128, 127)
    assert np.array_equal(y, _ort_resize_f32(x, zx, sx, zy, sy))


def test_upsample2x_is_bilinear():
    x = np.random.default_rng(3).integers(-128, 128, (1, 2, 4, 5))
    im, ex = float32_parts(1 / 16)
    y = K.upsample2x(x, 0, im, im, -4, 0, -10**6, 10**6)   # s_x = s_y: y = 16 x interpolated
    ref = _ort_resize_f32(x.astype(np.int64), 0, 1.0, 0, 1.0)
    assert np.array_equal(y, ref) and np.abs(y - 0.75 * x.repeat(2, 2).repeat(2, 3)).max() <= 256


def test_pad_reflect_matches_numpy():
    x = np.arange(20).reshape(1, 1, 4, 5)
    assert np.array_equal(K.pad_reflect(x, (1, 2, 1, 2)),
                          np.pad(x, ((0, 0), (0, 0), (1, 1), (2, 2)), mode="reflect"))


def test_layernorm_softmax_l2norm_within_one_lsb():
    rng = np.random.default_rng(3)
    sx, sy = 0.05, 1 / 32
    x = rng.integers(-128, 128, (6, 16))
    real = (x - 3) * sx
    # LayerNorm with gamma = 0.9 (2^24 gamma / s_y on int32), beta = 0.1 (2^16 beta / s_y)
    k = 24
    ln = K.layernorm(x, 3, np.full(16, round(0.9 * 2**k / sy)), np.full(16, round(0.1 * 2**16 / sy)),
                     round(1e-5 * 16**4 / sx**2), k, 0, -128, 127)
    ref = (real - real.mean(-1, keepdims=True)) / np.sqrt(real.var(-1, keepdims=True) + 1e-5)
    ref = np.clip(np.round((0.9 * ref + 0.1) / sy), -128, 127)
    assert np.max(np.abs(ln - ref)) <= 1
    assert np.mean(ln == ref) >= 0.98  # gamma keeps ~31 bits: only near-ties may differ
    e = np.round(2.0**20 * np.exp(-sx * np.arange(256))).astype(np.int64)
    m, s = _mq(1 / (2.0**30 / 256))
    sm = K.softmax(x, e, m[0], s[0], -128, -128, 127)
    ex = np.exp(real - real.max(-1, keepdims=True))
    ref = np.clip(np.round(ex / ex.sum(-1, keepdims=True) * 256) - 128, -128, 127)
    assert np.max(np.abs(sm - ref)) <= 1
    m, s = _mq(1 / (2.0**30 / 127))
    l2 = K.l2norm(x, 3, math.ceil(256 * 1e-12 / sx), m[0], s[0], 0, -128, 127)
    ref = np.round(real / np.linalg.norm(real, axis=-1, keepdims=True) * 127)
    assert np.max(np.abs(l2 - ref)) <= 1


def _ort_qlinear_add(a, b, sa, za, sb, zb, sy, zy):
    """ONNX Runtime's own QLinearAdd (com.microsoft) on int8 vectors a, b."""
    import onnx
    from onnx import TensorProto, helper

    from ddnd_deploy.ortsession import ort_session

    def scalar(name, value, dtype):
        return helper.make_tensor(name, dtype, [], [value])

    inits = [scalar("sa", sa, TensorProto.FLOAT), scalar("za", za, TensorProto.INT8),
             scalar("sb", sb, TensorProto.FLOAT), scalar("zb", zb, TensorProto.INT8),
             scalar("sy", sy, TensorProto.FLOAT), scalar("zy", zy, TensorProto.INT8)]
    node = helper.make_node("QLinearAdd", ["a", "sa", "za", "b", "sb", "zb", "sy", "zy"], ["y"],
                            domain="com.microsoft")
    graph = helper.make_graph([node], "qladd", [helper.make_tensor_value_info("a", TensorProto.INT8, [a.size]),
                                                helper.make_tensor_value_info("b", TensorProto.INT8, [b.size])],
                              [helper.make_tensor_value_info("y", TensorProto.INT8, [a.size])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17), helper.make_opsetid("com.microsoft", 1)])
    return ort_session(model.SerializeToString()).run(None, {"a": a.astype(np.int8), "b": b.astype(np.int8)})[0]


def _has_avx2() -> bool:
    try:
        return " avx2 " in open("/proc/cpuinfo").read().replace("\n", " ")
    except OSError:
        return False


@pytest.mark.skipif(not _has_avx2(), reason="the kernel models ORT's AVX2 QLinearAdd; this CPU has no AVX2")
@pytest.mark.parametrize("sa, za, sb, zb, sy, zy", [(1 / 70, 0, 1 / 192, 1, 1 / 68, -3), (0.013, -16, 2.1e-4, 7, 0.017, -14),
                                                    (1 / 3, 5, 1 / 5, -9, 1 / 7, 2), (0.0213, -14, 0.0171, -17, 0.0257, -13)])
def test_add_is_onnx_runtimes_qlinearadd_on_every_operand_pair(sa, za, sb, zb, sy, zy):
    a, b = np.meshgrid(np.arange(-128, 128), np.arange(-128, 128))
    a, b = a.reshape(-1), b.reshape(-1)
    y = K.add(a, b, *float32_add_params("t", sa, za, sb, zb, sy, zy), -128, 127)
    ref = _ort_qlinear_add(a, b, sa, za, sb, zb, sy, zy)
    assert np.array_equal(y, ref.astype(np.int64)), f"{int((y != ref).sum())} of 65536 differ"


def test_add_and_concat_requantize():
    a = np.array([[-128, 0, 127]])
    b = np.array([[5, -5, 100]])
    y = K.add(a, b, *float32_add_params("t", 0.1, -1, 0.05, 2, 0.2, 4), -128, 127)
    ref = np.clip(np.round(0.5 * (a + 1) + 0.25 * (b - 2)) + 4, -128, 127)  # exact, ties even
    assert np.array_equal(y, ref)
    m1, s1 = quantize_multiplier(1.0)
    m2, s2 = quantize_multiplier(0.5)
    c = K.concat([a, b], [0, 0], [m1, m2], [s1, s2], 0, 1, -128, 127)
    assert c.tolist() == [[-128, 0, 127, 2, -2, 50]]  # 2.5 and -2.5 round to even


def test_lut_steps_equal_the_monotone_table_they_replace():
    codes = np.arange(-32768, 32768)
    sigmoid = np.clip(np.rint(1 / (1 + np.exp(-codes * 4e-4)) * 255) - 128, -128, 127).astype(np.int64)
    jumpy = np.clip(np.cumsum(np.random.default_rng(1).integers(0, 40, 65536)) // 9000 - 128, -128, 127)
    for table in (sigmoid, jumpy):
        th, y0 = K.table_steps(table, -32768)
        assert len(th) <= 255 and np.all(np.diff(th) >= 0)
        assert np.array_equal(K.lut_steps(codes, th, y0), K.lut(codes, table, -32768))
    assert K.table_steps(np.array([0, 2, 1]), 0) is None  # not monotone: stays a table
