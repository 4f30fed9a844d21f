"""Whether ONNX Runtime's int8 kernels compute the same on this CPU as everywhere else.

ORT's x86 u8s8 / s8s8 GEMMs without VNNI use VPMADDUBSW, whose int16 pair sums saturate
(ORT's quantization notes; what made an oracle test 37 LSB off on AVX-512F without VNNI).
Tests that compare against those kernels (``session.qdqisint8allowed``) skip elsewhere, by name.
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
