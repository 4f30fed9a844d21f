"""matmul: an activation times an int8 weight (with bias), or two activations."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.intgraph import dtype_range
from ddnd_deploy.intops.fixedpoint import quantize_multiplier, quantize_multiplier_array
from ddnd_deploy.intops.layouts import FAST_OUT, MAX_K_ACT, fold_bias, int8_fast_kernel, interleave4, padded_rows
from ddnd_deploy.intops.ops.conv import fast_head
from ddnd_deploy.intops.spec import (DTYPE_CODE, c_int, ITEMSIZE, NULL, Box, CKernel, Case, Const, Geometry, In, OpSpec,
                                     first, one_node_graph, per, prod, qrange, rand, tensor)

# ddnd_matmul_act_s8_y8: the columns of b each core packs at a time, as many as its share of
# the cores' split (8 cluster cores: DDND_SCRATCH_SLOTS) within this many bytes of scratch
ACT_CORES = 8
ACT_PACK_BYTES = 2048

_W = "const int32_t *multiplier, const int32_t *shift, int32_t y_zp, int32_t qmin, int32_t qmax"


class Matmul(OpSpec):
    op = "matmul"
    kind = "matmul"
    lowered_by = ("matmul", "matmul_bias", "gemm")
    kernels = (
        CKernel.of(f"ddnd_matmul(const void *a, int32_t a_zp, const int8_t *weight, const int32_t *bias, {_W}, "
                   "int32_t a_dtype, int32_t rows, int32_t k, int32_t n, void *y, int32_t y_dtype, "
                   "int32_t core, int32_t n_cores)"),
        CKernel.of("ddnd_matmul_act(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t multiplier, "
                   "int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t a_dtype, int32_t b_dtype, "
                   "int32_t batch, int32_t m, int32_t k, int32_t n, void *y, int32_t y_dtype, int32_t core, "
                   "int32_t n_cores)"),
        *(CKernel.of(f"ddnd_matmul_s8_{yt}(const int8_t *a, const int8_t *weight_t, const int32_t *bias_fold, "
                     f"{_W}, const int8_t *lut, int32_t rows, int32_t k, int32_t n, int32_t k_pad, "
                     f"int8_t *scratch, {ct} *y, int32_t core, int32_t n_cores)")
          for yt, ct in (("y8", "int8_t"), ("y16", "int16_t"))),
        CKernel.of("ddnd_matmul_act_acc(const void *a, int32_t a_zp, const void *b, int32_t b_zp, "
                   "int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t a_dtype, "
                   "int32_t b_dtype, int32_t batch, int32_t m, int32_t k, int32_t n, int32_t first, int64_t *acc, "
                   "void *y, int32_t y_dtype, int32_t core, int32_t n_cores)"),
        CKernel.of("ddnd_matmul_act_s8_y8(const int8_t *a, int32_t a_zp, const int8_t *b, int32_t b_zp, "
                   "int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t batch, "
                   "int32_t m, int32_t k, int32_t n, int32_t cols, int8_t *scratch, int8_t *y, int32_t core, "
                   "int32_t n_cores)"),
    )

    @property
    def throughput(self):
        return ("mac_per_cycle", self.kind)

    def layer_kind(self, node):
        """A weight matmul is priced as ``matmul``; a product of two activations (its own kernel,
        whose output stage weighs as much as its MACs where k is short) as ``matmul_act``."""
        return self.kind if "weight" in node.params else "matmul_act"

    # the tilings of a product of two activations (``tilings``), by index
    BATCH, COLUMNS, SLICES = 0, 1, 2

    def operands(self, node, graph):
        """By weights: bands of rows of a; of two activations: bands of the batch."""
        t = graph.tensors
        xs, y = [t[n] for n in node.inputs], t[node.outputs[0]]
        iy = ITEMSIZE[y.dtype]
        if "weight" in node.params:
            x = xs[0]
            rows, k, n = prod(x.shape[:-1]), x.shape[-1], y.shape[-1]
            return Geometry([Box(node.inputs[0], 1, rows, k * ITEMSIZE[x.dtype])],
                            Box(node.outputs[0], 1, rows, n * iy), 1, rows, False, True)
        a_, b_ = xs
        batch = prod(a_.shape[:-2])
        return Geometry([Box(node.inputs[0], 1, batch, prod(a_.shape[-2:]) * ITEMSIZE[a_.dtype]),
                         Box(node.inputs[1], 1, batch, prod(b_.shape[-2:]) * ITEMSIZE[b_.dtype])],
                        Box(node.outputs[0], 1, batch, prod(y.shape[-2:]) * iy), 1, batch, False, True)

    def tilings(self, node, graph):
        """Of two activations (batch, m, k) @ (batch, k, n), when a batch does not fit: bands of
        the columns n (a whole, the columns of b and y), then slices of k (the columns of a, the
        rows of b) summed into an int64 accumulator per output element in the layer's scratch,
        y requantized from it after every slice (``tiled_body``)."""
        geo = [self.operands(node, graph)]
        if "weight" in node.params:
            return geo
        t = graph.tensors
        (a_, b_), y = [t[n] for n in node.inputs], t[node.outputs[0]]
        ia, ib, iy = ITEMSIZE[a_.dtype], ITEMSIZE[b_.dtype], ITEMSIZE[y.dtype]
        batch, m, k, n = prod(a_.shape[:-2]), a_.shape[-2], a_.shape[-1], b_.shape[-1]
        geo.append(Geometry([Box(node.inputs[0], 1, 1, a_.nbytes, "all", "all"),
                             Box(node.inputs[1], batch * k, n, ib)],
                            Box(node.outputs[0], batch * m, n, iy), 1, n, False, True))
        outputs = batch * m * n
        geo.append(Geometry([Box(node.inputs[0], batch * m, k, ia), Box(node.inputs[1], batch, k, n * ib)],
                            Box(node.outputs[0], 1, 1, y.nbytes, "all", "all"), 1, k, False, True,
                            scratch=outputs))     # 8 bytes an output over the 8 cores' scratch
        return geo

    def tile_node(self, node, graph, tile):
        t = graph.tensors
        xs, y, nr = [t[n] for n in node.inputs], t[node.outputs[0]], tile.nr
        if "weight" in node.params:
            xs, y = [replace(xs[0], shape=(nr, xs[0].shape[-1]))], replace(y, shape=(nr, y.shape[-1]))
        elif tile.variant == self.COLUMNS:
            xs = [xs[0], replace(xs[1], shape=(*xs[1].shape[:-1], nr))]
            y = replace(y, shape=(*y.shape[:-1], nr))
        elif tile.variant == self.SLICES:
            xs = [replace(xs[0], shape=(*xs[0].shape[:-1], nr)),
                  replace(xs[1], shape=(*xs[1].shape[:-2], nr, xs[1].shape[-1]))]
        else:
            xs = [replace(xs[0], shape=(nr, *xs[0].shape[-2:])), replace(xs[1], shape=(nr, *xs[1].shape[-2:]))]
            y = replace(y, shape=(nr, *y.shape[-2:]))
        return dict(node.attrs), dict(node.params), xs, y

    def tiled_body(self, node, graph, param_at, variant=0):
        """Slices of k (``tilings``): ddnd_matmul_act_acc on the tile's slice, the accumulators
        (int64, one per output element) at the start of the layer's scratch, zeroed by the first
        slice."""
        if variant != self.SLICES or "weight" in node.params:
            return None
        t = graph.tensors
        (a_, b_), y = [t[n] for n in node.inputs], t[node.outputs[0]]
        p = node.params
        qmin, qmax = qrange(graph, node)
        return (f"ddnd_matmul_act_acc(t->in[0], {a_.zero_point}, t->in[1], {b_.zero_point}, "
                f"{c_int(first(p['multiplier']))}, {c_int(first(p['shift']))}, {y.zero_point}, {qmin}, {qmax}, "
                f"{DTYPE_CODE[a_.dtype]}, {DTYPE_CODE[b_.dtype]}, {prod(a_.shape[:-2])}, {a_.shape[-2]}, "
                f"t->r1 - t->r0, {b_.shape[-1]}, t->r0 == 0, (int64_t *)(void *)t->scratch, t->out, "
                f"{DTYPE_CODE[y.dtype]}, core, n_cores);")

    def run(self, node, graph, env):
        t, p = graph.tensors, node.params
        x, zx, zy = env[node.inputs[0]], t[node.inputs[0]].zero_point, t[node.outputs[0]].zero_point
        qmin, qmax = qrange(graph, node)
        if "weight" in p:
            return K.matmul(x, zx, p["weight"], p["bias"], p["multiplier"], p["shift"], zy,
                            qmin, qmax, self.rounding)
        b, bi = env[node.inputs[1]], t[node.inputs[1]]
        return K.matmul_act(x, zx, b, bi.zero_point, p["multiplier"][0], p["shift"][0], zy,
                            qmin, qmax, self.rounding)

    def c_call(self, node, graph, ctx):
        t, p, a = graph.tensors, node.params, node.attrs
        xi, yi = t[node.inputs[0]], t[node.outputs[0]]
        if "weight" in p:
            w = np.asarray(p["weight"])
            k, n = w.shape
            rows = prod(xi.shape[:-1])
            if int8_fast_kernel(node, graph):
                head, ydt = fast_head(node, graph)
                wrows, k_pad = padded_rows(w.T)
                if k_pad != k:       # rows of a are copied zero-padded only when k is not aligned
                    ctx.need_scratch(2 * k_pad)
                return self.call(
                    f"ddnd_matmul_s8_{FAST_OUT[ydt]}", a=In(0), **head,
                    weight_t=Const("weight", interleave4(wrows), "int8",
                                   f"transposed (n, k) rows zero-padded to {k_pad}, interleaved by 4"),
                    bias_fold=Const("bias_fold", fold_bias(per(p["bias"], n), wrows, xi.zero_point), "int32",
                                    "bias - a_zp * sum(w)"),
                    multiplier=Const("multiplier", per(p["multiplier"], n)),
                    shift=Const("shift", per(p["shift"], n)),
                    rows=rows, k=k, n=n, k_pad=k_pad)
            qmin, qmax = qrange(graph, node)
            return self.call("ddnd_matmul", a=In(0), a_zp=xi.zero_point, weight=Const("weight", w, "int8"),
                             bias=Const("bias", per(p["bias"], n)),
                             multiplier=Const("multiplier", per(p["multiplier"], n)),
                             shift=Const("shift", per(p["shift"], n)), y_zp=yi.zero_point, qmin=qmin,
                             qmax=qmax, a_dtype=DTYPE_CODE[xi.dtype], rows=rows, k=k, n=n,
                             y_dtype=DTYPE_CODE[yi.dtype])
        bi = t[node.inputs[1]]
        qmin, qmax = qrange(graph, node)
        v = dict(a=In(0), a_zp=xi.zero_point, b=In(1), b_zp=bi.zero_point, multiplier=first(p["multiplier"]),
                 shift=first(p["shift"]), y_zp=yi.zero_point, qmin=qmin, qmax=qmax,
                 batch=prod(xi.shape[:-2]), m=int(xi.shape[-2]), k=int(xi.shape[-1]), n=int(bi.shape[-1]))
        if prod(xi.shape[:-2]) != prod(bi.shape[:-2]):
            raise DDNDError(f"node {node.name}: batched matmul with broadcast batch is not supported in C")
        if xi.dtype == bi.dtype == yi.dtype == "int8" and int(xi.shape[-1]) <= MAX_K_ACT:
            k, n = v["k"], v["n"]
            cols = 0           # k not a multiple of 4: rows of y over the cores, no scratch
            if k % 4 == 0:     # columns of b packed in the core's scratch, ACT_PACK_BYTES at most
                cols = min(-(-n // ACT_CORES), max(1, ACT_PACK_BYTES // k))
                ctx.need_scratch(4 * v["m"] + cols * k)
            return self.call("ddnd_matmul_act_s8_y8", **v, cols=cols)
        return self.call("ddnd_matmul_act", **v, a_dtype=DTYPE_CODE[xi.dtype], b_dtype=DTYPE_CODE[bi.dtype],
                         y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        out = []
        for rows, k, n, xd, yd, lut in ((11, 24, 5, "int8", "int8", False), (6, 32, 4, "int8", "int16", False),
                                        (7, 40, 15, "int8", "int8", True), (5, 9, 6, "uint8", "int8", False),
                                        (6, 24, 9, "int8", "int8", 400),
                                        (4, 7, 3, "int16", "int16", False), (3, 20, 2, "int8", "int8", "clamp"),
                                        (3, 12, 3, "int8", "int16", "clamp")):
            x, wt = rand(rng, (1, rows, k), xd), rand(rng, (k, n), "int8")
            m, s = quantize_multiplier_array(rng.uniform(0.5, 2, n) / (40.0 * k))
            params = {"weight": wt, "bias": rng.integers(-900, 900, n).astype(np.int32), "multiplier": m, "shift": s}
            attrs, zy = {}, int(rng.integers(-5, 5))
            if lut == "clamp":       # a fused Relu / Clip: the output codes clamped
                attrs = {"clamp": (zy - 3, zy + 40)}
            elif lut is True:
                attrs = {"mid_zero_point": zy, "mid_dtype": yd}
                params["out_lut"] = rng.integers(-128, 128, 256).astype(np.int8)
            elif lut:  # an int16 pre-activation fused with its table's window [-(lut + 1), lut]
                zy = int(rng.integers(-300, 300))
                attrs = {"mid_zero_point": zy, "mid_dtype": "int16", "mid_qmin": -lut - 1, "mid_qmax": lut}
                params["multiplier"], params["shift"] = quantize_multiplier_array(rng.uniform(0.5, 2, n) * lut / (1000.0 * k))
                params["out_lut"] = rng.integers(-128, 128, 2 * lut + 2).astype(np.int8)
            zx = int(rng.integers(-9, 9)) if xd != "uint8" else 3
            g = one_node_graph("matmul", [tensor("x", x.shape, xd, zx)], tensor("y", (1, rows, n), yd, zy),
                               attrs, params, self.rounding)
            out.append(Case(f"matmul_{xd}_{yd}_{rows}x{k}x{n}" + ("_lut" if lut is True else f"_{lut}" if isinstance(lut, str) else f"_window{lut}" if lut else ""),
                            g, {"x": x}))
        for bt, mm, kk, nn, xd, yd in ((2, 5, 7, 37, "int8", "int8"), (1, 3, 40, 8, "int8", "int8"),
                                       (2, 3, 5, 4, "uint8", "int16")):
            a, b = rand(rng, (bt, mm, kk), xd), rand(rng, (bt, kk, nn), "int8")
            m, s = quantize_multiplier(1.0 / (60.0 * kk))
            g = one_node_graph("matmul", [tensor("a", a.shape, xd, -5 if xd == "int8" else 5),
                                          tensor("b", b.shape, "int8", 7)],
                               tensor("y", (bt, mm, nn), yd, 1), {},
                               {"multiplier": np.array([m], np.int32), "shift": np.array([s], np.int32)}, self.rounding)
            out.append(Case(f"matmul_act_{xd}_{yd}_{bt}x{mm}x{kk}x{nn}", g, {"a": a, "b": b}))
        return out


# ---- what the lowering supports of the ONNX ops it lowers to these (ir/lowerable.py applies it) ----

def _gemm(v) -> str | None:
    if v.attr("transA", 0) or v.attr("alpha", 1.0) != 1.0 or v.attr("beta", 1.0) != 1.0:
        return "only transA=0, alpha=1, beta=1 is supported"
    return None


Matmul.onnx_rules = {
    "Gemm": (_gemm, "Gemm runs as a matmul with bias"),
}


SPECS = (Matmul(),)
