"""The C kernels equal their numpy twins (intops/kernels.py) bit for bit: host, ASan/UBSan, rv32,
in both roundings, on the hand-made edge cases that the op specs' generated cases
(tests/test_spec_kernels.py: every op, every entry point, random shapes, types and zero points)
do not reach: requantization edges, extreme values, the fast kernels' channel-group tails and
plain rows, the gap8 add's fitted table, the tiled upsample's row bands, the typed kernels'
shares cut at awkward places.

One generated C driver per rounding holds every case's inputs and the numpy outputs as static
arrays; its main() runs each kernel, compares, prints the mismatching cases and returns the
error count. It is built with -DDDND_ROUNDING_ORT=0 (gap8: the *_gap8 kernels, the requantizing
kernels in the gap8 rounding, its overflow edges) or =1 (ort: the float32-emulating kernels).
Every kernel runs as several sequential "cores" (1, 3 and 8; the generic ones also 13, more
cores than some outputs have rows): every split must give the numpy output. The fast kernels
(ddnd_kernels_fast.h) get the emitter's re-laid-out weights and folded biases (emit/calls.py);
the typed entry points of ddnd_kernels.c (_s8_y8, ...) run the same cases as the generic ones.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddnd_deploy.emit import build
from ddnd_deploy.intops.layouts import fold_bias, interleave4, padded_rows
from ddnd_deploy.emit.carray import DTYPE_CODES, c_array
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.ops.elementwise import LutSteps
from ddnd_deploy.intops.f32ops import f32_bits
from ddnd_deploy.intops.fixedpoint import (float32_parts, quantize_multiplier,
                                          quantize_multiplier_array, quantize_multiplier_shared)
from ddnd_deploy.quant.lower_other import add_table_fit, float32_add_params, ln_q_bits
from ddnd_deploy.intops.intgraph import TensorInfo, dtype_range

pytestmark = pytest.mark.slow  # builds every kernel driver for the host, ASan, the portable loops and rv32

RNG = np.random.default_rng(1234)


def rand(shape, dtype):
    lo, hi = dtype_range(dtype)
    return RNG.integers(lo, hi + 1, size=shape).astype(dtype)


def mults(n, real):
    m, s = quantize_multiplier_array(real * RNG.uniform(0.5, 2.0, n))
    return m, s


class Driver:
    """Collects cases: C declarations, the kernel call, expected output."""

    def __init__(self):
        self.decls, self.calls = [], []

    def arr(self, name, a, dtype=None):
        a = np.asarray(a)
        self.decls.append(c_array(name, a, dtype or a.dtype.name))
        return name

    def case(self, name, expected, out_dtype, call, splits=(1, 3, 8, 13)):
        """A generic kernel (call has {y}, {yd}, {core}, {n}) run as n sequential cores."""
        self.split_case(name, expected, out_dtype, call, splits)

    def scratch(self, name, nbytes):
        """A writable int8 buffer (a fast kernel's per-core scratch)."""
        self.decls.append(c_array(f"{name}_scratch", np.zeros(nbytes), "int8", "static"))
        return f"{name}_scratch"

    def split_case(self, name, expected, out_dtype, call, splits=(1, 3, 8)):
        """A kernel run as n sequential cores (call has {core}, {n}), for each n: every split
        must write every output element (the buffer starts as 0x5a) with the numpy value."""
        want = self.arr(f"{name}_want", np.asarray(expected).astype(out_dtype), out_dtype)
        got = f"{name}_got"
        self.decls.append(c_array(got, np.zeros(np.size(expected)), out_dtype, "static"))
        for n in splits:
            self.calls.append(f"    memset({got}, 0x5a, sizeof {got});\n"
                              f"    for (core = 0; core < {n}; ++core) {{\n"
                              f"        {call.format(y=got, yd=DTYPE_CODES[out_dtype], core='core', n=n)};\n    }}\n"
                              f"    errors += check(\"{name}_cores{n}\", {got}, {want}, sizeof {want});\n")

    def source(self) -> str:
        return ("#include <stdint.h>\n#include <stdio.h>\n#include <string.h>\n"
                "#include \"ddnd_kernels.h\"\n#include \"ddnd_kernels_fast.h\"\n"
                "#include \"ddnd_port.h\"\n\n" + "".join(self.decls)
                + "\nstatic int check(const char *name, const void *got, const void *want, size_t n)\n{\n"
                "    char line[96];\n    if (memcmp(got, want, n) == 0) {\n        return 0;\n    }\n"
                "    snprintf(line, sizeof line, \"mismatch %s\\n\", name);\n"
                "    ddnd_port_print(line);\n    return 1;\n}\n\n"
                "int main(void)\n{\n    int errors = 0;\n    int32_t core;\n" + "".join(self.calls)
                + "    ddnd_port_print(errors ? \"FAIL\\n\" : \"OK\\n\");\n    return errors;\n}\n")


def conv_case(d, name, xd, yd, cin, h, w, cout, kh, kw, stride, dil, pads, groups, rnd):
    x = rand((1, cin, h, w), xd)
    wt = rand((cout, cin // groups, kh, kw), "int8")
    bias = RNG.integers(-5000, 5000, cout).astype(np.int32)
    m, s = mults(cout, 40.0 / (255 * 127 * np.sqrt(cin // groups * kh * kw)))
    zx, zy = int(RNG.integers(-20, 20)) if xd != "uint8" else 7, 3
    lo, hi = dtype_range(yd)
    if groups == cin == cout and name.startswith("dw"):
        want = K.dwconv2d(x, zx, wt, bias, m, s, zy, stride, dil, pads, lo, hi, rnd)
        call = (f"ddnd_dwconv2d({d.arr(name + '_x', x)}, {zx}, {d.arr(name + '_w', wt)}, "
                f"{d.arr(name + '_b', bias)}, {d.arr(name + '_m', m)}, {d.arr(name + '_s', s)}, {zy}, "
                f"{stride[0]}, {stride[1]}, {dil[0]}, {dil[1]}, {pads[0]}, {pads[1]}, {pads[2]}, {pads[3]}, "
                f"{lo}, {hi}, {DTYPE_CODES[xd]}, {cin}, {h}, {w}, {kh}, {kw}, {{y}}, {{yd}}, {{core}}, {{n}})")
    else:
        want = K.conv2d(x, zx, wt, bias, m, s, zy, stride, dil, pads, groups, lo, hi, rnd)
        call = (f"ddnd_conv2d({d.arr(name + '_x', x)}, {zx}, {d.arr(name + '_w', wt)}, "
                f"{d.arr(name + '_b', bias)}, {d.arr(name + '_m', m)}, {d.arr(name + '_s', s)}, {zy}, "
                f"{stride[0]}, {stride[1]}, {dil[0]}, {dil[1]}, {pads[0]}, {pads[1]}, {pads[2]}, {pads[3]}, "
                f"{groups}, {lo}, {hi}, {DTYPE_CODES[xd]}, {cin}, {h}, {w}, {cout}, {kh}, {kw}, {{y}}, {{yd}}, {{core}}, {{n}})")
    d.case(name, want, yd, call)


def fast_conv_case(d, name, op, yd, cin, h, w, cout, kh, kw, stride=(1, 1), dil=(1, 1),
                   pads=(0, 0, 0, 0), x=None, wt=None, zx=None, grouped=True, table=None,
                   reflect=False, rnd="gap8", ms=None):
    """conv2d / pointwise / dwconv2d through its fast kernel, as the emitter lays it out
    (weights in interleaved groups of 4 rows, or plain rows where grouped is False)."""
    x = rand((1, cin, h, w), "int8") if x is None else x
    wt = rand((cout, 1 if op == "dw" else cin, kh, kw), "int8") if wt is None else wt
    bias = RNG.integers(-5000, 5000, cout).astype(np.int32)
    m, s = mults(cout, 40.0 / (255 * 127 * np.sqrt(wt[0].size))) if ms is None else ms
    zx = int(RNG.integers(-20, 20)) if zx is None else zx
    zy = -2
    lo, hi = dtype_range(yd)
    geo = f"{stride[0]}, {stride[1]}, {dil[0]}, {dil[1]}, {pads[0]}, {pads[1]}, {pads[2]}, {pads[3]}"
    yt = "y16" if yd == "int16" else "y8"
    if op == "dw":
        want = K.dwconv2d(x, zx, wt, bias, m, s, zy, stride, dil, pads, lo, hi, rnd)
        rows = wt.reshape(cout, kh * kw)
        call = (f"ddnd_dwconv2d_s8_{yt}({d.arr(name + '_x', x)}, {zx}, {d.arr(name + '_w', rows)}, "
                f"{d.arr(name + '_bf', fold_bias(bias, rows, zx))}, {d.arr(name + '_m', m)}, "
                f"{d.arr(name + '_s', s)}, {zy}, {geo}, {lo}, {hi}, NULL, {cin}, {h}, {w}, {kh}, {kw}, "
                "{y}, {core}, {n})")
    else:
        if op == "pw":
            want = K.pointwise(x, zx, wt, bias, m, s, zy, lo, hi, rnd)
        elif reflect:         # the reflection pad fused into the convolution
            want = K.conv2d(K.pad_reflect(x, pads).astype(np.int8), zx, wt, bias, m, s, zy, stride,
                            dil, (0, 0, 0, 0), 1, lo, hi, rnd)
        else:
            want = K.conv2d(x, zx, wt, bias, m, s, zy, stride, dil, pads, 1, lo, hi, rnd)
        rows, k_pad = padded_rows(wt.reshape(cout, -1))
        scratch = d.scratch(name, 2 * k_pad)
        lut = "NULL"
        if table is not None:      # a fused output table: y = table[v + 128]
            want = table[want.astype(np.int64) + 128]
            lut = d.arr(name + "_lut", table)
        call = (f"ddnd_conv2d_s8_{yt}({d.arr(name + '_x', x)}, {zx}, "
                f"{d.arr(name + '_w', interleave4(rows) if grouped else rows)}, "
                f"{d.arr(name + '_bf', fold_bias(bias, rows, zx))}, {d.arr(name + '_m', m)}, "
                f"{d.arr(name + '_s', s)}, {zy}, {geo}, {lo}, {hi}, {lut}, {cin}, {h}, {w}, {cout}, {kh}, "
                f"{kw}, {k_pad}, {int(grouped)}, {int(reflect)}, {scratch}, {{y}}, {{core}}, {{n}})")
    d.split_case(name, want, yd, call)


def fast_cases(d, rnd):
    """The fast kernels on awkward shapes: odd widths and channel counts, k not a multiple of
    16, asymmetric pads, strides, dilations, int16 outputs, extreme values."""
    fast_conv_case(d, "f_conv", "conv", "int8", 5, 6, 7, 7, 3, 3, pads=(1, 1, 1, 1), rnd=rnd)
    fast_conv_case(d, "f_conv_s2", "conv", "int16", 3, 9, 11, 4, 3, 3, (2, 2), (1, 2), (1, 0, 1, 1),
                   rnd=rnd)
    fast_conv_case(d, "f_conv_nopad", "conv", "int8", 16, 6, 8, 6, 3, 3, rnd=rnd)
    fast_conv_case(d, "f_conv_ext", "conv", "int8", 64, 4, 4, 3, 3, 3, pads=(1, 1, 1, 1),
                   x=np.full((1, 64, 4, 4), -128, np.int8), wt=np.full((3, 64, 3, 3), -128, np.int8),
                   zx=127, rnd=rnd)
    fast_conv_case(d, "f_pw", "pw", "int8", 20, 3, 5, 9, 1, 1, rnd=rnd)
    # groups of 4 output channels with tails of 0..3 rows, one output row (split by pixels)
    fast_conv_case(d, "f_conv_g8", "conv", "int8", 8, 3, 9, 8, 3, 3, pads=(1, 1, 1, 1), rnd=rnd)
    fast_conv_case(d, "f_conv_g6", "conv", "int16", 4, 1, 13, 6, 1, 3, pads=(0, 1, 0, 1), rnd=rnd)
    fast_conv_case(d, "f_pw_g11", "pw", "int8", 12, 1, 17, 11, 1, 1, rnd=rnd)
    fast_conv_case(d, "f_conv_plain", "conv", "int8", 8, 3, 9, 7, 3, 3, pads=(1, 1, 1, 1), grouped=False, rnd=rnd)
    fast_conv_case(d, "f_conv_reflect", "conv", "int8", 5, 6, 7, 8, 3, 3, pads=(1, 1, 1, 1), reflect=True, rnd=rnd)
    fast_conv_case(d, "f_conv_reflect2", "conv", "int16", 3, 7, 9, 5, 3, 3, (2, 2), (1, 1), (2, 1, 1, 2),
                   reflect=True, rnd=rnd)
    fast_conv_case(d, "f_conv_lut", "conv", "int8", 6, 4, 7, 9, 3, 3, pads=(1, 1, 1, 1),
                   table=RNG.integers(-128, 128, 256).astype(np.int8), rnd=rnd)
    # interior pixel pairs of one row read together (stride 1 and 2), odd output widths, cin 1
    fast_conv_case(d, "f_conv_s2_wide", "conv", "int8", 4, 7, 14, 6, 3, 3, (2, 2), pads=(1, 1, 1, 1), rnd=rnd)
    fast_conv_case(d, "f_conv_c1_s2", "conv", "int8", 1, 9, 17, 5, 3, 3, (2, 2), pads=(0, 0, 1, 1), rnd=rnd)
    fast_conv_case(d, "f_conv_wide", "conv", "int16", 3, 4, 15, 5, 3, 3, pads=(1, 1, 1, 1), reflect=True, rnd=rnd)
    # one output channel (the heads): interior windows read straight from x on RISC-V
    fast_conv_case(d, "f_conv_head", "conv", "int8", 5, 6, 11, 1, 3, 3, pads=(1, 1, 1, 1), reflect=True, rnd=rnd)
    fast_conv_case(d, "f_conv_head16", "conv", "int16", 16, 5, 12, 1, 3, 3, pads=(1, 1, 1, 1), rnd=rnd)
    fast_conv_case(d, "f_conv_headlut", "conv", "int8", 3, 4, 9, 1, 3, 3, pads=(0, 1, 1, 1),
                   table=RNG.integers(-128, 128, 256).astype(np.int8), rnd=rnd)
    # per-channel multipliers off the output stage's usual form (M >= 1/2, powers of two,
    # tiny M with shift -32 and below, M = 0) beside usual ones, in every block of rows
    edge = [2.0**-13, 0.75, 1 / 9, 2.0**-40, 2.0**-12 * 1.3, 1.0, 0.0, 2.0**-33 * 3, 1.5 * 2.0**-2,
            2.0**-14 * 1.9, 2.0**-31, 2.0**-12]
    for name, yd, table in (("f_conv_rq", "int8", None), ("f_conv_rq16", "int16", None),
                            ("f_conv_rqlut", "int8", RNG.integers(-128, 128, 256).astype(np.int8))):
        fast_conv_case(d, name, "conv", yd, 3, 5, 6, len(edge), 3, 3, pads=(1, 1, 1, 1),
                       ms=quantize_multiplier_array(np.array(edge)), table=table, rnd=rnd)
    fast_conv_case(d, "f_dw_dil", "dw", "int8", 5, 7, 9, 5, 3, 3, (1, 1), (2, 2), (2, 2, 2, 2), rnd=rnd)
    # the 3x3 pairs path (int8 out, stride_w 1, dilation 1 or 2): odd and even interiors, one
    # interior column, rows off the image at both ends, a row stride
    fast_conv_case(d, "f_dw_3", "dw", "int8", 6, 7, 9, 6, 3, 3, pads=(1, 1, 1, 1), rnd=rnd)
    fast_conv_case(d, "f_dw_3e", "dw", "int8", 3, 5, 8, 3, 3, 3, pads=(0, 1, 2, 0), rnd=rnd)
    fast_conv_case(d, "f_dw_3n", "dw", "int8", 2, 4, 3, 2, 3, 3, pads=(1, 1, 1, 1), rnd=rnd)
    fast_conv_case(d, "f_dw_dil_s", "dw", "int8", 4, 9, 11, 4, 3, 3, (2, 1), (2, 2), (2, 2, 1, 2), rnd=rnd)
    fast_conv_case(d, "f_dw_s2", "dw", "int16", 6, 8, 7, 6, 3, 3, (2, 2), (1, 1), (1, 1, 0, 1), rnd=rnd)
    fast_conv_case(d, "f_dw_k5", "dw", "int8", 4, 9, 10, 4, 5, 5, pads=(2, 2, 2, 2), rnd=rnd)  # not 3x3

    for name, rows, k, n, yd in (("f_mm_pad", 11, 24, 5, "int8"), ("f_mm", 6, 32, 4, "int16"),
                                 ("f_mm_g", 7, 40, 15, "int8")):
        a = rand((1, rows, k), "int8"); wt = rand((k, n), "int8"); za = int(RNG.integers(-9, 9))
        b = RNG.integers(-900, 900, n).astype(np.int32); m, s = mults(n, 1.0 / 2000)
        lo, hi = dtype_range(yd)
        wrows, k_pad = padded_rows(wt.T)
        scratch = d.scratch(name, 2 * k_pad)
        d.split_case(name, K.matmul(a, za, wt, b, m, s, 3, lo, hi, rnd), yd,
                     f"ddnd_matmul_s8_{'y16' if yd == 'int16' else 'y8'}({d.arr(name + '_a', a)}, "
                     f"{d.arr(name + '_w', interleave4(wrows))}, {d.arr(name + '_bf', fold_bias(b, wrows, za))}, "
                     f"{d.arr(name + '_m', m)}, {d.arr(name + '_s', s)}, 3, {lo}, {hi}, NULL, {rows}, {k}, {n}, "
                     f"{k_pad}, {scratch}, {{y}}, {{core}}, {{n}})")

    # k % 4 != 0: rows over the cores; else the columns of b packed cols at a time (blocks of one
    # column and odd tails, odd m, each zero point zero or not, the attention's extreme codes)
    for name, (bt, mm_, kk, nn), cols, (za, zb), real in (
            ("f_ma_wide", (2, 5, 7, 37), 0, (-5, 7), 1 / 3000), ("f_ma_narrow", (1, 3, 40, 8), 3, (-5, 7), 1 / 3000),
            ("f_ma_pack", (2, 5, 12, 37), 4, (-5, 7), 1 / 3000), ("f_ma_one", (1, 8, 64, 9), 1, (0, 7), 1 / 9000),
            ("f_ma_attn", (1, 8, 8, 60), 8, (-128, 9), 1 / 200), ("f_ma_bz0", (3, 2, 16, 5), 2, (3, 0), 1 / 900),
            ("f_ma_col1", (2, 5, 12, 7), 1, (-5, 7), 1 / 3000),
            # the multipliers of the attention's two products
            ("f_ma_attn_v", (1, 3, 8, 9), 2, (60, -100), (1754215424, -9)),
            ("f_ma_attn_qk", (1, 4, 256, 6), 1, (0, 7), (1403815808, -13)),
            # M >= 1/2 (not ddnd_rq_fast): the general requantization
            ("f_ma_big_m", (1, 3, 8, 10), 2, (-5, 7), 0.75), ("f_ma_big_m1", (1, 5, 8, 3), 1, (-5, 7), 0.6)):
        a, bb = rand((bt, mm_, kk), "int8"), rand((bt, kk, nn), "int8")
        mm, ss = real if isinstance(real, tuple) else quantize_multiplier(real)
        scratch = d.scratch(name, 4 * mm_ + max(cols, 1) * kk)
        d.split_case(name, K.matmul_act(a, za, bb, zb, mm, ss, 1, -128, 127, rnd), "int8",
                     f"ddnd_matmul_act_s8_y8({d.arr(name + '_a', a)}, {za}, {d.arr(name + '_b', bb)}, {zb}, "
                     f"{mm}, {ss}, 1, -128, 127, {bt}, {mm_}, {kk}, {nn}, {cols}, {scratch}, {{y}}, {{core}}, {{n}})")
    matmul_slices_cases(d, rnd)


def matmul_slices_cases(d, rnd):
    """ddnd_matmul_act_acc as the tiled program calls it on a product of two activations cut into
    slices of k (intops/ops/matmul.py, tiling SLICES): every core takes its share of the outputs
    in each slice, in turn, into one int64 accumulator per output; after the last slice the output
    equals the whole product's (including sums past 2^16 terms-worth of int8 partial sums)."""
    for name, (bt, m, k, n), cuts, (ad, bd) in (
            ("mm_acc", (2, 5, 40, 7), (0, 13, 26, 40), ("int8", "int8")),
            ("mm_acc_one", (1, 3, 9, 4), (0, 9), ("int8", "int8")),
            ("mm_acc_i16", (1, 4, 21, 6), (0, 8, 21), ("int16", "int8"))):
        a, b = rand((bt, m, k), ad), rand((bt, k, n), bd)
        za, zb = (-5, 7) if ad == "int8" else (0, 3)
        mm, ss = quantize_multiplier(1.0 / (3000 if ad == "int8" else 4000000))
        want = K.matmul_act(a, za, b, zb, mm, ss, 1, -128, 127, rnd)
        wname = d.arr(f"{name}_want", np.asarray(want).astype("int8"), "int8")
        got, acc = f"{name}_got", f"{name}_acc"
        d.decls.append(c_array(got, np.zeros(want.size), "int8", "static"))
        d.decls.append(c_array(acc, np.zeros(want.size), "int64", "static"))
        slices = []
        for i, (k0, k1) in enumerate(zip(cuts, cuts[1:])):
            sa = d.arr(f"{name}_a{i}", np.ascontiguousarray(a[..., k0:k1]), ad)
            sb = d.arr(f"{name}_b{i}", np.ascontiguousarray(b[:, k0:k1, :]), bd)
            slices.append((sa, sb, k1 - k0, int(i == 0)))
        for cores in (1, 3, 8):
            body = f"    memset({got}, 0x5a, sizeof {got});\n    memset({acc}, 0x5a, sizeof {acc});\n"
            for sa, sb, ks, first in slices:
                body += (f"    for (core = 0; core < {cores}; ++core) {{\n"
                         f"        ddnd_matmul_act_acc({sa}, {za}, {sb}, {zb}, {mm}, {ss}, 1, -128, 127, "
                         f"{DTYPE_CODES[ad]}, {DTYPE_CODES[bd]}, {bt}, {m}, {ks}, {n}, {first}, {acc}, {got}, "
                         f"DDND_INT8, core, {cores});\n    }}\n")
            d.calls.append(body + f"    errors += check(\"{name}_cores{cores}\", {got}, {wname}, sizeof {wname});\n")


EDGE_ACC = np.array([2**31 - 1, -2**31, -(2**31 - 1), 0, 1, -1, 2**30, -2**30, 2**27 + 3,
                     -(2**27) - 5, 65535, -65536, 8, -8, 24, -24, 7, -9], dtype=np.int32)
EDGE_M = [0.5, 0.75, 1.0, 3.99, 1.5 * 2.0**29, 2.0**27, 1.3 * 2.0**-31, 2.0**-30, 1 / 16, 1 / 9,
          0.0, 2.0**-31 * 3]


def gap8_cases(d, rnd):
    """The gap8 kernels (in both drivers: they do not depend on DDND_ROUNDING_ORT) and the
    requantization's overflow edges (|acc| = 2^31 - 1, -2^31, M >= 0.5, M near 2^30, tiny M,
    powers of two) through ddnd_requant on int32 accumulators."""
    for i, real in enumerate(EDGE_M):
        mm, ss = quantize_multiplier(real)
        d.case(f"rq_edge{i}", K.requant(EDGE_ACC, 0, mm, ss, -3, -32768, 32767, rnd), "int16",
               f"ddnd_requant({d.arr(f'rqe_x{i}', EDGE_ACC, 'int32')}, 0, {mm}, {ss}, -3, -32768, 32767, "
               f"DDND_INT32, {EDGE_ACC.size}, {{y}}, {{yd}}, {{core}}, {{n}})")

    a = rand((1, 4, 3, 5), "int8"); b2 = rand((1, 4, 3, 5), "int8"); bc = rand((1, 4, 1, 1), "int8")
    a16 = rand((1, 4, 3, 5), "int16")
    dims = d.arr("g8_dims", [1, 4, 3, 5], "int32")
    full = d.arr("g8_bs", [60, 15, 5, 1], "int32")
    bcs = d.arr("g8_bcs", [0, 1, 0, 0], "int32")
    (ma, mb), n = quantize_multiplier_shared([0.81, 0.33], [133, 124])
    d.case("add_gap8", K.add_gap8(a, 5, b2, -4, ma, mb, n, 2, -128, 127), "int8",
           f"ddnd_add_gap8({d.arr('g8_a', a)}, 5, {d.arr('g8_b', b2)}, -4, {ma}, {mb}, {n}, 2, -128, 127, "
           f"DDND_INT8, DDND_INT8, {dims}, {full}, {{y}}, {{yd}}, {{core}}, {{n}})")
    (ma, mb), n = quantize_multiplier_shared([1.7, 0.02], [32768 + 9, 124])
    d.case("add_gap8_i16", K.add_gap8(a16, -9, bc, -4, ma, mb, n, 11, -32768, 32767), "int16",
           f"ddnd_add_gap8({d.arr('g8_a16', a16)}, -9, {d.arr('g8_bc', bc)}, -4, {ma}, {mb}, {n}, 11, "
           f"-32768, 32767, DDND_INT16, DDND_INT8, {dims}, {bcs}, {{y}}, {{yd}}, {{core}}, {{n}})")
    ti = lambda s_, z: TensorInfo("t", (1,), "int8", s_, z)  # noqa: E731
    for name, b, bs, scalar, (sa, za, sb, zb, sy, zy) in (
            ("add_table", b2, full, False, (1 / 86, 6, 1 / 199, -2, 1 / 83, 2)),
            ("add_table_bc", bc, bcs, True, (1 / 70, 3, 1 / 192, -2, 1 / 68, 1))):
        ort = float32_add_params("t", sa, za, sb, zb, sy, zy)
        ma, n, table, _ = add_table_fit(ti(sa, za), np.arange(-128, 128), ti(sy, zy), ort, scalar)
        want = K.add_table_gap8(a, b, ma, table, -128, n, -128, 127)
        d.case(name, want, "int8",
               f"ddnd_add_table_gap8(g8_a, {d.arr(name + '_b', b)}, {ma}, {d.arr(name + '_t', table)}, "
               f"-128, {n}, -128, 127, DDND_INT8, DDND_INT8, {dims}, {bs}, {{y}}, {{yd}}, {{core}}, {{n}})")

    x = rand((1, 3, 4, 5), "int8")
    d.arr("u8_x", x)
    for name, real in (("up_gap8_even", 1 / 16), ("up_gap8", 1.13 / 16)):
        mm, ss = quantize_multiplier(real)
        d.case(name, K.upsample2x_gap8(x, 5, mm, ss, -1, -128, 127), "int8",
               f"ddnd_upsample2x_gap8(u8_x, 5, {mm}, {ss}, -1, -128, 127, DDND_INT8, 3, 4, 5, {{y}}, {{yd}}, {{core}}, {{n}})")
    # the int8 power-of-two path: one column, one row, extreme codes (saturation, ties)
    mm, ss = quantize_multiplier(1 / 16)
    for name, xe, zx, zy in (("up_gap8_w1", rand((1, 2, 3, 1), "int8"), 3, 2),
                             ("up_gap8_h1", rand((1, 2, 1, 6), "int8"), -4, 0),
                             ("up_gap8_ext", RNG.choice(np.array([-128, -127, 126, 127], np.int8), (1, 2, 4, 7)), -100, 90)):
        n_, c_, h_, w_ = xe.shape
        d.case(name, K.upsample2x_gap8(xe, zx, mm, ss, zy, -128, 127), "int8",
               f"ddnd_upsample2x_gap8({d.arr(name + '_x', xe)}, {zx}, {mm}, {ss}, {zy}, -128, 127, DDND_INT8, "
               f"{c_}, {h_}, {w_}, {{y}}, {{yd}}, {{core}}, {{n}})")
    x16 = rand((1, 2, 3, 3), "int16"); mm, ss = quantize_multiplier(0.9 / 16)
    d.case("up_gap8_i16", K.upsample2x_gap8(x16, 7, mm, ss, 0, -32768, 32767), "int16",
           f"ddnd_upsample2x_gap8({d.arr('u16_x', x16)}, 7, {mm}, {ss}, 0, -32768, 32767, DDND_INT16, "
           f"2, 3, 3, {{y}}, {{yd}}, {{core}}, {{n}})")
    # the int16 power-of-two path (the disparity head's x2): full-range codes, extremes, one
    # column, one row, a multiplier that saturates
    for name, xe, zx, zy, real in (
            ("up_gap8_i16_even", rand((1, 2, 4, 6), "int16"), 0, 0, 1 / 16),
            ("up_gap8_i16_ext", RNG.choice(np.array([-32768, -32767, 32766, 32767], np.int16), (1, 1, 3, 5)), 3, -2, 1 / 16),
            ("up_gap8_i16_w1", rand((1, 2, 3, 1), "int16"), -7, 5, 1 / 16),
            ("up_gap8_i16_h1", rand((1, 1, 1, 4), "int16"), 0, 0, 1 / 8)):
        n_, c_, h_, w_ = xe.shape
        mm, ss = quantize_multiplier(real)
        d.case(name, K.upsample2x_gap8(xe, zx, mm, ss, zy, -32768, 32767), "int16",
               f"ddnd_upsample2x_gap8({d.arr(name + '_x', xe)}, {zx}, {mm}, {ss}, {zy}, -32768, 32767, "
               f"DDND_INT16, {c_}, {h_}, {w_}, {{y}}, {{yd}}, {{core}}, {{n}})")
    table = RNG.integers(-(1 << 26), (1 << 26) + 1, 256).astype(np.int32); mm, ss = quantize_multiplier(3e-7)
    d.case("up_gap8_table", K.upsample2x_gap8(x, 0, mm, ss, 4, -128, 127, table, -128), "int8",
           f"ddnd_upsample2x_table_gap8(u8_x, {d.arr('ut_t', table)}, -128, {mm}, {ss}, 4, -128, 127, "
           f"DDND_INT8, 3, 4, 5, {{y}}, {{yd}}, {{core}}, {{n}})")

    # int8 rows of a multiple of 4 take the sums of x and x^2 with the zero point after (extreme
    # codes, zero points far from 0, a constant row); other lengths and int16 the direct sums
    for name, xd, c, zx in (("ln_gap8", "int8", 16, 2), ("ln_gap8_i16", "int16", 5, 2),
                            ("ln_gap8_c32", "int8", 32, -13), ("ln_gap8_c12", "int8", 12, 127),
                            ("ln_gap8_c7", "int8", 7, -128)):
        x = rand((1, 6, c), xd)
        if xd == "int8":
            x[0, 0, : c // 2], x[0, 0, c // 2:], x[0, 1, :] = -128, 127, 5
        g = RNG.integers(-(2**31 - 1), 2**31, c).astype(np.int32)
        be = RNG.integers(-(2**30 - 1), 2**30, c).astype(np.int32)
        eps, q = int(RNG.integers(0, 1 << 20)), ln_q_bits(c)
        lo, hi = dtype_range(xd)
        d.case(name, K.layernorm_gap8(x, zx, g, be, eps, q, 27, -3, lo, hi), xd,
               f"ddnd_layernorm_gap8({d.arr(name + '_x', x)}, {zx}, {d.arr(name + '_g', g)}, "
               f"{d.arr(name + '_b', be)}, {eps}, {q}, 27, -3, {lo}, {hi}, {DTYPE_CODES[xd]}, 6, {c}, "
               f"{{y}}, {{yd}}, {{core}}, {{n}})")

    x = rand((1, 4, 9), "int8")
    lut = np.round(2**20 * np.exp(-0.05 * np.arange(256))).astype(np.int32); mm, ss = quantize_multiplier(255.0 / 2**30)
    d.case("sm_gap8", K.softmax_gap8(x, lut, mm, ss, -128, -128, 127), "int8",
           f"ddnd_softmax_gap8({d.arr('smg_x', x)}, {d.arr('smg_lut', lut)}, {mm}, {ss}, -128, -128, 127, "
           f"DDND_INT8, 4, 9, {{y}}, {{yd}}, {{core}}, {{n}})")
    x = rand((1, 5, 12), "int8"); mm, ss = quantize_multiplier(127.0 / 2**30)
    d.case("l2_gap8", K.l2norm_gap8(x, 1, 300, mm, ss, 0, -128, 127), "int8",
           f"ddnd_l2norm_gap8({d.arr('l2g_x', x)}, 1, 300, {mm}, {ss}, 0, -128, 127, DDND_INT8, 5, 12, "
           f"{{y}}, {{yd}}, {{core}}, {{n}})")
    # rows of a multiple of 4 take sum x and sum x^2 with the zero point after: zero points far
    # from 0, extreme codes; a row of 10 the direct sum
    for name, c, zx in (("l2_gap8_zp", 64, -12), ("l2_gap8_ext", 16, 127), ("l2_gap8_c10", 10, 15)):
        x = rand((1, 3, c), "int8")
        x[0, 0, ::2], x[0, 0, 1::2] = -128, 127
        d.case(name, K.l2norm_gap8(x, zx, 300, mm, ss, 0, -128, 127), "int8",
               f"ddnd_l2norm_gap8({d.arr(name + '_x', x)}, {zx}, 300, {mm}, {ss}, 0, -128, 127, DDND_INT8, 3, {c}, "
               f"{{y}}, {{yd}}, {{core}}, {{n}})")
    x = np.zeros((1, 2, 12), np.int8); x[0, 1, 3] = 1   # a zero row (eps only) and a tiny one
    d.case("l2_gap8_eps", K.l2norm_gap8(x, 0, 0, mm, ss, 0, -128, 127), "int8",
           f"ddnd_l2norm_gap8({d.arr('l2e_x', x)}, 0, 0, {mm}, {ss}, 0, -128, 127, DDND_INT8, 2, 12, "
           f"{{y}}, {{yd}}, {{core}}, {{n}})")


def layernorm_f32_cases(d):
    """ORT's float32 DQ -> LayerNorm -> Q (kernels.layernorm_f32): row lengths with every tail
    shape of the eight-lane variance (none, 1 to 3, 4, 5 to 7 elements), 8-bit and 16-bit
    codes, constant rows (variance 0, a subnormal epsilon), a row per core and fewer rows than
    cores."""
    for c, rows, xd, yd, eps in ((8, 5, "int8", "int8", 1e-5), (9, 3, "uint8", "int8", 1e-6),
                                 (12, 4, "int8", "int16", 1e-5), (15, 9, "int8", "int8", 1e-3),
                                 (32, 2, "int8", "uint8", 1e-6), (100, 3, "int16", "int8", 1e-5),
                                 (20, 6, "int8", "int8", 1e-40)):
        x = rand((1, rows, c), xd)
        if eps < 1e-30:
            x[0, :3] = x[0, :3, :1]
        sx, sy = float(RNG.uniform(0.002, 0.3)), float(RNG.uniform(0.002, 0.1))
        zx, zy = int(RNG.integers(-5, 6)), int(RNG.integers(-5, 6))
        if yd == "int16":
            sy /= 300
        if xd == "int16":
            sx /= 200
        g = f32_bits(RNG.normal(1.0, 0.5, c)); b = f32_bits(RNG.normal(0.0, 0.3, c))
        sc = f32_bits([sx, sy, eps])
        lo, hi = dtype_range(yd)
        name = f"lnf_{c}_{xd}_{yd}"
        d.case(name, K.layernorm_f32(x, zx, g, b, sc, zy, lo, hi), yd,
               f"ddnd_layernorm_f32({d.arr(name + '_x', x)}, {zx}, {d.arr(name + '_g', g)}, "
               f"{d.arr(name + '_b', b)}, {d.arr(name + '_s', sc)}, {zy}, {lo}, {hi}, "
               f"{DTYPE_CODES[xd]}, {rows}, {c}, {{y}}, {{yd}}, {{core}}, {{n}})")


    # codes that keep (almost) every bit of the float32 output: s_y = 2^-22, 25-bit range
    for c in (8, 9, 12, 15, 100):
        x = rand((1, 64, c), "int8")
        g = f32_bits(RNG.normal(0.0, 0.4, c)); b = f32_bits(RNG.normal(0.0, 0.2, c))
        sc = f32_bits([float(RNG.uniform(0.002, 0.3)), 2.0**-22, 1e-5])
        name = f"lnf_bits_{c}"
        d.case(name, K.layernorm_f32(x, 1, g, b, sc, 0, -2**24, 2**24), "int32",
               f"ddnd_layernorm_f32({d.arr(name + '_x', x)}, 1, {d.arr(name + '_g', g)}, "
               f"{d.arr(name + '_b', b)}, {d.arr(name + '_s', sc)}, 0, -16777216, 16777216, "
               f"DDND_INT8, 64, {c}, {{y}}, {{yd}}, {{core}}, {{n}})")


def build_driver(rnd: str) -> str:
    d = Driver()
    if rnd == "ort":
        layernorm_f32_cases(d)
    fast_cases(d, rnd)
    conv_case(d, "conv_g2", "int8", "int8", 4, 7, 9, 6, 3, 3, (2, 1), (1, 2), (1, 2, 0, 1), 2, rnd)

    x = rand((1, 3, 4, 50), "int16")
    table = np.clip(np.cumsum(np.random.default_rng(5).integers(0, 3, 65536)) // 300 - 128, -128, 127)
    th, y0 = K.table_steps(table, -32768)
    d.case("lut_steps", K.lut_steps(x, th, y0), "int8",
           f"ddnd_lut_steps({d.arr('ls_x', x)}, {d.arr('ls_t', th.astype(np.int16), 'int16')}, {len(th)}, {y0}, "
           f"DDND_INT16, 600, {{y}}, {{yd}}, {{core}}, {{n}})")
    a = rand((1, 4, 3, 5), "int8"); bc = rand((1, 4, 1, 1), "int8"); b2 = rand((1, 4, 3, 5), "int8")
    ma, mb, sa, sb, fx, rr = float32_add_params("t", 1 / 70, 3, 1 / 192, -2, 1 / 68, 1)
    d.case("add_bcast", K.add(a, bc, ma, mb, sa, sb, fx, rr, -128, 127, True), "int8",
           f"ddnd_add({d.arr('add_a', a)}, {d.arr('add_c', bc)}, {ma}, {mb}, {sa}, {sb}, {fx}, {rr}, "
           f"-128, 127, 1, "
           f"DDND_INT8, DDND_INT8, {d.arr('add_dims', [1, 4, 3, 5], 'int32')}, "
           f"{d.arr('add_bs', [0, 1, 0, 0], 'int32')}, {{y}}, {{yd}}, {{core}}, {{n}})")
    ma, mb, sa, sb, fx, rr = float32_add_params("t", 0.013, 3, 2.1e-4, -2, 0.017, 1)
    d.case("add_act", K.add(a, b2, ma, mb, sa, sb, fx, rr, -128, 127), "int8",
           f"ddnd_add(add_a, {d.arr('add_b2', b2)}, {ma}, {mb}, {sa}, {sb}, {fx}, {rr}, -128, 127, 0, "
           f"DDND_INT8, DDND_INT8, add_dims, {d.arr('add_bs2', [60, 15, 5, 1], 'int32')}, {{y}}, {{yd}}, {{core}}, {{n}})")
    mm, ss = quantize_multiplier(1.0 / 150)
    d.case("mul_bcast", K.mul(a, 3, bc, -2, mm, ss, 1, -128, 127, rnd), "int8",
           f"ddnd_mul(add_a, 3, add_c, -2, {mm}, {ss}, 1, -128, 127, DDND_INT8, DDND_INT8, "
           f"add_dims, add_bs, {{y}}, {{yd}}, {{core}}, {{n}})")

    x = rand((1, 2, 3, 4), "int8"); mm, ss = quantize_multiplier(0.5)  # every odd value a tie
    d.case("requant_ties", K.requant(x, 0, mm, ss, 0, -128, 127, rnd), "int8",
           f"ddnd_requant({d.arr('rqt_x', x)}, 0, {mm}, {ss}, 0, -128, 127, DDND_INT8, 24, {{y}}, {{yd}}, {{core}}, {{n}})")

    x = rand((1, 3, 4, 5), "int8"); (im, ex), (om, ey) = float32_parts(1 / 68), float32_parts(1 / 69)
    d.arr('up_x', x)
    # the tiled program's split: each core its run of output rows of every plane
    d.case("upsample2x_rows", K.upsample2x(x, 5, im, om, ex - 4 - ey, -1, -128, 127), "int8",
           f"ddnd_upsample2x_rows(up_x, 5, {im}, {om}, {ex - 4 - ey}, -1, -128, 127, DDND_INT8, "
           f"3, 4, 5, 0, 4, 8 * {{core}} / {{n}}, 8 * ({{core}} + 1) / {{n}}, 0, 8, {{y}}, {{yd}})")
    # ORT's float32 ELU -> Resize: the taps' float32 values from a table (24-bit integers on 2^ex),
    # whole and by output rows (the tiled program's split)
    xt = rand((1, 3, 4, 5), "int8")
    tab = (RNG.integers(-(1 << 23), 1 << 23, 256) << RNG.integers(0, 3, 256)).astype(np.int64)
    want = K.upsample2x(xt, 0, im, om, 1, 3, -128, 127, tab, -128)
    d.case("upsample2x_table", want, "int8",
           f"ddnd_upsample2x_table({d.arr('upt_x', xt)}, {d.arr('upt_t', tab)}, -128, {om}, 1, 3, -128, 127, "
           f"DDND_INT8, 3, 4, 5, {{y}}, {{yd}})", splits=(1,))
    d.case("upsample2x_table_rows", want, "int8",
           f"ddnd_upsample2x_table_rows(upt_x, upt_t, -128, {om}, 1, 3, -128, 127, DDND_INT8, "
           f"3, 4, 5, 0, 4, 8 * {{core}} / {{n}}, 8 * ({{core}} + 1) / {{n}}, 0, 8, {{y}}, {{yd}})")

    # bilinear by other integer factors, by output rows (the tiled program's split): ORT's float32
    # at power-of-two factors (from codes and from a table), the gap8 sum at any
    xb = rand((1, 2, 3, 5), "int8")
    d.arr("ub_x", xb)
    want = K.upsample_bilinear(xb, 5, im, om, ex - 5 - ey, (4, 2), -1, -128, 127)
    d.case("upsample_bilinear_rows", want, "int8",
           f"ddnd_upsample_bilinear_rows(ub_x, 5, {im}, {om}, {ex - 5 - ey}, 4, 2, -1, -128, 127, DDND_INT8, "
           f"2, 3, 5, 0, 3, 12 * {{core}} / {{n}}, 12 * ({{core}} + 1) / {{n}}, 0, 12, {{y}}, {{yd}})")
    want = K.upsample_bilinear(xt, 0, im, om, 1, (1, 4), 3, -128, 127, tab, -128)
    d.case("upsample_bilinear_table_rows", want, "int8",
           f"ddnd_upsample_bilinear_table_rows(upt_x, upt_t, -128, {om}, 1, 1, 4, 3, -128, 127, DDND_INT8, "
           f"3, 4, 5, 0, 4, 4 * {{core}} / {{n}}, 4 * ({{core}} + 1) / {{n}}, 0, 4, {{y}}, {{yd}})")
    for name, xe, zx, scale, real, table in (
            ("ub_gap8_3x3", xb, 5, (3, 3), 1.13 / 36, None),
            ("ub_gap8_ext", RNG.choice(np.array([-128, -127, 126, 127], np.int8), (1, 2, 4, 3)), -100, (3, 5),
             1 / 60, None),
            ("ub_gap8_even", xb, -3, (4, 4), 1 / 64, None),
            ("ub_gap8_m", xb, 1, (2, 3), 0.71, None),       # not the usual multiplier: ddnd_rq_apply_gap8
            ("ub_gap8_table", xt, 0, (3, 1), 3e-7, RNG.integers(-(1 << 26), (1 << 26) + 1, 256).astype(np.int32))):
        _, c_, h_, w_ = xe.shape
        sh, sw = scale
        mm, ss = quantize_multiplier(real)
        want = K.upsample_bilinear_gap8(xe, zx, mm, ss, scale, 2, -128, 127, table, -128)
        tab_c = "NULL, 0" if table is None else f"{d.arr(name + '_t', table)}, -128"
        n_out = sh * h_
        d.case(name, want, "int8",
               f"ddnd_upsample_bilinear_gap8_rows({d.arr(name + '_x', xe)}, {zx}, (const int32_t *){tab_c}, {mm}, "
               f"{ss}, {sh}, {sw}, 2, -128, 127, DDND_INT8, {c_}, {h_}, {w_}, 0, {h_}, "
               f"{n_out} * {{core}} / {{n}}, {n_out} * ({{core}} + 1) / {{n}}, 0, {n_out}, {{y}}, {{yd}})")
    x16 = rand((1, 2, 3, 4), "int16")
    mm, ss = quantize_multiplier(0.9 / 24)
    d.case("ub_gap8_i16", K.upsample_bilinear_gap8(x16, 7, mm, ss, (2, 3), 0, -32768, 32767), "int16",
           f"ddnd_upsample_bilinear_gap8_rows({d.arr('ub16_x', x16)}, 7, NULL, 0, {mm}, {ss}, 2, 3, 0, -32768, "
           f"32767, DDND_INT16, 2, 3, 4, 0, 3, 6 * {{core}} / {{n}}, 6 * ({{core}} + 1) / {{n}}, 0, 6, {{y}}, {{yd}})")

    gap8_cases(d, rnd)
    typed_cases(d, rnd)
    return d.source()


def typed_cases(d, rnd):
    """The typed entry points (no element-type arguments) on the generic cases' shapes and on
    shapes that cross the cores' shares in awkward places: word copies that start and end
    unaligned, concat segments cut by a share, rows fewer than cores."""
    x = rand((1, 3, 7, 11), "int8"); table = rand((256,), "int8")
    d.case("lut_s8", K.lut(x, table, -128), "int8",
           f"ddnd_lut_s8_y8({d.arr('lts_x', x)}, {d.arr('lts_t', table)}, -128, 231, {{y}}, {{core}}, {{n}})")
    x = RNG.integers(-100, 128, size=(1, 77)).astype(np.int8); table = rand((228,), "int8")
    d.case("lut_s8_part", K.lut(x, table, -100), "int8",
           f"ddnd_lut_s8_y8({d.arr('ltp_x', x)}, {d.arr('ltp_t', table)}, -100, 77, {{y}}, {{core}}, {{n}})")
    x = rand((1, 2, 5, 31), "int16")
    table = np.clip(np.cumsum(np.random.default_rng(6).integers(0, 3, 65536)) // 300 - 128, -128, 127)
    th, y0 = K.table_steps(table, -32768)
    first, shift = LutSteps.buckets(th)
    d.case("lut_steps_s16", K.lut_steps(x, th, y0), "int8",
           f"ddnd_lut_steps_s16_y8({d.arr('lss_x', x)}, {d.arr('lss_t', th.astype(np.int16), 'int16')}, "
           f"{len(th)}, {y0}, {d.arr('lss_f', first, 'uint8')}, {shift}, 310, {{y}}, {{core}}, {{n}})")

    a = rand((1, 6, 5, 7), "int8"); bc = rand((1, 6, 1, 1), "int8"); b2 = rand((1, 6, 5, 7), "int8")
    brow = rand((1, 1, 5, 7), "int8")
    dims = d.arr("ad8_dims", [1, 6, 5, 7], "int32")
    ma, mb, sa, sb, fx, rr = float32_add_params("t", 1 / 70, 3, 1 / 192, -2, 1 / 68, 1)
    d.case("add_s8_bcast", K.add(a, bc, ma, mb, sa, sb, fx, rr, -128, 127, True), "int8",
           f"ddnd_add_s8_y8({d.arr('ad8_a', a)}, {d.arr('ad8_c', bc)}, {ma}, {mb}, {sa}, {sb}, {fx}, {rr}, "
           f"-128, 127, 1, {dims}, {d.arr('ad8_bs', [0, 1, 0, 0], 'int32')}, {{y}}, {{core}}, {{n}})")
    ma, mb, sa, sb, fx, rr = float32_add_params("t", 0.013, 3, 2.1e-4, -2, 0.017, 1)
    d.case("add_s8_act", K.add(a, b2, ma, mb, sa, sb, fx, rr, -128, 127), "int8",
           f"ddnd_add_s8_y8(ad8_a, {d.arr('ad8_b2', b2)}, {ma}, {mb}, {sa}, {sb}, {fx}, {rr}, -128, 127, 0, "
           f"{dims}, {d.arr('ad8_bs2', [210, 35, 7, 1], 'int32')}, {{y}}, {{core}}, {{n}})")
    d.case("add_s8_rows", K.add(a, brow, ma, mb, sa, sb, fx, rr, -128, 127), "int8",
           f"ddnd_add_s8_y8(ad8_a, {d.arr('ad8_br', brow)}, {ma}, {mb}, {sa}, {sb}, {fx}, {rr}, -128, 127, 0, "
           f"{dims}, {d.arr('ad8_bs3', [0, 0, 7, 1], 'int32')}, {{y}}, {{core}}, {{n}})")
    mm, ss = quantize_multiplier(1.0 / 150)
    d.case("mul_s8_bcast", K.mul(a, 3, bc, -2, mm, ss, 1, -128, 127, rnd), "int8",
           f"ddnd_mul_s8_y8(ad8_a, 3, ad8_c, -2, {mm}, {ss}, 1, -128, 127, {dims}, ad8_bs, {{y}}, {{core}}, {{n}})")

    # concat: input 0 an identity (copied), input 1 requantized, input 2 copied; along
    # channels (outer 1) and along the last axis (outer 3 * 5: segments of 1, 7 and 9 elements)
    x0, x1, x2 = rand((3, 5, 1), "int8"), rand((3, 5, 7), "int8"), rand((3, 5, 9), "int8")
    m, s = quantize_multiplier_array([1.0, 0.7, 1.0])
    from ddnd_deploy.intops.layouts import concat_copies
    from ddnd_deploy.intops.intgraph import TensorInfo
    infos = [TensorInfo(f"x{i}", v.shape, "int8", 1.0, zp) for i, (v, zp) in enumerate(((x0, 5), (x1, -3), (x2, 5)))]
    copies = concat_copies(infos, m, s, TensorInfo("y", (3, 5, 17), "int8", 1.0, 5))
    assert copies == [1, 0, 1]
    for nm, v in (("cc8_x0", x0), ("cc8_x1", x1), ("cc8_x2", x2)):
        d.arr(nm, v)
    d.decls.append("static const void *const cc8_xs[3] = {cc8_x0, cc8_x1, cc8_x2};\n")
    zps, mn, sn, cp = d.arr("cc8_zp", [5, -3, 5], "int32"), d.arr("cc8_m", m), d.arr("cc8_s", s), \
        d.arr("cc8_copy", copies, "int32")
    d.case("concat_s8_last", K.concat([x0, x1, x2], [5, -3, 5], m, s, 5, 2, -128, 127, rnd), "int8",
           f"ddnd_concat_s8_y8(cc8_xs, {zps}, {mn}, {sn}, {cp}, 5, -128, 127, 3, 15, "
           f"{d.arr('cc8_in', [1, 7, 9], 'int32')}, {{y}}, {{core}}, {{n}})")
    flat = [v.reshape(-1) for v in (x0, x1, x2)]
    d.case("concat_s8_chan", K.concat(flat, [5, -3, 5], m, s, 5, 0, -128, 127, rnd), "int8",
           f"ddnd_concat_s8_y8(cc8_xs, {zps}, {mn}, {sn}, {cp}, 5, -128, 127, 3, 1, "
           f"{d.arr('cc8_in1', [15, 105, 135], 'int32')}, {{y}}, {{core}}, {{n}})")
    d.case("concat_generic_copy", K.concat(flat, [5, -3, 5], m, s, 5, 0, -128, 127, rnd), "int8",
           f"ddnd_concat(cc8_xs, {zps}, {mn}, {sn}, {cp}, 5, -128, 127, 3, "
           f"{d.arr('cc8_dt', [0, 0, 0], 'int32')}, 1, cc8_in1, {{y}}, {{yd}}, {{core}}, {{n}})")

    for name, dt, shape, pads in (("pad_b8", "int8", (2, 5, 37), (2, 3, 1, 2)),
                                  ("pad_b8_u8", "uint8", (3, 4, 6), (1, 1, 1, 1)),
                                  ("pad_i16", "int16", (2, 6, 9), (2, 2, 3, 1))):
        x = rand((1, *shape), dt)
        fn = "ddnd_pad_reflect_b8" if name.startswith("pad_b8") else "ddnd_pad_reflect"
        tcode = "" if fn.endswith("b8") else f"{DTYPE_CODES[dt]}, "
        d.case(name, K.pad_reflect(x, pads), dt,
               f"{fn}({d.arr(name + '_x', x)}, {pads[0]}, {pads[1]}, {pads[2]}, {pads[3]}, {tcode}"
               f"{shape[0]}, {shape[1]}, {shape[2]}, {{y}}, {{core}}, {{n}})")

    x = rand((1, 3, 7, 8), "int8"); mm, ss = quantize_multiplier(1.0 / 9)
    d.case("avgpool_s8", K.avgpool(x, -4, (3, 3), (2, 2), (1, 1, 1, 1), mm, ss, 2, -128, 127, rnd), "int8",
           f"ddnd_avgpool_s8_y8({d.arr('aps_x', x)}, -4, 3, 3, 2, 2, 1, 1, 1, 1, {mm}, {ss}, 2, -128, 127, "
           f"3, 7, 8, {{y}}, {{core}}, {{n}})")
    x = rand((1, 1, 5, 6), "int8")
    d.case("avgpool_s8_small", K.avgpool(x, 0, (2, 2), (2, 2), (0, 0, 0, 0), mm, ss, 0, -128, 127, rnd), "int8",
           f"ddnd_avgpool_s8_y8({d.arr('ap1_x', x)}, 0, 2, 2, 2, 2, 0, 0, 0, 0, {mm}, {ss}, 0, -128, 127, "
           f"1, 5, 6, {{y}}, {{core}}, {{n}})")

    for rows in (2, 11):
        x = rand((1, rows, 24), "int8"); g = RNG.integers(-(1 << 24), 1 << 24, 24).astype(np.int32)
        be = RNG.integers(-(1 << 20), 1 << 20, 24).astype(np.int32)
        d.case(f"layernorm_s8_r{rows}", K.layernorm(x, -1, g, be, 77, 22, 3, -128, 127), "int8",
               f"ddnd_layernorm_s8_y8({d.arr(f'lns{rows}_x', x)}, -1, {d.arr(f'lns{rows}_g', g)}, "
               f"{d.arr(f'lns{rows}_b', be)}, 77, 22, 3, -128, 127, {rows}, 24, {{y}}, {{core}}, {{n}})")
        lut = np.round(2**20 * np.exp(-0.05 * np.arange(256))).astype(np.int32)
        mm, ss = quantize_multiplier(255.0 / 2**30)
        d.case(f"softmax_s8_r{rows}", K.softmax(x, lut, mm, ss, -128, -128, 127), "int8",
               f"ddnd_softmax_s8_y8(lns{rows}_x, {d.arr(f'sms{rows}_lut', lut)}, {mm}, {ss}, -128, -128, 127, "
               f"{rows}, 24, {{y}}, {{core}}, {{n}})")
        mm, ss = quantize_multiplier(127.0 / 2**30)
        d.case(f"l2norm_s8_r{rows}", K.l2norm(x, 2, 300, mm, ss, 0, -128, 127), "int8",
               f"ddnd_l2norm_s8_y8(lns{rows}_x, 2, 300, {mm}, {ss}, 0, -128, 127, {rows}, 24, "
               f"{{y}}, {{core}}, {{n}})")

    x = rand((1, 13, 4, 8), "int8")
    d.case("transpose_b8", K.transpose(x, (0, 2, 3, 1)), "int8",
           f"ddnd_transpose_b8({d.arr('trb_x', x)}, {d.arr('trb_p', [0, 2, 3, 1], 'int32')}, 4, "
           f"{d.arr('trb_d', [1, 13, 4, 8], 'int32')}, {{y}}, {{core}}, {{n}})")
    x = rand((5, 3, 7), "int16")
    d.case("transpose_i16_r3", K.transpose(x, (2, 0, 1)), "int16",
           f"ddnd_transpose({d.arr('tr3_x', x)}, {d.arr('tr3_p', [2, 0, 1, 0], 'int32')}, DDND_INT16, 3, "
           f"{d.arr('tr3_d', [5, 3, 7, 1], 'int32')}, {{y}}, {{core}}, {{n}})")
    x = rand((1, 37), "int8")
    d.case("reshape_copy", x.reshape(37), "int8",
           f"ddnd_reshape({d.arr('rs_x', x)}, DDND_INT8, 37, {{y}}, {{core}}, {{n}})")


@pytest.fixture(scope="module", params=["gap8", "ort"])
def kernel_dir(request, tmp_path_factory):
    """(staged sources with the driver of one rounding, the -D that selects it)."""
    d = build.stage_sources(tmp_path_factory.mktemp(f"ckernels_{request.param}"), ["common", "kernels"])
    (d / "ddnd_test_kernels.c").write_text(build_driver(request.param))
    return d, [f"DDND_ROUNDING_ORT={int(request.param == 'ort')}"]


SOURCES = ["ddnd_kernels.c", "ddnd_kernels_f32.c", "ddnd_test_kernels.c"]


@pytest.mark.parametrize("target", ["host", "asan", "plain", "sse2", "avx2", "rv32"])
def test_c_kernels_equal_numpy(kernel_dir, target):
    """host: the x86 dot products (VNNI where the CPU has it, else AVX2, else SSE2); avx2: no
    VNNI (DDND_NO_VNNI); sse2: SSE2 only (DDND_NO_AVX2); plain: the portable loops
    (DDND_NO_SIMD); rv32: the 4-bytes-a-step path the GAP8 takes with its dot-product
    instruction."""
    kernel_dir, defines = kernel_dir
    if target == "rv32":
        if build.rv32_missing():
            pytest.skip(f"rv32 toolchain missing: {build.rv32_missing()}")
        exe = build.build_rv32(kernel_dir, kernel_dir / "k_rv32", SOURCES + ["ddnd_port_rv32.c"],
                               defines=defines)
    else:
        exe = build.build_host(kernel_dir, kernel_dir / f"k_{target}", SOURCES + ["ddnd_port_host.c"],
                               sanitize=target == "asan",
                               defines=defines + {"plain": ["DDND_NO_SIMD"], "sse2": ["DDND_NO_AVX2"],
                                                  "avx2": ["DDND_NO_VNNI"]}.get(target, []))
    res = build.run(exe, rv32=target == "rv32")
    assert res.returncode == 0 and res.stdout.strip().endswith("OK"), res.stdout + res.stderr


def test_driver_detects_a_wrong_kernel(kernel_dir):
    """The comparison is real: a kernel with its rounding changed must fail."""
    kernel_dir, defines = kernel_dir
    src = (kernel_dir / "ddnd_kernels.c").read_text()
    broken = kernel_dir / "broken"
    broken.mkdir(exist_ok=True)
    for f in kernel_dir.glob("*.[ch]"):
        (broken / f.name).write_text(f.read_text())
    (broken / "ddnd_kernels.c").write_text(src.replace("int64_t acc = bias[co];", "int64_t acc = bias[co] + 4096;"))
    exe = build.build_host(broken, broken / "k_broken", SOURCES + ["ddnd_port_host.c"], defines=defines)
    res = build.run(exe)
    assert res.returncode > 0 and "mismatch" in res.stdout


def test_driver_detects_a_wrong_fast_kernel(kernel_dir):
    """The fast cases are real too: a dot product off by 2^16 must fail them."""
    kernel_dir, defines = kernel_dir
    broken = kernel_dir / "broken_fast"
    broken.mkdir(exist_ok=True)
    for f in kernel_dir.glob("*.[ch]"):
        (broken / f.name).write_text(f.read_text())
    dot = (kernel_dir / "ddnd_dot.h").read_text()
    assert "    s[3] = s11;\n" in dot
    (broken / "ddnd_dot.h").write_text(dot.replace("    s[3] = s11;\n", "    s[3] = s11 + 65536;\n"))
    exe = build.build_host(broken, broken / "k_broken", SOURCES + ["ddnd_port_host.c"], defines=defines)
    res = build.run(exe)
    assert res.returncode > 0 and "mismatch f_conv_cores1" in res.stdout
    assert "mismatch conv_g2" not in res.stdout


@pytest.mark.parametrize("kernel_dir", ["gap8"], indirect=True)
def test_driver_detects_a_wrong_gap8_rounding(kernel_dir):
    """The gap8 cases are real: the requantization rounding half down instead of up must fail."""
    kernel_dir, defines = kernel_dir
    broken = kernel_dir / "broken_gap8"
    broken.mkdir(exist_ok=True)
    for f in kernel_dir.glob("*.[ch]"):
        (broken / f.name).write_text(f.read_text())
    arith = (kernel_dir / "ddnd_arith.h").read_text()
    good = "        return (hi + ((int32_t)1 << (q->rsh - 1))) >> q->rsh;\n"
    assert good in arith
    (broken / "ddnd_arith.h").write_text(arith.replace(good, good.replace("(hi + ", "(hi - 1 + ")))
    exe = build.build_host(broken, broken / "k_broken", SOURCES + ["ddnd_port_host.c"], defines=defines)
    res = build.run(exe)
    assert res.returncode > 0 and "mismatch rq_edge" in res.stdout and "mismatch up_gap8_cores1\n" in res.stdout
