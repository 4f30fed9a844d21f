"""Whether ONNX Runtime's int8 kernels compute the same on this CPU as everywhere else.

ORT's x86 u8s8 / s8s8 GEMMs without VNNI use VPMADDUBSW, whose int16 pair sums saturate
(ORT's quantization notes; what made an oracle test 37 LSB off on AVX-512F without VNNI).
Tests that compare against those kernels (``session.qdqisint8allowed``) skip elsewhere, by name.

ORT 1.32 runs a float32 LayerNormalization row of 8 or more values with MLAS's AVX2+FMA kernel
on x86 CPUs with AVX2 and FMA (AVX-512 ones included), and with a scalar loop elsewhere; the ort
form of DQ -> LayerNormalization -> Q (kernels.layernorm_f32) is the AVX2 kernel, so tests that
need it bit-exact skip where ORT computes otherwise (another CPU, another ORT version: before the
AVX2 kernel, ORT summed x and x^2 in float32 and divided by the square root), by name; a probe
against ORT decides (``ort_layernorm_is_emulated``).
"""

from __future__ import annotations

import functools
import platform

import pytest


def _x86_flags() -> set[str] | None:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        return None
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def int8_kernels_exact() -> bool:
    flags = _x86_flags()
    return flags is None or bool(flags & {"avx512_vnni", "avx_vnni", "amx_int8"})


needs_exact_int8_kernels = pytest.mark.skipif(
    not int8_kernels_exact(),
    reason="ONNX Runtime's int8 GEMMs saturate (VPMADDUBSW) on x86 without VNNI: not comparable")


def dq_ln_q(c, sx, zx, gamma, beta, eps, sy, zy, dtype=None):
    """A DequantizeLinear -> LayerNormalization -> QuantizeLinear ONNX model (rows of c) whose
    outputs are the codes ``yq`` and the float32 LayerNorm output ``y``."""
    import numpy as np
    from onnx import TensorProto, helper, numpy_helper

    dtype = TensorProto.INT8 if dtype is None else dtype
    f32, npdt = np.float32, (np.int8 if dtype == TensorProto.INT8 else np.uint8)
    nodes = [helper.make_node("DequantizeLinear", ["xq", "sx", "zx"], ["x"]),
             helper.make_node("LayerNormalization", ["x", "g", "b"], ["y"], axis=-1, epsilon=eps),
             helper.make_node("QuantizeLinear", ["y", "sy", "zy"], ["yq"])]
    inits = [numpy_helper.from_array(np.array(sx, f32), "sx"), numpy_helper.from_array(np.array(zx, npdt), "zx"),
             numpy_helper.from_array(np.asarray(gamma, f32), "g"), numpy_helper.from_array(np.asarray(beta, f32), "b"),
             numpy_helper.from_array(np.array(sy, f32), "sy"), numpy_helper.from_array(np.array(zy, npdt), "zy")]
    g = helper.make_graph(nodes, "dq_ln_q", [helper.make_tensor_value_info("xq", dtype, [None, c])],
                          [helper.make_tensor_value_info("yq", dtype, [None, c]),
                           helper.make_tensor_value_info("y", TensorProto.FLOAT, [None, c])], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    return m


@functools.lru_cache(maxsize=1)
def ort_layernorm_is_emulated() -> bool:
    """Whether this ONNX Runtime, on this CPU, computes a float32 LayerNormalization as the ort
    form does (kernels.layernorm_f32: ORT 1.32's MLAS AVX2+FMA kernel on x86 with AVX2 and FMA).
    Probed: rows of 13 and 48 values through ORT, every float32 output bit compared."""
    import numpy as np

    from ddnd_deploy.ortsession import ort_session
    from ddnd_deploy.intops import kernels as K
    from ddnd_deploy.intops.f32ops import f32_bits

    rng = np.random.default_rng(0)
    for c in (13, 48):
        gamma, beta = rng.normal(1, 0.5, c).astype(np.float32), rng.normal(0, 0.3, c).astype(np.float32)
        sess = ort_session(dq_ln_q(c, 0.05, 3, gamma, beta, 1e-5, 0.03, -2).SerializeToString(), optimize=False)
        xq = rng.integers(-128, 128, (256, c)).astype(np.int8)
        _, yf = sess.run(None, {"xq": xq})
        got = K.layernorm_f32(xq, 3, f32_bits(gamma), f32_bits(beta), f32_bits([0.05, 2.0**-22, 1e-5]),
                              0, -2**40, 2**40)
        if not np.array_equal(got, np.rint(yf.astype(np.float64) * 2**22).astype(np.int64)):
            return False
    return True


LAYERNORM_REASON = ("this ONNX Runtime, on this CPU, computes LayerNormalization otherwise than the "
                    "ort form (ORT 1.32's MLAS AVX2+FMA kernel, taken on x86 with AVX2 and FMA)")
# a string condition: evaluated when a test runs (the probe opens an ORT session), not at import;
# the test module must import ort_layernorm_is_emulated
needs_ort_avx2_layernorm = pytest.mark.skipif("not ort_layernorm_is_emulated()", reason=LAYERNORM_REASON)
