"""One C kernel call per IntGraph node, with the argument order of the oracle's dispatch.

``node_call(node, graph, ptr, consts)`` returns ``(statement, parallel)``: the C statement for
``node`` and whether it is a fast kernel that takes ``core, n_cores`` (and computes only that
core's slice) rather than a generic one that core 0 runs alone. ``ptr(name)`` spells a
tensor's arena pointer, ``consts.add(node, key, array, dtype, note)`` declares a constant
array in the weights header and returns its C name, ``consts.need_scratch(nbytes)`` asks for
a per-core scratch buffer ``ddnd_scratch[core]`` of at least nbytes.

Fast paths (``fast_call``, templates/kernels/ddnd_kernels_fast.h) are chosen here, at code
generation time, for int8 inputs and int8/int16 outputs of conv2d (groups 1), pointwise,
dwconv2d, matmul and matmul_act; they get their weights re-laid out (rows zero-padded to a
multiple of KALIGN, matmul weights transposed) and the input zero point folded into the bias
(``bias - x_zp * sum(w)``, exact in int64, used only when it fits int32). Everything else
takes the generic kernels of ddnd_kernels.c.

The graph's rounding (``graph.rounding``) picks the kernel of the ops that have a gap8 form
(add, upsample2x, layernorm, softmax, l2norm: ``ddnd_<op>_gap8``); every other requantization
follows the network's DDND_ROUNDING_ORT macro (ddnd_rounding.h, written by ``emit``).
"""

from __future__ import annotations

import math

import numpy as np

from ddnd_deploy.emit.carray import DTYPE_CODES, c_int
from ddnd_deploy.errors import DDNDError
from ddnd_deploy.quant.intgraph import dtype_range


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
MAX_K_PAD = 1 << 16    # int32 dot products: k_pad * 2^14 < 2^31 (ddnd_dot.h)
MAX_K_ACT = 1 << 15    # matmul_act: k * 255^2 < 2^31
FAST_OUT = {"int8": "y8", "int16": "y16"}


def padded_rows(rows: np.ndarray) -> tuple[np.ndarray, int]:
    """(n, k) int8 rows zero-padded to k_pad, a multiple of KALIGN, and k_pad."""
    n, k = rows.shape
    k_pad = -(-k // KALIGN) * KALIGN
    out = np.zeros((n, k_pad), dtype=np.int8)
    out[:, :k] = rows
    return out, k_pad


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
    if xi.dtype != "int8" or yi.dtype not in FAST_OUT:
        return None
    x, y, zx, zy, suffix = ptr(node.inputs[0]), ptr(node.outputs[0]), xi.zero_point, yi.zero_point, FAST_OUT[yi.dtype]
    qmin, qmax = dtype_range(yi.dtype)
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
            if cin_g != 1 or cout != cin:
                return None
            rows = w.reshape(cout, kh * kw)
            folded = fold_bias(bias, rows, zx)
            if folded is None:
                return None
            wn = consts.add(node, "weight", rows, "int8", "(c, kh*kw)")
            bn = consts.add(node, "bias_fold", folded, "int32", "bias - x_zp * sum(w)")
            return (f"ddnd_dwconv2d_s8_{suffix}({x}, {zx}, {wn}, {bn}, {requant(cout)}, {zy}, {geo}, "
                    f"{qmin}, {qmax}, {cin}, {h}, {wd}, {kh}, {kw}, {y}, {tail});")
        if op == "conv2d" and a.get("groups", 1) != 1:
            return None
        rows, k_pad = padded_rows(w.reshape(cout, cin_g * kh * kw))
        folded = fold_bias(bias, rows, zx)
        if folded is None or k_pad > MAX_K_PAD:
            return None
        wn = consts.add(node, "weight", rows, "int8", f"(cout, cin*kh*kw) rows zero-padded to {k_pad}")
        bn = consts.add(node, "bias_fold", folded, "int32", "bias - x_zp * sum(w)")
        consts.need_scratch(2 * k_pad)
        return (f"ddnd_conv2d_s8_{suffix}({x}, {zx}, {wn}, {bn}, {requant(cout)}, {zy}, {geo}, "
                f"{qmin}, {qmax}, {cin}, {h}, {wd}, {cout}, {kh}, {kw}, {k_pad}, ddnd_scratch[core], "
                f"{y}, {tail});")
    if op == "matmul" and "weight" in p:
        w = np.asarray(p["weight"])
        k, n = w.shape
        rows, k_pad = padded_rows(w.T)
        folded = fold_bias(_per(p["bias"], n), rows, zx)
        if folded is None or k_pad > MAX_K_PAD:
            return None
        wn = consts.add(node, "weight", rows, "int8", f"transposed (n, k) rows zero-padded to {k_pad}")
        bn = consts.add(node, "bias_fold", folded, "int32", "bias - a_zp * sum(w)")
        consts.need_scratch(2 * k_pad)
        return (f"ddnd_matmul_s8_{suffix}({x}, {wn}, {bn}, {requant(n)}, {zy}, {qmin}, {qmax}, "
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


def node_call(node, graph, ptr, consts) -> tuple[str, bool]:
    """(C call of one node, whether it is a parallel fast kernel)."""
    stmt = fast_call(node, graph, ptr, consts)
    if stmt is not None:
        return stmt, True
    return generic_call(node, graph, ptr, consts), False


def generic_call(node, graph, ptr, consts) -> str:
    """The generic (single-core, any element type) kernel call of one node."""
    t, a, p, op = graph.tensors, node.attrs, node.params, node.op
    gap8 = graph.rounding == "gap8"
    xi, yi = t[node.inputs[0]], t[node.outputs[0]]
    x, y = ptr(node.inputs[0]), ptr(node.outputs[0])
    xd, yd = DTYPE_CODES[xi.dtype], DTYPE_CODES[yi.dtype]
    zx, zy = xi.zero_point, yi.zero_point
    qmin, qmax = dtype_range(yi.dtype)
    sat = f"{qmin}, {qmax}"

    def c(key, arr=None, dtype="int32"):
        return consts.add(node, key, p[key] if arr is None else arr, dtype)

    def m0():
        return f"{c_int(np.asarray(p['multiplier']).reshape(-1)[0])}, {c_int(np.asarray(p['shift']).reshape(-1)[0])}"

    if op in ("conv2d", "dwconv2d", "pointwise"):
        w = p["weight"]
        cout, _, kh, kw = w.shape
        _, cin, h, wd = xi.shape
        wts = f"{c('weight', w, 'int8')}, {c('bias')}, {c('multiplier', _per(p['multiplier'], cout))}, " \
              f"{c('shift', _per(p['shift'], cout))}"
        if op == "pointwise":
            return (f"ddnd_pointwise({x}, {zx}, {wts}, {zy}, {sat}, {xd}, {cin}, {h * wd}, {cout}, "
                    f"{y}, {yd});")
        (sh, sw), (dh, dw), pads = a["stride"], a["dilation"], a["pads"]
        geo = f"{sh}, {sw}, {dh}, {dw}, {pads[0]}, {pads[1]}, {pads[2]}, {pads[3]}"
        if op == "dwconv2d":
            return (f"ddnd_dwconv2d({x}, {zx}, {wts}, {zy}, {geo}, {sat}, {xd}, {cin}, {h}, {wd}, "
                    f"{kh}, {kw}, {y}, {yd});")
        return (f"ddnd_conv2d({x}, {zx}, {wts}, {zy}, {geo}, {a['groups']}, {sat}, {xd}, {cin}, {h}, "
                f"{wd}, {cout}, {kh}, {kw}, {y}, {yd});")
    if op == "matmul" and "weight" in p:
        k, n = p["weight"].shape
        rows = _prod(xi.shape[:-1])
        return (f"ddnd_matmul({x}, {zx}, {c('weight', p['weight'], 'int8')}, {c('bias', _per(p['bias'], n))}, "
                f"{c('multiplier', _per(p['multiplier'], n))}, {c('shift', _per(p['shift'], n))}, {zy}, "
                f"{sat}, {xd}, {rows}, {k}, {n}, {y}, {yd});")
    if op == "matmul":
        bi = t[node.inputs[1]]
        mm, kk, nn = xi.shape[-2], xi.shape[-1], bi.shape[-1]
        if _prod(xi.shape[:-2]) != _prod(bi.shape[:-2]):
            raise DDNDError(f"node {node.name}: batched matmul with broadcast batch is not supported in C")
        return (f"ddnd_matmul_act({x}, {zx}, {ptr(node.inputs[1])}, {bi.zero_point}, {m0()}, {zy}, "
                f"{sat}, {xd}, {DTYPE_CODES[bi.dtype]}, {_prod(xi.shape[:-2])}, {mm}, {kk}, {nn}, {y}, {yd});")
    if op in ("add", "mul"):
        if tuple(xi.shape) != tuple(yi.shape):
            raise DDNDError(f"node {node.name}: the first operand of {op} must have the output shape")
        if "const" in p:
            const = np.asarray(p["const"])
            b, bzp, bdt, bshape = c("const", const, const.dtype.name), a["const_zp"], const.dtype.name, const.shape
        else:
            bi = t[node.inputs[1]]
            b, bzp, bdt, bshape = ptr(node.inputs[1]), bi.zero_point, bi.dtype, bi.shape
        dims = c("dims", np.array(_pad4(yi.shape)))
        strides = c("b_strides", np.array(_broadcast_strides(bshape, yi.shape)))
        mult = np.asarray(p["multiplier"]).reshape(-1)
        shs = [int(v) for v in np.asarray(p["shift"]).reshape(-1)]
        sh = shs[0]
        if op == "add" and gap8 and "table" in p:
            return (f"ddnd_add_table_gap8({x}, {b}, {c_int(mult[0])}, {c('table')}, {a['b_min']}, "
                    f"{sh}, {sat}, {xd}, {DTYPE_CODES[bdt]}, {dims}, {strides}, {y}, {yd});")
        if op == "add" and gap8:
            return (f"ddnd_add_gap8({x}, {zx}, {b}, {bzp}, {c_int(mult[0])}, {c_int(mult[1])}, {sh}, "
                    f"{zy}, {sat}, {xd}, {DTYPE_CODES[bdt]}, {dims}, {strides}, {y}, {yd});")
        if op == "add":
            fixed = int(np.asarray(p["fixed"]).reshape(-1)[0])
            return (f"ddnd_add({x}, {b}, {c_int(mult[0])}, {c_int(mult[1])}, "
                    f"{shs[0]}, {shs[1]}, {c_int(fixed)}, {shs[2]}, {sat}, {int(a.get('b_scalar', 0))}, "
                    f"{xd}, {DTYPE_CODES[bdt]}, {dims}, {strides}, {y}, {yd});")
        return (f"ddnd_mul({x}, {zx}, {b}, {bzp}, {c_int(mult[0])}, {sh}, {zy}, {sat}, {xd}, "
                f"{DTYPE_CODES[bdt]}, {dims}, {strides}, {y}, {yd});")
    if op == "lut_steps":
        th = np.asarray(p["thresholds"]).astype(np.int16)
        return (f"ddnd_lut_steps({x}, {c('thresholds', th, 'int16')}, {len(th)}, {a['y0']}, {xd}, "
                f"{_prod(xi.shape)}, {y}, {yd});")
    if op == "lut":
        table = np.asarray(p["lut"]).astype(np.int64).astype(yi.dtype)   # the oracle's astype
        return (f"ddnd_lut({x}, {c('lut', table, yi.dtype)}, {a['in_min']}, {xd}, {_prod(xi.shape)}, "
                f"{y}, {yd});")
    if op == "requant":
        return f"ddnd_requant({x}, {zx}, {m0()}, {zy}, {sat}, {xd}, {_prod(xi.shape)}, {y}, {yd});"
    if op == "concat":
        axis = a["axis"] % len(yi.shape)
        ins = [t[n] for n in node.inputs]
        xs = consts.add_pointers(node, [ptr(n) for n in node.inputs])
        return (f"ddnd_concat({xs}, {c('x_zps', np.array([i.zero_point for i in ins]))}, "
                f"{c('multiplier', _per(p['multiplier'], len(ins)))}, {c('shift', _per(p['shift'], len(ins)))}, "
                f"{zy}, {sat}, {len(ins)}, {c('x_dtypes', np.array([list(DTYPE_CODES).index(i.dtype) for i in ins]))}, "
                f"{_prod(yi.shape[:axis])}, {c('inner', np.array([_prod(i.shape[axis:]) for i in ins]))}, {y}, {yd});")
    if op == "upsample2x" and gap8:
        geo = f"{zy}, {sat}, {xd}, {_prod(xi.shape[:-2])}, {xi.shape[-2]}, {xi.shape[-1]}, {y}, {yd}"
        if "in_table" in p:
            return (f"ddnd_upsample2x_table_gap8({x}, {c('in_table', np.asarray(p['in_table']), 'int32')}, "
                    f"{a['in_min']}, {m0()}, {geo});")
        return f"ddnd_upsample2x_gap8({x}, {zx}, {m0()}, {geo});"
    if op == "upsample2x" and "in_table" in p:
        ups = ", ".join(c_int(np.asarray(p[k]).reshape(-1)[0]) for k in ("out_mant", "exp"))
        return (f"ddnd_upsample2x_table({x}, {c('in_table', np.asarray(p['in_table']), 'int64')}, "
                f"{a['in_min']}, {ups}, {zy}, {sat}, {xd}, {_prod(xi.shape[:-2])}, "
                f"{xi.shape[-2]}, {xi.shape[-1]}, {y}, {yd});")
    if op == "upsample2x":
        ups = ", ".join(c_int(np.asarray(p[k]).reshape(-1)[0]) for k in ("in_mant", "out_mant", "exp"))
        return (f"ddnd_upsample2x({x}, {zx}, {ups}, {zy}, {sat}, {xd}, {_prod(xi.shape[:-2])}, "
                f"{xi.shape[-2]}, {xi.shape[-1]}, {y}, {yd});")
    if op == "pad_reflect":
        pt, pl, pb, pr = a["pads"]
        return (f"ddnd_pad_reflect({x}, {pt}, {pl}, {pb}, {pr}, {xd}, {_prod(xi.shape[:-2])}, "
                f"{xi.shape[-2]}, {xi.shape[-1]}, {y});")
    if op == "avgpool":
        (kh, kw), (sh, sw), pads = a["kernel_shape"], a["stride"], a["pads"]
        _, ch, h, w = xi.shape
        return (f"ddnd_avgpool({x}, {zx}, {kh}, {kw}, {sh}, {sw}, {pads[0]}, {pads[1]}, {pads[2]}, "
                f"{pads[3]}, {m0()}, {zy}, {sat}, {xd}, {ch}, {h}, {w}, {y}, {yd});")
    if op in ("layernorm", "softmax", "l2norm"):
        cdim = int(xi.shape[-1])
        rows = _prod(xi.shape) // cdim
        if op == "layernorm" and gap8:
            return (f"ddnd_layernorm_gap8({x}, {zx}, {c('gamma', _per(p['gamma'], cdim))}, "
                    f"{c('beta', _per(p['beta'], cdim))}, {c_int(a['eps_q'])}, {a['q']}, "
                    f"{c_int(np.asarray(p['shift']).reshape(-1)[0])}, {zy}, {sat}, "
                    f"{xd}, {rows}, {cdim}, {y}, {yd});")
        if op == "layernorm":
            return (f"ddnd_layernorm({x}, {zx}, {c('gamma', _per(p['gamma'], cdim))}, "
                    f"{c('beta', _per(p['beta'], cdim))}, {c_int(a['eps_q'])}, "
                    f"{c_int(np.asarray(p['shift']).reshape(-1)[0])}, {zy}, {sat}, "
                    f"{xd}, {rows}, {cdim}, {y}, {yd});")
        if op == "softmax":
            return (f"ddnd_softmax{'_gap8' if gap8 else ''}({x}, {c('exp_lut', np.asarray(p['exp_lut']).astype(np.int32))}, {m0()}, "
                    f"{zy}, {sat}, {xd}, {rows}, {cdim}, {y}, {yd});")
        return (f"ddnd_l2norm{'_gap8' if gap8 else ''}({x}, {zx}, {c_int(a['eps_q'])}, {m0()}, {zy}, {sat}, {xd}, {rows}, "
                f"{cdim}, {y}, {yd});")
    if op == "transpose":
        shape = list(xi.shape)
        perm = list(a["perm"])
        while len(shape) > 4 and shape[0] == 1 and perm[0] == 0:
            shape, perm = shape[1:], [q - 1 for q in perm[1:]]
        return (f"ddnd_transpose({x}, {c('perm', np.array(perm + [0] * (4 - len(perm))))}, {xd}, "
                f"{len(shape)}, {c('dims', np.array(shape + [1] * (4 - len(shape))))}, {y});")
    if op == "reshape":
        return f"ddnd_reshape({x}, {xd}, {_prod(xi.shape)}, {y});"
    if op == "gather":
        axis = a["axis"] % len(xi.shape)
        idx = np.array(a["indices"]).reshape(-1)
        return (f"ddnd_gather({x}, {c('indices', idx)}, {idx.size}, {xd}, {_prod(xi.shape[:axis])}, "
                f"{xi.shape[axis]}, {_prod(xi.shape[axis + 1:])}, {y});")
    raise DDNDError(f"emit: node {node.name!r} has op {op!r}, which has no C kernel")
