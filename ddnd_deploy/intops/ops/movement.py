"""concat, upsample2x, upsample_bilinear, upsample_nearest, zero_insert, depth_to_space, pad_reflect, slice, transpose, reshape, gather: the data-movement ops."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.fixedpoint import float32_parts, quantize_multiplier, quantize_multiplier_array
from ddnd_deploy.intops.layouts import concat_copies
from ddnd_deploy.intops.intgraph import dtype_range
from ddnd_deploy.intops.spec import (C_DTYPE, DTYPE_CODE, ITEMSIZE, Box, CKernel, Case, Const, FlatTiles, Geometry,
                                     In, OpSpec, c_int, first,
                                     one_node_graph, per, prod, qrange, rand, tensor)

_N = "int32_t core, int32_t n_cores"
BYTE_TYPES = ("int8", "uint8")


class Concat(OpSpec):
    op = "concat"
    kind = "movement"
    lowered_by = ("concat",)
    _H = ("const void *const *xs, const int32_t *x_zps, const int32_t *multipliers, const int32_t *shifts, "
          "const int32_t *copy, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t n_inputs")
    kernels = (
        CKernel.of(f"ddnd_concat({_H}, const int32_t *x_dtypes, int32_t outer, const int32_t *inner, void *y, "
                   f"int32_t y_dtype, {_N})"),
        CKernel.of(f"ddnd_concat_s8_y8({_H}, int32_t outer, const int32_t *inner, int8_t *y, {_N})"))

    def operands(self, node, graph):
        """Along the channels of a batch-1 tensor: bands of the next axis (each input's channels
        whole); else bands of the outer index."""
        t = graph.tensors
        y = t[node.outputs[0]]
        iy = ITEMSIZE[y.dtype]
        ax = node.attrs["axis"] % len(y.shape)
        pre = prod(y.shape[:ax])
        if pre == 1 and ax + 1 < len(y.shape):
            r = y.shape[ax + 1]
            ins = [Box(nm, t[nm].shape[ax], r, prod(t[nm].shape[ax + 2:]) * ITEMSIZE[t[nm].dtype])
                   for nm in node.inputs]
            return Geometry(ins, Box(node.outputs[0], y.shape[ax], r, prod(y.shape[ax + 2:]) * iy), 1, r, False, True)
        ins = [Box(nm, 1, pre, prod(t[nm].shape[ax:]) * ITEMSIZE[t[nm].dtype]) for nm in node.inputs]
        return Geometry(ins, Box(node.outputs[0], 1, pre, prod(y.shape[ax:]) * iy), 1, pre, False, True)

    def tile_node(self, node, graph, tile):
        t = graph.tensors
        attrs, params, xs, y = dict(node.attrs), dict(node.params), [t[n] for n in node.inputs], t[node.outputs[0]]
        ax, nr = node.attrs["axis"] % len(y.shape), tile.nr
        if prod(y.shape[:ax]) == 1 and ax + 1 < len(y.shape):
            xs = [replace(x, shape=(*x.shape[:ax + 1], nr, *x.shape[ax + 2:])) for x in xs]
            y = replace(y, shape=(*y.shape[:ax + 1], nr, *y.shape[ax + 2:]))
        else:
            xs = [replace(x, shape=(nr, *x.shape[ax:])) for x in xs]
            y = replace(y, shape=(nr, *y.shape[ax:]))
            attrs["axis"] = 1
        return attrs, params, xs, y

    def output_aliases(self, node, aliases):     # every input written in place into the output
        out_root = aliases.get(node.outputs[0], node.outputs[0])
        return all(aliases.get(i) == out_root for i in node.inputs)

    def run(self, node, graph, env):
        t, p = graph.tensors, node.params
        qmin, qmax = qrange(graph, node)
        return K.concat([env[n] for n in node.inputs], [t[n].zero_point for n in node.inputs], p["multiplier"],
                        p["shift"], t[node.outputs[0]].zero_point, node.attrs["axis"], qmin, qmax, self.rounding)

    def c_call(self, node, graph, ctx):
        t = graph.tensors
        yi = t[node.outputs[0]]
        axis = node.attrs["axis"] % len(yi.shape)
        ins = [t[n] for n in node.inputs]
        mult, shift = per(node.params["multiplier"], len(ins)), per(node.params["shift"], len(ins))
        typed = yi.dtype == "int8" and all(i.dtype == "int8" for i in ins)
        v = {} if typed else {"x_dtypes": Const("x_dtypes", np.array([list(DTYPE_CODE).index(i.dtype) for i in ins]))}
        qmin, qmax = qrange(graph, node)
        v.update(x_zps=Const("x_zps", np.array([i.zero_point for i in ins])), multipliers=Const("multiplier", mult),
                 shifts=Const("shift", shift), copy=Const("copy", np.array(concat_copies(ins, mult, shift, yi))),
                 y_zp=yi.zero_point, qmin=qmin, qmax=qmax, n_inputs=len(ins), outer=prod(yi.shape[:axis]),
                 inner=Const("inner", np.array([prod(i.shape[axis:]) for i in ins])))
        if typed:
            return self.call("ddnd_concat_s8_y8", **v)
        return self.call("ddnd_concat", **v, y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        out = []
        for i, (dts, yd, axis) in enumerate(((("int8", "int8"), "int8", 1), (("int8", "int16", "uint8"), "int16", 1),
                                             (("int8", "int8", "int8"), "int8", 2), (("uint8", "int8"), "int8", -1))):
            shapes = [(1, 2 + k, 3, 4) if axis == 1 else (1, 3, 2 + k, 4) if axis == 2 else (1, 2, 3, 2 + k)
                      for k in range(len(dts))]
            xs = [rand(rng, s, d) for s, d in zip(shapes, dts)]
            ysh = list(shapes[0])
            ysh[axis] = sum(s[axis] for s in shapes)
            reals = [1.0 if k == 0 and i == 0 else rng.uniform(0.3, 2.0) for k in range(len(dts))]
            m, s = quantize_multiplier_array(np.array(reals))
            zps = [0 if i == 0 else int(rng.integers(-5, 5)) if d != "uint8" else 3 for d in dts]
            ins = [tensor(f"x{k}", sh, d, z) for k, (sh, d, z) in enumerate(zip(shapes, dts, zps))]
            g = one_node_graph("concat", ins, tensor("y", ysh, yd, 0 if i == 0 else 2), {"axis": axis},
                               {"multiplier": m, "shift": s}, self.rounding)
            out.append(Case(f"concat_{i}_{'_'.join(dts)}_{yd}", g, {f"x{k}": x for k, x in enumerate(xs)}))
        return out


class Upsample2x(OpSpec):
    op = "upsample2x"
    kind = "movement"
    lowered_by = ("resize",)
    _T = "int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t planes"
    _B = "int32_t band_h, int32_t w, int32_t row0, int32_t h, int32_t oy0, int32_t oy1, int32_t y_row0, int32_t y_rows"
    kernels = (
        CKernel.of(f"ddnd_upsample2x(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant, int32_t exp, "
                   f"{_T}, int32_t h, int32_t w, void *y, int32_t y_dtype)"),
        CKernel.of(f"ddnd_upsample2x_table(const void *x, const int64_t *table, int32_t in_min, int32_t out_mant, "
                   f"int32_t exp, {_T}, int32_t h, int32_t w, void *y, int32_t y_dtype)"),
        CKernel.of(f"ddnd_upsample2x_rows(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant, "
                   f"int32_t exp, {_T}, {_B}, void *y, int32_t y_dtype)"),
        CKernel.of(f"ddnd_upsample2x_table_rows(const void *x, const int64_t *table, int32_t in_min, "
                   f"int32_t out_mant, int32_t exp, {_T}, {_B}, void *y, int32_t y_dtype)"),
        CKernel.of(f"ddnd_upsample2x_gap8(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift, {_T}, "
                   f"int32_t h, int32_t w, void *y, int32_t y_dtype, {_N})"),
        CKernel.of(f"ddnd_upsample2x_table_gap8(const void *x, const int32_t *table, int32_t in_min, "
                   f"int32_t multiplier, int32_t shift, {_T}, int32_t h, int32_t w, void *y, int32_t y_dtype, {_N})"),
        CKernel.of(f"ddnd_upsample2x_gap8_rows(const void *x, int32_t x_zp, const int32_t *table, int32_t in_min, "
                   f"int32_t multiplier, int32_t shift, {_T}, {_B}, void *y, int32_t y_dtype)"))

    def operands(self, node, graph):     # planes chunked, output rows banded (the input rows they read)
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        planes, h, w = prod(x.shape[:-2]), x.shape[-2], x.shape[-1]
        return Geometry([Box(node.inputs[0], planes, h, w * ITEMSIZE[x.dtype], "chunk", "up2")],
                        Box(node.outputs[0], planes, 2 * h, 2 * w * ITEMSIZE[y.dtype], "chunk", "same"),
                        planes, 2 * h, True, True)

    def tiled_body(self, node, graph, param_at, variant=0):
        """The _rows kernels on the tile: its (plane, output row) pairs split over the cores
        (ddnd_share), so that a tile of few rows and many planes keeps every core busy, one call
        per plane of the core's run."""
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        qmin, qmax = dtype_range(y.dtype)
        w, xb, yb = x.shape[-1], ITEMSIZE[x.dtype], ITEMSIZE[y.dtype]
        kernel = self.rows_kernel(node, x, w * xb, param_at)
        return ("{\n        const int32_t n = t->r1 - t->r0;\n        int32_t u, e;\n"
                "        ddnd_share((t->c1 - t->c0) * n, 1, core, n_cores, &u, &e);\n"
                "        while (u < e) {\n"
                "            const int32_t pl = u / n, a = u - pl * n, b = e - pl * n < n ? e - pl * n : n;\n"
                f"            {kernel}"
                f"{y.zero_point}, {qmin}, {qmax}, {C_DTYPE[x.dtype]}, 1, "
                f"t->in_rows[0], {w}, t->in_r0[0], {x.shape[-2]}, t->r0 + a, t->r0 + b, t->r0, n, "
                f"(uint8_t *)t->out + pl * n * {2 * w * yb}, {C_DTYPE[y.dtype]});\n"
                "            u += b - a;\n        }\n    }")

    def rows_kernel(self, node, x, row_bytes, param_at) -> str:
        """The head of the _rows kernel's call on plane ``pl`` of the tile (through its
        multiplier and shift): ddnd_upsample2x_gap8_rows, with the input table if there is one."""
        p = node.params
        table = param_at.get("in_table")
        tab = "NULL, 0" if table is None else f"(const int32_t *)(const void *){table}, {node.attrs['in_min']}"
        return (f"ddnd_upsample2x_gap8_rows((const uint8_t *)t->in[0] + pl * t->in_rows[0] * {row_bytes}, "
                f"{x.zero_point}, {tab}, {c_int(first(p['multiplier']))}, {c_int(first(p['shift']))}, ")

    def run(self, node, graph, env):
        t, p, a = graph.tensors, node.params, node.attrs
        x, zx, zy = env[node.inputs[0]], t[node.inputs[0]].zero_point, t[node.outputs[0]].zero_point
        qmin, qmax = qrange(graph, node)
        return K.upsample2x_gap8(x, zx, p["multiplier"][0], p["shift"][0], zy, qmin, qmax,
                                 p.get("in_table"), a.get("in_min", 0))

    def c_call(self, node, graph, ctx):
        p, a = node.params, node.attrs
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        qmin, qmax = qrange(graph, node)
        geo = dict(y_zp=yi.zero_point, qmin=qmin, qmax=qmax, x_dtype=DTYPE_CODE[xi.dtype],
                   planes=prod(xi.shape[:-2]), h=int(xi.shape[-2]), w=int(xi.shape[-1]), y_dtype=DTYPE_CODE[yi.dtype])
        rq = dict(multiplier=first(p["multiplier"]), shift=first(p["shift"]))
        if "in_table" in p:
            return self.call("ddnd_upsample2x_table_gap8", x=In(0),
                             table=Const("in_table", np.asarray(p["in_table"]), "int32"), in_min=a["in_min"],
                             **rq, **geo)
        return self.call("ddnd_upsample2x_gap8", x=In(0), x_zp=xi.zero_point, **rq, **geo)

    def cases(self, rng):
        out = []
        for i, (xd, yd, shape, table) in enumerate((("int8", "int8", (1, 3, 4, 5), False),
                                                    ("int16", "int16", (1, 2, 3, 3), False),
                                                    ("int8", "int8", (1, 2, 1, 3), False),
                                                    ("int8", "int8", (1, 3, 4, 5), True))):
            x = rand(rng, shape, xd)
            params, attrs = self.case_params(rng, xd, table)
            zx = 0 if table else 5
            g = one_node_graph("upsample2x", [tensor("x", shape, xd, zx)],
                               tensor("y", (*shape[:2], 2 * shape[2], 2 * shape[3]), yd, -1), attrs, params, self.rounding)
            out.append(Case(f"upsample2x_{i}_{xd}" + ("_table" if table else ""), g, {"x": x}))
        return out

    def case_params(self, rng, xd, table):
        attrs = {}
        m, s = quantize_multiplier((3e-7 if table else 1.13 / 16 if xd == "int8" else 0.9 / 16))
        params = {"multiplier": np.array([m], np.int32), "shift": np.array([s], np.int32)}
        if table:
            params["in_table"] = rng.integers(-(1 << 26), (1 << 26) + 1, 256).astype(np.int32)
            attrs["in_min"] = -128
        return params, attrs


class Upsample2xOrt(Upsample2x):
    """upsample2x in the ort rounding: ORT's float32 bilinear Resize, emulated exactly (kernels.upsample2x)."""

    rounding = "ort"

    def rows_kernel(self, node, x, row_bytes, param_at):
        p = node.params
        if "in_table" in p:
            ups = ", ".join(c_int(first(p[k])) for k in ("out_mant", "exp"))
            return (f"ddnd_upsample2x_table_rows((const uint8_t *)t->in[0] + pl * t->in_rows[0] * {row_bytes}, "
                    f"(const int64_t *)(const void *){param_at['in_table']}, {node.attrs['in_min']}, {ups}, ")
        ups = ", ".join(c_int(first(p[k])) for k in ("in_mant", "out_mant", "exp"))
        return (f"ddnd_upsample2x_rows((const uint8_t *)t->in[0] + pl * t->in_rows[0] * {row_bytes}, "
                f"{x.zero_point}, {ups}, ")

    def run(self, node, graph, env):
        t, p, a = graph.tensors, node.params, node.attrs
        x, zx, zy = env[node.inputs[0]], t[node.inputs[0]].zero_point, t[node.outputs[0]].zero_point
        qmin, qmax = qrange(graph, node)
        return K.upsample2x(x, zx, p["in_mant"][0], p["out_mant"][0], p["exp"][0], zy, qmin, qmax,
                            p.get("in_table"), a.get("in_min", 0))

    def c_call(self, node, graph, ctx):
        p, a = node.params, node.attrs
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        qmin, qmax = qrange(graph, node)
        geo = dict(y_zp=yi.zero_point, qmin=qmin, qmax=qmax, x_dtype=DTYPE_CODE[xi.dtype],
                   planes=prod(xi.shape[:-2]), h=int(xi.shape[-2]), w=int(xi.shape[-1]), y_dtype=DTYPE_CODE[yi.dtype])
        if "in_table" in p:
            return self.call("ddnd_upsample2x_table", x=In(0), table=Const("in_table", np.asarray(p["in_table"]), "int64"),
                             in_min=a["in_min"], out_mant=first(p["out_mant"]), exp=first(p["exp"]), **geo)
        # one core (the tiled program calls ddnd_upsample2x_rows, split by rows: emit/tiled.py)
        return self.call("ddnd_upsample2x", x=In(0), x_zp=xi.zero_point, in_mant=first(p["in_mant"]),
                         out_mant=first(p["out_mant"]), exp=first(p["exp"]), **geo)

    def case_params(self, rng, xd, table):
        attrs = {}
        (im, ex), (om, ey) = float32_parts(1 / 68), float32_parts(1 / 69)
        e = ex - 4 - ey + (8 if xd == "int16" else 0)
        params = {"in_mant": np.array([im]), "out_mant": np.array([om]), "exp": np.array([e])}
        if table:
            params["in_table"] = (rng.integers(-(1 << 30), 1 << 30, 256).astype(np.int64) >> 6) << 6
            attrs["in_min"] = -128
        return params, attrs


class UpsampleBilinear(Upsample2x):
    """Bilinear upsampling by integer factors attrs["scale"] = (sh, sw) other than (2, 2) (those
    are upsample2x's), half-pixel: one exact integer sum and one gap8 requantization
    (kernels.upsample_bilinear_gap8); the C splits the (plane, output row) pairs over the cores
    and the tiled program bands them by input rows (sh output rows each) with the input rows they
    read (``operands``)."""

    op = "upsample_bilinear"
    _S = "int32_t sh, int32_t sw"
    _T, _B = Upsample2x._T, Upsample2x._B
    kernels = (
        CKernel.of(f"ddnd_upsample_bilinear(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant, "
                   f"int32_t exp, {_S}, {_T}, int32_t h, int32_t w, void *y, int32_t y_dtype)"),
        CKernel.of(f"ddnd_upsample_bilinear_table(const void *x, const int64_t *table, int32_t in_min, "
                   f"int32_t out_mant, int32_t exp, {_S}, {_T}, int32_t h, int32_t w, void *y, int32_t y_dtype)"),
        CKernel.of(f"ddnd_upsample_bilinear_rows(const void *x, int32_t x_zp, int32_t in_mant, int32_t out_mant, "
                   f"int32_t exp, {_S}, {_T}, {_B}, void *y, int32_t y_dtype)"),
        CKernel.of(f"ddnd_upsample_bilinear_table_rows(const void *x, const int64_t *table, int32_t in_min, "
                   f"int32_t out_mant, int32_t exp, {_S}, {_T}, {_B}, void *y, int32_t y_dtype)"),
        CKernel.of(f"ddnd_upsample_bilinear_gap8(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift, "
                   f"{_S}, {_T}, int32_t h, int32_t w, void *y, int32_t y_dtype, {_N})"),
        CKernel.of(f"ddnd_upsample_bilinear_table_gap8(const void *x, const int32_t *table, int32_t in_min, "
                   f"int32_t multiplier, int32_t shift, {_S}, {_T}, int32_t h, int32_t w, void *y, int32_t y_dtype, "
                   f"{_N})"),
        CKernel.of(f"ddnd_upsample_bilinear_gap8_rows(const void *x, int32_t x_zp, const int32_t *table, "
                   f"int32_t in_min, int32_t multiplier, int32_t shift, {_S}, {_T}, {_B}, void *y, int32_t y_dtype)"))
    # (x dtype, scale, input shape, table) of the generated C cases
    CASES = (("int8", (3, 3), (1, 3, 4, 5), False), ("int8", (4, 4), (1, 2, 3, 3), False),
             ("int16", (2, 3), (1, 2, 3, 4), False), ("int8", (1, 2), (1, 3, 2, 5), False),
             ("int8", (5, 2), (1, 1, 1, 2), False), ("int8", (3, 1), (1, 3, 4, 5), True),
             ("int8", (4, 4), (1, 1, 2, 3), True))

    @staticmethod
    def scale_problem(sh: int, sw: int) -> str | None:
        """What this form's kernel cannot take of the factors (None: any integer factors)."""
        return None

    def operands(self, node, graph):
        """Planes chunked; rows banded by input rows, a box row of the output being the sh output
        rows of one input row (contiguous in memory). Output rows sh r0 .. sh r1 read input rows
        r0 - 1 .. r1 (clamped; kernels.bilinear_taps: output sh r reads from row r - 1, output
        sh r + sh - 1 up to row r + 1): the input's box is a 3-row window of stride 1 and pad 1
        (r_mode conv), its pads read by no one."""
        sh, sw = node.attrs["scale"]
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        planes, h, w = prod(x.shape[:-2]), x.shape[-2], x.shape[-1]
        return Geometry([Box(node.inputs[0], planes, h, w * ITEMSIZE[x.dtype], "chunk", "conv", 1, 1, 3)],
                        Box(node.outputs[0], planes, h, sh * sw * w * ITEMSIZE[y.dtype], "chunk", "same"),
                        planes, h, True, True)

    def tiled_body(self, node, graph, param_at, variant=0):
        """The _rows kernel on the tile (input rows t->r0 .. t->r1: output rows sh t->r0 ..
        sh t->r1): its (plane, output row) pairs split over the cores (ddnd_share), one call per
        plane of the core's run."""
        sh, sw = node.attrs["scale"]
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        qmin, qmax = dtype_range(y.dtype)
        w, xb, yb = x.shape[-1], ITEMSIZE[x.dtype], ITEMSIZE[y.dtype]
        kernel = self.rows_kernel(node, x, w * xb, param_at)
        return ("{\n"
                f"        const int32_t n = {sh} * (t->r1 - t->r0), o0 = {sh} * t->r0;\n"
                "        int32_t u, e;\n"
                "        ddnd_share((t->c1 - t->c0) * n, 1, core, n_cores, &u, &e);\n"
                "        while (u < e) {\n"
                "            const int32_t pl = u / n, a = u - pl * n, b = e - pl * n < n ? e - pl * n : n;\n"
                f"            {kernel}"
                f"{y.zero_point}, {qmin}, {qmax}, {C_DTYPE[x.dtype]}, 1, "
                f"t->in_rows[0], {w}, t->in_r0[0], {x.shape[-2]}, o0 + a, o0 + b, o0, n, "
                f"(uint8_t *)t->out + pl * n * {sw * w * yb}, {C_DTYPE[y.dtype]});\n"
                "            u += b - a;\n        }\n    }")

    def rows_kernel(self, node, x, row_bytes, param_at) -> str:
        """ddnd_upsample_bilinear_gap8_rows's head on plane ``pl``, up to its scale."""
        p, (sh, sw) = node.params, node.attrs["scale"]
        table = param_at.get("in_table")
        tab = "NULL, 0" if table is None else f"(const int32_t *)(const void *){table}, {node.attrs['in_min']}"
        return (f"ddnd_upsample_bilinear_gap8_rows((const uint8_t *)t->in[0] + pl * t->in_rows[0] * {row_bytes}, "
                f"{x.zero_point}, {tab}, {c_int(first(p['multiplier']))}, {c_int(first(p['shift']))}, {sh}, {sw}, ")

    def run(self, node, graph, env):
        t, p, a = graph.tensors, node.params, node.attrs
        x, zx, zy = env[node.inputs[0]], t[node.inputs[0]].zero_point, t[node.outputs[0]].zero_point
        qmin, qmax = qrange(graph, node)
        return K.upsample_bilinear_gap8(x, zx, p["multiplier"][0], p["shift"][0], tuple(a["scale"]), zy, qmin, qmax,
                                        p.get("in_table"), a.get("in_min", 0))

    def _geo(self, node, graph):
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        qmin, qmax = qrange(graph, node)
        sh, sw = node.attrs["scale"]
        return dict(sh=int(sh), sw=int(sw), y_zp=yi.zero_point, qmin=qmin, qmax=qmax, x_dtype=DTYPE_CODE[xi.dtype],
                    planes=prod(xi.shape[:-2]), h=int(xi.shape[-2]), w=int(xi.shape[-1]),
                    y_dtype=DTYPE_CODE[yi.dtype])

    def c_call(self, node, graph, ctx):
        p, a = node.params, node.attrs
        geo = self._geo(node, graph)
        rq = dict(multiplier=first(p["multiplier"]), shift=first(p["shift"]))
        if "in_table" in p:
            return self.call("ddnd_upsample_bilinear_table_gap8", x=In(0),
                             table=Const("in_table", np.asarray(p["in_table"]), "int32"), in_min=a["in_min"],
                             **rq, **geo)
        return self.call("ddnd_upsample_bilinear_gap8", x=In(0), x_zp=graph.tensors[node.inputs[0]].zero_point,
                         **rq, **geo)

    def cases(self, rng):
        out = []
        for i, (xd, (sh, sw), shape, table) in enumerate(self.CASES):
            x = rand(rng, shape, xd)
            params, attrs = self.case_params(rng, xd, table, (sh, sw))
            attrs["scale"] = (sh, sw)
            g = one_node_graph("upsample_bilinear", [tensor("x", shape, xd, 0 if table else 5)],
                               tensor("y", (*shape[:2], sh * shape[2], sw * shape[3]), xd, -1), attrs, params,
                               self.rounding)
            out.append(Case(f"upsample_bilinear_{i}_{xd}_{sh}x{sw}" + ("_table" if table else ""), g, {"x": x}))
        return out

    def case_params(self, rng, xd, table, scale=(2, 2)):
        k = 4 * scale[0] * scale[1]
        attrs = {}
        m, s = quantize_multiplier(3e-7 if table else (1.13 if xd == "int8" else 0.9) / k)
        params = {"multiplier": np.array([m], np.int32), "shift": np.array([s], np.int32)}
        if table:
            bits = 30 - (k - 1).bit_length()
            params["in_table"] = rng.integers(-(1 << bits), (1 << bits) + 1, 1 << ITEMSIZE[xd] * 8).astype(np.int32)
            attrs["in_min"] = -(1 << (ITEMSIZE[xd] * 8 - 1))
        return params, attrs


class UpsampleBilinearOrt(UpsampleBilinear):
    """upsample_bilinear in the ort rounding: ORT's float32 bilinear Resize at power-of-two
    scales, emulated exactly (kernels.upsample_bilinear)."""

    rounding = "ort"

    @staticmethod
    def scale_problem(sh: int, sw: int) -> str | None:
        """ORT's float32 weights are exact (dyadic) only at power-of-two factors."""
        if (sh * sw) & (sh * sw - 1):
            return (f"scale {sh}x{sw}: in the ort rounding a bilinear Resize takes power-of-two scales; "
                    "quantize with --rounding gap8")
        return None

    CASES = (("int8", (4, 4), (1, 2, 3, 5), False), ("int8", (1, 2), (1, 3, 2, 5), False),
             ("int16", (2, 4), (1, 2, 3, 4), False), ("int8", (8, 1), (1, 1, 2, 3), False),
             ("int8", (4, 2), (1, 3, 4, 5), True))

    def rows_kernel(self, node, x, row_bytes, param_at):
        p, (sh, sw) = node.params, node.attrs["scale"]
        if "in_table" in p:
            ups = ", ".join(c_int(first(p[k])) for k in ("out_mant", "exp"))
            return (f"ddnd_upsample_bilinear_table_rows((const uint8_t *)t->in[0] + pl * t->in_rows[0] * {row_bytes}, "
                    f"(const int64_t *)(const void *){param_at['in_table']}, {node.attrs['in_min']}, {ups}, "
                    f"{sh}, {sw}, ")
        ups = ", ".join(c_int(first(p[k])) for k in ("in_mant", "out_mant", "exp"))
        return (f"ddnd_upsample_bilinear_rows((const uint8_t *)t->in[0] + pl * t->in_rows[0] * {row_bytes}, "
                f"{x.zero_point}, {ups}, {sh}, {sw}, ")

    def run(self, node, graph, env):
        t, p, a = graph.tensors, node.params, node.attrs
        x, zx, zy = env[node.inputs[0]], t[node.inputs[0]].zero_point, t[node.outputs[0]].zero_point
        qmin, qmax = qrange(graph, node)
        return K.upsample_bilinear(x, zx, p["in_mant"][0], p["out_mant"][0], p["exp"][0], tuple(a["scale"]), zy,
                                   qmin, qmax, p.get("in_table"), a.get("in_min", 0))

    def c_call(self, node, graph, ctx):
        p, a = node.params, node.attrs
        geo = self._geo(node, graph)
        if "in_table" in p:
            return self.call("ddnd_upsample_bilinear_table", x=In(0),
                             table=Const("in_table", np.asarray(p["in_table"]), "int64"), in_min=a["in_min"],
                             out_mant=first(p["out_mant"]), exp=first(p["exp"]), **geo)
        # one core (the tiled program calls ddnd_upsample_bilinear_rows, split by rows: emit/tiled.py)
        return self.call("ddnd_upsample_bilinear", x=In(0), x_zp=graph.tensors[node.inputs[0]].zero_point,
                         in_mant=first(p["in_mant"]), out_mant=first(p["out_mant"]), exp=first(p["exp"]), **geo)

    def case_params(self, rng, xd, table, scale=(2, 2)):
        k = 4 * scale[0] * scale[1]
        attrs = {}
        (im, ex), (om, ey) = float32_parts(1 / 68), float32_parts(1 / 69)
        e = ex - (k.bit_length() - 1) - ey + (8 if xd == "int16" else 0)
        params = {"in_mant": np.array([im]), "out_mant": np.array([om]), "exp": np.array([e])}
        if table:
            params["in_table"] = (rng.integers(-(1 << 30), 1 << 30, 256).astype(np.int64) >> 6) << 6
            attrs["in_min"] = -128
        return params, attrs


def plane_operands(node, graph) -> Geometry:
    """One input and the output tiled by chunks of whole planes (H x W each)."""
    x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
    planes = prod(x.shape[:-2])
    return Geometry([Box(node.inputs[0], planes, x.shape[-2], x.shape[-1] * ITEMSIZE[x.dtype], "chunk", "all")],
                    Box(node.outputs[0], planes, y.shape[-2], y.shape[-1] * ITEMSIZE[y.dtype], "chunk", "all"),
                    planes, y.shape[-2], True, False)


def plane_tile(node, graph, tile):
    """The node on a tile of ``plane_operands``: its tile.nc planes."""
    x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
    return (dict(node.attrs), dict(node.params), [replace(x, shape=(1, tile.nc, *x.shape[-2:]))],
            replace(y, shape=(1, tile.nc, *y.shape[-2:])))


class PadReflect(OpSpec):
    op = "pad_reflect"
    kind = "movement"
    lowered_by = ("pad",)
    _P = "const void *x, int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r"
    kernels = (CKernel.of(f"ddnd_pad_reflect({_P}, int32_t dtype, int32_t planes, int32_t h, int32_t w, void *y, {_N})"),
               CKernel.of(f"ddnd_pad_reflect_b8({_P}, int32_t planes, int32_t h, int32_t w, void *y, {_N})"))

    def operands(self, node, graph):
        return plane_operands(node, graph)

    def tile_node(self, node, graph, tile):
        return plane_tile(node, graph, tile)

    def run(self, node, graph, env):
        return K.pad_reflect(env[node.inputs[0]], node.attrs["pads"])

    def c_call(self, node, graph, ctx):
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        pt, pl, pb, pr = node.attrs["pads"]
        v = dict(x=In(0), pad_t=pt, pad_l=pl, pad_b=pb, pad_r=pr, planes=prod(xi.shape[:-2]), h=int(xi.shape[-2]),
                 w=int(xi.shape[-1]))
        if yi.dtype in BYTE_TYPES:
            return self.call("ddnd_pad_reflect_b8", **v)
        return self.call("ddnd_pad_reflect", **v, dtype=DTYPE_CODE[xi.dtype])

    def cases(self, rng):
        out = []
        for xd, shape, pads in (("int8", (1, 3, 4, 5), (1, 2, 2, 1)), ("int16", (1, 2, 5, 4), (2, 1, 1, 3)),
                                ("uint8", (1, 1, 3, 3), (1, 1, 1, 1))):
            x = rand(rng, shape, xd)
            ysh = (*shape[:2], shape[2] + pads[0] + pads[2], shape[3] + pads[1] + pads[3])
            g = one_node_graph("pad_reflect", [tensor("x", shape, xd, 0)], tensor("y", ysh, xd, 0), {"pads": pads},
                               {}, self.rounding)
            out.append(Case(f"pad_reflect_{xd}", g, {"x": x}))
        return out


class ZeroInsert(OpSpec):
    """A transposed convolution's input as the stride-1 conv2d after it reads it: sh - 1 rows and
    sw - 1 columns of the input's zero-point code between its pixels, and borders of that code
    (a ConvTranspose's kernel - 1 - pads, its output_padding at the bottom and right). Codes
    copied, the input's quantization kept."""

    op = "zero_insert"
    kind = "movement"
    lowered_by = ("conv_transpose",)
    kernels = (CKernel.of("ddnd_zero_insert(const void *x, int32_t sh, int32_t sw, int32_t pad_t, int32_t pad_l, "
                          "int32_t pad_b, int32_t pad_r, int32_t value, int32_t dtype, int32_t planes, int32_t h, "
                          f"int32_t w, void *y, {_N})"),)

    @staticmethod
    def _grouped(node) -> bool:
        """No top border and sh - 1 rows below the last: sh output rows per input row."""
        (sh, _), (pt, _, pb, _) = node.attrs["stride"], node.attrs["pads"]
        return pt == 0 and pb == sh - 1

    def operands(self, node, graph):
        """Grouped (``_grouped``): chunks of planes x bands of input rows, each with its sh output
        rows; else chunks of whole planes."""
        if not self._grouped(node):
            return plane_operands(node, graph)
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        sh, planes, h = node.attrs["stride"][0], prod(x.shape[:-2]), x.shape[-2]
        return Geometry([Box(node.inputs[0], planes, h, x.shape[-1] * ITEMSIZE[x.dtype], "chunk", "same")],
                        Box(node.outputs[0], planes, h, sh * y.shape[-1] * ITEMSIZE[y.dtype], "chunk", "same"),
                        planes, h, True, True)

    def tile_node(self, node, graph, tile):
        if not self._grouped(node):
            return plane_tile(node, graph, tile)
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        sh = node.attrs["stride"][0]
        return (dict(node.attrs), dict(node.params), [replace(x, shape=(1, tile.nc, tile.nr, x.shape[-1]))],
                replace(y, shape=(1, tile.nc, tile.nr * sh, y.shape[-1])))

    def run(self, node, graph, env):
        a = node.attrs
        return K.zero_insert(env[node.inputs[0]], a["stride"], a["pads"], a["value"])

    def c_call(self, node, graph, ctx):
        xi = graph.tensors[node.inputs[0]]
        (sh, sw), (pt, pl, pb, pr) = node.attrs["stride"], node.attrs["pads"]
        return self.call("ddnd_zero_insert", x=In(0), sh=sh, sw=sw, pad_t=pt, pad_l=pl, pad_b=pb, pad_r=pr,
                         value=int(node.attrs["value"]), dtype=DTYPE_CODE[xi.dtype], planes=prod(xi.shape[:-2]),
                         h=int(xi.shape[-2]), w=int(xi.shape[-1]))

    def cases(self, rng):
        out = []
        for xd, shape, stride, pads, zp in (("int8", (1, 3, 4, 5), (2, 2), (1, 1, 2, 2), -3),
                                            ("int8", (1, 4, 5, 6), (2, 2), (0, 2, 1, 1), 4),
                                            ("int8", (1, 2, 3, 6), (3, 2), (2, 0, 3, 1), 7),
                                            ("uint8", (1, 2, 5, 4), (2, 1), (0, 2, 1, 0), 128),
                                            ("int16", (1, 2, 3, 3), (2, 3), (1, 2, 1, 2), -9),
                                            ("int8", (1, 1, 1, 1), (2, 2), (2, 2, 3, 3), 0)):
            x = rand(rng, shape, xd)
            y = K.zero_insert(x, stride, pads, zp)
            g = one_node_graph("zero_insert", [tensor("x", shape, xd, zp)], tensor("y", y.shape, xd, zp),
                               {"stride": stride, "pads": pads, "value": zp}, {}, self.rounding)
            out.append(Case(f"zero_insert_{xd}_s{stride[0]}{stride[1]}_p{''.join(map(str, pads))}", g, {"x": x}))
        return out


class DepthToSpace(OpSpec):
    """Channel (ry * sw + rx) * C + c to pixel (ry, rx) of each sh x sw block of output channel c
    (ONNX DepthToSpace, DCR), cropped to the output's width: the sub-pixel phases of a
    ConvTranspose interleaved. Codes copied, the input's quantization kept."""

    op = "depth_to_space"
    kind = "movement"
    lowered_by = ("conv_transpose",)
    kernels = (CKernel.of("ddnd_depth_to_space(const void *x, int32_t sh, int32_t sw, int32_t dtype, int32_t planes, "
                          f"int32_t h, int32_t w, int32_t ho, int32_t wo, void *y, {_N})"),)

    def operands(self, node, graph):
        """Bands of output row groups (sh rows each; the output's H is a multiple of sh, the
        lowering's condition), each reading the same rows of every input plane (all phases of all
        channels); the channels are not chunked (a chunk's phases are C planes apart)."""
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        sh, _ = node.attrs["block"]
        groups, planes = y.shape[-2] // sh, prod(y.shape[:-2])
        return Geometry([Box(node.inputs[0], prod(x.shape[:-2]), x.shape[-2], x.shape[-1] * ITEMSIZE[x.dtype],
                             "all", "same")],
                        Box(node.outputs[0], planes, groups, sh * y.shape[-1] * ITEMSIZE[y.dtype], "all", "same"),
                        planes, groups, False, True)

    def tile_node(self, node, graph, tile):
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        sh, _ = node.attrs["block"]
        return (dict(node.attrs), dict(node.params), [replace(x, shape=(*x.shape[:-2], tile.nr, x.shape[-1]))],
                replace(y, shape=(*y.shape[:-2], tile.nr * sh, y.shape[-1])))

    def run(self, node, graph, env):
        y = graph.tensors[node.outputs[0]]
        return K.depth_to_space(env[node.inputs[0]], node.attrs["block"], y.shape[-2:])

    def c_call(self, node, graph, ctx):
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        sh, sw = node.attrs["block"]
        return self.call("ddnd_depth_to_space", x=In(0), sh=sh, sw=sw, dtype=DTYPE_CODE[xi.dtype],
                         planes=prod(yi.shape[:-2]), h=int(xi.shape[-2]), w=int(xi.shape[-1]), ho=int(yi.shape[-2]),
                         wo=int(yi.shape[-1]))

    def cases(self, rng):
        out = []
        for xd, (c, h, w), (sh, sw), (ho, wo) in (("int8", (3, 4, 5), (2, 2), (8, 10)),
                                                   ("int8", (2, 5, 3), (2, 3), (10, 8)),
                                                   ("uint8", (1, 3, 4), (3, 1), (9, 4)),
                                                   ("int16", (2, 3, 3), (2, 2), (6, 5))):
            x = rand(rng, (1, c * sh * sw, h, w), xd)
            g = one_node_graph("depth_to_space", [tensor("x", x.shape, xd, 1)], tensor("y", (1, c, ho, wo), xd, 1),
                               {"block": (sh, sw)}, {}, self.rounding)
            out.append(Case(f"depth_to_space_{xd}_{sh}x{sw}_{ho}x{wo}", g, {"x": x}))
        return out


class UpsampleNearest(OpSpec):
    """Nearest-neighbour upsampling by integer factors of H and W: codes copied, the input's
    quantization kept (ONNX Resize nearest, asymmetric coordinates, floor)."""

    op = "upsample_nearest"
    kind = "movement"
    lowered_by = ("resize",)
    kernels = (CKernel.of("ddnd_upsample_nearest(const void *x, int32_t sh, int32_t sw, int32_t dtype, "
                          f"int32_t planes, int32_t h, int32_t w, void *y, {_N})"),)

    def operands(self, node, graph):
        return plane_operands(node, graph)

    def tile_node(self, node, graph, tile):
        return plane_tile(node, graph, tile)

    def run(self, node, graph, env):
        sh, sw = node.attrs["scale"]
        return K.upsample_nearest(env[node.inputs[0]], sh, sw)

    def c_call(self, node, graph, ctx):
        xi = graph.tensors[node.inputs[0]]
        sh, sw = node.attrs["scale"]
        return self.call("ddnd_upsample_nearest", x=In(0), sh=sh, sw=sw, dtype=DTYPE_CODE[xi.dtype],
                         planes=prod(xi.shape[:-2]), h=int(xi.shape[-2]), w=int(xi.shape[-1]))

    def cases(self, rng):
        out = []
        for xd, shape, (sh, sw) in (("int8", (1, 3, 4, 5), (2, 2)), ("int16", (1, 2, 3, 3), (2, 3)),
                                    ("uint8", (1, 1, 2, 7), (3, 1)), ("int8", (1, 2, 5, 1), (1, 4))):
            x = rand(rng, shape, xd)
            ysh = (*shape[:2], shape[2] * sh, shape[3] * sw)
            g = one_node_graph("upsample_nearest", [tensor("x", shape, xd, 3)], tensor("y", ysh, xd, 3),
                               {"scale": (sh, sw)}, {}, self.rounding)
            out.append(Case(f"upsample_nearest_{xd}_{sh}x{sw}", g, {"x": x}))
        return out


class Slice(OpSpec):
    """x[start:end] along one axis of N x C x H x W other than N (step 1): codes copied, the
    input's quantization kept (ONNX Slice on an activation)."""

    op = "slice"
    kind = "movement"
    lowered_by = ("movement",)
    kernels = (CKernel.of("ddnd_slice(const void *x, int32_t outer, int32_t n_in, int32_t start, int32_t n_out, "
                          f"int32_t inner_bytes, void *y, {_N})"),)

    def operands(self, node, graph):
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        xb, yb = x.shape[-1] * ITEMSIZE[x.dtype], y.shape[-1] * ITEMSIZE[y.dtype]
        if node.attrs["axis"] == 1:      # channels: bands of rows, every channel of each
            return Geometry([Box(node.inputs[0], x.shape[1], x.shape[2], xb, "all", "same")],
                            Box(node.outputs[0], y.shape[1], y.shape[2], yb, "all", "same"),
                            y.shape[1], y.shape[2], False, True)
        return plane_operands(node, graph)      # rows or columns: chunks of whole planes

    def tile_node(self, node, graph, tile):
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        if node.attrs["axis"] == 1:
            return (dict(node.attrs), dict(node.params), [replace(x, shape=(1, x.shape[1], tile.nr, x.shape[3]))],
                    replace(y, shape=(1, y.shape[1], tile.nr, y.shape[3])))
        return plane_tile(node, graph, tile)

    def run(self, node, graph, env):
        a = node.attrs
        return K.slice_axis(env[node.inputs[0]], a["axis"], a["start"], a["end"])

    def c_call(self, node, graph, ctx):
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        a = node.attrs
        ax = a["axis"]
        return self.call("ddnd_slice", x=In(0), outer=prod(xi.shape[:ax]), n_in=int(xi.shape[ax]), start=a["start"],
                         n_out=int(yi.shape[ax]), inner_bytes=prod(xi.shape[ax + 1:]) * ITEMSIZE[xi.dtype])

    def cases(self, rng):
        out = []
        for xd, shape, axis, (s0, s1) in (("int8", (1, 6, 3, 5), 1, (2, 5)), ("int16", (1, 2, 7, 4), 2, (1, 6)),
                                          ("uint8", (1, 3, 4, 9), 3, (0, 4)), ("int8", (1, 4, 5, 6), 3, (5, 6))):
            x = rand(rng, shape, xd)
            ysh = list(shape)
            ysh[axis] = s1 - s0
            g = one_node_graph("slice", [tensor("x", shape, xd, 2)], tensor("y", tuple(ysh), xd, 2),
                               {"axis": axis, "start": s0, "end": s1}, {}, self.rounding)
            out.append(Case(f"slice_{xd}_axis{axis}_{s0}_{s1}", g, {"x": x}))
        return out


class Transpose(OpSpec):
    op = "transpose"
    kind = "movement"
    lowered_by = ("movement",)
    kernels = (CKernel.of(f"ddnd_transpose(const void *x, const int32_t *perm, int32_t dtype, int32_t rank, "
                          f"const int32_t *dims, void *y, {_N})"),
               CKernel.of(f"ddnd_transpose_b8(const void *x, const int32_t *perm, int32_t rank, const int32_t *dims, "
                          f"void *y, {_N})"))

    @staticmethod
    def _band_axes(node, y) -> list[int]:
        """The output axes a tiling bands, in ``tilings``' order: the first axis longer than 1,
        then the others longer than 1, longest first (the smallest band of rows)."""
        first = next((i for i, d in enumerate(y.shape) if d > 1), len(y.shape) - 1)
        rest = sorted((i for i, d in enumerate(y.shape) if d > 1 and i != first), key=lambda i: (-y.shape[i], i))
        return [first, *rest]

    def _geometry(self, node, graph, ax: int) -> Geometry:
        """Bands of output axis ``ax`` (the axes before it the lines of a box, those after it a
        row), and of the input axis it comes from."""
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        p = list(node.attrs["perm"])[ax]
        inp = Box(node.inputs[0], prod(x.shape[:p]), x.shape[p], prod(x.shape[p + 1:]) * ITEMSIZE[x.dtype])
        out = Box(node.outputs[0], prod(y.shape[:ax]), y.shape[ax], prod(y.shape[ax + 1:]) * ITEMSIZE[y.dtype])
        return Geometry([inp], out, 1, y.shape[ax], False, True)

    def operands(self, node, graph):
        return self.tilings(node, graph)[0]

    def tilings(self, node, graph):
        y = graph.tensors[node.outputs[0]]
        return [self._geometry(node, graph, ax) for ax in self._band_axes(node, y)]

    def tile_node(self, node, graph, tile):
        x, y = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        ax = self._band_axes(node, y)[tile.variant]
        p = list(node.attrs["perm"])[ax]
        return (dict(node.attrs), dict(node.params), [replace(x, shape=(*x.shape[:p], tile.nr, *x.shape[p + 1:]))],
                replace(y, shape=(*y.shape[:ax], tile.nr, *y.shape[ax + 1:])))

    def run(self, node, graph, env):
        return K.transpose(env[node.inputs[0]], node.attrs["perm"])

    def c_call(self, node, graph, ctx):
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        shape, perm = list(xi.shape), list(node.attrs["perm"])
        while len(shape) > 4 and shape[0] == 1 and perm[0] == 0:
            shape, perm = shape[1:], [q - 1 for q in perm[1:]]
        v = dict(x=In(0), perm=Const("perm", np.array(perm + [0] * (4 - len(perm)))), rank=len(shape),
                 dims=Const("dims", np.array(shape + [1] * (4 - len(shape)))))
        if yi.dtype in BYTE_TYPES:
            return self.call("ddnd_transpose_b8", **v)
        return self.call("ddnd_transpose", **v, dtype=DTYPE_CODE[xi.dtype])

    def cases(self, rng):
        out = []
        for xd, shape, perm in (("int8", (1, 3, 4, 5), (0, 2, 3, 1)), ("int16", (2, 3, 4), (2, 0, 1)),
                                ("uint8", (1, 1, 6, 7), (0, 1, 3, 2)), ("int8", (1, 1, 2, 3, 4), (0, 1, 4, 2, 3))):
            x = rand(rng, shape, xd)
            g = one_node_graph("transpose", [tensor("x", shape, xd, 0)],
                               tensor("y", tuple(shape[p] for p in perm), xd, 0), {"perm": perm}, {}, self.rounding)
            out.append(Case(f"transpose_{xd}_{len(shape)}d", g, {"x": x}))
        return out


class Reshape(FlatTiles, OpSpec):
    op = "reshape"
    view = True
    kind = "movement"
    lowered_by = ("movement",)
    kernels = (CKernel.of(f"ddnd_reshape(const void *x, int32_t dtype, int32_t n, void *y, {_N})"),)

    def output_aliases(self, node, aliases):     # the output is its input's buffer
        return aliases.get(node.outputs[0]) == aliases.get(node.inputs[0], node.inputs[0])

    def run(self, node, graph, env):
        return K.reshape(env[node.inputs[0]], node.attrs["shape"])

    def c_call(self, node, graph, ctx):
        xi = graph.tensors[node.inputs[0]]
        return self.call("ddnd_reshape", x=In(0), dtype=DTYPE_CODE[xi.dtype], n=prod(xi.shape))

    def cases(self, rng):
        out = []
        for xd, shape, new in (("int8", (1, 3, 4, 5), (1, 12, 5)), ("int16", (2, 6), (3, 4))):
            g = one_node_graph("reshape", [tensor("x", shape, xd, 0)], tensor("y", new, xd, 0), {"shape": new}, {},
                               self.rounding)
            out.append(Case(f"reshape_{xd}", g, {"x": rand(rng, shape, xd)}))
        return out


class Gather(OpSpec):
    op = "gather"
    kind = "elementwise"     # not in plan/layers.py's table: its default class
    lowered_by = ("movement",)
    kernels = (CKernel.of(f"ddnd_gather(const void *x, const int32_t *indices, int32_t n_indices, int32_t dtype, "
                          f"int32_t outer, int32_t axis_len, int32_t inner, void *y, {_N})"),)

    def run(self, node, graph, env):
        a = node.attrs
        return K.gather(env[node.inputs[0]], a["axis"], a["indices"], a["keep_axis"])

    def c_call(self, node, graph, ctx):
        xi = graph.tensors[node.inputs[0]]
        axis = node.attrs["axis"] % len(xi.shape)
        idx = np.array(node.attrs["indices"]).reshape(-1)
        return self.call("ddnd_gather", x=In(0), indices=Const("indices", idx), n_indices=idx.size,
                         dtype=DTYPE_CODE[xi.dtype], outer=prod(xi.shape[:axis]), axis_len=int(xi.shape[axis]),
                         inner=prod(xi.shape[axis + 1:]))

    def cases(self, rng):
        out = []
        for xd, shape, axis, idx, keep in (("int8", (3, 6, 5), 1, (4, 0, -1), 1), ("int16", (2, 4, 3), 2, (1,), 0),
                                           ("uint8", (5, 2), 0, (2, 2, 0), 1)):
            x = rand(rng, shape, xd)
            y = K.gather(x, axis, idx, keep)
            g = one_node_graph("gather", [tensor("x", shape, xd, 0)], tensor("y", y.shape, xd, 0),
                               {"axis": axis, "indices": idx, "keep_axis": keep}, {}, self.rounding)
            out.append(Case(f"gather_{xd}_ax{axis}", g, {"x": x}))
        return out


# ---- what the lowering supports of the ONNX ops it lowers to these (ir/lowerable.py applies it) ----

def slice_bounds(v_consts, shape) -> tuple[int, int, int] | str:
    """(axis, start, end) of a Slice of one axis with step 1, its bounds clipped as ONNX does, or
    what is wrong."""
    if len(v_consts) < 3 or any(c is None for c in v_consts[1:]):
        return "starts, ends, axes and steps must be constants"
    starts, ends = (np.asarray(c).reshape(-1) for c in v_consts[1:3])
    axes = np.asarray(v_consts[3]).reshape(-1) if len(v_consts) > 3 and v_consts[3] is not None \
        else np.arange(starts.size)
    steps = np.asarray(v_consts[4]).reshape(-1) if len(v_consts) > 4 and v_consts[4] is not None \
        else np.ones(starts.size, np.int64)
    if shape is None or len(shape) != 4:
        return "only a Slice of an N x C x H x W tensor is supported"
    if starts.size != 1 or int(steps[0]) != 1:
        return "only a Slice of one axis with step 1 is supported"
    axis = int(axes[0]) % 4
    if axis == 0:
        return "a Slice of the batch axis is not supported"
    n = int(shape[axis])
    lo, hi = int(starts[0]), int(ends[0])
    lo = max(0, min(n, lo + n if lo < 0 else lo))
    hi = max(0, min(n, hi + n if hi < 0 else hi))
    if hi <= lo:
        return f"the Slice of axis {axis} is empty"
    return axis, lo, hi


def split_sizes(split, num_outputs, n_out: int, n: int) -> list[int] | str:
    """The part sizes of a Split of an axis of n elements into n_out outputs: the constant
    ``split`` input (or attribute), else equal parts (the last smaller, as ONNX's num_outputs)."""
    if split is not None:
        sizes = [int(v) for v in np.asarray(split).reshape(-1)]
        if len(sizes) != n_out or sum(sizes) != n or min(sizes) <= 0:
            return f"split sizes {sizes} do not cut {n} into {n_out} parts"
        return sizes
    part = -(-n // n_out)
    sizes = [min(part, n - k * part) for k in range(n_out)]
    if min(sizes) <= 0:
        return f"{n} does not split into {n_out} parts"
    return sizes


def _split(v) -> str | None:
    x = v.in_shapes[0]
    if x is None or len(x) != 4:
        return "only a Split of an N x C x H x W tensor is supported"
    axis = int(v.attr("axis", 0)) % 4
    if axis == 0:
        return "a Split of the batch axis is not supported"
    split = v.consts[1] if len(v.consts) > 1 and v.inputs[1] else v.attr("split")
    if len(v.inputs) > 1 and v.inputs[1] and split is None:
        return "the split sizes must be a constant"
    got = split_sizes(split, v.attr("num_outputs"), len(v.out_shapes), int(x[axis]))
    return got if isinstance(got, str) else None


def _slice(v) -> str | None:
    got = slice_bounds(v.consts, v.in_shapes[0])
    return got if isinstance(got, str) else None


def _gather(v) -> str | None:
    return "the indices must be a constant" if len(v.consts) < 2 or v.consts[1] is None else None


def _pad(v) -> str | None:
    mode = v.attr("mode", "constant")
    if mode != "reflect":
        return f"mode {mode!r} is left as its own op (a zero pad folds into the Conv after it only)"
    pads = v.consts[1] if len(v.consts) > 1 else None
    if pads is None:
        return "the pads must be a constant"
    if len(v.inputs) > 3 and v.inputs[3]:
        return "the axes input of Pad is not supported"
    pads = [int(p) for p in np.asarray(pads).reshape(-1)]
    r = len(pads) // 2
    if r != 4 or any(pads[i] or pads[r + i] for i in (0, 1)) or min(pads) < 0:
        return f"pads {pads} are not a padding of H and W of an N x C x H x W tensor"
    return None


def _conv_transpose(v) -> str | None:
    x, w = v.in_shapes[0], v.in_shapes[1] if len(v.in_shapes) > 1 else None
    if w is None or len(w) != 4 or (x is not None and len(x) != 4):
        return "only a 2-D ConvTranspose (a 4-D weight) is supported"
    k = tuple(int(d) for d in w[2:])
    if tuple(v.attr("kernel_shape", k)) != k:
        return f"kernel_shape {tuple(v.attr('kernel_shape'))} is not the weight's {k}"
    groups, cin = int(v.attr("group", 1)), int(w[0])
    if groups != 1 and not (groups == cin and int(w[1]) == 1):
        return f"group {groups} with a weight of shape {tuple(w)} is neither 1 nor depthwise (group = channels)"
    strides = tuple(int(d) for d in v.attr("strides", (1, 1)))
    pads = tuple(int(d) for d in v.attr("pads", (0, 0, 0, 0)))
    extra = tuple(int(d) for d in v.attr("output_padding", (0, 0)))
    if len(strides) != 2 or len(pads) != 4 or len(extra) != 2 or min(strides) < 1:
        return f"strides {strides}, pads {pads}, output_padding {extra} are not those of a 2-D ConvTranspose"
    if any(p < 0 or p > k[i % 2] - 1 for i, p in enumerate(pads)):
        return f"pads {pads} are not each 0 .. kernel - 1 of kernel {k}"
    if any(e < 0 or e >= s for e, s in zip(extra, strides)):
        return f"output_padding {extra} is not each below its stride {strides}"
    return None


def resize_factors(x, y) -> tuple[int, int] | None:
    """(sh, sw) when y is x upsampled by integer factors of H and W (N and C kept), else None."""
    if x is None or y is None or len(x) != 4 or len(y) != 4 or tuple(y[:2]) != tuple(x[:2]):
        return None
    if any(int(b) % int(a) or int(b) < int(a) for a, b in zip(x[2:], y[2:])):
        return None
    return int(y[2]) // int(x[2]), int(y[3]) // int(x[3])


def _resize(v) -> str | None:
    mode = v.attr("mode", "nearest")
    ctm = v.attr("coordinate_transformation_mode", "half_pixel")
    x, y = v.in_shapes[0], v.out_shapes[0]
    if mode == "nearest":
        if ctm != "asymmetric" or v.attr("nearest_mode", "round_prefer_floor") != "floor":
            return (f"nearest with coordinate_transformation_mode {ctm!r} and nearest_mode "
                    f"{v.attr('nearest_mode', 'round_prefer_floor')!r} is not supported (PyTorch's nearest "
                    "interpolation gives asymmetric and floor)")
        if x is not None and y is not None and resize_factors(x, y) is None:
            return f"resizes {tuple(x)} to {tuple(y)}, not by integer factors of H and W"
        return None
    if mode != "linear":
        return f"mode {mode!r} is not supported"
    if ctm not in ("half_pixel", "pytorch_half_pixel"):
        return f"coordinate_transformation_mode {ctm!r} is not supported (align_corners=False gives half_pixel)"
    if x is not None and y is not None and resize_factors(x, y) is None:
        return f"resizes {tuple(x)} to {tuple(y)}, not by integer factors of H and W"
    return None


def _resize_ort(v) -> str | None:
    """The ort form's factors of a bilinear Resize (after ``_resize``): powers of two."""
    x, y = v.in_shapes[0], v.out_shapes[0]
    factors = resize_factors(x, y) if v.attr("mode", "nearest") == "linear" else None
    return None if factors is None else UpsampleBilinearOrt.scale_problem(*factors)


UpsampleBilinearOrt.rounding_rules = {"Resize": _resize_ort}
Upsample2x.onnx_rules = {
    "Resize": (_resize, "Resize runs as bilinear (mode linear, half_pixel coordinates) by integer factors of H "
                        "and W (powers of two in the ort rounding) or nearest by integer factors (asymmetric "
                        "coordinates, floor) of N x C x H x W"),
}
PadReflect.onnx_rules = {
    "Pad": (_pad, "Pad runs as reflect padding of H and W"),
}
Slice.onnx_rules = {
    "Slice": (_slice, "Slice runs on one axis of N x C x H x W other than N, step 1, constant bounds"),
    "Split": (_split, "Split runs on one axis of N x C x H x W other than N, constant sizes or equal parts"),
}
ZeroInsert.onnx_rules = {
    "ConvTranspose": (_conv_transpose, "ConvTranspose runs 2-D, group 1 or depthwise, pads 0 .. kernel - 1, "
                                       "output_padding below the stride"),
}
Gather.onnx_rules = {
    "Gather": (_gather, "Gather runs with constant indices"),
}


SPECS = (Concat(), Upsample2x(), UpsampleBilinear(), UpsampleNearest(), ZeroInsert(), DepthToSpace(), PadReflect(), Slice(), Transpose(), Reshape(), Gather())
ORT_SPECS = (Upsample2xOrt(), UpsampleBilinearOrt())   # the ort forms that differ (registry.py derives the others)
