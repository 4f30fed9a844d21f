"""conv2d, dwconv2d, pointwise and avgpool: the windowed ops (NCHW, batch 1).

The C: the generic kernels of ddnd_kernels.c for any types; the int8 fast kernels of
ddnd_kernels_fast.h (re-laid-out weights, folded bias, an optional fused output table, a fused
reflection pad) where ``layouts.int8_fast_kernel`` says so.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.intops.layouts import (CHANNEL_ALIGN, FAST_OUT, fold_bias, int8_fast_kernel,
                                        interleave4, padded_rows)
from ddnd_deploy.intops.intgraph import dtype_range
from ddnd_deploy.intops.fixedpoint import quantize_multiplier_array
from ddnd_deploy.intops.spec import (DTYPE_CODE, ITEMSIZE, NULL, Box, CKernel, Case, Const, Geometry, In, OpSpec,
                                     first, one_node_graph, per, qrange, rand, tensor)

_GEO = ("int32_t stride_h, int32_t stride_w, int32_t dil_h, int32_t dil_w, int32_t pad_t, "
        "int32_t pad_l, int32_t pad_b, int32_t pad_r")
_RQ = "const int32_t *multiplier, const int32_t *shift, int32_t y_zp"


def _fast_protos(op: str, geometry: str) -> tuple[CKernel, ...]:
    return tuple(CKernel.of(
        f"ddnd_{op}_s8_{yt}(const int8_t *x, int32_t x_zp, const int8_t *weight, const int32_t *bias_fold, "
        f"{_RQ}, {_GEO}, int32_t qmin, int32_t qmax, const int8_t *lut, {geometry}, {ct} *y, "
        "int32_t core, int32_t n_cores)") for yt, ct in (("y8", "int8_t"), ("y16", "int16_t")))


def _geo_values(node) -> dict:
    a = node.attrs
    if node.op == "pointwise":
        (sh, sw), (dh, dw), pads = (1, 1), (1, 1), (0, 0, 0, 0)
    else:
        (sh, sw), (dh, dw), pads = a["stride"], a["dilation"], a["pads"]
    return dict(stride_h=sh, stride_w=sw, dil_h=dh, dil_w=dw, pad_t=pads[0], pad_l=pads[1],
                pad_b=pads[2], pad_r=pads[3])


def fast_head(node, graph):
    """(values common to the fast kernels, stored dtype): zero point, saturation, table.

    With a fused table (fold_tables.fuse_output_tables) the layer requantizes into the table's
    input window [mid_qmin, mid_qmax] (an int8 range, or an int16 pre-activation's window) and
    stores the int8 table value lut[v - qmin] (the kernels offset the pointer by -qmin once)."""
    a, p = node.attrs, node.params
    yi = graph.tensors[node.outputs[0]]
    if "out_lut" not in p:
        qmin, qmax = qrange(graph, node)
        return dict(y_zp=yi.zero_point, qmin=qmin, qmax=qmax, lut=NULL), yi.dtype
    qmin, qmax = dtype_range(a["mid_dtype"])
    qmin, qmax = int(a.get("mid_qmin", qmin)), int(a.get("mid_qmax", qmax))
    table = np.asarray(p["out_lut"]).reshape(1, -1)
    if table.shape[1] != qmax - qmin + 1:
        raise DDNDError(f"node {node.name!r}: its fused table has {table.shape[1]} entries for the "
                        f"window [{qmin}, {qmax}]")
    lut = Const("out_lut", table, "int8", f"fused output table, indexed by v - ({qmin}) for v in [{qmin}, {qmax}]")
    return dict(y_zp=a["mid_zero_point"], qmin=qmin, qmax=qmax, lut=lut), "int8"


def _requant(p, n) -> dict:
    return dict(multiplier=Const("multiplier", per(p["multiplier"], n)),
                shift=Const("shift", per(p["shift"], n)))


def _weights(p, cout) -> dict:
    return dict(weight=Const("weight", p["weight"], "int8"), bias=Const("bias", p["bias"]),
                **_requant(p, cout))


def fast_conv_call(spec: OpSpec, node, graph, ctx):
    """The fast kernel call of a conv2d (groups 1), pointwise or dwconv2d."""
    p = node.params
    xi = graph.tensors[node.inputs[0]]
    head, ydt = fast_head(node, graph)
    zx = xi.zero_point
    w = np.asarray(p["weight"])
    cout, cin_g, kh, kw = w.shape
    _, cin, h, wd = xi.shape
    bias = per(p["bias"], cout)
    # (the constants in the order the layer's parameters are laid out: table, weight, bias, requant)
    common = dict(x=In(0), x_zp=zx, **head)
    rest = dict(**_requant(p, cout), **_geo_values(node), h=h, w=wd, kh=kh, kw=kw)
    if node.op == "dwconv2d":
        rows = w.reshape(cout, kh * kw)
        return spec.call(f"ddnd_dwconv2d_s8_{FAST_OUT[ydt]}", **common,
                         weight=Const("weight", rows, "int8", "(c, kh*kw)"),
                         bias_fold=Const("bias_fold", fold_bias(bias, rows, zx), "int32", "bias - x_zp * sum(w)"),
                         **rest, c=cin)
    rows, k_pad = padded_rows(w.reshape(cout, cin_g * kh * kw))
    # groups of 4 interleaved, so channel chunks are multiples of 4, unless the layer's tiles
    # asked for plain rows (an L1 too small for aligned chunks)
    grouped = not getattr(ctx, "plain_rows", False)
    if grouped:
        getattr(ctx, "align_channels", lambda n: None)(CHANNEL_ALIGN)
    wc = Const("weight", interleave4(rows) if grouped else rows, "int8",
               f"(cout, cin*kh*kw) rows zero-padded to {k_pad}" + (", interleaved by 4" if grouped else ""))
    ctx.need_scratch(2 * k_pad)
    return spec.call(f"ddnd_conv2d_s8_{FAST_OUT[ydt]}", **common, weight=wc,
                     bias_fold=Const("bias_fold", fold_bias(bias, rows, zx), "int32", "bias - x_zp * sum(w)"),
                     **rest, cin=cin, cout=cout, k_pad=k_pad, grouped=int(grouped),
                     reflect=int(node.attrs.get("pad_mode") == "reflect"))


def _mults(rng, n, real):
    return quantize_multiplier_array(real * rng.uniform(0.5, 2.0, n))


def conv_case(rng, op, rounding, xd, yd, cin, h, w, cout, kh, kw, stride=(1, 1), dil=(1, 1),
              pads=(0, 0, 0, 0), groups=1, table=False, reflect=False, name=None, clamp=None) -> Case:
    """A one-node conv2d / dwconv2d / pointwise case with random weights and zero points.

    ``table``: True for a fused 256-entry table on an int8 mid; an int h for an int16 mid whose
    fused table is its window [-(h + 1), h] (requantized values reach past it both ways)."""
    x = rand(rng, (1, cin, h, w), xd)
    wt = rand(rng, (cout, cin // groups, kh, kw), "int8")
    bias = rng.integers(-5000, 5000, cout).astype(np.int32)
    m, s = _mults(rng, cout, 40.0 / (255 * 127 * np.sqrt(cin // groups * kh * kw)))
    zx = int(rng.integers(-20, 20)) if xd != "uint8" else int(rng.integers(0, 30))
    ph, pw = (h + pads[0] + pads[2] - dil[0] * (kh - 1) - 1) // stride[0] + 1, \
        (w + pads[1] + pads[3] - dil[1] * (kw - 1) - 1) // stride[1] + 1
    attrs = {"kernel_shape": (kh, kw)}
    if op != "pointwise":
        attrs.update(stride=tuple(stride), dilation=tuple(dil), pads=tuple(pads), groups=groups)
    params = {"weight": wt, "bias": bias, "multiplier": m, "shift": s}
    ydt, zy = yd, int(rng.integers(-5, 5))
    if reflect:
        attrs["pad_mode"] = "reflect"
    if clamp is not None:      # a fused Relu / Clip: the output codes clamped to [lo, hi]
        attrs["clamp"] = tuple(clamp)
    if table is True:
        attrs.update(mid_zero_point=zy, mid_dtype="int8")
        params["out_lut"] = rng.integers(-128, 128, 256).astype(np.int8)
        zy = 0
    elif table:  # an int16 pre-activation fused with the window [-(table + 1), table] of its table
        zy, hw = int(rng.integers(-300, 300)), int(table)
        attrs.update(mid_zero_point=zy, mid_dtype="int16", mid_qmin=-hw - 1, mid_qmax=hw)
        params["multiplier"], params["shift"] = _mults(rng, cout, 4.0 * hw / (255 * 127 * np.sqrt(cin // groups * kh * kw)))
        params["out_lut"] = rng.integers(-128, 128, 2 * hw + 2).astype(np.int8)
        zy = 0
    g = one_node_graph(op, [tensor("x", x.shape, xd, zx)], tensor("y", (1, cout, ph, pw), ydt, zy),
                       attrs, params, rounding)
    return Case(name or f"{op}_{xd}_{yd}_{cin}x{h}x{w}_{cout}k{kh}{kw}", g, {"x": x})


# ---- tile geometry (emit/tiled.py) ----------------------------------------------------------------

_PER_CHANNEL = ("weight", "bias", "multiplier", "shift")


def window_operands(node, graph, coupled: bool) -> Geometry:
    """A window op (conv2d, dwconv2d, avgpool): its input rows through the window (a halo band);
    the input's channels follow the output's chunk where they are coupled (depthwise, pool)."""
    t, a = graph.tensors, node.attrs
    x, y = t[node.inputs[0]], t[node.outputs[0]]
    _, c, h, w = x.shape
    _, co, ho, wo = y.shape
    kh = a["kernel_shape"][0] if "kernel_shape" in a else node.params["weight"].shape[2]
    dil = a.get("dilation", (1, 1))[0]
    chunkable = coupled or a.get("groups", 1) == 1
    inp = Box(node.inputs[0], c, h, w * ITEMSIZE[x.dtype], "chunk" if coupled else "all",
              "conv", a["stride"][0], a["pads"][0], dil * (kh - 1) + 1)
    out = Box(node.outputs[0], co, ho, wo * ITEMSIZE[y.dtype], "chunk", "same")
    return Geometry([inp], out, co, ho, chunkable, True)


def _chunk_params(params: dict, node, tile, optional: bool) -> None:
    """The per-channel parameters cut to the tile's channels (when the layer's are chunked)."""
    for k in _PER_CHANNEL:
        v = node.params.get(k) if optional else node.params[k]
        if v is None:
            continue
        v = np.asarray(v)
        if v.ndim >= 1 and v.shape[0] == tile.c_total and tile.c_total > 1:
            params[k] = v[:tile.nc]


def window_tile(node, graph, tile):
    """A window op's tile: the band's rows, the pads that fall outside the image, the chunk's
    channels and per-channel parameters."""
    t = graph.tensors
    x, y = t[node.inputs[0]], t[node.outputs[0]]
    attrs, params = dict(node.attrs), dict(node.params)
    _, bc, lo, brows, pt = tile.boxes[0]
    op0 = tile.inputs[0]
    pb = (tile.r1 - 1) * op0.stride - op0.pad_t + op0.keff - (lo + brows)
    pads = list(node.attrs["pads"])
    attrs["pads"] = (pt, pads[1], pb, pads[3])
    _chunk_params(params, node, tile, optional=True)
    return (attrs, params, [replace(x, shape=(1, bc, brows, x.shape[3]))],
            replace(y, shape=(1, tile.nc, tile.nr, y.shape[3])))


class Conv2d(OpSpec):
    op = "conv2d"
    kind = "conv"
    coupled = False       # an input channel per output channel (its tiles chunk the input's channels)
    lowered_by = ("conv",)
    kernels = (CKernel.of(
        f"ddnd_conv2d(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias, {_RQ}, {_GEO}, "
        "int32_t groups, int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t cin, int32_t h, int32_t w, "
        "int32_t cout, int32_t kh, int32_t kw, void *y, int32_t y_dtype, int32_t core, int32_t n_cores)"),
        *_fast_protos("conv2d", "int32_t cin, int32_t h, int32_t w, int32_t cout, int32_t kh, int32_t kw, "
                      "int32_t k_pad, int32_t grouped, int32_t reflect, int8_t *scratch"))

    def layer_kind(self, node):
        kh, kw = np.asarray(node.params["weight"]).shape[2:] if "weight" in node.params else (0, 0)
        return "pointwise" if (kh, kw, node.attrs.get("groups", 1)) == (1, 1, 1) else "conv"

    @property
    def throughput(self):
        return ("mac_per_cycle", self.kind)

    def operands(self, node, graph):
        return window_operands(node, graph, self.coupled)

    def tile_node(self, node, graph, tile):
        return window_tile(node, graph, tile)

    def run(self, node, graph, env):
        x, zx, zy, (qmin, qmax), p, a = _io(node, graph, env)
        return K.conv2d(x, zx, p["weight"], p["bias"], p["multiplier"], p["shift"], zy,
                        a["stride"], a["dilation"], a["pads"], a["groups"], qmin, qmax, self.rounding)

    def c_call(self, node, graph, ctx):
        if int8_fast_kernel(node, graph):
            return fast_conv_call(self, node, graph, ctx)
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        w = node.params["weight"]
        cout, _, kh, kw = w.shape
        _, cin, h, wd = xi.shape
        qmin, qmax = qrange(graph, node)
        return self.call("ddnd_conv2d", x=In(0), x_zp=xi.zero_point, **_weights(node.params, cout),
                         y_zp=yi.zero_point, **_geo_values(node), groups=node.attrs["groups"], qmin=qmin,
                         qmax=qmax, x_dtype=DTYPE_CODE[xi.dtype], cin=cin, h=h, w=wd, cout=cout, kh=kh,
                         kw=kw, y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        c = lambda *a, **k: conv_case(rng, "conv2d", self.rounding, *a, **k)   # noqa: E731
        return [c("int8", "int8", 3, 7, 9, 5, 3, 3, pads=(1, 1, 1, 1)),
                c("uint8", "int8", 1, 8, 10, 4, 3, 3, (2, 2), (1, 1), (1, 0, 1, 1)),
                c("int8", "int16", 4, 6, 7, 6, 3, 3, (1, 1), (2, 1), (2, 1, 1, 2)),
                c("int16", "int8", 2, 5, 6, 3, 3, 3, pads=(1, 1, 1, 1)),
                c("int8", "int8", 4, 5, 6, 4, 3, 3, pads=(1, 1, 1, 1), groups=2),
                c("int8", "int8", 6, 4, 7, 9, 3, 3, pads=(1, 1, 1, 1), table=True),
                c("int8", "int8", 5, 5, 6, 6, 3, 3, pads=(1, 1, 1, 1), table=300, name="conv2d_window"),
                c("int8", "int8", 5, 6, 7, 8, 3, 3, pads=(1, 1, 1, 1), reflect=True, name="conv2d_reflect"),
                c("int8", "int8", 16, 3, 9, 7, 1, 3, pads=(0, 1, 0, 1)),
                c("int8", "int8", 4, 6, 7, 5, 3, 3, (2, 2), pads=(1, 1, 1, 1), clamp=(-20, 30), name="conv2d_clamp"),
                c("int8", "int16", 3, 5, 6, 4, 3, 3, pads=(1, 1, 1, 1), clamp=(0, 900), name="conv2d_clamp16")]


class DwConv2d(Conv2d):
    op = "dwconv2d"
    kind = "depthwise"
    coupled = True

    def tile_node(self, node, graph, tile):
        attrs, params, xs, y = window_tile(node, graph, tile)
        attrs["groups"] = tile.nc
        return attrs, params, xs, y
    kernels = (CKernel.of(
        f"ddnd_dwconv2d(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias, {_RQ}, {_GEO}, "
        "int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t c, int32_t h, int32_t w, int32_t kh, int32_t kw, "
        "void *y, int32_t y_dtype, int32_t core, int32_t n_cores)"),
        *_fast_protos("dwconv2d", "int32_t c, int32_t h, int32_t w, int32_t kh, int32_t kw"))

    def layer_kind(self, node):
        return self.kind

    def run(self, node, graph, env):
        x, zx, zy, (qmin, qmax), p, a = _io(node, graph, env)
        return K.dwconv2d(x, zx, p["weight"], p["bias"], p["multiplier"], p["shift"], zy,
                          a["stride"], a["dilation"], a["pads"], qmin, qmax, self.rounding)

    def c_call(self, node, graph, ctx):
        if int8_fast_kernel(node, graph):
            return fast_conv_call(self, node, graph, ctx)
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        cout, _, kh, kw = node.params["weight"].shape
        _, cin, h, wd = xi.shape
        qmin, qmax = qrange(graph, node)
        return self.call("ddnd_dwconv2d", x=In(0), x_zp=xi.zero_point, **_weights(node.params, cout),
                         y_zp=yi.zero_point, **_geo_values(node), qmin=qmin, qmax=qmax,
                         x_dtype=DTYPE_CODE[xi.dtype], c=cin, h=h, w=wd, kh=kh, kw=kw,
                         y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        c = lambda cin, *a, **k: conv_case(rng, "dwconv2d", self.rounding, a[0], a[1], cin, *a[2:4], cin,  # noqa: E731
                                           *a[4:], groups=cin, **k)
        return [c(5, "int8", "int8", 7, 9, 3, 3, (1, 1), (2, 2), (2, 2, 2, 2)),
                c(6, "int8", "int16", 8, 7, 3, 3, (2, 2), (1, 1), (1, 1, 0, 1)),
                c(4, "int8", "int8", 9, 10, 5, 5, (1, 1), (1, 1), (2, 2, 2, 2)),
                c(3, "uint8", "int8", 6, 6, 3, 3, (1, 1), (1, 1), (1, 1, 1, 1)),
                c(4, "int16", "int8", 5, 7, 3, 3, (1, 1), (1, 1), (1, 1, 1, 1)),
                c(5, "int8", "int8", 6, 9, 3, 3, (1, 1), (1, 1), (1, 1, 1, 1), table=True, name="dwconv2d_lut"),
                c(5, "int8", "int8", 6, 9, 3, 3, (1, 1), (2, 2), (2, 2, 2, 2), table=200, name="dwconv2d_window"),
                c(4, "int8", "int8", 6, 7, 3, 3, (2, 2), (1, 1), (1, 1, 1, 1), clamp=(-128, 10), name="dwconv2d_clamp")]


class Pointwise(Conv2d):
    op = "pointwise"
    kind = "pointwise"       # the im2col kernel's 1x1 form, priced as MACs (budget/conv_cost.py)
    kernels = (CKernel.of(
        f"ddnd_pointwise(const void *x, int32_t x_zp, const int8_t *weight, const int32_t *bias, {_RQ}, "
        "int32_t qmin, int32_t qmax, int32_t x_dtype, int32_t cin, int32_t hw, int32_t cout, void *y, "
        "int32_t y_dtype, int32_t core, int32_t n_cores)"), *Conv2d.kernels[1:])   # its fast form: conv2d's

    def layer_kind(self, node):
        return self.kind

    def operands(self, node, graph):    # row bands, so that the fast kernel splits rows over cores
        t = graph.tensors
        x, y = t[node.inputs[0]], t[node.outputs[0]]
        _, c, h, w = x.shape
        co = y.shape[1]
        return Geometry([Box(node.inputs[0], c, h, w * ITEMSIZE[x.dtype], "all", "same")],
                        Box(node.outputs[0], co, h, w * ITEMSIZE[y.dtype], "chunk", "same"), co, h, True, True)

    def tile_node(self, node, graph, tile):
        t = graph.tensors
        x, y = t[node.inputs[0]], t[node.outputs[0]]
        params = dict(node.params)
        _chunk_params(params, node, tile, optional=False)
        return (dict(node.attrs), params, [replace(x, shape=(1, x.shape[1], tile.nr, x.shape[3]))],
                replace(y, shape=(1, tile.nc, tile.nr, y.shape[3])))

    def per_element(self, node):      # one input and one output channel
        return np.asarray(node.params["weight"]).shape[:2] == (1, 1)

    def run(self, node, graph, env):
        x, zx, zy, (qmin, qmax), p, a = _io(node, graph, env)
        return K.pointwise(x, zx, p["weight"], p["bias"], p["multiplier"], p["shift"], zy,
                           qmin, qmax, self.rounding)

    def c_call(self, node, graph, ctx):
        if int8_fast_kernel(node, graph):
            return fast_conv_call(self, node, graph, ctx)
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        cout = node.params["weight"].shape[0]
        _, cin, h, wd = xi.shape
        qmin, qmax = qrange(graph, node)
        return self.call("ddnd_pointwise", x=In(0), x_zp=xi.zero_point, **_weights(node.params, cout),
                         y_zp=yi.zero_point, qmin=qmin, qmax=qmax, x_dtype=DTYPE_CODE[xi.dtype], cin=cin,
                         hw=h * wd, cout=cout, y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        c = lambda *a, **k: conv_case(rng, "pointwise", self.rounding, *a, **k)   # noqa: E731
        return [c("int8", "int8", 20, 3, 5, 9, 1, 1), c("int8", "int16", 12, 1, 17, 11, 1, 1),
                c("uint8", "int8", 3, 4, 4, 5, 1, 1), c("int8", "int8", 6, 4, 4, 8, 1, 1, table=True),
                c("int8", "int8", 9, 3, 5, 8, 1, 1, table=511, name="pointwise_window"),
                c("int8", "int8", 8, 3, 4, 6, 1, 1, clamp=(-5, 127), name="pointwise_clamp")]



class AvgPool(OpSpec):
    op = "avgpool"
    kind = "pool"
    coupled = True
    lowered_by = ("avgpool", "global_avgpool")

    def operands(self, node, graph):
        return window_operands(node, graph, self.coupled)

    def tile_node(self, node, graph, tile):
        return window_tile(node, graph, tile)
    kernels = tuple(CKernel.of(
        f"ddnd_avgpool{sfx}(const {xt} *x, int32_t x_zp, int32_t kh, int32_t kw, int32_t stride_h, "
        "int32_t stride_w, int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r, int32_t multiplier, "
        f"int32_t shift, int32_t y_zp, int32_t qmin, int32_t qmax, {dt}int32_t c, int32_t h, int32_t w, "
        f"{yt} *y, {ydt}int32_t core, int32_t n_cores)")
        for sfx, xt, yt, dt, ydt in (("", "void", "void", "int32_t x_dtype, ", "int32_t y_dtype, "),
                                     ("_s8_y8", "int8_t", "int8_t", "", "")))

    def run(self, node, graph, env):
        x, zx, zy, (qmin, qmax), p, a = _io(node, graph, env)
        return K.avgpool(x, zx, a["kernel_shape"], a["stride"], a["pads"], p["multiplier"][0],
                         p["shift"][0], zy, qmin, qmax, self.rounding)

    def c_call(self, node, graph, ctx):
        a, p = node.attrs, node.params
        xi, yi = graph.tensors[node.inputs[0]], graph.tensors[node.outputs[0]]
        (kh, kw), (sh, sw), pads = a["kernel_shape"], a["stride"], a["pads"]
        _, ch, h, w = xi.shape
        qmin, qmax = qrange(graph, node)
        v = dict(x=In(0), x_zp=xi.zero_point, kh=kh, kw=kw, stride_h=sh, stride_w=sw, pad_t=pads[0],
                 pad_l=pads[1], pad_b=pads[2], pad_r=pads[3], multiplier=first(p["multiplier"]),
                 shift=first(p["shift"]), y_zp=yi.zero_point, qmin=qmin, qmax=qmax, c=ch, h=h, w=w)
        if (xi.dtype, yi.dtype) == ("int8", "int8"):
            return self.call("ddnd_avgpool_s8_y8", **v)
        return self.call("ddnd_avgpool", **v, x_dtype=DTYPE_CODE[xi.dtype], y_dtype=DTYPE_CODE[yi.dtype])

    def cases(self, rng):
        out = []
        for xd, yd, (k, s, pads) in (("int8", "int8", (3, 1, (1, 1, 1, 1))), ("int8", "int8", (3, 2, (0, 0, 0, 0))),
                                     ("uint8", "int16", (2, 2, (0, 0, 0, 0))), ("int16", "int8", (3, 1, (1, 1, 1, 1)))):
            c, h, w = 3, 7, 8
            x = rand(rng, (1, c, h, w), xd)
            m, sh = quantize_multiplier_array(np.array([1.0 / (k * k) * rng.uniform(0.5, 2)]))
            ho, wo = (h + pads[0] + pads[2] - k) // s + 1, (w + pads[1] + pads[3] - k) // s + 1
            zx = int(rng.integers(-10, 10)) if xd != "uint8" else 4
            g = one_node_graph("avgpool", [tensor("x", x.shape, xd, zx)],
                               tensor("y", (1, c, ho, wo), yd, int(rng.integers(-5, 5))),
                               {"kernel_shape": (k, k), "stride": (s, s), "pads": pads, "count_include_pad": 1},
                               {"multiplier": m, "shift": sh}, self.rounding)
            out.append(Case(f"avgpool_{xd}_{yd}_k{k}s{s}", g, {"x": x}))
        return out


class MaxPool(AvgPool):
    """Max pool: the largest code of each window (padded taps ignored); its output keeps the
    input's quantization (the lowering requantizes after it where the file asks for another)."""

    op = "maxpool"
    lowered_by = ("maxpool",)
    kernels = tuple(CKernel.of(
        f"ddnd_maxpool{sfx}(const {xt} *x, int32_t kh, int32_t kw, int32_t stride_h, int32_t stride_w, "
        "int32_t pad_t, int32_t pad_l, int32_t pad_b, int32_t pad_r, "
        f"{dt}int32_t c, int32_t h, int32_t w, {xt} *y, int32_t core, int32_t n_cores)")
        for sfx, xt, dt in (("", "void", "int32_t dtype, "), ("_s8", "int8_t", "")))

    def run(self, node, graph, env):
        a = node.attrs
        return K.maxpool(env[node.inputs[0]], a["kernel_shape"], a["stride"], a["pads"])

    def c_call(self, node, graph, ctx):
        a = node.attrs
        xi = graph.tensors[node.inputs[0]]
        (kh, kw), (sh, sw), pads = a["kernel_shape"], a["stride"], a["pads"]
        _, ch, h, w = xi.shape
        v = dict(x=In(0), kh=kh, kw=kw, stride_h=sh, stride_w=sw, pad_t=pads[0], pad_l=pads[1],
                 pad_b=pads[2], pad_r=pads[3], c=ch, h=h, w=w)
        if xi.dtype == "int8":
            return self.call("ddnd_maxpool_s8", **v)
        return self.call("ddnd_maxpool", **v, dtype=DTYPE_CODE[xi.dtype])

    def cases(self, rng):
        out = []
        for xd, (kh, kw), (sh, sw), pads, (h, w) in (
                ("int8", (2, 2), (2, 2), (0, 0, 0, 0), (8, 10)), ("int8", (3, 3), (2, 2), (1, 1, 1, 1), (7, 9)),
                ("int8", (3, 2), (1, 2), (1, 0, 2, 1), (6, 7)), ("int8", (2, 2), (2, 2), (1, 1, 0, 1), (7, 13)),
                ("uint8", (2, 2), (2, 2), (0, 0, 1, 1), (5, 5)),
                ("int16", (3, 3), (1, 1), (1, 1, 1, 1), (5, 6))):
            c = 3
            x = rand(rng, (1, c, h, w), xd)
            ho, wo = (h + pads[0] + pads[2] - kh) // sh + 1, (w + pads[1] + pads[3] - kw) // sw + 1
            zp = int(rng.integers(-5, 5)) if xd != "uint8" else 3
            g = one_node_graph("maxpool", [tensor("x", x.shape, xd, zp)], tensor("y", (1, c, ho, wo), xd, zp),
                               {"kernel_shape": (kh, kw), "stride": (sh, sw), "pads": pads}, {}, self.rounding)
            out.append(Case(f"maxpool_{xd}_k{kh}{kw}s{sh}{sw}_p{''.join(map(str, pads))}", g, {"x": x}))
        return out


def _io(node, graph, env):
    """(x, x_zp, y_zp, (qmin, qmax), params, attrs) of a one-input node."""
    t = graph.tensors
    return (env[node.inputs[0]], t[node.inputs[0]].zero_point, t[node.outputs[0]].zero_point,
            qrange(graph, node), node.params, node.attrs)


# ---- what the lowering supports of the ONNX ops it lowers to these (ir/lowerable.py applies it) ----

def _avgpool(v) -> str | None:
    if len(v.attr("kernel_shape", ())) != 2:
        return "only 2-D average pooling is supported"
    if v.attr("auto_pad", "NOTSET") != "NOTSET" or v.attr("ceil_mode", 0):
        return "auto_pad and ceil_mode=1 are not supported"
    if any(v.attr("pads", ())) and not v.attr("count_include_pad", 0):
        return "a padded pool must count the padding (count_include_pad=1)"
    return None


def _conv(v) -> str | None:
    if v.attr("auto_pad", "NOTSET") != "NOTSET":
        return "auto_pad is not supported; export with explicit pads"
    return None


AvgPool.onnx_rules = {
    "AveragePool": (_avgpool, "AveragePool runs 2-D, ceil_mode=0, counting the padding"),
}
Conv2d.onnx_rules = {
    "Conv": (_conv, "Conv runs with explicit pads"),
}


def _maxpool(v) -> str | None:
    k, pads = v.attr("kernel_shape", ()), v.attr("pads", ())
    if len(k) != 2:
        return f"kernel_shape {tuple(k)} is not a 2-D pool"
    if pads and any(int(p) >= int(k[i % 2]) for i, p in enumerate(pads)):
        return f"pads {tuple(pads)} reach a whole kernel {tuple(k)} (a window with no input)"
    if len(v.out_shapes) > 1:
        return "the Indices output is not supported"
    return None


MaxPool.onnx_rules = {
    "MaxPool": (_maxpool, "MaxPool runs 2-D, any kernel, stride and padding, ceil_mode=0, no dilation"),
}


SPECS = (Conv2d(), DwConv2d(), Pointwise(), AvgPool(), MaxPool())
