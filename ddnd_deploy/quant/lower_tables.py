"""ONNX Runtime as the lowering's calculator: the tables of elementwise regions and the grids
of the tensors they feed.

``run_chain`` runs a region's ONNX nodes (with the LUT chain it extends and the DQ of every
quantized constant) on every code of its root tensor, with ORT's int8 kernels, so that a table
is what ORT computes in the model; ``float32_grid`` and ``wide_qparams`` place the float32 values
of an elementwise prefix (ELU before a Resize) on an integer grid.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import numpy_helper

from ddnd_deploy.ortsession import ort_session

SHAPE_OPS = {"Shape", "Constant", "ConstantOfShape"}


def float32_grid(real, max_bits: int = 40):
    """(A, ex): float32 values ``real`` as integers A on one grid, real = A 2^ex exactly, or
    None when some |A| would reach 2^max_bits (values too far apart in magnitude).

    Each nonzero float32 is M 2^(e - 24) with an integer mantissa M < 2^24 (frexp); ex is the
    smallest such e - 24, so every A = real / 2^ex is an integer and |A| < 2^(24 + e_max - ex).
    """
    v = np.asarray(real, dtype=np.float32).astype(np.float64)
    nz = v[v != 0]
    ex = int((np.frexp(nz)[1] - 24).min()) if nz.size else 0
    a = np.ldexp(v, -ex)
    if nz.size and np.abs(a).max() >= 2.0**max_bits:
        return None
    return a.astype(np.int64), ex


def wide_qparams(lo: float, hi: float, s_in: float) -> tuple[float, int]:
    """(scale, zero point) of an int16 tensor that holds every real value in [lo, hi] unclipped.

    The scale is s_in / 2^k, s_in the scale of the 8-bit tensor the table reads, with the
    largest k <= 16 for which hi - lo spans at most 65,534 steps: where the elementwise prefix
    is the identity (ELU above 0) the code is (x - z_in) 2^k exactly, so the float32 value
    that ORT hands to the rest of the region is reproduced bit for bit; elsewhere the error is
    at most s_in / 2^(k+1). A range wider than 65,534 input steps gets (hi - lo) / 65530
    (rounded to float32). The zero point centres [lo, hi] on the int16 codes, so
    round(lo / s) + zp >= -32767 and round(hi / s) + zp <= 32767.
    """
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    span = hi - lo
    k = 16
    while k > 0 and span / (s_in / 2.0**k) > 65534:
        k -= 1
    scale = s_in / 2.0**k
    if span / scale > 65534:
        scale = span / 65530
    scale = float(np.float32(scale))
    zp = int(np.clip(np.round(-(lo + hi) / (2.0 * scale)), -32768, 32767))
    return float(scale), zp


def with_const_dq(qm, chain):
    """``chain`` with the DequantizeLinear of every quantized constant it reads put back.

    ``QDQModel`` folds DQ(int8 constant) to a float initializer; ORT instead fuses
    DQ(activation), DQ(constant) -> Add/Mul -> Q into QLinearAdd / QLinearMul, whose rounding
    differs from the float op (ORT's quantize_static quantizes GELU's 1.0 and 0.5 this way).
    Keeping the DQ nodes lets ORT tabulate the chain with the kernels it runs in the model.
    """
    out = []
    for n in chain:
        for i in n.input:
            p = qm.producer.get(i)
            if p is not None and p.op_type == "DequantizeLinear" and p.input[0] in qm.const \
                    and p not in out and p not in chain:
                out.append(p)
        out.append(n)
    return out


def run_chain(qm, chain, feed_name, rt, codes, q_out, float_out=False):
    """Run the ONNX nodes ``chain`` in ONNX Runtime on every code of the root tensor: the LUT.

    ``feed_name`` is the root's ONNX Q output (or the float image input, fed pixel / 255). The
    session fuses DQ -> Add/Mul -> Q into QLinearAdd/QLinearMul as ORT does in the model
    (``session.qdqisint8allowed``); ``float_out`` returns the float32 values before any Q.
    """
    if feed_name in qm.inputs:
        feed = (codes.astype(np.float32) / np.float32(255.0))
        elem = onnx.TensorProto.FLOAT
    else:
        elem = onnx.helper.np_dtype_to_tensor_dtype(np.dtype(rt.dtype))
        feed = codes.astype(np.dtype(rt.dtype))
    chain = with_const_dq(qm, chain)
    made = {o for n in chain for o in n.output}
    consts, seen = [], set()
    for n in chain:
        for i in n.input:
            if i and i in qm.const and i not in seen and i != feed_name and i not in made:
                seen.add(i)
                consts.append(numpy_helper.from_array(np.asarray(qm.const[i]), i))
    graph = onnx.helper.make_graph(
        [n for n in chain if n.op_type not in SHAPE_OPS], "lut",
        [onnx.helper.make_tensor_value_info(feed_name, elem, [len(codes)])],
        [onnx.helper.make_tensor_value_info(q_out, onnx.TensorProto.FLOAT if float_out else
                                            onnx.helper.np_dtype_to_tensor_dtype(np.dtype(
                                                qm.q_info[q_out][3])), [len(codes)])], consts)
    model = onnx.helper.make_model(graph, opset_imports=list(qm.model.opset_import))
    model.ir_version = qm.model.ir_version
    sess = ort_session(model.SerializeToString(), int8_kernels=True)
    out = sess.run(None, {feed_name: feed})[0]
    return out if float_out else out.astype(np.int64)

