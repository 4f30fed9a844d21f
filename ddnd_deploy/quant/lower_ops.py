"""Region handlers of the QDQ -> IntGraph lowering: one method per float-op pattern.

``Builder.lower_region`` peels trailing data movement, then picks a handler from
``HANDLERS`` (op type -> method name) or one of the multi-op patterns (elementwise LUT,
L2 normalisation, ``MatMul -> Add(DQ(int32 bias))`` with no Q between them, which is how
ddnd-deploy's writer quantizes a Linear: one matmul with bias, like a Gemm). Every
real-valued ratio becomes an int32 multiplier and shift here; the arithmetic that uses them
is in ``kernels``.
"""

from __future__ import annotations


import numpy as np

from ddnd_deploy.errors import DDNDError
from ddnd_deploy.intops.fixedpoint import (DEFAULT_ROUNDING, INT32_LIM, quantize_multiplier_array,
                                          quantize_real)
from ddnd_deploy.intops import kernels as K
from ddnd_deploy.ir import registry
from ddnd_deploy.intops.intgraph import IntNode, TensorInfo, dtype_range
from ddnd_deploy.quant.lower_other import OtherHandlers, span
from ddnd_deploy.quant.lower_tables import SHAPE_OPS, float32_grid, run_chain, wide_qparams

# the op sets of the lowering, from the ONNX op registry (ir/registry.py)
MOVEMENT = set(registry.MOVEMENT)
ELEMENTWISE = set(registry.TABULATED)
L2NORM = set(registry.L2NORM_PATTERN)
HANDLERS = dict(registry.HANDLERS)
SUPPORTED = sorted(set(HANDLERS) | MOVEMENT | ELEMENTWISE | L2NORM)
CLAMPED = ("conv2d", "dwconv2d", "pointwise", "matmul")   # the integer ops that take a fused clamp
# a one-row matmul with n >= VECTOR_MIN_N outputs (a classifier head) becomes a 1x1 conv, whose tiles chunk
# the outputs and their weight rows, when its per-core column (k bytes, twice) stays small; a head of few
# outputs (a steering value) stays one matmul holding its k x n weight whole
VECTOR_MIN_N, VECTOR_MAX_K = 8, 2048


def _mq(reals):
    m, s = quantize_multiplier_array(np.atleast_1d(np.asarray(reals, dtype=np.float64)))
    return m, s


def _ort_scale(s_in, s_w, s_out):
    """ORT's QLinearConv / QLinearMatMul output scale, float32(float32(s_in s_w) / s_out).

    The kernels requantize as ORT does, float32(float32(acc) * scale) rounded half to even, so
    the multiplier must be ORT's float32 value, exactly representable as (m, shift).
    """
    f = np.float32
    return (f(s_in) * np.asarray(s_w, dtype=f) / f(s_out)).astype(np.float64)


def subpixel_phases(k: int, s: int, p0: int, p1: int, n_in: int, n_out: int):
    """One axis of a ConvTranspose (kernel k, stride s, pads p0/p1, n_in -> n_out) as the s phases
    of a stride-1 conv over its input: output r + s m (phase r) sums x[m + q - (J - 1) + u] times
    w[t0 + s (J - 1 - u)] over the phase's J taps t0, t0 + s, .. < k (t0 = (r + p0) mod s,
    q = (r + p0 - t0) / s). All phases share one kernel of K taps, phase r's at offset off_r, and
    the conv's padding P before and A after: (P, A, K, rows, [(t0, J, off_r)] per phase), or None
    when the padding after would reach a whole kernel (the zero insertion runs it instead)."""
    taps = []
    for r in range(s):
        t0 = (r + p0) % s
        j = len(range(t0, k, s))
        taps.append((t0, j, (r + p0 - t0) // s))
    before = [j - 1 - q for _, j, q in taps if j]
    pad0 = max(before) if before else 0
    offs = [pad0 - (j - 1 - q) if j else 0 for _, j, q in taps]
    kk = max([o + j for o, (_, j, _) in zip(offs, taps)] + [1])
    rows = -(-n_out // s)
    pad1 = max(0, rows + kk - 1 - n_in - pad0)
    if pad0 < 0 or pad0 > kk - 1 or pad1 > kk - 1:
        return None
    del p1      # (the output size n_out holds the pad after and output_padding)
    return pad0, pad1, kk, rows, [(t0, j, o) for (t0, j, _), o in zip(taps, offs)]


def _subpixel_macs(phases, cout: int, cin: int) -> int:
    (ph, pw), n = phases, 1
    for p, s in ((ph, len(ph[4])), (pw, len(pw[4]))):
        n *= s
    return cout * n * ph[3] * pw[3] * cin * ph[2] * pw[2]


class Builder(OtherHandlers):
    """Accumulates IntNodes and TensorInfos while lowering regions in graph order."""

    def __init__(self, qm, rounding: str = DEFAULT_ROUNDING):
        self.qm = qm
        self.rounding = rounding
        self.gap8 = rounding == "gap8"
        self.nodes: list[IntNode] = []
        self.tensors: dict[str, TensorInfo] = {}
        self.int_name: dict[str, str] = {}  # ONNX Q output (or graph input) -> int tensor
        self.onnx_name: dict[str, str] = {}  # int tensor -> its ONNX Q output
        self.chains: dict[str, tuple[str, list]] = {}  # LUT tensor -> (root, ONNX nodes)

    # ---- bookkeeping -------------------------------------------------------------
    def emit(self, name, op, inputs, outputs, attrs=None, params=None, macs=0):
        if op == "lut" and len(params["lut"]) == 65536 and np.asarray(params["lut"]).dtype.itemsize == 1:
            steps = K.table_steps(params["lut"], attrs["in_min"])
            if steps is not None:  # a monotone int16 -> 8-bit table (a Sigmoid): keep its steps
                op, attrs, params = "lut_steps", {"y0": steps[1]}, {"thresholds": steps[0].astype(np.int16)}
        elif op == "lut" and len(params["lut"]) == 65536 and np.asarray(params["lut"]).dtype.itemsize == 2:
            # an int16 -> int16 table (a Sigmoid to an int16 disp_0): 128 KiB, no L1 tile holds
            # it; gap8 keeps it as linear interpolation within 1 LSB, ort only where that is exact
            interp = K.table_interp(params["lut"], attrs["in_min"], -32768, 32767, tol=1 if self.gap8 else 0)
            if interp is not None:
                op, attrs, params = "lut_interp", interp[1], {"knots": interp[0].astype(np.int32)}
        self.nodes.append(IntNode(name, op, list(inputs), list(outputs), attrs or {},
                                  params or {}, int(macs)))

    def t(self, name) -> TensorInfo:
        return self.tensors[name]

    def check_acc(self, node, bound, what="accumulator") -> None:
        """gap8 requantizes int32 accumulators: refuse a node whose bound reaches 2^31."""
        bound = int(np.max(bound))
        if self.gap8 and bound > INT32_LIM:
            raise DDNDError(f"node {node.name!r} ({node.op_type}): its {what} can reach {bound:,}, "
                            "beyond the int32 of the gap8 rounding; lower with --rounding ort")

    def eliminate_dead(self, outputs):
        needed = set(outputs)
        kept = []
        for n in reversed(self.nodes):
            if any(o in needed for o in n.outputs):
                kept.append(n)
                needed.update(n.inputs)
        self.nodes = kept[::-1]

    def live_tensors(self):
        live = set()
        for n in self.nodes:
            live.update(n.inputs)
            live.update(n.outputs)
        return live

    # ---- region dispatch ---------------------------------------------------------
    def lower_region(self, qnode, nodes, inputs, out):
        qm = self.qm
        acts = list(dict.fromkeys(self.int_name[i] for i in inputs))
        core = [n for n in nodes if n.op_type not in SHAPE_OPS]
        tail = []
        cur = qm.producer.get(qnode.input[0])
        while cur is not None and cur.op_type in MOVEMENT and len(core) > len(tail) + 1:
            tail.insert(0, cur)
            cur = qm.producer.get(cur.input[0])
        body = [n for n in core if n not in tail]
        core_out = out
        if tail:
            core_out = tail[0].input[0]
            o = self.t(out)
            self.tensors[core_out] = TensorInfo(core_out, qm.shapes[core_out], o.dtype, o.scale,
                                                o.zero_point)
        self._lower_body(qnode, body, nodes, inputs, acts, core_out)
        src = core_out
        for i, n in enumerate(tail):
            dst = out if i == len(tail) - 1 else n.output[0]
            if dst != out:
                o = self.t(out)
                self.tensors[dst] = TensorInfo(dst, qm.shapes[dst], o.dtype, o.scale, o.zero_point)
            self.movement(n, src, dst)
            src = dst

    def _lower_body(self, qnode, body, nodes, inputs, acts, out):
        ops = [n.op_type for n in body]
        name = body[-1].name if body else qnode.name
        if self._is_lut(body, acts):
            return self.lut(qnode, nodes, inputs, acts, out, name)
        pre = self._elementwise_prefix(body)
        if pre and len(body) - len(pre) == 1 and ops[-1] in HANDLERS and len(acts) == 1:
            if ops[-1] == "Resize" and self.resize_mode(body[-1]) == "linear":
                # ORT: DQ -> ELU -> Resize -> Q, all float32: exactly that
                root, lo, real = self._prefix_values(pre, acts[0])
                grid = float32_grid(real)
                if grid is not None:
                    return self.resize(body[-1], [root], out, table=(grid[0], lo, grid[1]))
            acts = [self._prefix_lut(qnode, pre, acts[0], out)]
            return getattr(self, HANDLERS[ops[-1]])(body[-1], acts, out)
        if len(body) == 1 and ops[0] in HANDLERS:
            return getattr(self, HANDLERS[ops[0]])(body[0], acts, out)
        if ops == ["MatMul", "Add"] and len(acts) == 1:
            return self.matmul_bias(body[0], body[1], acts, out)
        if len(body) == 1 and ops[0] in MOVEMENT:
            return self.movement(body[0], acts[0], out)
        if "ReduceL2" in ops and "Div" in ops and set(ops) <= L2NORM:
            return self.l2norm(body, acts, out)
        if len(body) >= 2 and ops[-1] in registry.FUSABLE and ops[0] in ("Conv", "ConvTranspose", "MatMul", "Gemm") \
                and body[-1].input[0] == body[-2].output[0]:
            return self.clamped(qnode, body, nodes, inputs, acts, out)
        bad = next((n for n in body if n.op_type not in SUPPORTED), body[0] if body else qnode)
        raise DDNDError(
            f"unsupported pattern at node {bad.name!r} (op {bad.op_type}, region "
            f"{'+'.join(ops) or 'empty'}); supported ops: {', '.join(SUPPORTED)}")

    def clamped(self, qnode, body, nodes, inputs, acts, out):
        """A layer (Conv, MatMul, MatMul + bias Add, Gemm) whose output a Relu or Clip reads with no
        QuantizeLinear between them: the layer's requantized output clamped to the codes of the
        clamp's bounds (Q is monotone, so Q(clip(x, a, b)) = clip(Q(x), Q(a), Q(b)))."""
        clamp, y = body[-1], self.t(out)
        lo, hi = -np.inf, np.inf
        if clamp.op_type == "Relu":
            lo = 0.0
        else:
            for i, which in ((1, "min"), (2, "max")):
                if len(clamp.input) > i and clamp.input[i]:
                    v = self.qm.const.get(clamp.input[i])
                    if v is None or v.size != 1:
                        raise DDNDError(f"node {clamp.name!r} (Clip): its {which} must be a constant scalar; "
                                        "the integer lowering supports Clip with constant min and max")
                    lo, hi = (float(v.reshape(())), hi) if i == 1 else (lo, float(v.reshape(())))
        start = len(self.nodes)
        self._lower_body(qnode, body[:-1], nodes, inputs, acts, out)
        made = [n for n in self.nodes[start:] if n.op != "reshape"]     # (a vector matmul's views)
        convs = [n for n in made if n.op in CLAMPED]
        if body[0].op_type == "ConvTranspose":   # its conv, between copies of codes
            fused = len(convs) == 1 and all(n.op in CLAMPED + ("zero_insert", "depth_to_space") for n in made)
        else:
            fused = len(made) == 1 and bool(convs)
        if not fused:
            raise DDNDError(f"unsupported pattern at node {clamp.name!r} (op {clamp.op_type} after "
                            f"{body[0].op_type}): the clamp fuses into one conv or matmul only")
        qlo, qhi = dtype_range(y.dtype)
        code = lambda r: int(np.clip(np.round(np.float32(r) / np.float32(y.scale)) + y.zero_point, qlo, qhi))  # noqa: E731
        for conv in convs:
            conv.attrs["clamp"] = (code(lo) if np.isfinite(lo) else qlo, code(hi) if np.isfinite(hi) else qhi)

    def _elementwise_prefix(self, body):
        """Leading elementwise nodes (scalar constants) that only feed each other / the rest."""
        pre = []
        for n in body:
            if n.op_type not in ELEMENTWISE or any(
                    i in self.qm.const and self.qm.const[i].size != 1 for i in n.input):
                break
            pre.append(n)
        return pre

    def _prefix_values(self, pre, act):
        """(root tensor, its lowest code, the float32 real value of ``pre`` on every root code)
        for an elementwise prefix of a region, run in ORT with the LUT chain it extends."""
        qm = self.qm
        root = self.chains[act][0] if act in self.chains else act
        chain = list(self.chains[act][1]) if act in self.chains else []
        chain += [qm.producer[i] for n in pre for i in n.input
                  if i in qm.dq_source and qm.producer[i] not in chain] + pre
        rt = self.t(root)
        lo, hi = dtype_range(rt.dtype)
        feed = root if root in qm.inputs else self.onnx_name[root]
        real = run_chain(qm, chain, feed, rt, np.arange(lo, hi + 1), pre[-1].output[0],
                          float_out=True)
        if not np.all(np.isfinite(real)):
            raise DDNDError(f"node {pre[-1].name!r} ({pre[-1].op_type}): the elementwise ops "
                            "before the region's last op give non-finite values")
        return root, lo, real

    def _prefix_lut(self, qnode, pre, act, out):
        """An elementwise prefix of a region (where ORT put no Q between it and the region's
        last op) becomes a LUT to an int16 tensor: ``wide_qparams`` picks its scale and zero
        point from the real values the table takes, so none of them clips (the rest of the
        region, which ORT runs in float32, sees them all)."""
        qm = self.qm
        tmp = pre[-1].output[0]
        root, lo, real = self._prefix_values(pre, act)
        scale, zp = wide_qparams(float(real.min()), float(real.max()), self.t(root).scale)
        self.tensors[tmp] = TensorInfo(tmp, qm.shapes[tmp], "int16", scale, zp)
        table = quantize_real(real, scale, zp, -32768, 32767).astype(np.int16)
        self.emit(pre[-1].name, "lut", [root], [tmp], {"in_min": lo}, {"lut": table}, 0)
        return tmp

    def _is_lut(self, body, acts):
        """One root tensor, elementwise ops only, scalar constants, or a chain of LUTs."""
        if any(n.op_type not in ELEMENTWISE for n in body):
            return False
        for n in body:
            for i in n.input:
                if i in self.qm.const and self.qm.const[i].size != 1:
                    return False
        roots = {self.chains[a][0] if a in self.chains else a for a in acts}
        return len(roots) == 1

    # ---- LUT ---------------------------------------------------------------------
    def lut(self, qnode, nodes, inputs, acts, out, name):
        """Tabulate Q(f(DQ(x))) by running this region (and the LUT chains it reads) in ORT."""
        qm = self.qm
        root = self.chains[acts[0]][0] if acts[0] in self.chains else acts[0]
        chain: list = []
        for a in acts:
            if a in self.chains:
                chain += [n for n in self.chains[a][1] if n not in chain]
        for n in nodes:
            for i in n.input:
                if i in qm.dq_source and qm.producer[i] not in chain:
                    chain.append(qm.producer[i])
        chain += [n for n in nodes if n not in chain] + [qnode]
        self.chains[out] = (root, chain)
        rt = self.t(root)
        lo, hi = dtype_range(rt.dtype)
        codes = np.arange(lo, hi + 1)
        feed = root if root in qm.inputs else self.onnx_name[root]
        table = run_chain(qm, chain, feed, rt, codes, qnode.output[0])
        o = self.t(out)
        table = table.astype(np.int16 if o.dtype == "int16" else np.int8 if o.dtype == "int8"
                             else np.uint8)
        self.emit(name, "lut", [root], [out], {"in_min": lo}, {"lut": table}, 0)

    # ---- convolution and matmul ---------------------------------------------------
    def _vector_matmul(self, node, src, out, w, bias, m, s):
        """A constant-weight matmul of one row (a linear layer's head: any output count) as a 1x1
        conv of a k x 1 x 1 map between two views, so that its tiles chunk the n outputs (and the
        n x k weight rows) like a pointwise conv's channels."""
        k, n = w.shape
        a, y = self.t(src), self.t(out)
        a4, y4 = f"{out}/in_k11", f"{out}/out_n11"
        self.tensors[a4] = TensorInfo(a4, (1, k, 1, 1), a.dtype, a.scale, a.zero_point)
        self.tensors[y4] = TensorInfo(y4, (1, n, 1, 1), y.dtype, y.scale, y.zero_point)
        self.emit(f"{node.name}/as_map", "reshape", [src], [a4], {"shape": (1, k, 1, 1)}, {}, 0)
        self.emit(node.name, "pointwise", [a4], [y4], {"kernel_shape": (1, 1)},
                  {"weight": np.ascontiguousarray(w.T).reshape(n, k, 1, 1), "bias": bias, "multiplier": m,
                   "shift": s}, k * n)
        self.emit(f"{node.name}/as_row", "reshape", [y4], [out], {"shape": tuple(y.shape)}, {}, 0)

    def _weight(self, node, name, axis_expected):
        w = self.qm.dq_const(name)
        if w is None:
            raise DDNDError(f"node {node.name!r} ({node.op_type}): weight {name!r} is not a "
                            "DequantizeLinear of an int8 initializer; quantize weights in QDQ")
        q, s, zp, axis = w
        if np.any(zp != 0):
            raise DDNDError(f"node {node.name!r}: weight {name!r} has a non-zero zero point; "
                            "sq8 needs symmetric weights")
        if s.size > 1 and (axis % q.ndim != axis_expected or s.size != q.shape[axis_expected]):
            # a scale per input channel (or row of a MatMul) cannot fold into the per-output
            # requantization; with square weights it would silently scale the wrong channels
            raise DDNDError(f"node {node.name!r} ({node.op_type}): weight {name!r} is quantized "
                            f"along axis {axis}, not its output-channel axis {axis_expected}; "
                            "quantize weights per output channel")
        return q.astype(np.int8), s.reshape(-1)

    def _bias(self, name, scale, n):
        """int32 bias on the accumulator scale ``scale`` (per channel): the file's own int32
        codes when it stores them on that scale (ORT's QDQ bias), else round(b / scale)."""
        if not name:
            return np.zeros(n, dtype=np.int32)
        scale = np.broadcast_to(np.asarray(scale, np.float64), (n,))
        dq = self.qm.dq_const(name)
        if dq is not None and dq[0].dtype == np.int32 and not np.any(dq[2]):
            bs = np.broadcast_to(dq[1].reshape(-1), (n,))
            if np.allclose(bs, scale, rtol=1e-6, atol=0):
                return np.broadcast_to(dq[0].reshape(-1), (n,)).astype(np.int32)
        b = np.broadcast_to(self.qm.const[name].astype(np.float64).reshape(-1), (n,))
        return np.round(b / scale).astype(np.int64).clip(-2**31, 2**31 - 1).astype(np.int32)

    def conv(self, node, acts, out):
        qm = self.qm
        x, y = self.t(acts[0]), self.t(out)
        w, sw = self._weight(node, node.input[1], 0)
        cout, cin_g, kh, kw = w.shape
        sw = np.broadcast_to(sw, (cout,))
        bias = self._bias(node.input[2] if len(node.input) > 2 else "", x.scale * sw, cout)
        stride = tuple(qm.attr(node, "strides", [1, 1]))
        dil = tuple(qm.attr(node, "dilations", [1, 1]))
        pads = tuple(qm.attr(node, "pads", [0, 0, 0, 0]))
        groups = int(qm.attr(node, "group", 1))
        m, s = _mq(_ort_scale(x.scale, sw, y.scale))
        # |acc| <= |bias| + max|x - zp| sum|w| per output channel (padded taps add 0)
        self.check_acc(node, np.abs(bias.astype(np.int64))
                       + span(x) * np.abs(w.astype(np.int64)).reshape(cout, -1).sum(axis=1))
        cin = x.shape[1]
        macs = int(np.prod(y.shape)) * cin_g * kh * kw
        params = {"weight": w, "bias": bias, "multiplier": m, "shift": s}
        if groups == cin == cout and cin_g == 1 and groups > 1:
            self.emit(node.name, "dwconv2d", acts, [out],
                      {"stride": stride, "dilation": dil, "pads": pads, "groups": groups,
                       "kernel_shape": (kh, kw)}, params, macs)
        elif (kh, kw) == (1, 1) and stride == (1, 1) and pads == (0, 0, 0, 0) and groups == 1:
            self.emit(node.name, "pointwise", acts, [out], {"kernel_shape": (1, 1)}, params, macs)
        else:
            self.emit(node.name, "conv2d", acts, [out],
                      {"stride": stride, "dilation": dil, "pads": pads, "groups": groups,
                       "kernel_shape": (kh, kw)}, params, macs)

    def conv_transpose(self, node, acts, out):
        """ConvTranspose(x, w [I, O/g, kh, kw]) as stride-1 convolutions that compute its sums of
        products exactly. Group 1 with a stride over 1: one conv2d of its sub-pixel phases, then
        depth_to_space (``_subpixel``), where that computes fewer products and no phase reads past
        the input. Otherwise zero_insert -> a stride-1 conv of padding 0: x's pixels sh, sw apart
        with sh - 1, sw - 1 rows and columns of its zero-point code between them, borders of
        kernel - 1 - pad (output_padding more at the bottom and right), then the conv with the
        kernel flipped in H and W and its in/out channels swapped ([O, I/g, kh, kw]); the inserted
        codes add 0. With stride 1 the borders are the conv's own zero-point padding (no
        zero_insert). The existing conv kernels, tiling and budget run every form."""
        qm = self.qm
        x, y = self.t(acts[0]), self.t(out)
        groups = int(qm.attr(node, "group", 1))
        w, sw = self._weight(node, node.input[1], 1 if groups == 1 else 0)
        cin, cout_g, kh, kw = w.shape
        stride = tuple(int(v) for v in qm.attr(node, "strides", [1, 1]))
        pt, pl, pb, pr = (int(v) for v in qm.attr(node, "pads", [0, 0, 0, 0]))
        oph, opw = (int(v) for v in qm.attr(node, "output_padding", [0, 0]))
        # (pads 0 .. kernel - 1 and output_padding below the stride: zero_insert's onnx_rules)
        if groups == 1:
            flipped = np.ascontiguousarray(np.transpose(w[:, :, ::-1, ::-1], (1, 0, 2, 3)))
        else:
            flipped = np.ascontiguousarray(w[:, :, ::-1, ::-1])
        cout = flipped.shape[0]
        sw = np.broadcast_to(sw, (cout,))
        bias = self._bias(node.input[2] if len(node.input) > 2 else "", x.scale * sw, cout)
        m, s = _mq(_ort_scale(x.scale, sw, y.scale))
        # |acc| <= |bias| + max|x - zp| sum|w| per output channel (inserted and border codes add 0)
        self.check_acc(node, np.abs(bias.astype(np.int64))
                       + span(x) * np.abs(flipped.astype(np.int64)).reshape(cout, -1).sum(axis=1))
        n, _, h, wd = x.shape
        pads = (kh - 1 - pt, kw - 1 - pl, kh - 1 - pb + oph, kw - 1 - pr + opw)
        params = {"weight": flipped, "bias": bias, "multiplier": m, "shift": s}
        macs = int(np.prod(y.shape)) * flipped.shape[1] * kh * kw
        if groups == 1 and stride != (1, 1) and y.shape[2] % stride[0] == 0:
            phases = (subpixel_phases(kh, stride[0], pt, pb, h, y.shape[2]),
                      subpixel_phases(kw, stride[1], pl, pr, wd, y.shape[3]))
            if None not in phases and _subpixel_macs(phases, cout, cin) < macs:
                return self._subpixel(node, acts[0], out, w, phases, stride, bias, m, s)
        src, conv_pads = acts[0], pads
        if stride != (1, 1):
            # the spread map holds sh rows per input row (its last row's sh - 1 below it): its tiles
            # band whole input rows; the conv pads the rest of the top and bottom borders itself
            grouped = 0 <= pads[2] - (stride[0] - 1) <= kh - 1
            spread = (0, pads[1], stride[0] - 1, pads[3]) if grouped else pads
            src = f"{out}/zero_inserted"
            conv_pads = (pads[0], 0, pads[2] - (stride[0] - 1), 0) if grouped else (0, 0, 0, 0)
            zshape = (n, cin, spread[0] + (h - 1) * stride[0] + 1 + spread[2],
                      spread[1] + (wd - 1) * stride[1] + 1 + spread[3])
            self.tensors[src] = TensorInfo(src, zshape, x.dtype, x.scale, x.zero_point)
            self.emit(f"{node.name}/zero_insert", "zero_insert", acts, [src],
                      {"stride": stride, "pads": spread, "value": int(x.zero_point)}, {}, 0)
        # stride 1: the borders are the conv's own padding (filled with the input's zero point)
        if groups == 1 and (kh, kw) == (1, 1) and conv_pads == (0, 0, 0, 0):
            self.emit(node.name, "pointwise", [src], [out], {"kernel_shape": (1, 1)}, params, macs)
            return
        geo = {"stride": (1, 1), "dilation": (1, 1), "pads": conv_pads, "groups": groups, "kernel_shape": (kh, kw)}
        self.emit(node.name, "dwconv2d" if groups > 1 else "conv2d", [src], [out], geo, params, macs)

    def _subpixel(self, node, src, out, w, phases, stride, bias, m, s):
        """A ConvTranspose (group 1) of stride over 1 as one stride-1 conv2d of its sh * sw
        sub-pixel phases, then depth_to_space (DCR): phase (ry, rx) of output channel o is conv
        channel (ry sw + rx) O + o, its kernel the taps of w that reach that phase (flipped, at the
        phase's offset in the common kernel: ``subpixel_phases``). Every output is the transposed
        convolution's sum of products without the zero insertion's zero taps."""
        x, y = self.t(src), self.t(out)
        (ph, pw), (sh, sw) = phases, stride
        cin, cout = w.shape[0], w.shape[1]
        kh2, kw2 = ph[2], pw[2]
        wc = np.zeros((sh, sw, cout, cin, kh2, kw2), np.int8)
        for ry, (ty, jy, oy) in enumerate(ph[4]):
            for rx, (tx, jx, ox) in enumerate(pw[4]):
                for uy in range(jy):
                    for ux in range(jx):
                        wc[ry, rx, :, :, oy + uy, ox + ux] = w[:, :, ty + sh * (jy - 1 - uy), tx + sw * (jx - 1 - ux)].T
        wc = wc.reshape(sh * sw * cout, cin, kh2, kw2)
        rep = lambda v: np.tile(np.asarray(v).reshape(-1), sh * sw).astype(np.int32)  # noqa: E731  (per phase)
        self.check_acc(node, np.abs(rep(bias).astype(np.int64))
                       + span(x) * np.abs(wc.astype(np.int64)).reshape(len(wc), -1).sum(axis=1))
        rows, cols = x.shape[2] + ph[0] + ph[1] - kh2 + 1, x.shape[3] + pw[0] + pw[1] - kw2 + 1
        mid = f"{out}/phases"
        self.tensors[mid] = TensorInfo(mid, (1, sh * sw * cout, rows, cols), y.dtype, y.scale, y.zero_point)
        geo = {"stride": (1, 1), "dilation": (1, 1), "pads": (ph[0], pw[0], ph[1], pw[1]), "groups": 1,
               "kernel_shape": (kh2, kw2)}
        self.emit(node.name, "conv2d", [src], [mid], geo,
                  {"weight": wc, "bias": rep(bias), "multiplier": rep(m), "shift": rep(s)},
                  len(wc) * rows * cols * cin * kh2 * kw2)
        self.emit(f"{node.name}/depth_to_space", "depth_to_space", [mid], [out], {"block": (sh, sw)}, {}, 0)

    def matmul(self, node, acts, out):
        if node.input[1] in self.qm.dq_source:
            a, b, y = self.t(acts[0]), self.t(acts[1]), self.t(out)
            m, s = _mq(_ort_scale(a.scale, b.scale, y.scale))
            k = a.shape[-1]
            self.check_acc(node, k * span(a) * span(b))
            self.emit(node.name, "matmul", acts, [out], {}, {"multiplier": m, "shift": s},
                      int(np.prod(y.shape)) * k)
            return
        self._matmul_weight(node, acts, out, node.input[1], False, "")

    def matmul_bias(self, mm, add, acts, out):
        """MatMul(a, DQ(w)) -> Add(DQ(bias)) with no Q between them: a matmul with bias."""
        qm = self.qm
        bias = next((i for i in add.input if i != mm.output[0]), "")
        if mm.output[0] not in add.input or qm.dq_const(mm.input[1]) is None \
                or bias not in qm.const:
            raise DDNDError(f"unsupported pattern at node {mm.name!r} (MatMul+Add): needs a "
                            "constant DequantizeLinear weight and a constant bias")
        self._matmul_weight(mm, acts, out, mm.input[1], False, bias)

    def gemm(self, node, acts, out):
        qm = self.qm           # (transA 0, alpha = beta = 1: matmul's onnx_rules)
        bias = node.input[2] if len(node.input) > 2 else ""
        self._matmul_weight(node, acts, out, node.input[1], bool(qm.attr(node, "transB", 0)), bias)

    def _matmul_weight(self, node, acts, out, wname, trans, bias_name):
        a, y = self.t(acts[0]), self.t(out)
        w, sw = self._weight(node, wname, 0 if trans else 1)  # output channels: B's columns
        if trans:
            w = w.T
        k, n = w.shape
        sw = np.broadcast_to(sw, (n,))
        bias = self._bias(bias_name, a.scale * sw, n)
        m, s = _mq(_ort_scale(a.scale, sw, y.scale))
        self.check_acc(node, np.abs(bias.astype(np.int64))
                       + span(a) * np.abs(w.astype(np.int64)).sum(axis=0))
        if int(np.prod(a.shape[:-1])) == 1 and n >= VECTOR_MIN_N and k <= VECTOR_MAX_K:
            return self._vector_matmul(node, acts[0], out, w, bias, m, s)
        self.emit(node.name, "matmul", acts, [out], {},
                  {"weight": np.ascontiguousarray(w), "bias": bias, "multiplier": m, "shift": s},
                  int(np.prod(y.shape)) * k)
