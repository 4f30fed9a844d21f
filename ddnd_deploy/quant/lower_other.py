"""Region handlers for the non-convolution ops: add/mul, concat, resize, pad, pooling,
LayerNorm, softmax, L2 normalisation and data movement (mixed into lower_ops.Builder).
"""

from __future__ import annotations

import math

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.fixedpoint import (INT32_LIM, bit_length, dequantize_int, float32_parts,
                                          quantize_multiplier_array,
                                          quantize_multiplier_shared, quantize_real,
                                          round_shift_even)
from ddnd_deploy.intops.f32ops import f32_bits
from ddnd_deploy.intops.intgraph import TensorInfo, dtype_range
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.ops.movement import resize_factors, slice_bounds, split_sizes
from ddnd_deploy.intops.registry import spec_of

# ORT 1.32 runs a LayerNormalization row of C >= 8 floats with MLAS's AVX2 kernel on x86, which
# the ort form emulates (kernels.layernorm_f32); shorter rows (ORT: another loop), epsilon <= 0
# (ORT: NaN on a constant row) and a LayerNorm after an elementwise prefix take the integer form
LN_F32_MIN_C = 8
TABLE_BITS = 26   # gap8 upsample2x_table: |table| <= 2^26, so 16 |table| fits int32


BILINEAR_MAX_PRODUCT = 4096   # sh sw: K = 4 sh sw <= 2^14, so K |d| fits int32 for int16 inputs


def bilinear_table_bits(scale) -> int:
    """The gap8 bilinear table's bits: |table| <= 2^b with K 2^b <= 2^30, K = 4 sh sw the weights'
    sum (kernels.upsample_bilinear_gap8): 26 at x2, 24 at x3 and x4."""
    k = 4 * scale[0] * scale[1]
    return 30 - (k - 1).bit_length()


def span(t: TensorInfo) -> int:
    """The largest |q - zero_point| of a tensor's integer type."""
    lo, hi = dtype_range(t.dtype)
    return max(t.zero_point - lo, hi - t.zero_point)


def ln_q_bits(c: int) -> int:
    """The fraction bits q of the normalised value in the gap8 LayerNorm (kernels.layernorm_gap8):
    25 - ceil(log2(C) / 2), so that |n| <= 1.5 sqrt(C - 1) 2^q < 2^26 for every C."""
    return 25 - (math.ceil(math.log2(c) / 2) if c > 1 else 0)


def _mq(reals):
    return quantize_multiplier_array(np.atleast_1d(np.asarray(reals, dtype=np.float64)))


class OtherHandlers:
    """Handlers that need only the Builder's ``qm``, ``t``, ``emit`` and ``tensors``."""

    def _const_operand(self, node, name):
        """(int array, scale, zero point) of a constant operand; a float one is quantized here."""
        dq = self.qm.dq_const(name)
        if dq is not None:
            q, s, zp, _ = dq
            if s.size == 1 and zp.size == 1:
                return q.astype(np.int64), float(s.reshape(())), int(zp.reshape(()))
        v = self.qm.const[name].astype(np.float64)  # int8 symmetric, per tensor
        scale = float(np.max(np.abs(v))) / 127.0 or 1.0
        return np.round(v / scale).astype(np.int64), scale, 0

    def _real_const(self, name):
        """The real value of a constant operand, as ORT sees it: DQ in float32, or the float."""
        dq = self.qm.dq_const(name)
        if dq is not None:
            q, s, zp, _ = dq
            if s.size == 1 and zp.size == 1:
                return dequantize_int(q, float(s.reshape(())), int(zp.reshape(()))).astype(
                    np.float64)
        return self.qm.const[name].astype(np.float64)

    def binary(self, node, acts, out):
        """Add or Mul of two activations, or of an activation and a broadcast constant."""
        y = self.t(out)
        a = self.t(acts[0])
        if len(acts) == 2:
            b = self.t(acts[1])
            bq, bs, bz, inputs, params, attrs = None, b.scale, b.zero_point, acts, {}, {}
        else:
            cname = next(i for i in node.input if i in self.qm.const)
            bq, bs, bz = self._const_operand(node, cname)
            rank = len(a.shape)
            bq = bq.reshape((1,) * (rank - bq.ndim) + bq.shape)
            inputs, params, attrs = acts, {"const": bq.astype(np.int8 if bq.min() >= -128
                                                              and bq.max() <= 127 else np.int32)}, {"const_zp": bz}
        if node.op_type == "Add":
            bshape = tuple(self.t(acts[1]).shape) if len(acts) == 2 else tuple(bq.shape)
            b_scalar = bshape != tuple(a.shape) and bshape[-1] == 1 and a.shape[-1] != 1
            ort = float32_add_params(node.name, a.scale, a.zero_point, bs, bz, y.scale, y.zero_point)
            if self.gap8:
                lo_b, hi_b = (dtype_range(self.t(acts[1]).dtype) if len(acts) == 2
                              else (int(bq.min()), int(bq.max())))
                b_codes = np.arange(lo_b, hi_b + 1, dtype=np.int64)
                return self._add_gap8(node, inputs, out, attrs, params, a, bs, bz, b_codes,
                                      ort, b_scalar)
            ma, mb, sa, sb, fixed, right = ort
            params.update(multiplier=np.array([ma, mb], np.int32),
                          shift=np.array([sa, sb, right], np.int32), fixed=np.array([fixed], np.int64))
            attrs = {**attrs, "b_scalar": int(b_scalar)}
            self.emit(node.name, "add", inputs, [out], attrs, params, int(np.prod(y.shape)))
        else:
            db = span(self.t(acts[1])) if len(acts) == 2 else int(np.max(np.abs(bq - bz), initial=0))
            self.check_acc(node, span(a) * db, "product")
            m, s = _mq(a.scale * bs / y.scale)
            params.update(multiplier=m, shift=s)
            self.emit(node.name, "mul", inputs, [out], attrs, params, int(np.prod(y.shape)))

    def _add_gap8(self, node, inputs, out, attrs, params, a, bs, bz, b_codes, ort, b_scalar):
        """The gap8 Add: ORT's QLinearAdd tabulated (``add_table_fit``) when both operands are
        8-bit, else two multipliers on one shift (kernels.add_gap8)."""
        y = self.t(out)
        numel = int(np.prod(y.shape))
        if _is8(a) and b_codes.size <= 256:
            fit = add_table_fit(a, b_codes, y, ort, b_scalar)
            if fit is not None:
                ma, n, table, mismatches = fit
                params.update(multiplier=np.array([ma], np.int32), shift=np.array([n], np.int32),
                              table=table)
                self.emit(node.name, "add", inputs, [out],
                          {**attrs, "b_min": int(b_codes[0]), "ort_mismatch": mismatches},
                          params, numel)
                return
        db = span(self.t(inputs[1])) if len(inputs) == 2 else int(np.max(np.abs(b_codes - bz), initial=0))
        try:
            (ma, mb), n = quantize_multiplier_shared([a.scale / y.scale, bs / y.scale], [span(a), db])
        except ValueError:
            raise DDNDError(f"node {node.name!r} (Add): input / output scale ratios "
                            f"{a.scale / y.scale:g}, {bs / y.scale:g} are too large for the gap8 "
                            "add's 32-bit sum; recalibrate, or lower with --rounding ort") from None
        params.update(multiplier=np.array([ma, mb], np.int32), shift=np.array([n], np.int32))
        self.emit(node.name, "add", inputs, [out], attrs, params, numel)

    def concat(self, node, acts, out):
        """Concat; an 8-bit input on another scale is first mapped onto the output's by a LUT.

        In both roundings: the LUT is ORT's float32 Q(DQ(x)), exact against ORT where a
        requantization would round differently on the frequent exact ties of 1/n scales, and
        one table read per element is cheaper than a requantization."""
        y = self.t(out)
        axis = int(self.qm.attr(node, "axis", 1)) % len(y.shape)
        names = [self.int_name[self.qm.dq_source[i]] for i in node.input]
        for i, name in enumerate(names):
            if not self._same_q(self.t(name), y) and _is8(self.t(name)) and _is8(y):
                tmp = f"{out}_in{i}"
                self.tensors[tmp] = TensorInfo(tmp, self.t(name).shape, y.dtype, y.scale,
                                               y.zero_point)
                self._emit_requant_lut(f"{node.name}_in{i}", name, tmp)
                names[i] = tmp
        m, s = _mq([self.t(n).scale / y.scale for n in names])
        self.emit(node.name, "concat", names, [out], {"axis": axis},
                  {"multiplier": m, "shift": s}, 0)

    def resize_mode(self, node) -> str:
        """A Resize node's mode (ONNX's default nearest)."""
        mode = self.qm.attr(node, "mode", b"nearest")
        return mode.decode() if isinstance(mode, bytes) else mode

    def resize(self, node, acts, out, table=None):
        """Bilinear by integer factors of DQ(x) (x2: upsample2x; any other: upsample_bilinear), or
        with ``table`` = (A, in_min, ex) of the float32 values that elementwise ops before the
        Resize make of each code (``lower_tables.float32_grid``); a nearest Resize copies codes
        (its output keeps the input's quantization)."""
        x, y = self.t(acts[0]), self.t(out)     # (mode, coordinates, factors: upsample2x's onnx_rules)
        if self.resize_mode(node) == "nearest":
            factors = resize_factors(x.shape, y.shape)
            if table is not None or factors is None or (x.dtype, x.scale, x.zero_point) != (
                    y.dtype, y.scale, y.zero_point):
                raise DDNDError(f"node {node.name!r} (Resize): a nearest Resize runs on its input's codes; "
                                "supported: the same quantization in and out and integer factors of H and W")
            self.emit(node.name, "upsample_nearest", acts, [out], {"scale": factors}, {}, 0)
            return
        factors = resize_factors(x.shape, y.shape)    # integer factors (upsample2x's onnx_rules)
        if factors == (2, 2):
            return self._upsample2x(node, acts, out, x, y, table)
        sh, sw = factors
        if sh * sw > BILINEAR_MAX_PRODUCT:
            raise DDNDError(f"node {node.name!r} (Resize): a bilinear Resize by {sh}x{sw} is beyond the "
                            f"integer kernels' bounds; supported: sh sw <= {BILINEAR_MAX_PRODUCT}")
        k = 4 * sh * sw         # the weights' sum: weights ky kx / k (kernels.bilinear_taps)
        attrs = {"scale": (sh, sw)}
        if self.gap8:
            # one exact integer sum of the four weighted taps, one requantization
            params, s_in = {}, x.scale
            if table is not None:   # the float32 values A 2^ex, rounded to the table's bits
                a = np.asarray(table[0], dtype=np.int64)
                kb = max(0, int(bit_length(np.max(np.abs(a), initial=0))) - bilinear_table_bits((sh, sw)))
                tq = a if kb == 0 else round_shift_even(a, kb)
                params["in_table"] = tq.astype(np.int32)
                attrs["in_min"] = int(table[1])
                s_in = 2.0 ** (table[2] + kb)
            m, s = _mq(s_in / (k * y.scale))
            params.update(multiplier=m, shift=s)
            self.emit(node.name, "upsample_bilinear", acts, [out], attrs, params, 4 * int(np.prod(y.shape)))
            return
        problem = spec_of("upsample_bilinear", rounding=self.rounding).scale_problem(sh, sw)
        if problem:             # (checked on reading the model: ir.lowerable)
            raise DDNDError(f"node {node.name!r} (Resize): {problem}")
        # ORT runs DQ -> float32 Resize -> Q; with dyadic weights the kernel emulates that exactly
        in_mant, ex = float32_parts(x.scale) if table is None else (0, table[2])
        out_mant, ey = float32_parts(y.scale)
        params = {"in_mant": np.array([in_mant], np.int32),
                  "out_mant": np.array([out_mant], np.int32),
                  "exp": np.array([ex - (k.bit_length() - 1) - ey], np.int32)}
        if table is not None:
            params["in_table"] = table[0]
            attrs["in_min"] = int(table[1])
        self.emit(node.name, "upsample_bilinear", acts, [out], attrs, params, 4 * int(np.prod(y.shape)))

    def _upsample2x(self, node, acts, out, x, y, table):
        """Bilinear x2 (upsample2x): weights k / 16."""
        attrs = {"scale": 2}
        if self.gap8:
            # one exact integer sum of the four weighted taps (weights k / 16), one requantization
            params, s_in = {}, x.scale
            if table is not None:   # the float32 values A 2^ex, rounded to <= 26 bits: T 2^(ex+k)
                a = np.asarray(table[0], dtype=np.int64)
                k = max(0, int(bit_length(np.max(np.abs(a), initial=0))) - TABLE_BITS)
                tq = a if k == 0 else round_shift_even(a, k)
                params["in_table"] = tq.astype(np.int32)
                attrs["in_min"] = int(table[1])
                s_in = 2.0 ** (table[2] + k)
            m, s = _mq(s_in / (16.0 * y.scale))
            params.update(multiplier=m, shift=s)
            self.emit(node.name, "upsample2x", acts, [out], attrs, params, 4 * int(np.prod(y.shape)))
            return
        # ORT runs DQ -> float32 Resize -> Q; the kernel emulates that float32 exactly
        in_mant, ex = float32_parts(x.scale) if table is None else (0, table[2])
        out_mant, ey = float32_parts(y.scale)
        params = {"in_mant": np.array([in_mant], np.int32),
                  "out_mant": np.array([out_mant], np.int32),
                  "exp": np.array([ex - 4 - ey], np.int32)}
        if table is not None:
            params["in_table"] = table[0]
            attrs["in_min"] = int(table[1])
        self.emit(node.name, "upsample2x", acts, [out], attrs, params, 4 * int(np.prod(y.shape)))

    def pad(self, node, acts, out):
        pads = [int(p) for p in self.qm.const[node.input[1]]]     # (reflect, H and W: pad_reflect's onnx_rules)
        x = self.t(acts[0])
        inner = out if self._same_q(x, self.t(out)) else self._tmp(out, x)
        self.emit(node.name, "pad_reflect", acts, [inner],
                  {"pads": (pads[2], pads[3], pads[6], pads[7])}, {}, 0)
        self._requant_to(node.name, inner, out)

    def avgpool(self, node, acts, out):
        qm = self.qm
        x, y = self.t(acts[0]), self.t(out)
        k = tuple(qm.attr(node, "kernel_shape"))
        stride = tuple(qm.attr(node, "strides", [1, 1]))
        pads = tuple(qm.attr(node, "pads", [0, 0, 0, 0]))     # (ceil_mode 0, padding counted: avgpool's onnx_rules)
        m, s = _mq(x.scale / (k[0] * k[1] * y.scale))
        self.emit(node.name, "avgpool", acts, [out],
                  {"kernel_shape": k, "stride": stride, "pads": pads, "count_include_pad": 1},
                  {"multiplier": m, "shift": s}, k[0] * k[1] * int(np.prod(y.shape)))

    def global_avgpool(self, node, acts, out):
        """GlobalAveragePool: an average pool whose window is the whole H x W map."""
        x, y = self.t(acts[0]), self.t(out)
        if len(x.shape) != 4:
            raise DDNDError(f"node {node.name!r} (GlobalAveragePool): input of rank {len(x.shape)}; the integer "
                            "lowering supports GlobalAveragePool of N x C x H x W")
        k = (int(x.shape[2]), int(x.shape[3]))
        m, s = _mq(x.scale / (k[0] * k[1] * y.scale))
        self.emit(node.name, "avgpool", acts, [out],
                  {"kernel_shape": k, "stride": (1, 1), "pads": (0, 0, 0, 0), "count_include_pad": 1},
                  {"multiplier": m, "shift": s}, k[0] * k[1] * int(np.prod(y.shape)))

    def maxpool(self, node, acts, out):
        """MaxPool: the input's codes (max commutes with the monotone quantization), requantized
        to the output's scale only where the file gives it another."""
        qm = self.qm
        x = self.t(acts[0])
        k = tuple(int(d) for d in qm.attr(node, "kernel_shape"))
        stride = tuple(int(d) for d in qm.attr(node, "strides", [1, 1]))
        pads = tuple(int(d) for d in qm.attr(node, "pads", [0, 0, 0, 0]))   # (maxpool's onnx_rules)
        inner = out if self._same_q(x, self.t(out)) else self._tmp(out, x)
        self.emit(node.name, "maxpool", acts, [inner], {"kernel_shape": k, "stride": stride, "pads": pads},
                  {}, k[0] * k[1] * int(np.prod(self.t(out).shape)))
        self._requant_to(node.name, inner, out)

    def layernorm(self, node, acts, out):
        qm = self.qm
        x, y = self.t(acts[0]), self.t(out)
        axis = int(qm.attr(node, "axis", -1)) % len(x.shape)     # the last one (layernorm's onnx_rules)
        eps = float(qm.attr(node, "epsilon", 1e-5))
        c = x.shape[-1]
        gamma = np.broadcast_to(self._real_const(node.input[1]), (c,))
        beta = qm.const[node.input[2]].astype(np.float64) if len(node.input) > 2 and node.input[2] \
            else np.zeros(c)
        eps_q = min(int(round(eps * c**4 / x.scale**2)), 2**62)
        if self.gap8:
            return self._layernorm_gap8(node, acts, out, axis, gamma, np.broadcast_to(beta, (c,)), eps_q)
        if c >= LN_F32_MIN_C and eps > 0 and node.input[0] in qm.dq_source:
            return self._layernorm_f32(node, acts, out, axis, gamma, np.broadcast_to(beta, (c,)), eps)
        # gamma / s_y on int32 with k fraction bits, k as large as fits (at most 30)
        gy = gamma / y.scale
        top = float(np.abs(gy).max())
        k = 30 if top == 0.0 else int(min(30, np.floor(np.log2((2**31 - 1) / top))))
        if k < 0:
            raise DDNDError(f"node {node.name!r} (LayerNormalization): gamma / output scale "
                            f"{top:g} too large for int32")
        gamma_q = np.round(gy * 2.0**k)
        beta_q = np.round(np.broadcast_to(beta, (c,)) / y.scale * 2.0**16)
        if np.abs(beta_q).max() >= 2**31:
            raise DDNDError(f"node {node.name!r} (LayerNormalization): bias too large for int32")
        self.emit(node.name, "layernorm", acts, [out], {"axis": axis, "eps_q": eps_q},
                  {"gamma": gamma_q.astype(np.int32), "beta": beta_q.astype(np.int32),
                   "shift": np.array([k], dtype=np.int32)},
                  4 * int(np.prod(x.shape)))

    def _layernorm_f32(self, node, acts, out, axis, gamma, beta, eps):
        """ort, DQ -> LayerNormalization -> Q: ORT's float32 arithmetic itself
        (kernels.layernorm_f32), its float32 constants as int32 bit patterns."""
        x, y = self.t(acts[0]), self.t(out)
        self.emit(node.name, "layernorm", acts, [out], {"axis": axis, "form": "f32"},
                  {"gamma": f32_bits(gamma), "beta": f32_bits(beta),
                   "scales": f32_bits([x.scale, y.scale, eps])},
                  4 * int(np.prod(x.shape)))

    def _layernorm_gap8(self, node, acts, out, axis, gamma, beta, eps_q):
        """gamma_i = round(2^(32 + r - q) gamma / s_y), beta_i = round(2^r beta / s_y) with the
        largest r <= 30 that keeps |gamma| < 2^31 and |beta| < 2^30 (kernels.layernorm_gap8)."""
        x, y = self.t(acts[0]), self.t(out)
        c = x.shape[-1]
        if c > 2**11:
            raise DDNDError(f"node {node.name!r} (LayerNormalization): {c} channels; the integer "
                            "LayerNorm supports at most 2048")
        q = ln_q_bits(c)
        gy, by = gamma / y.scale, beta / y.scale
        for r in range(30, 0, -1):
            g = np.round(gy * 2.0 ** (32 + r - q))
            bb = np.round(by * 2.0 ** r)
            if np.abs(g).max(initial=0) <= INT32_LIM and np.abs(bb).max(initial=0) < 2**30:
                break
        else:
            raise DDNDError(f"node {node.name!r} (LayerNormalization): gamma or beta / output scale "
                            "too large for the gap8 LayerNorm's int32; lower with --rounding ort")
        self.emit(node.name, "layernorm", acts, [out], {"axis": axis, "eps_q": eps_q, "q": q},
                  {"gamma": g.astype(np.int32), "beta": bb.astype(np.int32),
                   "shift": np.array([r], dtype=np.int32)},
                  4 * int(np.prod(x.shape)))

    def softmax(self, node, acts, out):
        x, y = self.t(acts[0]), self.t(out)
        axis = int(self.qm.attr(node, "axis", -1)) % len(x.shape)     # the last one (softmax's onnx_rules)
        lo, hi = dtype_range(x.dtype)
        k = np.arange(hi - lo + 1, dtype=np.float64)
        exp_lut = np.round(2.0**20 * np.exp(-x.scale * k)).astype(np.int32)
        # ONNX Runtime runs DQ -> Softmax -> Q as QLinearSoftmax, which scales the probability
        # by floor(1.0f / s_y) (float32), not by 1 / s_y: 254 for ORT's usual s_y = 1/255
        # (float32(1/255) is a little above 1/255). The requantization uses the same factor.
        inv_y = float(np.floor(np.float32(1.0) / np.float32(y.scale)))
        m, s = _mq(inv_y / 2.0**30 if inv_y >= 1.0 else 1.0 / (2.0**30 * y.scale))
        self.emit(node.name, "softmax", acts, [out], {"axis": axis},
                  {"exp_lut": exp_lut, "multiplier": m, "shift": s}, 2 * int(np.prod(x.shape)))

    def l2norm(self, body, acts, out):
        qm = self.qm
        x, y = self.t(acts[0]), self.t(out)
        red = next(n for n in body if n.op_type == "ReduceL2")   # over the last axis (l2norm's onnx_rules)
        eps = 0.0
        for n in body:
            if n.op_type in ("Clip", "Max"):
                for i in n.input[1:]:
                    if i in qm.const:
                        eps = max(eps, float(qm.const[i].reshape(-1)[0]))
                        break
        eps_q = int(math.ceil(2.0**8 * eps / x.scale))
        m, s = _mq(1.0 / (2.0**30 * y.scale))
        self.emit(red.name, "l2norm", acts, [out], {"axis": len(x.shape) - 1, "eps_q": eps_q},
                  {"multiplier": m, "shift": s}, 2 * int(np.prod(x.shape)))

    def movement(self, node, src, dst):
        """Transpose / Reshape / Gather / Squeeze / Unsqueeze / Flatten, requantized if needed."""
        qm = self.qm
        x, y = self.t(src), self.t(dst)
        inner = dst if self._same_q(x, y) else self._tmp(dst, x)
        if node.op_type == "Transpose":
            perm = qm.attr(node, "perm") or list(range(len(x.shape)))[::-1]
            self.emit(node.name, "transpose", [src], [inner], {"perm": tuple(perm)}, {}, 0)
        elif node.op_type == "Slice":
            consts = [None] + [qm.const.get(i) if i else None for i in node.input[1:]]
            axis, lo, hi = slice_bounds(consts, x.shape)       # a valid Slice (slice's onnx_rules)
            self.emit(node.name, "slice", [src], [inner], {"axis": axis, "start": lo, "end": hi}, {}, 0)
        elif node.op_type == "Split":
            # the output of the Split that dst is (a graph output is named after its DQ)
            q_out = self.onnx_name.get(dst)
            part = qm.q_info[q_out][0] if q_out in qm.q_info else dst
            axis = int(qm.attr(node, "axis", 0)) % len(x.shape)
            split = qm.const.get(node.input[1]) if len(node.input) > 1 and node.input[1] else qm.attr(node, "split")
            sizes = split_sizes(split, qm.attr(node, "num_outputs"), len(node.output), int(x.shape[axis]))
            k = list(node.output).index(part)
            lo = sum(sizes[:k])
            self.emit(f"{node.name}_{k}", "slice", [src], [inner], {"axis": axis, "start": lo, "end": lo + sizes[k]},
                      {}, 0)
        elif node.op_type == "Gather":
            idx = qm.const[node.input[1]]     # a constant (gather's onnx_rules)
            axis = int(qm.attr(node, "axis", 0)) % len(x.shape)
            self.emit(node.name, "gather", [src], [inner],
                      {"axis": axis, "indices": tuple(int(i) for i in idx.reshape(-1)),
                       "keep_axis": int(idx.ndim > 0)}, {}, 0)
        else:
            self.emit(node.name, "reshape", [src], [inner], {"shape": tuple(y.shape)}, {}, 0)
        self._requant_to(node.name, inner, dst)

    def _same_q(self, a: TensorInfo, b: TensorInfo) -> bool:
        return a.dtype == b.dtype and a.zero_point == b.zero_point and \
            abs(a.scale - b.scale) <= 1e-7 * abs(b.scale)

    def _tmp(self, dst, like: TensorInfo) -> str:
        name = dst + "_unscaled"
        self.tensors[name] = TensorInfo(name, self.t(dst).shape, like.dtype, like.scale,
                                        like.zero_point)
        return name

    def _requant_to(self, name, src, dst):
        if src == dst:
            return
        if _is8(self.t(src)) and _is8(self.t(dst)):
            self._emit_requant_lut(name + "_requant", src, dst)
            return
        m, s = _mq(self.t(src).scale / self.t(dst).scale)
        self.emit(name + "_requant", "requant", [src], [dst], {}, {"multiplier": m, "shift": s},
                  int(np.prod(self.t(dst).shape)))

    def _emit_requant_lut(self, name, src, dst):
        """Requantize 8-bit src to dst by a 256-entry LUT of ORT's own Q(DQ(x)) in float32.

        ORT runs DQ -> Q in float32; with our 1/n scales the real ratio often sits within
        float32 precision of a rounding tie, which a 31-bit multiplier resolves differently.
        Tabulating the float32 formula makes the requantization exact against ORT.
        """
        x, y = self.t(src), self.t(dst)
        lo, hi = dtype_range(x.dtype)
        ylo, yhi = dtype_range(y.dtype)
        real = dequantize_int(np.arange(lo, hi + 1), x.scale, x.zero_point)
        table = quantize_real(real, y.scale, y.zero_point, ylo, yhi)
        self.emit(name, "lut", [src], [dst], {"in_min": lo},
                  {"lut": table.astype(np.int8 if y.dtype == "int8" else np.uint8)}, 0)


def float32_add_params(name, sa, za, sb, zb, sy, zy):
    """(a_mant, b_mant, a_shift, b_shift, fixed, right) of kernels.add, as ORT's x86 QLinearAdd.

    ORT's float32 values: r = float32(s / s_y) = mant 2^e for a and b, and the fixed part
    F = float32(z_y - float32(float32(r_a z_a) + float32(r_b z_b))) = mant_F 2^e_F. They share
    the grid 2^e0 with e0 the smallest exponent, so right = -e0, shifts e - e0 and
    fixed = mant_F 2^(e_F - e0). Two ratios more than 2^22 apart (or right above 62) would
    overflow: the smaller one's mantissa is then shortened (rounded) instead, and an F finer than
    the grid is rounded onto it: close to ORT, no longer bit-exact (neither occurs for scales a
    calibration gives; the parity tests check the common case).
    """
    f32 = np.float32
    ra, rb = f32(sa) / f32(sy), f32(sb) / f32(sy)
    fixed_f = f32(f32(zy) - f32(f32(ra * f32(za)) + f32(rb * f32(zb))))
    parts = [list(float32_parts(float(r))) for r in (ra, rb)]
    parts = [[0, p[1]] if p[0] == 0 else p for p in parts]
    top = max(p[1] for p in parts)
    e0 = max(min(p[1] for p in parts), top - 22, -62)
    for p in parts:
        if p[1] < e0:
            p[0], p[1] = (p[0] + (1 << (e0 - p[1] - 1))) >> (e0 - p[1]), e0
    if fixed_f != 0:
        mf, ef = float32_parts(abs(float(fixed_f)))
        if ef < e0:  # F needs a finer grid: lower e0 while the shifts stay <= 22 and right <= 62
            e0 = min(e0, max(ef, top - 22, -62))
        fixed = mf << (ef - e0) if ef >= e0 else (mf + (1 << (e0 - ef - 1))) >> (e0 - ef)
        fixed = -fixed if fixed_f < 0 else fixed
    else:
        fixed = 0
    if e0 >= 0:
        raise DDNDError(f"node {name!r} (Add): input / output scale ratio >= 2^23 cannot be "
                        "requantized; recalibrate the model")
    if abs(fixed) >= 1 << 61:
        raise DDNDError(f"node {name!r} (Add): zero points too large for the output scale")
    return parts[0][0], parts[1][0], parts[0][1] - e0, parts[1][1] - e0, int(fixed), -e0


def add_table_fit(a: TensorInfo, b_codes, y: TensorInfo, ort, b_scalar: bool):
    """(a_mult, n, table, mismatches) of the tabulated gap8 Add (kernels.add_table_gap8), or None.

    ORT's float32 QLinearAdd (kernels.add with ``ort`` = float32_add_params, bit-exact with ORT)
    is evaluated on every pair of codes (a, b) of the two 8-bit operands; the fit looks for an
    int32 slope a_mult, a shift n and one int32 per b code with
        clamp((a_mult a + table[b - b_min]) >> n, qmin, qmax) == ORT's output
    for every pair. For a fixed (a_mult, n) each b code allows the interval of table values
    [max_a (y 2^n - a_mult a), min_a ((y + 1) 2^n - 1 - a_mult a)] (bounds dropped where y is
    saturated); the value nearest the ideal (r_b b + F + 1/2) 2^n in it is taken. Slopes near
    r_a 2^n (n from 23 down to 16) are tried until every b code has a nonempty interval; a code
    without one (two near-ties ORT resolves inconsistently with any line) takes the table value
    with the fewest mismatching a, counted in ``mismatches``. |a_mult a| + |table| <= 2^31 - 1
    keeps the sum an int32. None when no slope fits int32.
    """
    ma_o, mb_o, sa_o, sb_o, fixed, right = ort
    qmin, qmax = dtype_range(y.dtype)
    codes_a = np.arange(dtype_range(a.dtype)[0], dtype_range(a.dtype)[1] + 1, dtype=np.int64)
    bb = np.asarray(b_codes, dtype=np.int64)
    aa = codes_a[:, None]
    grid_a, grid_b = np.broadcast_arrays(aa, bb[None, :])
    ref = K.add(grid_a, grid_b, ma_o, mb_o, sa_o, sb_o, fixed, right, qmin, qmax, b_scalar)
    f32 = np.float32
    ra = float(f32(a.scale) / f32(y.scale))
    ideal_b = (K.add(np.zeros_like(bb), bb, ma_o, mb_o, sa_o, sb_o, fixed, right, -2**40, 2**40,
                     b_scalar)).astype(np.float64)   # ~ r_b b + F, rounded: the table's centre
    big = np.int64(1) << np.int64(62)
    best = None
    for n in range(23, 15, -1):
        base = int(round(ra * 2.0 ** n))
        for ma in sorted(range(base - 4, base + 5), key=lambda v: abs(v - ra * 2.0 ** n)):
            if ma <= 0 or ma * int(np.abs(codes_a).max()) >= INT32_LIM:
                continue
            lo = np.where(ref > qmin, ref * (1 << n) - ma * aa, -big).max(axis=0)
            hi = np.where(ref < qmax, (ref + 1) * (1 << n) - 1 - ma * aa, big).min(axis=0)
            bad = int(np.count_nonzero(lo > hi))
            if best is None or bad < best[0]:
                best = (bad, n, ma, lo, hi)
            if bad == 0:
                break
        if best is not None and best[0] == 0:
            break
    if best is None:
        return None
    _, n, ma, lo, hi = best
    want = np.round((ideal_b + 0.5) * 2.0 ** n).astype(np.int64)
    table = np.clip(want, lo, hi)
    mismatches = 0
    for j in np.nonzero(lo > hi)[0]:   # no value fits every a: the one with the fewest misses
        lo_a = np.where(ref[:, j] > qmin, ref[:, j] * (1 << n) - ma * codes_a, -big)
        hi_a = np.where(ref[:, j] < qmax, (ref[:, j] + 1) * (1 << n) - 1 - ma * codes_a, big)
        cands = np.unique(np.concatenate([lo_a[lo_a > -big], hi_a[hi_a < big], want[j:j + 1]]))
        miss = ((lo_a[None, :] > cands[:, None]) | (hi_a[None, :] < cands[:, None])).sum(axis=1)
        k = int(np.argmin(miss))
        table[j] = cands[k]
        mismatches += int(miss[k])
    limit = INT32_LIM - ma * int(np.abs(codes_a).max())
    if np.abs(table).max(initial=0) > limit:
        return None
    return ma, n, table.astype(np.int32), mismatches


def _is8(t: TensorInfo) -> bool:
    return t.dtype in ("int8", "uint8")
