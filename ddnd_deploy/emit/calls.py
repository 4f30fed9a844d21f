"""One C kernel call per IntGraph node, with the argument order of the oracle's dispatch.

``node_call(node, graph, ptr, consts)`` returns the C statement for ``node``: a kernel call
that ends in ``core, n_cores`` and computes only that core's share of the output (every
kernel, fast or generic, splits its work; ddnd_kernels.h). ``ptr(name)`` spells a
tensor's arena pointer, ``consts.add(node, key, array, dtype, note)`` declares a constant
array in the weights header and returns its C name, ``consts.need_scratch(nbytes)`` asks for
a per-core scratch buffer ``ddnd_scratch[core]`` of at least nbytes.

Fast paths (``fast_call``, templates/kernels/ddnd_kernels_fast.h) are chosen here, at code
generation time, for int8 inputs and int8/int16 outputs of conv2d (groups 1), pointwise,
dwconv2d, matmul and matmul_act; they get their weights re-laid out (rows zero-padded to a
multiple of KALIGN, matmul weights transposed) and the input zero point folded into the bias
(``bias - x_zp * sum(w)``, exact in int64, used only when it fits int32). Everything else
takes the kernels of ddnd_kernels.c, through the entry point of its type signature where it
has one (``TYPED``: int8 element-wise, row-wise and movement ops) and the generic entry point,
which takes the element types as arguments, for the rest. A concat input whose requantization
maps every value of its type to itself (checked on the oracle's own concat) is copied.

The graph's rounding (``graph.rounding``) picks the kernel of the ops that have a gap8 form
(add, upsample2x, layernorm, softmax, l2norm: ``ddnd_<op>_gap8``); every other requantization
follows the network's DDND_ROUNDING_ORT macro (ddnd_rounding.h, written by ``emit``).
"""

from __future__ import annotations

import math

import numpy as np

from ddnd_deploy.emit.carray import DTYPE_CODES, c_int
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.quant.fold_tables import FUSABLE, int8_fast_kernel
from ddnd_deploy.intops.intgraph import DTYPES, dtype_range


def _prod(shape) -> int:
    return int(math.prod(int(d) for d in shape))


def _per(arr, n: int) -> np.ndarray:
    """A per-channel int32 parameter of length n (a single value is repeated)."""
    a = np.asarray(arr).reshape(-1)
    return np.broadcast_to(a, (n,)).astype(np.int32) if a.size in (1, n) else a.astype(np.int32)


def _pad4(shape) -> list[int]:
    shape = [int(d) for d in shape]
    while len(shape) > 4 and shape[0] == 1:
        shape = shape[1:]
    if len(shape) > 4:
        raise DDNDError(f"tensor of rank {len(shape)} is beyond the C kernels' rank 4")
    return [1] * (4 - len(shape)) + shape


def _broadcast_strides(b_shape, y_shape) -> list[int]:
    """Element strides of b over y's 4-D index space (0 on broadcast axes)."""
    b4, y4 = _pad4(b_shape), _pad4(y_shape)
    strides, step = [0] * 4, 1
    for k in range(3, -1, -1):
        if b4[k] == y4[k]:
            strides[k] = step
        elif b4[k] != 1:
            raise DDNDError(f"shape {tuple(b_shape)} does not broadcast to {tuple(y_shape)}")
        step *= b4[k]
    return strides



KALIGN = 16            # DDND_KALIGN of ddnd_dot.h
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


def fast_call(node, graph, ptr, consts) -> str | None:
    """The fast kernel call of node (it takes core, n_cores), or None where none applies."""
    t, a, p, op = graph.tensors, node.attrs, node.params, node.op
    xi, yi = t[node.inputs[0]], t[node.outputs[0]]
    if op in FUSABLE and not (op == "matmul" and "weight" not in p):
        if not int8_fast_kernel(node, graph):
            return None
        # a fused output table: the kernel requantizes to the layer's own (mid) quantization
        zy, ydt = a.get("mid_zero_point", yi.zero_point), a.get("mid_dtype", yi.dtype)
        lut = (consts.add(node, "out_lut", np.asarray(p["out_lut"]).reshape(1, -1), "int8",
                          "fused output table, indexed by v + 128") if "out_lut" in p else "NULL")
    elif xi.dtype != "int8" or yi.dtype not in FAST_OUT:
        return None
    else:
        zy, ydt, lut = yi.zero_point, yi.dtype, "NULL"
    x, y, zx, suffix = ptr(node.inputs[0]), ptr(node.outputs[0]), xi.zero_point, FAST_OUT[ydt]
    qmin, qmax = dtype_range(ydt)
    tail = "core, n_cores"

    def requant(n):
        return f"{consts.add(node, 'multiplier', _per(p['multiplier'], n), 'int32')}, {consts.add(node, 'shift', _per(p['shift'], n), 'int32')}"

    if op in ("conv2d", "pointwise", "dwconv2d"):
        w = np.asarray(p["weight"])
        cout, cin_g, kh, kw = w.shape
        _, cin, h, wd = xi.shape
        if op == "pointwise":
            (sh, sw), (dh, dw), pads = (1, 1), (1, 1), (0, 0, 0, 0)
        else:
            (sh, sw), (dh, dw), pads = a["stride"], a["dilation"], a["pads"]
        geo = f"{sh}, {sw}, {dh}, {dw}, {pads[0]}, {pads[1]}, {pads[2]}, {pads[3]}"
        bias = _per(p["bias"], cout)
        if op == "dwconv2d":
            rows = w.reshape(cout, kh * kw)
            folded = fold_bias(bias, rows, zx)
            wn = consts.add(node, "weight", rows, "int8", "(c, kh*kw)")
            bn = consts.add(node, "bias_fold", folded, "int32", "bias - x_zp * sum(w)")
            return (f"ddnd_dwconv2d_s8_{suffix}({x}, {zx}, {wn}, {bn}, {requant(cout)}, {zy}, {geo}, "
                    f"{qmin}, {qmax}, {lut}, {cin}, {h}, {wd}, {kh}, {kw}, {y}, {tail});")
        rows, k_pad = padded_rows(w.reshape(cout, cin_g * kh * kw))
        folded = fold_bias(bias, rows, zx)
        # groups of 4 interleaved, so channel chunks are multiples of 4, unless the layer's
        # tiles asked for plain rows (an L1 too small for aligned chunks)
        grouped = not getattr(consts, "plain_rows", False)
        if grouped:
            getattr(consts, "align_channels", lambda n: None)(CHANNEL_ALIGN)
        wn = consts.add(node, "weight", interleave4(rows) if grouped else rows, "int8",
                        f"(cout, cin*kh*kw) rows zero-padded to {k_pad}"
                        + (", interleaved by 4" if grouped else ""))
        bn = consts.add(node, "bias_fold", folded, "int32", "bias - x_zp * sum(w)")
        consts.need_scratch(2 * k_pad)
        return (f"ddnd_conv2d_s8_{suffix}({x}, {zx}, {wn}, {bn}, {requant(cout)}, {zy}, {geo}, "
                f"{qmin}, {qmax}, {lut}, {cin}, {h}, {wd}, {cout}, {kh}, {kw}, {k_pad}, {int(grouped)}, "
                f"{int(a.get('pad_mode') == 'reflect')}, ddnd_scratch[core], "
                f"{y}, {tail});")
    if op == "matmul" and "weight" in p:
        w = np.asarray(p["weight"])
        k, n = w.shape
        rows, k_pad = padded_rows(w.T)
        folded = fold_bias(_per(p["bias"], n), rows, zx)
        wn = consts.add(node, "weight", interleave4(rows), "int8",
                        f"transposed (n, k) rows zero-padded to {k_pad}, interleaved by 4")
        bn = consts.add(node, "bias_fold", folded, "int32", "bias - a_zp * sum(w)")
        consts.need_scratch(2 * k_pad)
        return (f"ddnd_matmul_s8_{suffix}({x}, {wn}, {bn}, {requant(n)}, {zy}, {qmin}, {qmax}, {lut}, "
                f"{_prod(xi.shape[:-1])}, {k}, {n}, {k_pad}, ddnd_scratch[core], {y}, {tail});")
    if op == "matmul":
        bi = t[node.inputs[1]]
        kk = int(xi.shape[-1])
        if (bi.dtype != "int8" or yi.dtype != "int8" or kk > MAX_K_ACT
                or _prod(xi.shape[:-2]) != _prod(bi.shape[:-2])):
            return None
        m0 = (f"{c_int(np.asarray(p['multiplier']).reshape(-1)[0])}, "
              f"{c_int(np.asarray(p['shift']).reshape(-1)[0])}")
        return (f"ddnd_matmul_act_s8_y8({x}, {zx}, {ptr(node.inputs[1])}, {bi.zero_point}, {m0}, {zy}, "
                f"{qmin}, {qmax}, {_prod(xi.shape[:-2])}, {xi.shape[-2]}, {kk}, {bi.shape[-1]}, {y}, {tail});")
    return None


def node_call(node, graph, ptr, consts) -> str:
    """The C call of one node (fast where one applies, else typed or generic)."""
    stmt = fast_call(node, graph, ptr, consts)
    return stmt if stmt is not None else generic_call(node, graph, ptr, consts)


# The typed entry points of ddnd_kernels.c: (op, input types, output type) -> name suffix.
# They take the generic kernel's arguments less the element types (_T below).
TYPED = {
    ("lut", ("int8",), "int8"): "s8_y8",
    ("lut_steps", ("int16",), "int8"): "s16_y8",
    ("add", ("int8", "int8"), "int8"): "s8_y8",
    ("mul", ("int8", "int8"), "int8"): "s8_y8",
    ("avgpool", ("int8",), "int8"): "s8_y8",
    ("layernorm", ("int8",), "int8"): "s8_y8",
    ("softmax", ("int8",), "int8"): "s8_y8",
    ("l2norm", ("int8",), "int8"): "s8_y8",
}
BYTE_TYPES = ("int8", "uint8")


class _T(str):
    """An element-type argument of a generic kernel (a typed entry point has none)."""


def typed_suffix(op: str, in_types: tuple, out_type: str) -> str | None:
    """The suffix of the typed entry point for these types, or None (the generic one)."""
    if op == "concat":
        return "s8_y8" if out_type == "int8" and all(d == "int8" for d in in_types) else None
    if op in ("pad_reflect", "transpose"):
        return "b8" if out_type in BYTE_TYPES else None
    return TYPED.get((op, tuple(in_types), out_type))


def _kernel(base: str, suffix: str | None, *args) -> str:
    """``base[_suffix](args..., core, n_cores);``, the type arguments dropped when typed."""
    if suffix:
        args = tuple(a for a in args if not isinstance(a, _T))
    name = f"{base}_{suffix}" if suffix else base
    return f"{name}({', '.join(str(a) for a in args)}, core, n_cores);"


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


def generic_call(node, graph, ptr, consts) -> str:
    """The ddnd_kernels.c call of one node: its typed entry point, else the generic one."""
    t, a, p, op = graph.tensors, node.attrs, node.params, node.op
    if "out_lut" in p or a.get("pad_mode") == "reflect":
        raise DDNDError(f"emit: node {node.name!r} ({op}) has a fused table or reflection pad but no fast kernel")
    gap8 = graph.rounding == "gap8"
    xi, yi = t[node.inputs[0]], t[node.outputs[0]]
    x, y = ptr(node.inputs[0]), ptr(node.outputs[0])
    xd, yd = _T(DTYPE_CODES[xi.dtype]), _T(DTYPE_CODES[yi.dtype])
    zx, zy = xi.zero_point, yi.zero_point
    qmin, qmax = dtype_range(yi.dtype)
    sat = f"{qmin}, {qmax}"
    typed = typed_suffix(op, tuple(t[n].dtype for n in node.inputs), yi.dtype)

    def c(key, arr=None, dtype="int32"):
        return consts.add(node, key, p[key] if arr is None else arr, dtype)

    def m0():
        return f"{c_int(np.asarray(p['multiplier']).reshape(-1)[0])}, {c_int(np.asarray(p['shift']).reshape(-1)[0])}"

    def k(base, *args):
        return _kernel(base, typed, *args)

    if op in ("conv2d", "dwconv2d", "pointwise"):
        w = p["weight"]
        cout, _, kh, kw = w.shape
        _, cin, h, wd = xi.shape
        wts = f"{c('weight', w, 'int8')}, {c('bias')}, {c('multiplier', _per(p['multiplier'], cout))}, " \
              f"{c('shift', _per(p['shift'], cout))}"
        if op == "pointwise":
            return k("ddnd_pointwise", x, zx, wts, zy, sat, xd, cin, h * wd, cout, y, yd)
        (sh, sw), (dh, dw), pads = a["stride"], a["dilation"], a["pads"]
        geo = f"{sh}, {sw}, {dh}, {dw}, {pads[0]}, {pads[1]}, {pads[2]}, {pads[3]}"
        if op == "dwconv2d":
            return k("ddnd_dwconv2d", x, zx, wts, zy, geo, sat, xd, cin, h, wd, kh, kw, y, yd)
        return k("ddnd_conv2d", x, zx, wts, zy, geo, a["groups"], sat, xd, cin, h, wd, cout, kh, kw,
                 y, yd)
    if op == "matmul" and "weight" in p:
        kk, n = p["weight"].shape
        rows = _prod(xi.shape[:-1])
        return k("ddnd_matmul", x, zx, c("weight", p["weight"], "int8"), c("bias", _per(p["bias"], n)),
                 c("multiplier", _per(p["multiplier"], n)), c("shift", _per(p["shift"], n)), zy, sat,
                 xd, rows, kk, n, y, yd)
    if op == "matmul":
        bi = t[node.inputs[1]]
        mm, kk, nn = xi.shape[-2], xi.shape[-1], bi.shape[-1]
        if _prod(xi.shape[:-2]) != _prod(bi.shape[:-2]):
            raise DDNDError(f"node {node.name}: batched matmul with broadcast batch is not supported in C")
        return k("ddnd_matmul_act", x, zx, ptr(node.inputs[1]), bi.zero_point, m0(), zy, sat, xd,
                 _T(DTYPE_CODES[bi.dtype]), _prod(xi.shape[:-2]), mm, kk, nn, y, yd)
    if op in ("add", "mul"):
        if tuple(xi.shape) != tuple(yi.shape):
            raise DDNDError(f"node {node.name}: the first operand of {op} must have the output shape")
        if "const" in p:
            const = np.asarray(p["const"])
            b, bzp, bdt, bshape = c("const", const, const.dtype.name), a["const_zp"], const.dtype.name, const.shape
        else:
            bi = t[node.inputs[1]]
            b, bzp, bdt, bshape = ptr(node.inputs[1]), bi.zero_point, bi.dtype, bi.shape
        typed = typed_suffix(op, (xi.dtype, bdt), yi.dtype)
        dims = c("dims", np.array(_pad4(yi.shape)))
        strides = c("b_strides", np.array(_broadcast_strides(bshape, yi.shape)))
        mult = np.asarray(p["multiplier"]).reshape(-1)
        shs = [int(v) for v in np.asarray(p["shift"]).reshape(-1)]
        bd = _T(DTYPE_CODES[bdt])
        if op == "add" and gap8 and "table" in p:
            return _kernel("ddnd_add_table_gap8", None, x, b, c_int(mult[0]), c("table"), a["b_min"],
                           shs[0], sat, xd, bd, dims, strides, y, yd)
        if op == "add" and gap8:
            return _kernel("ddnd_add_gap8", None, x, zx, b, bzp, c_int(mult[0]), c_int(mult[1]),
                           shs[0], zy, sat, xd, bd, dims, strides, y, yd)
        if op == "add":
            fixed = int(np.asarray(p["fixed"]).reshape(-1)[0])
            return _kernel("ddnd_add", typed, x, b, c_int(mult[0]), c_int(mult[1]), shs[0], shs[1],
                           c_int(fixed), shs[2], sat, int(a.get("b_scalar", 0)), xd, bd, dims, strides,
                           y, yd)
        return _kernel("ddnd_mul", typed, x, zx, b, bzp, c_int(mult[0]), shs[0], zy, sat, xd, bd,
                       dims, strides, y, yd)
    if op == "lut_steps":
        th = np.asarray(p["thresholds"]).astype(np.int16)
        return k("ddnd_lut_steps", x, c("thresholds", th, "int16"), len(th), a["y0"], xd,
                 _prod(xi.shape), y, yd)
    if op == "lut":
        table = np.asarray(p["lut"]).astype(np.int64).astype(yi.dtype)   # the oracle's astype
        return k("ddnd_lut", x, c("lut", table, yi.dtype), a["in_min"], xd, _prod(xi.shape), y, yd)
    if op == "requant":
        return k("ddnd_requant", x, zx, m0(), zy, sat, xd, _prod(xi.shape), y, yd)
    if op == "concat":
        axis = a["axis"] % len(yi.shape)
        ins = [t[n] for n in node.inputs]
        mult, shift = _per(p["multiplier"], len(ins)), _per(p["shift"], len(ins))
        xs = consts.add_pointers(node, [ptr(n) for n in node.inputs])
        x_dtypes = _T(c("x_dtypes", np.array([list(DTYPE_CODES).index(i.dtype) for i in ins]))
                      if typed is None else "")
        return k("ddnd_concat", xs, c("x_zps", np.array([i.zero_point for i in ins])),
                 c("multiplier", mult), c("shift", shift),
                 c("copy", np.array(concat_copies(ins, mult, shift, yi))), zy, sat, len(ins),
                 x_dtypes, _prod(yi.shape[:axis]),
                 c("inner", np.array([_prod(i.shape[axis:]) for i in ins])), y, yd)
    if op == "upsample2x" and gap8:
        geo = (zy, sat, xd, _prod(xi.shape[:-2]), xi.shape[-2], xi.shape[-1], y, yd)
        if "in_table" in p:
            return _kernel("ddnd_upsample2x_table_gap8", None, x,
                           c("in_table", np.asarray(p["in_table"]), "int32"), a["in_min"], m0(), *geo)
        return _kernel("ddnd_upsample2x_gap8", None, x, zx, m0(), *geo)
    if op == "upsample2x" and "in_table" in p:
        ups = ", ".join(c_int(np.asarray(p[k]).reshape(-1)[0]) for k in ("out_mant", "exp"))
        return (f"ddnd_upsample2x_table({x}, {c('in_table', np.asarray(p['in_table']), 'int64')}, "
                f"{a['in_min']}, {ups}, {zy}, {sat}, {xd}, {_prod(xi.shape[:-2])}, "
                f"{xi.shape[-2]}, {xi.shape[-1]}, {y}, {yd});")
    if op == "upsample2x":
        # one core (the tiled program calls ddnd_upsample2x_rows, split by rows: tiled.py)
        ups = ", ".join(c_int(np.asarray(p[k]).reshape(-1)[0]) for k in ("in_mant", "out_mant", "exp"))
        return (f"ddnd_upsample2x({x}, {zx}, {ups}, {zy}, {sat}, {xd}, {_prod(xi.shape[:-2])}, "
                f"{xi.shape[-2]}, {xi.shape[-1]}, {y}, {yd});")
    if op == "pad_reflect":
        pt, pl, pb, pr = a["pads"]
        return k("ddnd_pad_reflect", x, pt, pl, pb, pr, xd, _prod(xi.shape[:-2]), xi.shape[-2],
                 xi.shape[-1], y)
    if op == "avgpool":
        (kh, kw), (sh, sw), pads = a["kernel_shape"], a["stride"], a["pads"]
        _, ch, h, w = xi.shape
        return k("ddnd_avgpool", x, zx, kh, kw, sh, sw, pads[0], pads[1], pads[2], pads[3], m0(), zy,
                 sat, xd, ch, h, w, y, yd)
    if op in ("layernorm", "softmax", "l2norm"):
        cdim = int(xi.shape[-1])
        rows = _prod(xi.shape) // cdim
        if op == "layernorm" and gap8:
            return _kernel("ddnd_layernorm_gap8", None, x, zx, c("gamma", _per(p["gamma"], cdim)),
                           c("beta", _per(p["beta"], cdim)), c_int(a["eps_q"]), a["q"],
                           c_int(np.asarray(p["shift"]).reshape(-1)[0]), zy, sat, xd, rows, cdim, y, yd)
        if op == "layernorm":
            return k("ddnd_layernorm", x, zx, c("gamma", _per(p["gamma"], cdim)),
                     c("beta", _per(p["beta"], cdim)), c_int(a["eps_q"]),
                     c_int(np.asarray(p["shift"]).reshape(-1)[0]), zy, sat, xd, rows, cdim, y, yd)
        if op == "softmax":
            if gap8:
                return _kernel("ddnd_softmax_gap8", None, x,
                               c("exp_lut", np.asarray(p["exp_lut"]).astype(np.int32)), m0(), zy, sat, xd,
                               rows, cdim, y, yd)
            return k("ddnd_softmax", x, c("exp_lut", np.asarray(p["exp_lut"]).astype(np.int32)), m0(),
                     zy, sat, xd, rows, cdim, y, yd)
        if gap8:
            return _kernel("ddnd_l2norm_gap8", None, x, zx, c_int(a["eps_q"]), m0(), zy, sat, xd, rows,
                           cdim, y, yd)
        return k("ddnd_l2norm", x, zx, c_int(a["eps_q"]), m0(), zy, sat, xd, rows, cdim, y, yd)
    if op == "transpose":
        shape = list(xi.shape)
        perm = list(a["perm"])
        while len(shape) > 4 and shape[0] == 1 and perm[0] == 0:
            shape, perm = shape[1:], [q - 1 for q in perm[1:]]
        return k("ddnd_transpose", x, c("perm", np.array(perm + [0] * (4 - len(perm)))), xd,
                 len(shape), c("dims", np.array(shape + [1] * (4 - len(shape)))), y)
    if op == "reshape":
        return k("ddnd_reshape", x, xd, _prod(xi.shape), y)
    if op == "gather":
        axis = a["axis"] % len(xi.shape)
        idx = np.array(a["indices"]).reshape(-1)
        return k("ddnd_gather", x, c("indices", idx), idx.size, xd, _prod(xi.shape[:axis]),
                 xi.shape[axis], _prod(xi.shape[axis + 1:]), y)
    raise DDNDError(f"emit: node {node.name!r} has op {op!r}, which has no C kernel")
