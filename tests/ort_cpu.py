"""Whether ONNX Runtime's int8 kernels compute the same on this CPU as everywhere else.

ORT's x86 u8s8 / s8s8 GEMMs without VNNI use VPMADDUBSW, whose int16 pair sums saturate
(ORT's quantization notes; what made an oracle test 37 LSB off on AVX-512F without VNNI).
Tests that compare against those kernels (``session.qdqisint8allowed``) skip elsewhere, by name.

ORT 1.32 runs a float32 LayerNormalization row of 8 or more values with MLAS's AVX2+FMA kernel
on x86 CPUs with AVX2 and FMA (AVX-512 ones included), and with a scalar loop elsewhere; the ort
form of DQ -> LayerNormalization -> Q (kernels.layernorm_f32) is the AVX2 kernel, so tests that
need it bit-exact skip on other CPUs, by name.
"""

from __future__ import annotations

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


def ort_layernorm_is_avx2() -> bool:
    flags = _x86_flags()
    return flags is not None and {"avx2", "fma"} <= flags


needs_ort_avx2_layernorm = pytest.mark.skipif(
    not ort_layernorm_is_avx2(),
    reason="ONNX Runtime runs LayerNormalization with MLAS's AVX2+FMA kernel only on x86 with AVX2 "
           "and FMA; this CPU takes another path, which the ort form does not reproduce")
