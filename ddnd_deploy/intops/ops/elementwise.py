"""lut, lut_steps, lut_interp, add, mul, requant: the element-wise ops (add and mul broadcast b)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.fixedpoint import quantize_multiplier
from ddnd_deploy.intops.spec import (DTYPE_CODE, ITEMSIZE, Box, CKernel, Case, Const, FlatTiles, Geometry, In,
                                     OpSpec, first, flat_operands, one_node_graph, prod, qrange, rand, tensor)

_N = "int32_t core, int32_t n_cores"


def pad4(shape) -> list[int]:
    shape = [int(d) for d in shape]
    while len(shape) > 4 and shape[0] == 1:
        shape = shape[1:]
    if len(shape) > 4:
        raise DDNDError(f"tensor of rank {len(shape)} is beyond the C kernels' rank 4")
    return [1] * (4 - len(shape)) + shape


def broadcast_strides(b_shape, y_shape) -> list[int]:
    """Element strides of b over y's 4-D index space (0 on broadcast axes)."""
    b4, y4 = pad4(b_shape), pad4(y_shape)
    strides, step = [0] * 4, 1
    for k in range(3, -1, -1):
        if b4[k] == y4[k]:
            strides[k] = step
        elif b4[k] != 1:
            raise DDNDError(f"shape {tuple(b_shape)} does not broadcast to {tuple(y_shape)}")
        step *= b4[k]
    return strides


class Lut(FlatTiles, OpSpec):
    op = "lut"
    in_place = True
    lowered_by = ("lut", "_prefix_lut", "_emit_requant_lut")
    kernels = (
        CKernel.of("ddnd_lut(const void *x, const void *table, int32_t in_min, int32_t x_dtype, int32_t n, "
                   f"void *y, int32_t y_dtype, {_N})"),
        CKernel.of(f"ddnd_lut_s8_y8(const int8_t *x, const int8_t *table, int32_t in_min, int32_t n, int8_t *y, {_N})"),
        CKernel.of(f"ddnd_lut_u8_y8(const uint8_t *x, const int8_t *table, int32_t in_min, int32_t n, int8_t *y, {_N})"))

    def per_element(self, node):
        return True

    def run(self, node, graph, env):
        return K.lut(env[node.inputs[0]], node.params["lut"], node.attrs["in_min"])

    def c_call(self, node, graph, ctx):
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        table = np.asarray(node.params["lut"]).astype(np.int64).astype(yi.dtype)   # the oracle's astype
        v = dict(x=In(0), table=Const("lut", table, yi.dtype), in_min=node.attrs["in_min"], n=prod(xi.shape))
        if (xi.dtype, yi.dtype) == ("int8", "int8"):
            return self.call("ddnd_lut_s8_y8", **v)
        if (xi.dtype, yi.dtype) == ("uint8", "int8"):
            return self.call("ddnd_lut_u8_y8", **v)
        return self.call("ddnd_lut", **v, x_dtype=DTYPE_CODE[xi.dtype], y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        out = []
        for xd, yd, n in (("int8", "int8", 37), ("uint8", "int8", 300), ("int8", "uint8", 17),
                          ("int16", "int8", 50), ("int8", "int16", 23)):
            lo, hi = (-32768, 32767) if xd == "int16" else ((0, 255) if xd == "uint8" else (-128, 127))
            x = rand(rng, (1, n), xd)
            table = rand(rng, (hi - lo + 1,), yd)
            g = one_node_graph("lut", [tensor("x", x.shape, xd, 0)], tensor("y", x.shape, yd, 0),
                               {"in_min": lo}, {"lut": table}, self.rounding)
            out.append(Case(f"lut_{xd}_{yd}_{n}", g, {"x": x}))
        return out


class LutSteps(FlatTiles, OpSpec):
    op = "lut_steps"
    lowered_by = ("lut",)
    kernels = (
        CKernel.of("ddnd_lut_steps(const void *x, const int16_t *thresholds, int32_t n_steps, int32_t y0, "
                   f"int32_t x_dtype, int32_t n, void *y, int32_t y_dtype, {_N})"),
        CKernel.of("ddnd_lut_steps_s16_y8(const int16_t *x, const int16_t *thresholds, int32_t n_steps, "
                   f"int32_t y0, int32_t n, int8_t *y, {_N})"))

    def run(self, node, graph, env):
        return K.lut_steps(env[node.inputs[0]], node.params["thresholds"], node.attrs["y0"])

    def c_call(self, node, graph, ctx):
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        th = np.asarray(node.params["thresholds"]).astype(np.int16)
        v = dict(x=In(0), thresholds=Const("thresholds", th, "int16"), n_steps=len(th), y0=node.attrs["y0"],
                 n=prod(xi.shape))
        if (xi.dtype, yi.dtype) == ("int16", "int8"):
            return self.call("ddnd_lut_steps_s16_y8", **v)
        return self.call("ddnd_lut_steps", **v, x_dtype=DTYPE_CODE[xi.dtype], y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        out = []
        for xd, yd, steps in (("int16", "int8", 200), ("int16", "int8", 1), ("int8", "int8", 40),
                              ("int16", "uint8", 255)):
            lo, hi = (-32768, 32767) if xd == "int16" else (-128, 127)
            x = rand(rng, (1, 3, 41), xd)
            x.reshape(-1)[:2] = (lo, hi)
            th = np.sort(rng.integers(lo, hi + 1, steps)).astype(np.int64)
            y0 = -128 if yd == "int8" else 0
            g = one_node_graph("lut_steps", [tensor("x", x.shape, xd, 0)], tensor("y", x.shape, yd, 0),
                               {"y0": y0}, {"thresholds": th}, self.rounding)
            out.append(Case(f"lut_steps_{xd}_{yd}_{steps}", g, {"x": x}))
        return out


class LutInterp(FlatTiles, OpSpec):
    op = "lut_interp"
    in_place = True
    lowered_by = ("lut",)
    kernels = (
        CKernel.of("ddnd_lut_interp_s16_y16(const int16_t *x, const int32_t *knots, int32_t in_min, "
                   f"int32_t span, int32_t shift, int32_t qmin, int32_t qmax, int32_t n, int16_t *y, {_N})"),)

    def per_element(self, node):
        return True

    def run(self, node, graph, env):
        return K.lut_interp(env[node.inputs[0]], node.params["knots"], **node.attrs)

    def c_call(self, node, graph, ctx):
        xi = graph.tensors[node.inputs[0]]
        knots = np.asarray(node.params["knots"]).astype(np.int32)
        a = node.attrs
        return self.call("ddnd_lut_interp_s16_y16", x=In(0), knots=Const("knots", knots, "int32"),
                         in_min=a["in_min"], span=a["span"], shift=a["shift"], qmin=a["qmin"], qmax=a["qmax"],
                         n=prod(xi.shape))

    def cases(self, rng):
        out = []
        codes = np.arange(-32768, 32768)
        tables = {  # a saturating sigmoid, a full-range one, a random walk (shift 0 or small), a step
            "sigmoid": np.clip(np.round(65535 / (1 + np.exp(-codes * 3e-4)) * 8) - 32768, -32768, 32767),
            "wide": np.round(65535 / (1 + np.exp(-codes * 1.2e-4)) - 32768),
            "walk": np.clip(np.cumsum(rng.integers(-3, 4, 65536)) + rng.integers(-32768, 0), -32768, 32767)
            * (np.abs(codes - 300) < 400),
            "step": np.where(codes > 1000, 30000, -30000)}
        for name, table in tables.items():
            knots, attrs = K.table_interp(table.astype(np.int64), -32768, -32768, 32767)
            x = rand(rng, (1, 2, 75), "int16")
            x.reshape(-1)[:4] = (-32768, 32767, attrs["in_min"], attrs["in_min"] + attrs["span"])
            g = one_node_graph("lut_interp", [tensor("x", x.shape, "int16", 0)], tensor("y", x.shape, "int16", 0),
                               attrs, {"knots": knots.astype(np.int32)}, self.rounding)
            out.append(Case(f"lut_interp_{name}_s{attrs['shift']}", g, {"x": x}))
        return out


_BIN_TAIL = "const int32_t *dims, const int32_t *b_strides"


def _row_const(node, y) -> bool:
    """Whether an add/mul's constant operand is one value per element of the last axis (it
    broadcasts over rows of that axis, so its tiles are whole rows, not flat runs)."""
    const = node.params.get("const")
    return const is not None and np.size(const) > 1 and np.size(const) == y.shape[-1] == np.shape(const)[-1]


class Add(OpSpec):
    op = "add"
    lowered_by = ("binary", "_add_gap8")
    kernels = (
        CKernel.of("ddnd_add(const void *a, const void *b, int32_t a_mant, int32_t b_mant, int32_t a_shift, "
                   "int32_t b_shift, int64_t fixed, int32_t right, int32_t qmin, int32_t qmax, int32_t b_scalar, "
                   f"int32_t a_dtype, int32_t b_dtype, {_BIN_TAIL}, void *y, int32_t y_dtype, {_N})"),
        CKernel.of("ddnd_add_s8_y8(const int8_t *a, const int8_t *b, int32_t a_mant, int32_t b_mant, "
                   "int32_t a_shift, int32_t b_shift, int64_t fixed, int32_t right, int32_t qmin, int32_t qmax, "
                   f"int32_t b_scalar, {_BIN_TAIL}, int8_t *y, {_N})"),
        CKernel.of("ddnd_add_gap8(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t a_mult, "
                   "int32_t b_mult, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t a_dtype, "
                   f"int32_t b_dtype, {_BIN_TAIL}, void *y, int32_t y_dtype, {_N})"),
        CKernel.of("ddnd_add_table_gap8(const void *a, const void *b, int32_t a_mult, const int32_t *table, "
                   "int32_t b_min, int32_t shift, int32_t qmin, int32_t qmax, int32_t a_dtype, int32_t b_dtype, "
                   f"{_BIN_TAIL}, void *y, int32_t y_dtype, {_N})"))

    def operands(self, node, graph):
        t = graph.tensors
        y = t[node.outputs[0]]
        same = all(tuple(t[n].shape) == tuple(y.shape) for n in node.inputs)
        if same and _row_const(node, y):   # a constant along the last axis: whole rows per tile
            cl = y.shape[-1]
            rows = y.numel // cl
            return Geometry([Box(nm, 1, rows, cl * ITEMSIZE[t[nm].dtype]) for nm in node.inputs],
                            Box(node.outputs[0], 1, rows, cl * ITEMSIZE[y.dtype]), 1, rows, False, True)
        if same and np.size(node.params.get("const", 0)) == 1:
            return flat_operands(node, graph)
        return super().operands(node, graph)   # a broadcast b: one tile holding the whole layer

    def tile_node(self, node, graph, tile):
        t = graph.tensors
        attrs, params, xs, y = dict(node.attrs), dict(node.params), [t[n] for n in node.inputs], t[node.outputs[0]]
        if _row_const(node, y):
            return attrs, params, [replace(x, shape=(tile.nr, y.shape[-1])) for x in xs], \
                replace(y, shape=(tile.nr, y.shape[-1]))
        if tile.r_total > 1:
            return attrs, params, [replace(x, shape=(tile.nr,)) for x in xs], replace(y, shape=(tile.nr,))
        return attrs, params, xs, y

    def per_element(self, node):      # with a scalar constant b
        return "const" in node.params and np.asarray(node.params["const"]).size == 1

    def b_operand(self, node, graph, env):
        if "const" in node.params:
            return node.params["const"], node.attrs["const_zp"]
        return env[node.inputs[1]], graph.tensors[node.inputs[1]].zero_point

    def run(self, node, graph, env):
        t, p, a = graph.tensors, node.params, node.attrs
        x, zx, zy = env[node.inputs[0]], t[node.inputs[0]].zero_point, t[node.outputs[0]].zero_point
        qmin, qmax = qrange(graph, node)
        b, zb = self.b_operand(node, graph, env)
        if "table" in p:
            return K.add_table_gap8(x, b, p["multiplier"][0], p["table"], a["b_min"], p["shift"][0], qmin, qmax)
        return K.add_gap8(x, zx, b, zb, p["multiplier"][0], p["multiplier"][1], p["shift"][0], zy, qmin, qmax)

    def binary_values(self, node, graph):
        """(values shared by add and mul: a, b, the broadcast walk; a's, b's and y's dtypes)."""
        t, p, a = graph.tensors, node.params, node.attrs
        xi, yi = t[node.inputs[0]], t[node.outputs[0]]
        if tuple(xi.shape) != tuple(yi.shape):
            raise DDNDError(f"node {node.name}: the first operand of {node.op} must have the output shape")
        if "const" in p:
            const = np.asarray(p["const"])
            b, bzp, bdt, bshape = Const("const", const, const.dtype.name), a["const_zp"], const.dtype.name, const.shape
        else:
            bi = t[node.inputs[1]]
            b, bzp, bdt, bshape = In(1), bi.zero_point, bi.dtype, bi.shape
        v = dict(a=In(0), b=b, dims=Const("dims", np.array(pad4(yi.shape))),
                 b_strides=Const("b_strides", np.array(broadcast_strides(bshape, yi.shape))))
        return v, bzp, (xi.dtype, bdt, yi.dtype)

    def c_call(self, node, graph, ctx):
        p, a = node.params, node.attrs
        v, bzp, (xd, bd, yd) = self.binary_values(node, graph)
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        qmin, qmax = qrange(graph, node)
        mult = np.asarray(p["multiplier"]).reshape(-1)
        shs = [int(s) for s in np.asarray(p["shift"]).reshape(-1)]
        types = dict(a_dtype=DTYPE_CODE[xd], b_dtype=DTYPE_CODE[bd], y_dtype=DTYPE_CODE[yd])
        if "table" in p:
            return self.call("ddnd_add_table_gap8", **v, a_mult=int(mult[0]), table=Const("table", p["table"]),
                             b_min=a["b_min"], shift=shs[0], qmin=qmin, qmax=qmax, **types)
        return self.call("ddnd_add_gap8", **v, a_zp=xi.zero_point, b_zp=bzp, a_mult=int(mult[0]),
                         b_mult=int(mult[1]), shift=shs[0], y_zp=yi.zero_point, qmin=qmin, qmax=qmax, **types)

    def cases(self, rng):
        out = []
        shapes = (((1, 4, 5, 6), (1, 4, 5, 6)), ((1, 4, 5, 6), (1, 4, 1, 1)), ((1, 3, 7, 5), (1, 1, 1, 5)),
                  ((2, 9, 8), (9, 1)))
        for i, ((ys, bs), (xd, bd, yd)) in enumerate(zip(shapes * 2, (
                ("int8", "int8", "int8"), ("int8", "int8", "int8"), ("uint8", "int8", "int16"),
                ("int16", "int8", "int8"), ("int8", "uint8", "int8"), ("int8", "int16", "int8"),
                ("int8", "int8", "int8"), ("int16", "int16", "int16")))):
            x, b = rand(rng, ys, xd), rand(rng, bs, bd)
            zx, zb, zy = (int(rng.integers(-9, 9)) if d != "uint8" else 5 for d in (xd, bd, yd))
            const = i in (1, 5)
            params, attrs = self.case_params(rng, i, xd, bd, bs)
            ins = [tensor("a", ys, xd, zx)]
            inputs = {"a": x}
            if const:
                params["const"], attrs["const_zp"] = b, zb
            else:
                ins.append(tensor("b", bs, bd, zb))
                inputs["b"] = b
            g = one_node_graph(self.op, ins, tensor("y", ys, yd, zy), attrs, params, self.rounding)
            out.append(Case(f"{self.op}_{i}_{xd}_{bd}_{yd}" + ("_const" if const else ""), g, inputs))
        return out

    def case_params(self, rng, i, xd, bd, bs):
        """A test case's (params, attrs) in this form: every fourth 8-bit case by table."""
        if xd in ("int8", "uint8") and bd in ("int8", "uint8") and i % 4 == 0:
            n = 16
            return ({"multiplier": np.array([int(rng.integers(1 << 14, 1 << 16))], np.int32),
                     "shift": np.array([n], np.int32),
                     "table": rng.integers(-(1 << 23), 1 << 23, 256).astype(np.int32)},
                    {"b_min": -128 if bd == "int8" else 0, "ort_mismatch": 0})
        n = 12 if "int16" in (xd, bd) else 20   # the kernel's contract: a_mult D_a + b_mult D_b + 2^(n-1) < 2^31
        return {"multiplier": np.array(rng.integers(1 << (n - 3), 1 << n, 2), np.int32),
                "shift": np.array([n], np.int32)}, {}


class AddOrt(Add):
    """add in the ort rounding: ORT's float32 QLinearAdd, emulated exactly (kernels.add)."""

    rounding = "ort"

    def run(self, node, graph, env):
        p, a = node.params, node.attrs
        qmin, qmax = qrange(graph, node)
        b, _ = self.b_operand(node, graph, env)
        return K.add(env[node.inputs[0]], b, p["multiplier"][0], p["multiplier"][1], p["shift"][0], p["shift"][1],
                     int(p["fixed"][0]), p["shift"][2], qmin, qmax, bool(a.get("b_scalar", 0)))

    def c_call(self, node, graph, ctx):
        p, a = node.params, node.attrs
        v, _, (xd, bd, yd) = self.binary_values(node, graph)
        qmin, qmax = qrange(graph, node)
        mult = np.asarray(p["multiplier"]).reshape(-1)
        shs = [int(s) for s in np.asarray(p["shift"]).reshape(-1)]
        v.update(a_mant=int(mult[0]), b_mant=int(mult[1]), a_shift=shs[0], b_shift=shs[1],
                 fixed=first(p["fixed"]), right=shs[2], qmin=qmin, qmax=qmax, b_scalar=int(a.get("b_scalar", 0)))
        if (xd, bd, yd) == ("int8", "int8", "int8"):
            return self.call("ddnd_add_s8_y8", **v)
        return self.call("ddnd_add", **v, a_dtype=DTYPE_CODE[xd], b_dtype=DTYPE_CODE[bd], y_dtype=DTYPE_CODE[yd])

    def case_params(self, rng, i, xd, bd, bs):
        return ({"multiplier": np.array(rng.integers(1 << 22, 1 << 23, 2), np.int32),
                 "shift": np.array([int(rng.integers(0, 3)), int(rng.integers(0, 3)), 30], np.int32),
                 "fixed": np.array([int(rng.integers(-(1 << 29), 1 << 29))], np.int64)},
                {"b_scalar": int(bs[-1] == 1 and prod(bs) > 1)})


class Mul(Add):
    op = "mul"
    lowered_by = ("binary",)
    kernels = (
        CKernel.of("ddnd_mul(const void *a, int32_t a_zp, const void *b, int32_t b_zp, int32_t multiplier, "
                   "int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, int32_t a_dtype, int32_t b_dtype, "
                   f"{_BIN_TAIL}, void *y, int32_t y_dtype, {_N})"),
        CKernel.of("ddnd_mul_s8_y8(const int8_t *a, int32_t a_zp, const int8_t *b, int32_t b_zp, "
                   "int32_t multiplier, int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, "
                   f"{_BIN_TAIL}, int8_t *y, {_N})"))

    def run(self, node, graph, env):
        t, p = graph.tensors, node.params
        x, zx, zy = env[node.inputs[0]], t[node.inputs[0]].zero_point, t[node.outputs[0]].zero_point
        qmin, qmax = qrange(graph, node)
        b, zb = self.b_operand(node, graph, env)
        return K.mul(x, zx, b, zb, p["multiplier"][0], p["shift"][0], zy, qmin, qmax, self.rounding)

    def c_call(self, node, graph, ctx):
        v, bzp, (xd, bd, yd) = self.binary_values(node, graph)
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        qmin, qmax = qrange(graph, node)
        v.update(a_zp=xi.zero_point, b_zp=bzp, multiplier=first(node.params["multiplier"]),
                 shift=first(node.params["shift"]), y_zp=yi.zero_point, qmin=qmin, qmax=qmax)
        if (xd, bd, yd) == ("int8", "int8", "int8"):
            return self.call("ddnd_mul_s8_y8", **v)
        return self.call("ddnd_mul", **v, a_dtype=DTYPE_CODE[xd], b_dtype=DTYPE_CODE[bd], y_dtype=DTYPE_CODE[yd])

    def cases(self, rng):
        out = []
        for i, (ys, bs, xd, bd, yd) in enumerate((((1, 4, 5, 6), (1, 4, 5, 6), "int8", "int8", "int8"),
                                                  ((1, 4, 5, 6), (1, 4, 1, 1), "int8", "int8", "int8"),
                                                  ((2, 9, 8), (9, 1), "uint8", "int8", "int16"),
                                                  ((1, 3, 4, 5), (1, 3, 4, 5), "int16", "int8", "int8"))):
            x, b = rand(rng, ys, xd), rand(rng, bs, bd)
            m, s = quantize_multiplier(1.0 / (300.0 if xd != "int16" else 3e4) * rng.uniform(0.5, 2))
            params = {"multiplier": np.array([m], np.int32), "shift": np.array([s], np.int32)}
            attrs, ins, inputs = {}, [tensor("a", ys, xd, 3 if xd == "uint8" else -2)], {"a": x}
            if i == 1:
                params["const"], attrs["const_zp"] = b, 4
            else:
                ins.append(tensor("b", bs, bd, 1))
                inputs["b"] = b
            g = one_node_graph("mul", ins, tensor("y", ys, yd, -1), attrs, params, self.rounding)
            out.append(Case(f"mul_{i}_{xd}_{bd}_{yd}", g, inputs))
        return out


class Requant(FlatTiles, OpSpec):
    op = "requant"
    in_place = True
    lowered_by = ("_requant_to",)
    kernels = (CKernel.of("ddnd_requant(const void *x, int32_t x_zp, int32_t multiplier, int32_t shift, "
                          "int32_t y_zp, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t n, void *y, "
                          f"int32_t y_dtype, {_N})"),)

    def per_element(self, node):
        return True

    def run(self, node, graph, env):
        t, p = graph.tensors, node.params
        qmin, qmax = qrange(graph, node)
        return K.requant(env[node.inputs[0]], t[node.inputs[0]].zero_point, p["multiplier"][0], p["shift"][0],
                         t[node.outputs[0]].zero_point, qmin, qmax, self.rounding)

    def c_call(self, node, graph, ctx):
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        qmin, qmax = qrange(graph, node)
        return self.call("ddnd_requant", x=In(0), x_zp=xi.zero_point, multiplier=first(node.params["multiplier"]),
                         shift=first(node.params["shift"]), y_zp=yi.zero_point, qmin=qmin, qmax=qmax,
                         x_dtype=DTYPE_CODE[xi.dtype], n=prod(xi.shape), y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        out = []
        for xd, yd, real in (("int8", "int8", 0.7), ("int16", "int8", 1 / 300), ("uint8", "int16", 20.0),
                             ("int8", "uint8", 1.3)):
            x = rand(rng, (1, 2, 5, 9), xd)
            m, s = quantize_multiplier(real)
            g = one_node_graph("requant", [tensor("x", x.shape, xd, 3 if xd == "uint8" else -4)],
                               tensor("y", x.shape, yd, 7 if yd == "uint8" else 2), {},
                               {"multiplier": np.array([m], np.int32), "shift": np.array([s], np.int32)}, self.rounding)
            out.append(Case(f"requant_{xd}_{yd}", g, {"x": x}))
        return out


SPECS = (Lut(), LutSteps(), LutInterp(), Add(), Mul(), Requant())
ORT_SPECS = (AddOrt(),)   # the ort forms that differ (registry.py derives the others)
